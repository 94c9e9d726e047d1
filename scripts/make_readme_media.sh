#!/usr/bin/env bash
# Regenerate the README media in docs/img/ from the paper's synchronisation scenario:
#   docs/img/paper-sync-overview.png   (fig_overview: both planes, barrier margin, |q|)
#   docs/img/paper-sync.gif            (both planes side by side, 64 frames)
# Usage: scripts/make_readme_media.sh        (about 30 s; needs the venv of scripts/test.sh)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
MF=(env MPLBACKEND=Agg "$PY" -m mobius_formation.cli.core)
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
mkdir -p docs/img

"${MF[@]}" run paper-sync --out "$OUT/paper-sync" --no-progress >/dev/null
"${MF[@]}" plot "$OUT/paper-sync" --figure fig_overview --format png --dpi 85 --out "$OUT/fig"
"${MF[@]}" animate "$OUT/paper-sync" --out docs/img/paper-sync.gif --frames 64 --fps 12 \
    --width 560 --colors 48 --no-mp4

# Palette PNG: a quarter of the size, no visible loss for line art.
"$PY" - "$OUT/fig/fig_overview.png" docs/img/paper-sync-overview.png <<'PYEOF'
import sys
from PIL import Image
Image.open(sys.argv[1]).convert("RGB").quantize(colors=96, method=Image.Quantize.MEDIANCUT,
                                               dither=Image.Dither.NONE).save(sys.argv[2],
                                                                              optimize=True)
PYEOF
ls -l docs/img

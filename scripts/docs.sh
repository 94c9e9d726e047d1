#!/usr/bin/env bash
# Build the documentation site, offline and strict: bash scripts/docs.sh  ->  site/
# (a broken link, a missing API reference or a failing gallery script is an error).
# Installs the project with its `docs` extra into .venv (created if missing), then runs
# `mkdocs build --strict`, which also executes every gallery script (gallery/plot_*.py) and
# generates the CLI reference from the typer app (docs/hooks/cli_reference.py).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/pip install -q -e ".[docs]"
export MPLBACKEND=Agg NO_MKDOCS_2_WARNING=1
exec .venv/bin/mkdocs build --strict "$@"

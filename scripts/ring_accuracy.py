"""Accuracy per engine on a ring (``bench.cases`` recipe: paper-sync, 5 % errors, T = 100 s):
final-state error against ``chart-numba`` at rtol 1e-11 (atol 1e-14), for engines and
tolerances given as ``engine:rtol`` (atol = rtol * 1e-3).

``python scripts/ring_accuracy.py N engine:rtol [engine:rtol ...]``, e.g. ``python
scripts/ring_accuracy.py 1000 chart-numba:1e-8 multirate:1e-8 multirate:1e-9``.  The error is
the largest difference of the final positions [m], speeds [m/s] and unwrapped headings [rad].
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _final(r) -> np.ndarray:
    return np.r_[r.x[-1], r.y[-1], r.v[-1], np.unwrap(r.theta, axis=0)[-1]]


def main(argv: list[str]) -> None:
    if len(argv) < 2 or "-h" in argv or "--help" in argv:
        print(__doc__)
        return
    from bench.cases import _ring
    from mobius_formation import simulate

    try:
        n = int(argv[0])
        runs = [(e, float(r)) for e, r in (spec.split(":") for spec in argv[1:])]
    except ValueError:
        sys.exit(
            f"arguments {argv!r}: must be N engine:rtol [engine:rtol ...], e.g. 1000 multirate:1e-8"
        )
    p = _ring(n)()
    ref = simulate(p, method="chart-numba", rtol=1e-11, atol=1e-14, progress=False, check=False)
    print(f"reference chart-numba rtol 1e-11: {ref.status}", flush=True)
    for engine, rtol in runs:
        spec = f"{engine}:{rtol:g}"
        t0 = time.perf_counter()
        r = simulate(p, method=engine, rtol=rtol, atol=rtol * 1e-3, progress=False, check=False)
        w = time.perf_counter() - t0
        err = float(np.abs(_final(r) - _final(ref)).max())
        print(f"  {spec:22s} {w:7.2f} s  {r.status}  final-state error {err:.2e}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

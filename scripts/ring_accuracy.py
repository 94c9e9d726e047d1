"""Accuracy per engine on a ring (``bench.cases`` recipe: paper-sync, 5 % errors, T = 100 s):
final-state error against ``chart-numba`` at ``--ref-rtol`` (default 1e-10; atol = rtol *
1e-3), for engines and tolerances given as ``engine:rtol`` (atol = rtol * 1e-3).

``python scripts/ring_accuracy.py N engine:rtol [engine:rtol ...] [--ref-rtol R]``, e.g.
``python scripts/ring_accuracy.py 1000 chart-numba:1e-8 multirate:1e-8 multirate:1e-9``.  The
error is the largest difference of the final positions [m], speeds [m/s] and unwrapped
headings [rad].  ``multirate:RTOL:WR_TOL`` also sets its waveform-relaxation tolerance
(``wr_tol``, default ``rtol``).  A reference that does not succeed is refused: with numpy
2.4.6 and numba 0.68.1 ``chart-numba`` (and ``multirate``) at rtol 1e-11 stop with
``step_failed`` on the 1,000-ring, which the former default reference was.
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

    ref_rtol = 1e-10
    if "--ref-rtol" in argv:
        i = argv.index("--ref-rtol")
        try:
            ref_rtol = float(argv[i + 1])
        except (IndexError, ValueError):
            sys.exit("--ref-rtol: must be followed by a number, e.g. --ref-rtol 1e-10")
        argv = argv[:i] + argv[i + 2 :]
    try:
        n = int(argv[0])
        runs = []
        for spec in argv[1:]:
            engine, *tols = spec.split(":")
            if not 1 <= len(tols) <= (2 if engine == "multirate" else 1):
                raise ValueError(spec)
            runs.append((engine, *(float(x) for x in tols)))
    except ValueError:
        sys.exit(
            f"arguments {argv!r}: must be N engine:rtol [engine:rtol ...] (multirate:rtol:wr_tol "
            "also), e.g. 1000 multirate:1e-8 multirate:1e-8:1e-10"
        )
    import functools

    from mobius_formation.sim.engines import ENGINES
    from mobius_formation.sim.engines.multirate import integrate_multirate

    p = _ring(n)()
    ref = simulate(
        p, method="chart-numba", rtol=ref_rtol, atol=ref_rtol * 1e-3, progress=False, check=False
    )
    print(f"reference chart-numba rtol {ref_rtol:g}: {ref.status}", flush=True)
    if ref.status != "success":
        sys.exit(f"the reference did not succeed ({ref.message}); try another --ref-rtol")
    for engine, rtol, *wr in runs:
        spec = f"{engine}:{rtol:g}" + (f":{wr[0]:g}" if wr else "")
        # multirate with the relaxation tolerance asked for, registered as "multirate" for this
        # run, so that simulate() plans it exactly as the engine itself
        ENGINES["multirate"] = (
            functools.partial(integrate_multirate, wr_tol=wr[0]) if wr else integrate_multirate
        )
        t0 = time.perf_counter()
        r = simulate(p, method=engine, rtol=rtol, atol=rtol * 1e-3, progress=False, check=False)
        w = time.perf_counter() - t0
        err = float(np.abs(_final(r) - _final(ref)).max())
        print(f"  {spec:22s} {w:7.2f} s  {r.status}  final-state error {err:.2e}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

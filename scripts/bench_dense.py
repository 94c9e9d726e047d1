"""Graph structures: circulants, complete graphs, stars and rings with random chords
(paper-sync gains, 5 % errors, T = 100 s), ``chart-numba`` against ``multirate`` -- the
measurements behind ``auto``'s band rule (``engines/handover.py``, ``AUTO_DENSE_...``).

``python scripts/bench_dense.py N:OFFSETS|N:complete|N:star|N:randomD [...] [--engines a,b]
[--cap S]``, e.g.
``python scripts/bench_dense.py 150:1,2,3,4,5 300:1,2,3,4,5 300:1,2,3``: one line per (graph,
engine) with wall time, status, steps, and multirate's windows and sweeps.  On a shared
machine compare engines of the same run only.  ``N:randomD`` is a ring plus random chords
(seed N) to mean degree about ``D``: connected, without the circulants' band structure.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def _graph(spec: str):
    """``N:OFFSETS``, ``N:complete``, ``N:star`` or ``N:randomD`` -> ``(N, name, graph)``."""
    from bench.cases import ring_with_chords
    from mobius_formation.model.graphs import circulant, complete, star

    n_text, kind = spec.split(":")
    n = int(n_text)
    if kind in ("complete", "star"):
        return n, kind, {"complete": complete, "star": star}[kind](n)
    if kind.startswith("random"):
        return n, kind, ring_with_chords(n, float(kind[6:]), seed=n)
    offsets = [int(x) for x in kind.split(",")]
    return n, f"offsets {offsets}", circulant(n, offsets)


def main(argv: list[str]) -> None:
    if not argv or "-h" in argv or "--help" in argv:
        print(__doc__)
        return
    from mobius_formation import Problem, load_scenario, simulate
    from mobius_formation.model.problem import random_feasible_state

    engines = ["chart-numba", "multirate"]
    cap = 120.0
    specs = []
    it = iter(argv)
    for a in it:
        if a == "--engines":
            engines = next(it).split(",")
        elif a == "--cap":
            cap = float(next(it))
        else:
            try:
                specs.append(_graph(a))
            except ValueError as exc:  # GraphError is a ValueError too
                sys.exit(
                    f"graph {a!r}: must be N:OFFSETS (e.g. 300:1,2,3), N:complete, N:star "
                    f"or N:randomD (e.g. 300:random4) ({exc})"
                )
    from mobius_formation.sim.engines import ENGINES

    unknown = [e for e in engines if e != "auto" and e not in ENGINES]
    if unknown:
        sys.exit(f"--engines: unknown {unknown}; available: {sorted(ENGINES) + ['auto']}")
    base = load_scenario("paper-sync")
    for n, name, graph in specs:
        init = random_feasible_state(
            base.geometry, base.gains, n, seed=n, error_fraction=0.05, speed_fraction=0.05
        )
        p = Problem(base.geometry, graph, base.gains, init, "synchronization", 100.0, 11)
        degree = f"mean {2 * graph.num_edges / n:.3g}, max {int(graph.degrees.max())}"
        for e in engines:
            t0 = time.perf_counter()
            r = simulate(p, method=e, progress=False, check=False, max_wall_time=cap)
            w = time.perf_counter() - t0
            tr = r.stop_time if r.stop_time is not None else float(r.t[-1])
            print(
                f"N = {n:5d} {name} (degree {degree}) {e:12s} {w:7.2f} s "
                f"{r.status:22s} t = {tr:6.1f} steps {r.diagnostics.n_steps} "
                f"windows {r.engine.get('n_windows', '-')} sweeps {r.engine.get('n_sweeps', '-')}"
                f" [{r.engine.get('method')}]",
                flush=True,
            )


if __name__ == "__main__":
    main(sys.argv[1:])

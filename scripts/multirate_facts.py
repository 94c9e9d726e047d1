"""Reproduce the multirate figures quoted in README and docs/performance.md that are not in
``python -m bench``: ``.venv/bin/python scripts/multirate_facts.py`` (about 2 minutes).

1. paper-sync: multirate vs radau-numba, wall time and final-position error against
   radau-numba at rtol 1e-11 (same process, after warm-up);
2. the 40-agent near-barrier ring of the tests (rtol 1e-11): chart-numba with the
   block-diagonal Newton vs the full Jacobian (status, Newton failures), and multirate;
3. a 200-agent ring (T = 100 s, rtol 1e-8): multirate against the shared-step chart-numba
   (largest position difference, closest approach, chart switches);
4. a 2,000-agent ring (T = 100 s, rtol 1e-8): chart-numba (shared step) against multirate;
5. the figures of a 1,000-agent swarm (``examples/swarm-ring-1000.toml``): wall time;
6. a complete graph of 60 agents synchronising (paper gains, 30 % errors): the closest
   approach at 14 s and where even the barrier chart's exp(ell) underflows.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from conftest import near_barrier_swarm  # noqa: E402

from mobius_formation import Problem, load_scenario, simulate  # noqa: E402
from mobius_formation.model.graphs import ring  # noqa: E402
from mobius_formation.model.problem import random_feasible_state  # noqa: E402
from mobius_formation.plotting.figures import plot_result  # noqa: E402
from mobius_formation.sim.engines.chart_numba import integrate_chart_numba  # noqa: E402
from mobius_formation.sim.engines.multirate import integrate_multirate  # noqa: E402


def _timed(f, *a, **k):
    t0 = time.perf_counter()
    r = f(*a, **k)
    return r, time.perf_counter() - t0


def _ring(n: int) -> Problem:
    p = load_scenario("paper-sync")
    init = random_feasible_state(
        p.geometry, p.gains, n, seed=n, error_fraction=0.05, speed_fraction=0.05
    )
    return Problem(p.geometry, ring(n), p.gains, init, t_final=100.0, samples=11)


def main() -> None:
    # 1. paper-sync
    p = load_scenario("paper-sync")
    for m in ("radau-numba", "multirate"):  # compile / load the cache
        simulate(p.replace(t_final=1.0, samples=2), method=m, progress=False)
    ref = simulate(p, method="radau-numba", rtol=1e-11, atol=1e-14, progress=False)
    for m in ("radau-numba", "multirate"):
        r, w = _timed(simulate, p, method=m, progress=False)
        err = max(np.abs(r.x[-1] - ref.x[-1]).max(), np.abs(r.y[-1] - ref.y[-1]).max())
        print(f"1. paper-sync {m:11s}: {w:.3f} s, final position error {err:.1e} m")
    # 2. 40-agent near-barrier ring
    law, y0 = near_barrier_swarm()
    ts = np.linspace(0.0, 60.0, 7)
    for lin in ("block", "dense"):
        r, w = _timed(
            integrate_chart_numba, law, "transformed", y0, ts, rtol=1e-11, atol=1e-14, linear=lin
        )
        print(
            f"2. 40 agents chart-numba linear={lin}: {r.status} {r.message} "
            f"({r.info['n_newton_failures']} Newton failures, {r.n_steps} steps, {w:.1f} s)"
        )
    r, w = _timed(integrate_multirate, law, "transformed", y0, ts, rtol=1e-11, atol=1e-14)
    print(f"2. 40 agents multirate: {r.status} ({w:.1f} s)")
    # 3. 200-agent ring
    pr = _ring(200)
    a, wa = _timed(simulate, pr, method="multirate", rtol=1e-8, atol=1e-11, progress=False)
    b, wb = _timed(simulate, pr, method="chart-numba", rtol=1e-8, atol=1e-11, progress=False)
    d = max(np.abs(a.x - b.x).max(), np.abs(a.y - b.y).max())
    print(
        f"3. 200 agents: multirate {wa:.1f} s, chart-numba {wb:.1f} s; positions differ by "
        f"{d:.1e} m; closest approach 10^{a.diagnostics.min_log10_D_ratio:.2f} vs "
        f"10^{b.diagnostics.min_log10_D_ratio:.2f}; chart switches "
        f"{a.engine['n_chart_switches']} vs {b.engine['n_chart_switches']}"
    )
    # 4. 2,000-agent ring
    pr = _ring(2000)
    for m in ("chart-numba", "multirate"):
        r, w = _timed(
            simulate, pr, method=m, rtol=1e-8, atol=1e-11, progress=False, max_wall_time=120.0
        )
        print(
            f"4. 2000 agents {m}: {r.status} {r.message[:70]} ({w:.1f} s, "
            f"{r.engine.get('n_newton_failures')} Newton failures, "
            f"{r.diagnostics.n_steps} steps)"
        )
    # 5. figures of a 1,000-agent swarm
    res = simulate(load_scenario(ROOT / "examples" / "swarm-ring-1000.toml"), progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        _, w = _timed(plot_result, res, tmp)
    print(f"5. all figures of 1000 agents: {w:.1f} s")
    # 6. complete graph, synchronisation
    from mobius_formation.model.graphs import complete

    base = load_scenario("paper-sync")
    init = random_feasible_state(
        base.geometry, base.gains, 60, seed=5, error_fraction=0.3, speed_fraction=0.3
    )
    for T in (14.0, 30.0):
        pr = Problem(base.geometry, complete(60), base.gains, init, t_final=T, samples=31)
        r = simulate(pr, method="multirate", progress=False)
        print(
            f"6. complete graph, 60 agents, T = {T:.0f} s: {r.status} "
            f"(stop t = {r.stop_time}), closest approach "
            f"10^{r.diagnostics.min_log10_D_ratio:.1f} (agent {r.diagnostics.min_D_agent})"
        )


if __name__ == "__main__":
    main()

import numpy as np

from mobius_formation import load_scenario, simulate
from mobius_formation.batch import simulate_batch
from mobius_formation.problem import random_feasible_state


def test_batch_matches_single_runs():
    p = load_scenario("paper-sync").replace(t_final=20.0, samples=5)
    probs = [p] + [
        p.replace(initial=random_feasible_state(p.geometry, p.gains, 5, seed=i)) for i in range(3)
    ]
    probs.append(load_scenario("paper-balancing").replace(t_final=20.0, samples=5))
    res = simulate_batch(probs, rtol=1e-9, trajectories=True)
    assert len(res.summaries) == len(probs)
    for pr, s, tr in zip(probs, res.summaries, res.trajectories, strict=True):
        single = simulate(pr, method="rosenbrock", rtol=1e-9, atol=1e-12, progress=False)
        assert s["status"] == single.status
        ys = np.stack([single.x, single.y, single.v, single.theta], -1)
        # same algorithm; the parallel build may order floating-point operations differently
        np.testing.assert_allclose(tr, ys, rtol=0, atol=1e-8)
        assert abs(s["min_D_ratio"] - single.diagnostics.min_D_ratio) < 1e-6
        assert s["min_D_ratio"] > 0


def test_large_swarm_chart_continuation_uses_multirate():
    """Batch scenarios with 4N > DENSE_MAX continue in multirate, not in chart-numba, whose
    block-diagonal Newton fails on this 40-agent swarm at rtol 1e-11 (see test_simulate)."""
    from conftest import near_barrier_problem

    p = near_barrier_problem()
    out = simulate_batch([p, p], rtol=1e-11, atol=1e-14)
    ref = simulate(p, method="radau-numba", rtol=1e-11, atol=1e-14, progress=False)
    assert out.status == ["success", "success"]
    # same hand-over (the same compiled Radau first) and the same continuation engine as
    # simulate: closest approach equal to 1e-6 in log10
    assert np.allclose(
        out.column("min_log10_D_ratio"), ref.diagnostics.min_log10_D_ratio, rtol=0, atol=1e-6
    )
    assert all(out.column("lyapunov_nonincreasing"))

import threading

import numpy as np
import pytest

from mobius_formation import load_scenario, simulate
from mobius_formation.config.settings import DEFAULT_SOLVER
from mobius_formation.model.graphs import ring
from mobius_formation.model.problem import Problem, random_feasible_state
from mobius_formation.sim.batch import NOT_STARTED, iter_batch, simulate_batch


def _small_problems():
    p = load_scenario("paper-sync").replace(t_final=20.0, samples=5)
    probs = [p] + [
        p.replace(initial=random_feasible_state(p.geometry, p.gains, 5, seed=i)) for i in range(3)
    ]
    probs.append(load_scenario("paper-balancing").replace(t_final=20.0, samples=5))
    return probs


def _slow_problem():
    """A ring of 200 agents over 10^5 s: far longer than any test waits for."""
    base = load_scenario("paper-sync")
    init = random_feasible_state(base.geometry, base.gains, 200, seed=3, error_fraction=0.05)
    return Problem(base.geometry, ring(200), base.gains, init, t_final=1e5, samples=1001)


def test_batch_matches_single_runs():
    """Each scenario is the same computation as a single simulate() call with the same
    settings (same engine choice and hand-over), whichever thread runs it."""
    probs = _small_problems()
    res = simulate_batch(probs, rtol=1e-9, trajectories=True, threads=2)
    assert len(res.summaries) == len(probs)
    for pr, s, tr, fin in zip(
        probs, res.summaries, res.trajectories, res.final_states, strict=True
    ):
        single = simulate(pr, rtol=1e-9, progress=False)
        assert s["status"] == single.status == "success"
        ys = np.stack([single.x, single.y, single.v, single.theta], -1)
        np.testing.assert_allclose(tr, ys, rtol=0, atol=1e-12)
        np.testing.assert_allclose(fin, ys[-1], rtol=0, atol=1e-12)
        assert s["min_D_ratio"] == single.diagnostics.min_D_ratio > 0
        assert s["method"] == single.engine["method"]
        assert s["t_reached"] == pr.t_final


def test_batch_and_simulate_share_the_default_settings():
    res = simulate_batch(_small_problems()[:1])
    single = simulate(_small_problems()[0], progress=False)
    assert res.info["rtol"] == single.engine["rtol"] == DEFAULT_SOLVER.rtol == 1e-9
    assert res.info["atol"] == single.engine["atol"] == DEFAULT_SOLVER.atol
    assert res.info["method"] == single.engine["requested_method"] == "auto"


def test_large_swarm_near_its_barrier_matches_simulate_and_multirate():
    """Batch scenarios run the same rule as simulate() (auto: chart-numba with its charts
    open, exact Schur Newton above 4N = 40); cross-checked against the per-agent-step
    multirate engine on this 40-agent swarm that nears its barrier (see test_simulate)."""
    from conftest import near_barrier_problem

    p = near_barrier_problem()
    out = simulate_batch([p, p], rtol=1e-11, atol=1e-14)
    ref = simulate(p, method="multirate", rtol=1e-11, atol=1e-14, progress=False)
    assert out.status == ["success", "success"]
    # closest approach: a minimum over each engine's own accepted steps (measured 2e-5 apart)
    assert np.allclose(
        out.column("min_log10_D_ratio"), ref.diagnostics.min_log10_D_ratio, rtol=0, atol=1e-4
    )
    assert all(out.column("lyapunov_nonincreasing"))


def test_a_slow_scenario_does_not_hold_the_others_and_keeps_what_it_computed():
    """The slow scenario (index 0) runs until every fast one has been streamed out; then the
    batch's stop flag ends it: status interrupted, with its samples up to the time reached."""
    probs = [_slow_problem()] + _small_problems()
    seen: list[int] = []
    fast_done = threading.Event()

    def on_result(i, row):
        seen.append(i)
        if set(range(1, len(probs))) <= set(seen):
            fast_done.set()

    res = simulate_batch(
        probs, threads=2, trajectories=True, on_result=on_result, stop=fast_done.is_set
    )
    assert seen[-1] == 0 and sorted(seen) == list(range(len(probs)))
    assert res.status[1:] == ["success"] * (len(probs) - 1)
    slow = res.summaries[0]
    assert slow["status"] == "interrupted"
    assert 0 < slow["t_reached"] < probs[0].t_final
    tr = res.trajectories[0]
    assert slow["t_last_sample"] <= slow["t_reached"]
    k = int(np.searchsorted(res.t[0], slow["t_last_sample"], side="right"))
    assert k >= 1 and np.all(np.isfinite(tr[:k])) and np.all(np.isnan(tr[k:]))
    np.testing.assert_array_equal(res.final_states[0], tr[k - 1])


def test_max_wall_per_scenario_stops_only_the_slow_one():
    probs = [_slow_problem(), _small_problems()[0]]
    res = simulate_batch(probs, threads=1, max_wall_per_scenario=1.0)
    slow, fast = res.summaries
    assert slow["status"] == "wall_time_exceeded" and 0 < slow["t_reached"] < probs[0].t_final
    assert np.all(np.isfinite(res.final_states[0]))
    assert fast["status"] == "success"


def test_max_wall_leaves_the_rest_not_started_and_iter_batch_streams():
    probs = [_slow_problem()] + _small_problems()
    items = list(iter_batch(probs, threads=1, max_wall=1.0))
    assert sorted(it.index for it in items) == list(range(len(probs)))
    by = {it.index: it.summary for it in items}
    assert by[0]["status"] == "wall_time_exceeded" and by[0]["t_reached"] > 0
    # one thread: the others were queued behind the slow one and found the deadline passed
    assert {by[i]["status"] for i in range(1, len(probs))} == {NOT_STARTED}
    assert all(not by[i]["success"] for i in range(1, len(probs)))


@pytest.mark.parametrize(
    "kw, field",
    [({"max_wall": 0}, "max_wall"), ({"max_wall_per_scenario": -1.0}, "max_wall_per_scenario")],
)
def test_bad_limits_name_the_option(kw, field):
    with pytest.raises(ValueError, match=field):
        simulate_batch(_small_problems()[:1], **kw)


def test_removed_rosenbrock_options_are_gone():
    with pytest.raises(TypeError):
        simulate_batch(_small_problems()[:1], scheme="rodas5p")
    with pytest.raises(ValueError, match="unknown engine"):
        simulate_batch(_small_problems()[:1], method="rosenbrock")


def test_tolerance_check_reruns_each_scenario_tighter():
    """``tolerance_check=True``: each row carries the comparison with a run at 10x tighter
    tolerances.  Oracles: the 10x tighter run done here by hand through simulate() gives the
    same final positions, and the difference is the integration error (tiny, verdicts agree)."""
    probs = _small_problems()[:2]
    out = simulate_batch(probs, tolerance_check=True, rtol=1e-8, atol=1e-11)
    for p, row in zip(probs, out.summaries, strict=True):
        tc = row["tolerance_check"]
        assert tc["verdicts_agree"] is True
        assert 0 <= tc["final_position_difference_m"] < 1e-5
        tight = simulate(p, rtol=1e-9, atol=1e-12, progress=False)
        loose = simulate(p, rtol=1e-8, atol=1e-11, progress=False)
        d = np.abs((loose.x[-1] + 1j * loose.y[-1]) - (tight.x[-1] + 1j * tight.y[-1])).max()
        assert tc["final_position_difference_m"] == pytest.approx(d, rel=1e-6, abs=1e-15)
    assert "tolerance_check" not in simulate_batch(probs[:1]).summaries[0]

"""Sweeps: expansion, seeding independent of chunking, Dask LocalCluster == local, resuming
after a kill, and clear errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("pyarrow")

from mobius_formation.config.scenario import load_scenario  # noqa: E402
from mobius_formation.design.sweep import (  # noqa: E402
    OUTCOME_COLUMNS,
    SweepError,
    _problem,
    load_sweep,
    run_seed,
    run_sweep,
    sweep_from_dict,
)
from mobius_formation.model.problem import random_feasible_state  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _plan(**over):
    d = {
        "name": "t",
        "scenario": "paper-sync",
        "replicates": 3,
        "seed": 7,
        "chunk_size": 2,
        "grid": {
            "control.kappa1": [0.004, 0.02],
            "simulation.t_final": [8.0],
            "simulation.samples": [17],
        },
    }
    d.update(over)
    return sweep_from_dict(d)


def test_expansion_and_seeds():
    plan = _plan()
    assert plan["n_runs"] == 6
    assert plan["combos"] == [[0.004, 8.0, 17], [0.02, 8.0, 17]]
    # run i gets the i-th child of SeedSequence(seed).spawn: independent of chunking
    kids = np.random.SeedSequence(7).spawn(6)
    for i in range(6):
        assert run_seed(7, i) == int(kids[i].generate_state(1, np.uint64)[0])
        prob, _, _ = _problem(plan, i)
        base = load_scenario("paper-sync")
        ref = random_feasible_state(base.geometry, prob.gains, base.n, run_seed(7, i))
        np.testing.assert_array_equal(prob.initial.x, ref.x)
        assert prob.gains.kappa1 == [0.004, 0.02][i // 3]


def test_range_values():
    plan = _plan(
        grid={
            "control.kappa2": {"start": 1.0, "stop": 100.0, "num": 3, "log": True},
            "control.K": {"start": -0.1, "stop": -0.02, "num": 2},
        },
        replicates=1,
    )
    np.testing.assert_allclose([c[0] for c in plan["combos"]], [1, 1, 10, 10, 100, 100])
    np.testing.assert_allclose([c[1] for c in plan["combos"]], [-0.1, -0.02] * 3)


def test_table_independent_of_chunking(tmp_path):
    a = run_sweep(_plan(chunk_size=2), tmp_path / "a")["table"]
    b = run_sweep(_plan(chunk_size=5), tmp_path / "b")["table"]
    pd.testing.assert_frame_equal(a, b)
    assert list(a.columns) == [
        "run",
        "combo",
        "replicate",
        "control.kappa1",
        "simulation.t_final",
        "simulation.samples",
        *OUTCOME_COLUMNS,
    ]
    assert (a["status"] == "success").all()
    # body clearance of a circle scenario: engine's centre clearance minus the Khepera radius
    np.testing.assert_allclose(a["min_body_clearance_m"], a["min_fence_clearance_m"] - 0.07)
    # CSV holds the same numbers
    c = pd.read_csv(tmp_path / "a" / "results.csv")
    np.testing.assert_allclose(c["min_D_ratio"], a["min_D_ratio"], rtol=1e-15)


def test_sampled_engine_independent_of_chunking(tmp_path):
    over = {"engine": "sampled", "grid": {"simulation.t_final": [4.0], "loop.rate_hz": [20, 50]}}
    a = run_sweep(_plan(chunk_size=1, **over), tmp_path / "a")["table"]
    b = run_sweep(_plan(chunk_size=6, **over), tmp_path / "b")["table"]
    pd.testing.assert_frame_equal(a, b)
    assert (a["peak_u"] > 0).all()


def test_peaks_against_simulate(tmp_path):
    """Peak |omega|, |u| and the speed from the sweep equal simulate()'s sampled controls."""
    from mobius_formation import simulate

    plan = _plan(replicates=1, grid={"simulation.t_final": [8.0], "simulation.samples": [17]})
    tab = run_sweep(plan, tmp_path / "p")["table"]
    prob, _, _ = _problem(plan, 0)
    res = simulate(prob, rtol=1e-10, atol=1e-13, progress=False)
    assert tab["peak_omega"][0] == pytest.approx(np.abs(res.omega).max(), rel=1e-4)
    assert tab["peak_u"][0] == pytest.approx(np.abs(res.u).max(), rel=1e-3)
    assert tab["peak_v"][0] == pytest.approx(np.abs(res.v).max(), rel=1e-5)


@pytest.mark.slow
def test_dask_local_cluster_identical(tmp_path):
    pytest.importorskip("distributed")
    plan = _plan()
    local = run_sweep(plan, tmp_path / "local")["table"]
    dask = run_sweep(plan, tmp_path / "dask", dask="local:2")["table"]
    pd.testing.assert_frame_equal(local, dask)


def test_resume_after_partial_run(tmp_path):
    plan = _plan()
    full = run_sweep(plan, tmp_path / "ref")["table"]
    out = tmp_path / "r"
    first = run_sweep(plan, out, max_chunks=1)
    assert first["table"] is None and first["done"] == 1
    # a stray temporary file of a chunk that was being written when killed is ignored
    (out / "parts" / ".part-000001.parquet.tmp-999").write_bytes(b"garbage")
    second = run_sweep(plan, out)
    assert second["computed"] == 2
    pd.testing.assert_frame_equal(second["table"], full)


@pytest.mark.slow
def test_killed_sweep_resumes(tmp_path):
    """SIGKILL the CLI after the first chunk is on disk; the second invocation computes only
    what is missing and the table equals an uninterrupted run."""
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        'name = "kill"\nscenario = "paper-sync"\nreplicates = 6\nseed = 3\nchunk_size = 1\n'
        'engine = "sampled"\n[grid]\n"simulation.t_final" = [6.0]\n'
    )
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "mobius_formation.cli.core",
        "sweep",
        str(sweep),
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parts = out / "parts"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if parts.exists() and len(list(parts.glob("part-*.parquet"))) >= 1:
            break
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    n_before = len(list(parts.glob("part-*.parquet")))
    assert n_before >= 1
    before = {p.name: p.read_bytes() for p in parts.glob("part-*.parquet")}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert f"{6 - n_before} computed now, {n_before} resumed" in r.stdout
    # nothing computed before the kill was recomputed (same bytes)
    for name, data in before.items():
        assert (parts / name).read_bytes() == data
    tab = pd.read_parquet(out / "results.parquet")
    ref = run_sweep(load_sweep(sweep), tmp_path / "ref")["table"]
    pd.testing.assert_frame_equal(tab, ref)


@pytest.mark.parametrize(
    "over, field",
    [
        ({"colour": 1}, "colour"),
        ({"grid": {"control.kappa1": []}}, 'grid."control.kappa1"'),
        ({"grid": {"control.kapa1": [1.0]}}, 'grid."control.kapa1"'),
        ({"grid": {"controls.kappa1": [1.0]}}, 'grid."controls.kappa1"'),
        ({"grid": {"control.kappa2": {"start": 1, "stop": 2, "num": 0}}}, 'grid."control.kappa2"'),
        ({"grid": {"loop.rate_hz": [50.0]}}, 'grid."loop.rate_hz"'),
        ({"grid": {"control.kappa1": [-1.0]}}, "control.kappa1"),
        ({"starts": {"kind": "random", "noise": 1}}, "starts.noise"),
        ({"scenario": "no-such-scenario"}, "scenario"),
        ({"robot": "r2d2"}, "robot"),
        ({"replicates": 0}, "replicates"),
    ],
)
def test_bad_sweep_input_names_field(over, field):
    with pytest.raises(SweepError) as ei:
        _plan(**over)
    assert any(field in f for f, _ in ei.value.errors), ei.value.errors


def test_unreachable_scheduler(tmp_path):
    pytest.importorskip("distributed")
    with pytest.raises(SweepError, match=r"--dask: cannot reach the Dask scheduler"):
        run_sweep(_plan(), tmp_path / "x", dask="tcp://127.0.0.1:9")
    with pytest.raises(SweepError, match=r"--dask: expected local:W"):
        run_sweep(_plan(), tmp_path / "y", dask="local:zero")


def test_other_sweep_in_folder_refused(tmp_path):
    run_sweep(_plan(), tmp_path / "o", max_chunks=1)
    with pytest.raises(SweepError, match="--out: .* different sweep"):
        run_sweep(_plan(seed=8), tmp_path / "o")


def test_example_sweep_file_loads():
    plan = load_sweep(EXAMPLES / "sweeps" / "arena-gains.toml")
    assert plan["n_runs"] == 36
    prob, _, _ = _problem(plan, 0)
    assert prob.geometry.concentric


def test_time_to_converge_matches_simulate(tmp_path):
    """The table's time to converge (from the batch engine's samples) equals simulate()'s."""
    from mobius_formation import simulate

    sc = tmp_path / "fast.toml"
    sc.write_text(
        'name = "fast"\n[geometry]\norbit_center = [0.0, 0.0]\norbit_radius = 0.5\n'
        'fence_center = [0.0, 0.0]\nfence_radius = 1.0\n[graph]\nkind = "ring"\n'
        '[control]\npattern = "synchronization"\ns_d = 0.4\ndelta_S = 0.3\nkappa1 = 1.0\n'
        "kappa2 = 5.0\nK = -0.3\n[agents]\nrandom = { count = 3, seed = 1 }\n"
        "[simulation]\nt_final = 120.0\nsamples = 241\n"
    )
    plan = sweep_from_dict(
        {"name": "f", "scenario": str(sc), "replicates": 2, "seed": 5, "rtol": 1e-10}
    )
    tab = run_sweep(plan, tmp_path / "o")["table"]
    for r in range(2):
        prob, _, _ = _problem(plan, r)
        res = simulate(prob, rtol=1e-10, atol=1e-13, progress=False)
        ref = res.diagnostics.time_to_converge
        assert ref is not None and 0 < ref < 120
        assert tab["time_to_converge"][r] == pytest.approx(ref, abs=1e-12)
        assert tab["final_q"][r] == pytest.approx(res.diagnostics.final_order_parameter, abs=1e-6)


def test_sampled_sweep_with_the_safety_filter(tmp_path):
    """``loop.safety_filter = true``: the paper's experiment at 50 Hz, which the unfiltered
    sampled loop takes across the barrier (t ~ 19 s), stays inside with the filter, and the
    sweep's filter columns equal the pre-flight loop's own count of ticks with an
    intervention.  A filter without engine "sampled", or with a bad setting, is refused by
    name."""
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.robot.fleet import FleetOptions
    from mobius_formation.robot.preflight import preflight
    from mobius_formation.sim.safety_filter import SafetyFilter

    d = {
        "name": "f",
        "scenario": "paper-experiment",
        "replicates": 1,
        "engine": "sampled",
        "starts": {"kind": "measured"},
        "grid": {"simulation.t_final": [22.0]},
        "loop": {"substeps": 10},
    }
    bare = run_sweep(sweep_from_dict(d), tmp_path / "bare")["table"]
    assert bare["status"][0] == "barrier_crossed" and np.isnan(bare["filter_ticks"][0])
    d["loop"] = {"substeps": 10, "safety_filter": True}
    tab = run_sweep(sweep_from_dict(d), tmp_path / "filt")["table"]
    assert tab["status"][0] == "success" and tab["filter_infeasible_ticks"][0] == 0
    prob = load_scenario("paper-experiment").replace(t_final=22.0)
    ref = preflight(
        prob, KHEPERA4, 50.0, safety_filter=SafetyFilter(),
        fleet_options=FleetOptions(cmd_timeout_s=1e9),
    ).summary  # fmt: skip
    assert tab["filter_ticks"][0] == ref["safety_filter"]["ticks_with_intervention"] > 0
    assert tab["min_D_ratio"][0] == pytest.approx(ref["min_D_ratio"], rel=1e-7)
    d["engine"] = "batch"
    with pytest.raises(SweepError, match="loop.safety_filter: the safety filter needs engine"):
        sweep_from_dict(d)
    d["engine"] = "sampled"
    d["loop"] = {"safety_filter": {"decay_per_tick": 2.0}}
    with pytest.raises(SweepError, match="loop.safety_filter.decay_per_tick: must be in"):
        sweep_from_dict(d)
    d["loop"] = {"safety_filter": {"bogus": 1}}
    with pytest.raises(SweepError, match=r"loop.safety_filter: unknown setting\(s\) \['bogus'\]"):
        sweep_from_dict(d)
    d["loop"] = {"safety_filter": "yes"}
    with pytest.raises(SweepError, match="loop.safety_filter"):
        sweep_from_dict(d)

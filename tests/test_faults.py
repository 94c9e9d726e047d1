"""The lab fault model: validation, its draws against second formulations, its plant side
against closed forms, the scalar pre-flight against the vectorised loop with faults on, and
the Monte-Carlo verdict's statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobius_formation.config.faults import (
    CHUNK_TICKS,
    KHEPERA_MOCAP_LAB,
    FaultError,
    FaultModel,
    FaultStream,
    get_faults,
    lag_step,
    wheel_transfer,
)
from mobius_formation.config.robots import KHEPERA4, ProfileError, RobotProfile, get_profile
from mobius_formation.config.scenario import load_scenario
from mobius_formation.robot.fleet import FleetModel, FleetOptions
from mobius_formation.robot.preflight import (
    MC_ITEMS,
    clopper_pearson_upper,
    fault_tightened_filter,
    format_monte_carlo,
    monte_carlo_preflight,
    preflight,
)
from mobius_formation.sim.safety_filter import SafetyFilter
from mobius_formation.sim.sampled import sampled_batch

#: every fault on at once
ALL = FaultModel(
    pose_sigma_m=0.002,
    yaw_sigma_rad=0.01,
    noise_corr_s=0.1,
    pose_drop_probability=0.1,
    pose_delay_s=0.005,
    cmd_latency_s=0.02,
    cmd_jitter_s=0.01,
    late_tick_probability=0.3,
    late_tick_max_s=0.012,
    slip=0.05,
    actuator_tau_s=0.03,
    wheel_base_error=0.03,
)


# -- validation -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field, value, rule",
    [
        ("pose_sigma_m", -0.001, ">= 0"),
        ("pose_sigma_m", math.nan, "finite"),
        ("yaw_sigma_rad", math.inf, "finite"),
        ("slip", 1.0, "below 1"),
        ("slip", 1.5, "below 1"),
        ("pose_drop_probability", 1.0, "below 1"),
        ("wheel_base_error", 1.0, "below 1"),
        ("late_tick_probability", 1.5, "<= 1"),
        ("cmd_latency_s", "20 ms", "a number"),
    ],
)
def test_bad_fault_fields_are_named(field, value, rule):
    with pytest.raises(FaultError, match=rf"{field}.*{rule}|{rule}.*{field}"):
        FaultModel(**{field: value})


def test_jitter_rules():
    with pytest.raises(FaultError, match="cmd_jitter_s.*cmd_latency_s"):
        FaultModel(cmd_latency_s=0.005, cmd_jitter_s=0.01)
    fm = FaultModel(cmd_latency_s=0.05, cmd_jitter_s=0.03)
    with pytest.raises(FaultError, match="cmd_jitter_s.*below one tick"):
        fm.check_rate(50.0)  # 30 ms >= 20 ms
    fm.check_rate(25.0)
    with pytest.raises(FaultError, match="late_tick_max_s.*below one tick"):
        FaultModel(late_tick_max_s=0.02, late_tick_probability=0.1).check_rate(50.0)
    # refused before anything runs, by every entry point
    p = load_scenario("paper-experiment").replace(t_final=1.0)
    i = p.initial
    with pytest.raises(FaultError, match="cmd_jitter_s"):
        sampled_batch(p, i.x[None], i.y[None], i.theta[None], KHEPERA4, 50.0, faults=fm, seeds=[0])
    with pytest.raises(FaultError, match="cmd_jitter_s"):
        preflight(p, KHEPERA4, 50.0, fleet_options=FleetOptions(faults=fm, cmd_timeout_s=1e9))


def test_profile_faults_table(tmp_path):
    f = tmp_path / "lab.toml"
    f.write_text(
        'name = "k4-lab"\nwheel_base_m = 0.1054\nv_max = 0.8\nomega_max = 15.0\n'
        "wheel_speed_max = 0.8\n[faults]\npose_sigma_m = 0.001\nslip = 0.05\n"
    )
    prof = RobotProfile.from_toml(f)
    assert prof.faults == FaultModel(pose_sigma_m=0.001, slip=0.05, name="k4-lab")
    f.write_text(f.read_text().replace("slip = 0.05", "slip = 1.2"))
    with pytest.raises(ProfileError, match=r"\[faults\].*slip.*below 1"):
        RobotProfile.from_toml(f)
    f.write_text(f.read_text().replace("slip = 1.2", "slipp = 0.1"))
    with pytest.raises(ProfileError, match=r"unknown keys \['slipp'\]"):
        RobotProfile.from_toml(f)
    lab = get_profile("khepera4-mocap-lab")
    assert lab.faults == KHEPERA_MOCAP_LAB and lab.v_max == KHEPERA4.v_max
    assert get_faults("khepera-mocap-lab") is KHEPERA_MOCAP_LAB
    with pytest.raises(FaultError, match="unknown fault profile 'nope'"):
        get_faults("nope")


def test_documented_lab_profile():
    f = KHEPERA_MOCAP_LAB
    assert (f.pose_sigma_m, f.cmd_latency_s, f.cmd_jitter_s, f.slip) == (0.001, 0.02, 0.01, 0.05)
    assert f.yaw_sigma_rad == pytest.approx(0.5 * math.pi / 180)


# -- the draws against a second formulation -----------------------------------------------


def _manual_noise(fm, n, rate, seed, ticks):
    """The documented draw order and the AR(1) recursion as a plain loop."""
    rng = np.random.default_rng(seed)
    rng.random((n, 2))
    rng.random(n)
    rho = math.exp(-1.0 / rate / fm.noise_corr_s)
    sig = np.array([fm.pose_sigma_m, fm.pose_sigma_m, fm.yaw_sigma_rad])[:, None]
    out, e = [], None
    for _c in range(-(-ticks // CHUNK_TICKS)):
        w = rng.standard_normal((CHUNK_TICKS, 3, n))
        rng.random((CHUNK_TICKS, n))
        rng.random((CHUNK_TICKS, n))
        rng.random(CHUNK_TICKS)
        rng.random(CHUNK_TICKS)
        for r in range(CHUNK_TICKS):
            e = w[r] if e is None else rho * e + math.sqrt(1 - rho * rho) * w[r]
            out.append(e * sig)
    return np.array(out[:ticks])


def test_ar1_noise_matches_the_recursion_across_chunks():
    n, ticks = 3, 3 * CHUNK_TICKS + 17
    s = FaultStream(ALL, n, 50.0, np.random.default_rng(7))
    got = np.array([s.tick(i)[0].noise[s.tick(i)[1]] for i in range(ticks)])
    np.testing.assert_allclose(got, _manual_noise(ALL, n, 50.0, 7, ticks), rtol=1e-12, atol=0)


def test_ar1_statistics():
    fm = FaultModel(pose_sigma_m=0.001, yaw_sigma_rad=0.01, noise_corr_s=0.1)
    s = FaultStream(fm, 200, 50.0, np.random.default_rng(3))
    e = np.concatenate([s.chunk(c).noise for c in range(8)])  # (2048, 3, 200)
    rho = math.exp(-0.02 / 0.1)
    # stationary: the standard deviation holds from the first tick on (4 % = many SEs)
    assert np.std(e[0, 0]) == pytest.approx(0.001, rel=0.15)
    assert np.std(e[:, 0]) == pytest.approx(0.001, rel=0.04)
    assert np.std(e[:, 2]) == pytest.approx(0.01, rel=0.04)
    lag1 = np.mean(e[1:, 0] * e[:-1, 0]) / np.mean(e[:, 0] ** 2)
    assert lag1 == pytest.approx(rho, abs=0.01)


def test_draw_rules():
    s = FaultStream(ALL, 4, 50.0, np.random.default_rng(11))
    ch = s.chunk(0)
    assert ch.received[0].all() and ch.u_late[0] == 1.0  # first pose arrives, first tick on time
    drop = 1 - np.concatenate([s.chunk(c).received[1:] for c in range(4)]).mean()
    assert drop == pytest.approx(0.1, abs=0.02)
    d = np.concatenate([s.chunk(c).cmd_delay_s for c in range(4)])
    assert d.min() >= 0.01 - 1e-15 and d.max() <= 0.03 + 1e-15
    assert np.all((s.wheel_factor >= 0.95) & (s.wheel_factor <= 1.0))
    assert np.all(np.abs(s.base_factor - 1) <= 0.03)
    # the same seed gives the same faults, another seed others; switching a fault on does not
    # change the others' draws
    s2 = FaultStream(ALL, 4, 50.0, np.random.default_rng(11))
    np.testing.assert_array_equal(s2.chunk(0).noise, ch.noise)
    assert not np.array_equal(
        FaultStream(ALL, 4, 50.0, np.random.default_rng(12)).chunk(0).noise, ch.noise
    )
    s3 = FaultStream(ALL.replace(slip=0.0), 4, 50.0, np.random.default_rng(11))
    np.testing.assert_array_equal(s3.chunk(0).noise, ch.noise)


# -- the plant side against closed forms ----------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    v=st.floats(-1, 1),
    w=st.floats(-10, 10),
    fl=st.floats(0.5, 1),
    fr=st.floats(0.5, 1),
    e=st.floats(-0.3, 0.3),
)
def test_wheel_transfer_closed_form(v, w, fl, fr, e):
    b = 0.1054
    ve, we = wheel_transfer(
        np.array([v]), np.array([w]), b, np.array([[fl, fr]]), np.array([1 + e])
    )
    # wheels: the firmware's v -/+ w b/2, scaled; the body of base b(1+e) moves with their mean
    # and their difference over the true base
    vl, vr = fl * (v - w * b / 2), fr * (v + w * b / 2)
    assert ve[0] == pytest.approx((vl + vr) / 2, abs=1e-12)
    assert we[0] == pytest.approx((vr - vl) / (b * (1 + e)), abs=1e-9)
    if fl == fr:  # equal slip: the same curvature scaled, turn rate also by the base
        assert ve[0] == pytest.approx(fl * v, abs=1e-12)
        assert we[0] == pytest.approx(fl * w / (1 + e), abs=1e-9)


def test_lag_step_is_the_exact_solution():
    tau, h, y0, u = 0.03, 0.002, 0.1, 0.5
    mean, new = lag_step(np.array(y0), np.array(u), h, tau)
    # fine RK4 of y' = (u - y) / tau, and the trapezoidal mean of its samples
    m = 2000
    ys, y = [y0], y0
    for _ in range(m):
        f = lambda z: (u - z) / tau  # noqa: E731
        k1 = f(y)
        k2 = f(y + h / m / 2 * k1)
        k3 = f(y + h / m / 2 * k2)
        k4 = f(y + h / m * k3)
        y += h / m / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ys.append(y)
    ys = np.array(ys)
    assert new == pytest.approx(ys[-1], abs=1e-12)
    assert mean == pytest.approx(np.trapezoid(ys, dx=1 / m), abs=1e-9)
    assert lag_step(np.array(y0), np.array(u), h, 0.0) == (u, u)


def test_commands_in_order_under_jitter():
    fm = FaultModel(cmd_latency_s=0.015, cmd_jitter_s=0.015 * 0.999)
    f = FleetModel(
        [0.0], [0.0], [0.0], KHEPERA4, FleetOptions(faults=fm, seed=1, cmd_timeout_s=1e9)
    )
    for i in range(200):
        f.command(0, 0.1 + 0.001 * i, 0.0, i * 0.02)
    arr = [e[0] for e in f._pending]
    assert all(b >= a for a, b in zip(arr, arr[1:], strict=False))
    raw = [0.02 * i + f.faults.tick(i)[0].cmd_delay_s[f.faults.tick(i)[1], 0] for i in range(200)]
    assert arr == pytest.approx(np.maximum.accumulate(raw), abs=1e-15)
    assert any(b < a for a, b in zip(raw, raw[1:], strict=False))  # the rule did act


# -- scalar pre-flight against the vectorised loop, faults on ------------------------------


@pytest.mark.parametrize("fm", [KHEPERA_MOCAP_LAB, ALL], ids=["khepera-lab", "all-faults"])
def test_preflight_matches_sampled_batch_with_faults(fm):
    p = load_scenario("paper-experiment").replace(t_final=5.0)
    i = p.initial
    seeds = np.array([3, 4, 5])
    B = seeds.size
    out = sampled_batch(
        p,
        np.tile(i.x, (B, 1)),
        np.tile(i.y, (B, 1)),
        np.tile(i.theta, (B, 1)),
        KHEPERA4,
        50.0,
        v0=np.tile(i.v, (B, 1)),
        faults=fm,
        seeds=seeds,
    )
    ideal = preflight(p, KHEPERA4, 50.0).summary
    for b, s in enumerate(seeds):
        ref = preflight(
            p, KHEPERA4, 50.0, fleet_options=FleetOptions(faults=fm, seed=int(s), cmd_timeout_s=1e9)
        ).summary
        # (a noisy pose can leave the barrier's domain: the loop stops, in both the same tick)
        assert (ref["crossed_at"] is None) == bool(np.isnan(out.crossed_at[b]))
        if ref["crossed_at"] is not None:
            assert out.crossed_at[b] == pytest.approx(ref["crossed_at"], abs=1e-9)
        for mine, theirs in (
            (out.min_D_ratio, "min_D_ratio"),
            (out.min_fence_clearance_m, "min_fence_clearance_m"),
            (out.max_speed_error_ratio, "max_speed_error_ratio"),
            (out.max_v, "max_requested_v"),
            (out.max_omega, "max_requested_omega"),
            (out.max_wheel, "max_requested_wheel_speed"),
            (out.min_pair_distance_m, "min_pair_distance_m"),
        ):
            assert mine[b] == pytest.approx(ref[theirs], rel=1e-9, abs=1e-12), theirs
        assert out.min_pair_distance_time[b] == pytest.approx(ref["min_pair_distance_time"])
        assert out.min_D_time[b] == pytest.approx(ref["min_D_time"])
        assert f"r{out.min_D_robot[b]}" == ref["min_D_robot"]
        # the faults did change the run
        assert ref["max_requested_omega"] != pytest.approx(ideal["max_requested_omega"], 1e-6)
    assert len(set(np.round(out.max_omega, 12))) == B  # each seed its own faults


def test_crossing_with_faults_found_by_both():
    # paper-experiment's 50 Hz loop crosses (t ~ 19.2 s without faults); with faults both
    # formulations stop at the same tick up to the loop's rounding amplification near the barrier
    p = load_scenario("paper-experiment").replace(t_final=22.0)
    i = p.initial
    out = sampled_batch(
        p, i.x[None], i.y[None], i.theta[None], KHEPERA4, 50.0, v0=i.v[None],
        faults=KHEPERA_MOCAP_LAB, seeds=[9],
    )  # fmt: skip
    ref = preflight(
        p,
        KHEPERA4,
        50.0,
        fleet_options=FleetOptions(faults=KHEPERA_MOCAP_LAB, seed=9, cmd_timeout_s=1e9),
    )
    assert ref.crossed_at is not None
    assert out.crossed_at[0] == pytest.approx(ref.crossed_at, abs=0.06)


# -- Monte Carlo -------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 7, 59, 500, 3000])
def test_clopper_pearson_zero_failures_closed_form(n):
    assert clopper_pearson_upper(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-10)


@pytest.mark.parametrize("k, n", [(1, 10), (3, 500), (40, 100), (99, 100)])
def test_clopper_pearson_definition(k, n):
    from scipy.stats import binom

    p = clopper_pearson_upper(k, n)
    # the bound is the p at which seeing <= k failures has probability 5 %
    assert binom.cdf(k, n, p) == pytest.approx(0.05, abs=1e-9)
    assert clopper_pearson_upper(n, n) == 1.0


def test_rule_of_three_trials_needed():
    # 299 clean episodes bound the risk to just above 1 %, 300 to just below (ln 20 / 0.01)
    assert clopper_pearson_upper(0, 298) > 0.01 > clopper_pearson_upper(0, 299)


def test_monte_carlo_counts_match_scalar_reruns():
    p = load_scenario("paper-experiment").replace(t_final=3.0)
    fm = ALL.replace(pose_sigma_m=0.004)
    rep = monte_carlo_preflight(p, KHEPERA4, 50.0, fm, 4, seed=20, batch=3)
    assert [it["name"] for it in rep.items] == list(MC_ITEMS)
    for e, s in enumerate(rep.episodes["seed"]):
        one = preflight(
            p, KHEPERA4, 50.0, fleet_options=FleetOptions(faults=fm, seed=int(s), cmd_timeout_s=1e9)
        )
        by_name = {it.name.split(" (radius")[0].split(",")[0]: it for it in one.items}
        for name in MC_ITEMS:
            key = name.replace(" (robot body)", "").replace(" (bodies)", "")
            match = [it for n_, it in by_name.items() if n_.startswith(key)]
            assert match, name
            assert rep.episodes["fail: " + name][e] == (not match[0].ok), (s, name)
        assert rep.episodes["min_D_ratio"][e] == pytest.approx(one.summary["min_D_ratio"], rel=1e-9)
    for it in rep.items:
        assert it["upper_95"] == pytest.approx(clopper_pearson_upper(it["failures"], 4)) and it[
            "ok"
        ] == (it["upper_95"] < 0.01)
    assert not rep.ok  # 4 clean episodes bound the risk at 53 %, far above 1 %
    assert rep.worst["seed"] in set(rep.episodes["seed"].tolist())


def test_monte_carlo_with_the_filter_matches_scalar_reruns():
    """``monte_carlo_preflight(safety_filter=...)``: every episode through the filter with the
    fault-widened floors, as the scalar pre-flight with the filter runs it (the paper's
    experiment to 22 s: the filter acts from ~12 s): the same margins, pair distance and
    intervention count per episode."""
    p = load_scenario("paper-experiment").replace(t_final=22.0)
    rep = monte_carlo_preflight(
        p, KHEPERA4, 50.0, KHEPERA_MOCAP_LAB, 2, seed=5, safety_filter=SafetyFilter()
    )
    sf = rep.summary["safety_filter"]
    tight = fault_tightened_filter(SafetyFilter(), KHEPERA_MOCAP_LAB, KHEPERA4)
    assert sf["min_separation_m"] == pytest.approx(tight.min_separation_m)
    assert sf["episodes_with_intervention"] == 2
    total = 0
    for e, s in enumerate(rep.episodes["seed"]):
        opts = FleetOptions(faults=KHEPERA_MOCAP_LAB, seed=int(s), cmd_timeout_s=1e9)
        one = preflight(p, KHEPERA4, 50.0, fleet_options=opts, safety_filter=SafetyFilter())
        ref = one.summary
        for key in ("min_D_ratio", "min_fence_clearance_m", "min_pair_distance_m"):
            assert rep.episodes[key][e] == pytest.approx(ref[key], rel=1e-7, abs=1e-9), key
        assert rep.episodes["filter_ticks"][e] == ref["safety_filter"]["ticks_with_intervention"]
        total += ref["safety_filter"]["ticks_with_intervention"]
    assert sf["ticks_with_intervention"] == total > 0
    assert "safety filter (floors widened by the faults" in format_monte_carlo(p, rep)


def test_filter_floors_take_the_fault_bounds():
    f = fault_tightened_filter(SafetyFilter(), KHEPERA_MOCAP_LAB, KHEPERA4)
    assert f.min_body_clearance_m == pytest.approx(0.002 + 0.003)
    assert f.min_separation_m == pytest.approx(2 * 0.070 + 0.02 + 3 * math.sqrt(2) * 0.001)
    assert f.latency_s == pytest.approx(0.030)
    assert fault_tightened_filter(SafetyFilter(), None, KHEPERA4) == SafetyFilter()


# -- the command line ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, message",
    [
        (["--pose-sigma", "-0.001"], "pose_sigma_m (--pose-sigma) must be a finite number >= 0"),
        (["--pose-sigma", "nan"], "pose_sigma_m (--pose-sigma) must be a finite number >= 0"),
        (["--slip", "1.0"], "slip (--slip) must be below 1"),
        (
            ["--latency", "0.05", "--jitter", "0.03"],
            "cmd_jitter_s (--jitter) = 0.03 s must be below one tick",
        ),
        (["--jitter", "0.01"], "cmd_jitter_s (--jitter) = 0.01 s must not exceed cmd_latency_s"),
        (["--faults", "nope"], "unknown fault profile 'nope'"),
        (["--trials", "5"], "--trials needs faults"),
        (["--faults", "khepera-mocap-lab", "--trials", "5", "--max-risk", "1.5"], "--max-risk"),
    ],
)
def test_cli_refuses_bad_faults_before_running(args, message):
    from typer.testing import CliRunner

    from mobius_formation.cli.core import app

    r = CliRunner().invoke(app, ["preflight", "paper-experiment", *args])
    assert r.exit_code == 2, r.output
    assert message in r.output
    assert "pre-flight" not in r.output  # nothing ran
    assert "Traceback" not in r.output


def test_cli_monte_carlo_writes_report_and_worst_run(tmp_path):
    import json

    from typer.testing import CliRunner

    from mobius_formation.cli.core import app
    from mobius_formation.results import load_results

    out = tmp_path / "mc"
    r = CliRunner().invoke(
        app,
        ["preflight", "paper-experiment", "--duration", "1.5", "--faults", "khepera-mocap-lab",
         "--trials", "3", "--seed", "50", "--out", str(out), "--max-risk", "0.5"],
    )  # fmt: skip
    assert r.exit_code in (0, 1), r.output
    rep = json.loads((out / "report.json").read_text())
    assert rep["trials"] == 3 and rep["seed"] == 50 and rep["faults"]["slip"] == 0.05
    assert [it["name"] for it in rep["items"]] == list(MC_ITEMS)
    assert rep["worst"]["seed"] in (50, 51, 52)
    lines = (out / "episodes.csv").read_text().splitlines()
    assert len(lines) == 4 and lines[0].startswith("seed,")
    assert (out / "manifest.json").is_file()
    res = load_results(out / "worst")
    assert res.t[-1] == pytest.approx(1.48, abs=0.03) or rep["worst"]["crossed_at"] is not None
    # 3 clean episodes bound a risk at 1 - 0.05 ** (1/3) = 63 %: NO-GO even at 50 %
    assert (r.exit_code == 1) and "NO-GO" in r.output


def test_a_reannounced_frame_is_the_same_sample():
    """fleet-sim re-publishes a frame the controller missed: the same measurement, so that a
    lock-stepped run draws one pose per tick as the pre-flight does."""
    f = FleetModel([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], KHEPERA4, FleetOptions(faults=ALL, seed=4))
    a = f.measured()
    b = f.measured()
    for u, v in zip(a, b, strict=True):
        np.testing.assert_array_equal(u, v)
    f.advance(0.002)
    c = f.measured()
    s = FaultStream(ALL, 2, 50.0, np.random.default_rng(4))
    np.testing.assert_allclose(c[0] - f._hist[0][1], s.tick(1)[0].noise[1, 0], rtol=0, atol=1e-15)

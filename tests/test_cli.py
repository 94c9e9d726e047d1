import csv
import json

import pytest
from typer.testing import CliRunner

from mobius_formation.cli.core import app

runner = CliRunner()


def test_scenarios_lists_builtins():
    r = runner.invoke(app, ["scenarios"])
    assert r.exit_code == 0 and "paper-sync" in r.output and "paper-balancing" in r.output


def test_check_json_gives_tables_I_and_II():
    r = runner.invoke(app, ["check", "paper-balancing", "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert abs(d["geometry"]["alpha"] - 0.5) < 1e-12
    assert round(d["geometry"]["delta_T"], 4) == 0.1325
    a = d["agents"]
    assert len(a) == 5
    keys = {"rho0", "abs_rho0", "s0", "gamma0_deg", "psi0_deg", "abs_E0", "abs_s_err0", "feasible"}
    assert keys <= set(a[0])
    assert [round(x["abs_rho0"], 2) for x in a] == [0.54, 0.56, 0.56, 0.56, 0.54]
    assert [round(x["abs_E0"], 4) for x in a][2:] == [0.0688, 0.0645, 0.0427]
    assert [round(x["gamma0_deg"], 2) for x in a] == [90.0, 50.15, 27.38, 68.6, 78.07]
    assert all(x["feasible"] for x in a)


def test_check_fails_listing_every_broken_condition(tmp_path):
    from mobius_formation.config.scenario import builtin_path

    text = builtin_path("paper-balancing").read_text()
    text = text.replace('kind = "ring"', 'kind = "path"').replace("v = [0.4,", "v = [-0.4,")
    f = tmp_path / "bad.toml"
    f.write_text(text)
    r = runner.invoke(app, ["check", str(f)])
    assert r.exit_code == 1
    assert "circulant" in r.output and "agents[0]" in r.output
    r = runner.invoke(app, ["run", str(f), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "refusing to run" in r.output


def test_invalid_scenario_exits_2_naming_the_field(tmp_path):
    f = tmp_path / "bad.toml"
    from mobius_formation.config.scenario import builtin_path

    f.write_text(
        builtin_path("paper-sync").read_text().replace("kappa2 = 10.0", "kappa2 = 10.0\nkapa3 = 1")
    )
    r = runner.invoke(app, ["check", str(f)])
    assert r.exit_code == 2 and "control.kapa3" in r.output and "unknown key" in r.output
    r = runner.invoke(app, ["run", "nonexistent-scenario"])
    assert r.exit_code == 2 and "built-in" in r.output


def test_run_writes_results(tmp_path):
    out = tmp_path / "o"
    r = runner.invoke(
        app,
        [
            "run",
            "paper-sync",
            "--out",
            str(out),
            "--t-final",
            "20",
            "--samples",
            "21",
            "--no-progress",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "closest to the barrier" in r.output
    s = json.loads((out / "summary.json").read_text())
    for k in (
        "status",
        "message",
        "scenario",
        "alpha",
        "delta_T",
        "t_final",
        "max_E_ratio",
        "max_speed_error_ratio",
        "min_fence_clearance_m",
        "lyapunov_nonincreasing",
        "final_order_parameter",
        "final_max_orbit_error_m",
        "rhs_evaluations",
        "wall_time_s",
    ):
        assert k in s, k
    assert s["status"] == "success" and s["t_final"] == 20.0 and s["max_E_ratio"] < 1
    with open(out / "trajectory.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == [
        "t",
        "agent",
        "x",
        "y",
        "v",
        "theta",
        "u",
        "omega",
        "rho_x",
        "rho_y",
        "s",
        "gamma",
    ]
    assert len(rows) == 1 + 21 * 5
    assert rows[1][:2] == ["0", "0"] and float(rows[1][2]) == 1.25


def test_bad_options_are_clear_errors(tmp_path):
    for args, words in (
        (["--rtol", "-1"], "rtol: must be"),
        (["--plane", "up"], "simulation.plane"),
        (["--t-final", "-3"], "simulation.t_final"),
        (["--samples", "1"], "simulation.samples"),
    ):
        r = runner.invoke(app, ["run", "paper-sync", "--out", str(tmp_path / "o"), *args])
        assert r.exit_code == 2 and words in r.output, (args, r.output)
        assert "Traceback" not in r.output


def _no_simulation(monkeypatch):
    import mobius_formation.cli.core as cli

    def fail(*a, **k):  # pragma: no cover - reached only if the check comes too late
        raise AssertionError("the simulation started before --out was checked")

    monkeypatch.setattr(cli, "simulate", fail)


def test_bad_out_is_refused_before_the_simulation(tmp_path, monkeypatch):
    import errno
    import os

    import mobius_formation.results.atomic as atomic

    _no_simulation(monkeypatch)
    (tmp_path / "file").write_text("x")
    full = tmp_path / "full"
    full.mkdir()
    (full / "summary.json").write_text("{}")
    cases = [
        (tmp_path / "file" / "out", "is a file, not a folder"),
        (tmp_path / "file", "exists and is not a folder"),
        (tmp_path / ("n" * 300), "300 bytes"),
        (full, "not empty"),
    ]
    for out, words in cases:
        r = runner.invoke(app, ["run", "paper-sync", "--out", str(out), "--no-progress"])
        assert r.exit_code == 2, (out, r.output)
        assert words in r.output and str(out)[:40] in r.output, r.output
        assert "Traceback" not in r.output
    # a read-only mount (injected: permission bits do not stop root)

    def refuse(*a, **k):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(atomic.tempfile, "mkdtemp", refuse)
    r = runner.invoke(app, ["run", "paper-sync", "--out", str(tmp_path / "ro" / "o")])
    assert r.exit_code == 2 and "Read-only file system" in r.output, r.output


def test_overwrite_replaces_the_folder(tmp_path):
    out = tmp_path / "o"
    args = ["run", "paper-sync", "--out", str(out), "--t-final", "2", "--samples", "3"]
    assert runner.invoke(app, [*args, "--no-progress"]).exit_code == 0
    (out / "figures").mkdir()
    r = runner.invoke(app, [*args, "--no-progress"])
    assert r.exit_code == 2 and "--overwrite" in r.output
    r = runner.invoke(app, [*args, "--no-progress", "--overwrite", "--t-final", "3"])
    assert r.exit_code == 0, r.output
    assert not (out / "figures").exists()
    assert json.loads((out / "summary.json").read_text())["t_final"] == 3.0


def test_tolerance_check_reruns_at_tighter_rtol(tmp_path):
    out = tmp_path / "o"
    r = runner.invoke(
        app,
        ["run", "paper-sync", "--out", str(out), "--t-final", "20", "--samples", "21"]
        + ["--no-progress", "--tolerance-check"],
    )
    assert r.exit_code == 0, r.output
    assert "tolerance check" in r.output and "verdicts agree" in r.output
    tc = json.loads((out / "summary.json").read_text())["tolerance_check"]
    assert tc["rtol"] == [1e-9, 1e-10] and tc["atol"] == [1e-12, 1e-13]
    assert tc["t_compared"] == 20.0 and tc["verdicts_agree"]
    # both runs solve the same ODE to ~1e-9: their positions agree far below a millimetre
    assert 0.0 < tc["final_position_difference_m"] < 1e-6


# ---------------------------------------------------------------------------- exit codes
def _variant(tmp_path, name, old, new, base="paper-sync"):
    from mobius_formation.config.scenario import builtin_path

    text = builtin_path(base).read_text()
    assert old in text
    f = tmp_path / f"{name}.toml"
    f.write_text(text.replace(old, new))
    return f


@pytest.mark.parametrize(
    "name, old, new, field",
    [
        ("assumption1", "fence_radius = 1.5811388300841898", "fence_radius = 1.2", "geometry"),
        ("sign-of-K", "K = -0.04", "K = 0.04", "control.K"),
        ("w-delta", "v = [0.4,", "v = [-0.4,", "agents[0]"),
        ("gain-range", "kappa2 = 10.0", "kappa2 = 1e12", "control.kappa2"),
        ("speed", "s_d = 0.06", "s_d = 500.0", "control.s_d"),
    ],
)
def test_exit_1_for_each_broken_hypothesis_in_check_and_run(tmp_path, name, old, new, field):
    f = _variant(tmp_path, name, old, new)
    r = runner.invoke(app, ["check", str(f)])
    assert r.exit_code == 1, r.output
    assert field in r.output and "broken condition" in r.output
    assert "Traceback" not in r.output
    r = runner.invoke(app, ["run", str(f), "--out", str(tmp_path / "o"), "--no-progress"])
    assert r.exit_code == 1 and "refusing to run" in r.output and field in r.output
    assert str(f) in r.output  # the header names the file, not the TOML's `name`
    assert not (tmp_path / "o").exists()


def test_sign_of_K_gets_the_feasibility_table(tmp_path):
    f = _variant(tmp_path, "k", "K = -0.04", "K = 0.04")
    r = runner.invoke(app, ["check", str(f)])
    assert r.exit_code == 1
    assert "feasible" in r.output and "control.K: synchronization needs K < 0" in r.output


def test_exit_2_for_invalid_input_naming_file_and_field(tmp_path):
    f = _variant(tmp_path, "typo", "kappa2 = 10.0", 'kappa2 = "10"')
    r = runner.invoke(app, ["check", str(f)])
    assert r.exit_code == 2 and f"invalid scenario {f}" in r.output
    assert "control.kappa2" in r.output
    g = _variant(tmp_path, "neg", "orbit_radius = 1.0", "orbit_radius = -1.0")
    r = runner.invoke(app, ["run", str(g), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and str(g) in r.output and "geometry.orbit_radius" in r.output
    h = tmp_path / "latin1.toml"
    h.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    r = runner.invoke(app, ["check", str(h)])
    assert r.exit_code == 2 and "UTF-8" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["plot", str(tmp_path / "no-such-results")])
    assert r.exit_code == 2


def test_exit_3_when_the_barrier_resolution_is_lost(tmp_path):
    # a resolution floor of 0.5 stops the run as soon as some D_k/delta_T^2 < 0.5
    f = _variant(
        tmp_path, "floor", 'plane = "original"', 'plane = "original"\nresolution_floor = 0.5'
    )
    r = runner.invoke(
        app, ["run", str(f), "--out", str(tmp_path / "o"), "--t-final", "30", "--no-progress"]
    )
    assert r.exit_code == 3, r.output
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["status"] == "barrier_resolution_lost" and s["t_reached"] < 30


@pytest.mark.parametrize("status", ["step_failed", "wall_time_exceeded"])
def test_exit_4_when_the_integrator_stops(tmp_path, monkeypatch, status):
    import dataclasses

    import mobius_formation.cli.core as cli
    from mobius_formation.sim.simulate import simulate as real

    def stopped(problem, **kw):
        return dataclasses.replace(real(problem, **kw), status=status, stop_time=1.0)

    monkeypatch.setattr(cli, "simulate", stopped)
    args = ["run", "paper-sync", "--out", str(tmp_path / "o"), "--t-final", "2", "--samples", "3"]
    r = runner.invoke(app, [*args, "--no-progress"])
    assert r.exit_code == 4, r.output


def test_check_json_for_assumption_1(tmp_path):
    f = _variant(tmp_path, "a1", "fence_radius = 1.5811388300841898", "fence_radius = 1.2")
    r = runner.invoke(app, ["check", str(f), "--json"])
    assert r.exit_code == 1
    d = json.loads(r.output)
    assert d["ok"] is False and d["violations"][0].startswith("geometry.fence_radius:")
    assert "Assumption 1" in d["violations"][0]


def test_check_robot_warns_on_speed_limit_and_body_radius(tmp_path):
    """``check --robot``: the speed barrier's top speed on the orbit against the robot's
    v_max, and each agent whose centre starts closer to the fence than the body radius.
    Oracle for the radius: the start clearances recomputed here from the scenario's circles
    (fence centre (0.5, 0), radius sqrt(5/2) m) and Table I's positions."""
    import json
    import math

    import numpy as np

    from mobius_formation import load_scenario

    p = load_scenario("paper-sync")
    x, y = np.asarray(p.initial.x), np.asarray(p.initial.y)
    clearance = math.sqrt(2.5) - np.hypot(x - 0.5, y)
    radius = float(np.median(clearance))
    prof = tmp_path / "slow.toml"
    prof.write_text(
        'name = "slow"\nwheel_base_m = 0.1\nv_max = 0.01\nomega_max = 1.0\n'
        f"wheel_speed_max = 0.02\nradius_m = {radius!r}\n"
    )
    r = runner.invoke(app, ["check", "paper-sync", "--robot", str(prof), "--json"])
    # synchronization with bodies is refused (exit 1: the robots converge to one point,
    # tests/test_separation.py); the warnings are reported all the same
    assert r.exit_code == 1, r.output
    out = json.loads(r.output)
    assert out["separation"]["verdict"] == "collide"
    assert out["robot"] == "slow"
    warned = sorted(
        int(w.split("]")[0].split("[")[1]) for w in out["warnings"] if w.startswith("agents[")
    )
    assert warned == sorted(int(k) for k in np.flatnonzero(clearance < radius))
    band_top = out["scaling"]["speed_band_m_s"][1]
    assert band_top > 0.01
    assert any(w.startswith("control.s_d:") and "0.01 m/s" in w for w in out["warnings"])
    # the built-in Khepera IV fits paper-sync's speeds and starts: no robot warning
    r = runner.invoke(app, ["check", "paper-sync", "--robot", "khepera4", "--json"])
    ws = json.loads(r.output)["warnings"]
    assert not [w for w in ws if w.startswith(("agents[", "control.s_d:"))]
    r = runner.invoke(app, ["check", "paper-sync", "--robot", "nosuch"])
    assert r.exit_code == 2 and "unknown robot profile 'nosuch'" in r.output


def test_an_internal_error_has_its_own_exit_code(tmp_path, monkeypatch, capsys):
    """Issue 27: a crash is not a refusal.  Exit 1 means "breaks a hypothesis"; a bug is exit
    70 (``EXIT_INTERNAL_ERROR``) with its traceback and a message that says so."""
    from mobius_formation.cli import core as cli

    def bug(*_a, **_k):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(cli, "simulate", bug)
    code = cli.main(["run", "paper-sync", "--t-final", "1", "--out", str(tmp_path / "o")])
    assert code == cli.EXIT_INTERNAL_ERROR == 70
    err = capsys.readouterr().err
    assert "internal error: RuntimeError: simulated bug" in err
    assert "Traceback" in err and "not a problem with your scenario" in err
    # refusals and invalid input keep their codes through the same entry point
    assert cli.main(["run", "no-such-scenario", "--out", str(tmp_path / "p")]) == 2
    assert cli.main(["scenarios"]) == 0

"""Cold start (issue 26): a short ``auto`` run on a cold numba cache runs the reference
engines and compiles in the background; the warm-up compiles under a lock."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from mobius_formation import load_scenario, simulate
from mobius_formation.config.settings import SolverSettings
from mobius_formation.model.graphs import ring
from mobius_formation.sim.engines import cache, warmup
from mobius_formation.sim.engines.handover import (
    AUTO_COLD_REFERENCE_MAX_AGENT_SECONDS,
    COLD_START_ENV,
    choose_plan,
    plan_run,
)

AUTO = SolverSettings()


@pytest.fixture
def cold(monkeypatch):
    """Every kernel module reads as not compiled; no background process is started."""
    monkeypatch.setattr(cache, "_has_fresh_index", lambda module: False)
    monkeypatch.delenv(COLD_START_ENV, raising=False)
    started = []
    monkeypatch.setattr(warmup, "compile_in_background", lambda: started.append(1) or True)
    return started


def test_cold_auto_plans_the_reference_engines_up_to_the_threshold(cold):
    g = ring(5)
    t_ok = AUTO_COLD_REFERENCE_MAX_AGENT_SECONDS / 5
    plan = choose_plan(AUTO, g, t_ok)
    ref = plan_run(AUTO.replace(method="radau"), g)
    assert (plan.first, plan.then, plan.rescue) == (ref.first, ref.then, None)
    assert "cold start" in plan.label and "_radau_step" in plan.label
    assert cold == []  # only with background=True
    # a longer run pays for the compile: auto's usual plan
    assert choose_plan(AUTO, g, t_ok * 1.01) == plan_run(AUTO, g)
    # an explicit engine is never replaced, and the environment can forbid the fallback
    assert choose_plan(AUTO.replace(method="chart-numba"), g, 1.0).first == "chart-numba"


def test_the_fallback_can_be_switched_off(cold, monkeypatch):
    monkeypatch.setenv(COLD_START_ENV, "compile")
    assert choose_plan(AUTO, ring(5), 1.0) == plan_run(AUTO, ring(5))


def test_a_warm_cache_keeps_autos_plan(monkeypatch):
    monkeypatch.setattr(cache, "_has_fresh_index", lambda module: True)
    monkeypatch.delenv(COLD_START_ENV, raising=False)
    assert choose_plan(AUTO, ring(5), 1.0, background=True) == plan_run(AUTO, ring(5))


def test_a_cold_run_reports_its_choice_and_starts_the_compile(cold):
    p = load_scenario("paper-experiment").replace(t_final=5.0, samples=6)
    r = simulate(p, progress=False)
    assert r.success and r.engine["method"] == "radau"
    assert r.engine["choice"].startswith("auto: radau, then chart (cold start:")
    assert "compiling in the background for the next run" in r.engine["choice"]
    assert cold == [1]
    # the same run, warm, agrees (both barrier-safe Radau IIA at the same tolerances)
    w = simulate(p, method="chart-numba", progress=False)
    assert abs(r.x[-1] - w.x[-1]).max() < 1e-6


def test_a_second_compile_waits_for_none(tmp_path, monkeypatch):
    """The lock: while one process holds it, a second ``main`` exits at once (0) without
    compiling, and ``compile_in_background`` starts nothing."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys, time\n"
            f"fd = os.open({str(tmp_path / warmup.LOCK_NAME)!r}, os.O_RDWR | os.O_CREAT)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX)\nprint('locked', flush=True)\ntime.sleep(60)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert warmup.compile_running()
        monkeypatch.setattr(warmup, "warm_up_all", lambda: pytest.fail("compiled anyway"))
        assert warmup.main(["--quiet"]) == 0
        assert warmup.compile_in_background() is False
    finally:
        holder.kill()
        holder.wait()
    assert not warmup.compile_running()


def test_background_compile_is_detached_and_logged(tmp_path, monkeypatch):
    calls = {}

    class FakePopen:
        def __init__(self, args, **kw):
            calls["args"], calls["kw"] = args, kw

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(warmup.subprocess, "Popen", FakePopen)
    assert warmup.compile_in_background() is True
    assert calls["args"][1:] == ["-m", "mobius_formation.sim.engines.warmup", "--quiet"]
    assert calls["kw"]["start_new_session"] is True
    assert (tmp_path / warmup.LOG_NAME).exists()


@pytest.mark.slow
def test_two_processes_compiling_at_once_leave_a_working_cache(tmp_path):
    """Two real compiles into one fresh cache folder at once (numba writes each cache file
    under a temporary name and renames it): both finish, and a third process then loads the
    kernels from the cache and integrates correctly."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    code = (
        "from mobius_formation.sim.engines.warmup import warm_up_all\n"
        "print(warm_up_all(('chart-numba',)))\n"
    )
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env) for _ in range(2)]
    assert [p.wait(timeout=900) for p in procs] == [0, 0]
    check = (
        "from mobius_formation import load_scenario, simulate\n"
        "from mobius_formation.sim.engines import cache\n"
        "assert not cache.kernels_needing_compile(['chart-numba'])\n"
        "r = simulate(load_scenario('paper-sync').replace(t_final=20.0), method='chart-numba',"
        " progress=False)\n"
        "assert r.success, r.message\n"
        "print(r.x[-1].tolist())\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", check], env=env, capture_output=True, text=True, timeout=900
    )
    assert out.returncode == 0, out.stderr


def test_the_cli_note_says_what_a_cold_run_does(cold, tmp_path):
    from typer.testing import CliRunner

    from mobius_formation.cli import app

    out = CliRunner().invoke(
        app, ["run", "paper-experiment", "--t-final", "3", "--out", str(tmp_path / "o")]
    )
    assert out.exit_code == 0, out.output
    assert "note: radau, then chart (cold start:" in out.output
    assert "they are compiling in the background for the next run" in out.output
    assert cold  # asked for by the note's plan (a real second request finds the lock held)

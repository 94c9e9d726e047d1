"""``mobius-formation run``: interrupts and time limits keep what was computed (issue 15)."""

import json
import signal
import subprocess
import sys

from typer.testing import CliRunner

from mobius_formation.cli.core import app

runner = CliRunner()

#: paper-sync over a horizon no test waits for (about 10^3 x its usual 300 s)
LONG = ["paper-sync", "--t-final", "300000", "--samples", "3001", "--no-progress"]


def _summary(out):
    return json.loads((out / "summary.json").read_text())


def test_max_wall_writes_the_partial_result(tmp_path):
    out = tmp_path / "o"
    r = runner.invoke(app, ["run", *LONG, "--out", str(out), "--max-wall", "1"])
    assert r.exit_code == 4, r.output
    s = _summary(out)
    assert s["status"] == "wall_time_exceeded" and not s["success"]
    assert 0 < s["t_reached"] < 300000 and s["stop_time"] >= s["t_reached"]
    assert "wall-time limit" in s["message"]


def test_bad_max_wall_is_a_clear_error(tmp_path):
    r = runner.invoke(app, ["run", "paper-sync", "--out", str(tmp_path / "o"), "--max-wall", "0"])
    assert r.exit_code == 2 and "--max-wall" in r.output


def test_sigint_mid_run_writes_an_interrupted_partial_result(tmp_path):
    """Send SIGINT once the run has announced itself (its handler is installed by then); the
    run finishes its current step, writes the partial result and exits 130."""
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "mobius_formation.cli.core", "run", *LONG, "--out", str(out)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        for line in proc.stderr:
            if line.startswith("simulating"):
                break
        proc.send_signal(signal.SIGINT)
        stdout, _ = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stdout
    s = _summary(out)
    assert s["status"] == "interrupted" and not s["success"]
    assert 0 <= s["t_reached"] < 300000
    assert "interrupted" in stdout


def test_one_time_compile_is_announced(tmp_path, monkeypatch):
    """With an empty numba cache folder the kernels will be compiled: the notice says so;
    with the package's own (warm) cache it stays silent."""
    from mobius_formation.sim.engines import chart_numba, multirate, radau_numba
    from mobius_formation.sim.engines.cache import compile_notice, kernels_needing_compile

    for mod in (radau_numba, chart_numba, multirate):
        mod.warm_up()  # compiles (and caches) or loads the cache
    assert kernels_needing_compile(["chart-numba", "multirate", "radau-numba"]) == []
    assert compile_notice(["chart-numba"]) is None
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert kernels_needing_compile(["multirate"]) == [
        "_radau_step",
        "_chart_kernels",
        "_multirate_kernels",
    ]
    assert "compiling" in compile_notice(["radau-numba"])
    assert compile_notice(["radau"]) is None  # the numpy reference compiles nothing


def test_stale_kernel_caches_are_invalidated_when_a_compiled_dependency_changes(
    tmp_path, monkeypatch
):
    """numba keys a kernel module's cache on that file only; an edit of the Radau step
    (_radau_step.py) must still drop the caches of every kernel module that compiles it in
    (and only those older than the edit), and an edit of the compiled model
    (mobius_formation/model/compiled/model.py, outside engines/) those of every kernel module."""
    import os

    from mobius_formation.sim.engines import cache

    engines = tmp_path / "sim" / "engines"  # and the compiled model, tmp_path/model/compiled
    (engines / "compiled").mkdir(parents=True)
    (tmp_path / "model" / "compiled").mkdir(parents=True)
    pyc = engines / "__pycache__"
    pyc.mkdir()
    for m in ("_kernels", "_radau_step", "_radau_kernels", "_chart_kernels", "_multirate_kernels"):
        (engines / f"{m}.py").write_text("")
        for ext in ("nbi", "nbc"):
            (pyc / f"{m}.f-1.py311.{ext}").write_text("")
    for m in ("linalg", "slots"):
        (engines / "compiled" / f"{m}.py").write_text("")
    for m in ("model", "params"):
        (tmp_path / "model" / "compiled" / f"{m}.py").write_text("")
    old = 1_000_000_000
    for f in list(tmp_path.rglob("*")):
        if f.is_file():
            os.utime(f, (old, old))
    monkeypatch.setattr(cache, "_HERE", engines)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert cache.invalidate_stale_caches() == []  # everything as old as its sources
    os.utime(engines / "_radau_step.py", (old + 10, old + 10))  # not used by _kernels
    gone = cache.invalidate_stale_caches()
    assert gone == ["_radau_step", "_radau_kernels", "_chart_kernels", "_multirate_kernels"]
    assert sorted(p.name for p in pyc.iterdir()) == [
        "_kernels.f-1.py311.nbc",
        "_kernels.f-1.py311.nbi",
    ]
    os.utime(tmp_path / "model" / "compiled" / "model.py", (old + 20, old + 20))  # used by all
    assert cache.invalidate_stale_caches() == ["_kernels"]
    assert list(pyc.iterdir()) == []

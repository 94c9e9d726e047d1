"""Atomic, versioned results folders: every fault injected leaves one complete result.

The oracle for "complete" is independent of the writer: a folder is complete when every file
the manifest lists hashes (``hashlib.sha256`` here) to the listed digest and the loaded
result carries the message of exactly one of the two runs.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import mobius_formation.results.atomic as atomic
from mobius_formation.config.scenario import load_scenario
from mobius_formation.results import RESULT_FILES, load_results, write_results
from mobius_formation.results.atomic import (
    FORMAT_VERSION,
    ResultsFolderError,
    ResultsMismatchError,
    check_output_folder,
)
from mobius_formation.sim.simulate import simulate


@pytest.fixture(scope="module")
def res():
    return simulate(load_scenario("paper-sync").replace(t_final=5.0, samples=51), progress=False)


@pytest.fixture(scope="module")
def res_b(res):
    """A second, different result (same problem, another message and status)."""
    return dataclasses.replace(res, message="run B", x=res.x + 1.0)


def _complete(folder: Path) -> str:
    """The message of the result in ``folder``, after checking it independently."""
    man = json.loads((folder / "manifest.json").read_text())
    for name, meta in man["files"].items():
        data = (folder / name).read_bytes()
        assert len(data) == meta["bytes"], name
        assert hashlib.sha256(data).hexdigest() == meta["sha256"], name
    names = {p.name for p in folder.iterdir()}
    assert names == set(man["files"]) | {"manifest.json"}, names
    return load_results(folder).message


def _siblings(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.parent.iterdir() if p.name != folder.name)


def test_manifest_lists_every_file_with_hashes_and_versions(res, tmp_path):
    from mobius_formation import __version__

    out = tmp_path / "run"
    paths = write_results(res, out)
    man = json.loads((out / "manifest.json").read_text())
    assert man["format_version"] == FORMAT_VERSION == 2
    assert man["package_version"] == __version__
    assert set(man["files"]) == set(RESULT_FILES)
    for name, meta in man["files"].items():
        assert meta["sha256"] == hashlib.sha256((out / name).read_bytes()).hexdigest()
        assert meta["bytes"] == (out / name).stat().st_size
    assert all(p.parent == out and p.is_file() for p in paths.values())
    assert _siblings(out) == []  # no temporary folder left beside it
    assert _complete(out) == res.message


def test_non_empty_out_is_refused_without_overwrite(res, res_b, tmp_path):
    out = tmp_path / "run"
    write_results(res, out)
    with pytest.raises(ResultsFolderError, match="not empty.*overwrite"):
        write_results(res_b, out)
    assert _complete(out) == res.message


def test_overwrite_replaces_the_whole_folder_figures_included(res, res_b, tmp_path):
    out = tmp_path / "run"
    write_results(res, out)
    (out / "figures").mkdir()
    (out / "figures" / "fig_safety.png").write_bytes(b"old figure")
    write_results(res_b, out, overwrite=True)
    assert not (out / "figures").exists()
    assert _complete(out) == "run B"
    np.testing.assert_array_equal(load_results(out).x, res_b.x)
    assert _siblings(out) == []


def test_overwrite_without_the_atomic_exchange(res, res_b, tmp_path, monkeypatch):
    """Where renameat2(RENAME_EXCHANGE) is missing, the rename-aside path gives the same."""
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    out = tmp_path / "run"
    write_results(res, out)
    write_results(res_b, out, overwrite=True)
    assert _complete(out) == "run B"
    assert _siblings(out) == []


def test_overwrite_refuses_a_folder_that_is_not_a_result(res, tmp_path):
    out = tmp_path / "home"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    with pytest.raises(ResultsFolderError, match="not a results folder"):
        write_results(res, out, overwrite=True)
    assert (out / "thesis.tex").read_text() == "precious"


def test_empty_existing_folder_is_used(res, tmp_path):
    write_results(res, tmp_path)
    assert _complete(tmp_path) == res.message


@pytest.mark.parametrize("stage", ["trajectory.csv", "results.nc", "results.mat", "manifest"])
def test_failure_while_writing_keeps_the_old_folder(res, res_b, tmp_path, monkeypatch, stage):
    import mobius_formation.results.write as results  # where write_results looks its writers up

    out = tmp_path / "run"
    write_results(res, out)

    def boom(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    target = {
        "trajectory.csv": (results.np, "savetxt"),
        "results.nc": (results, "write_netcdf"),
        "results.mat": (results, "write_mat"),
        "manifest": (atomic, "write_manifest"),
    }[stage]
    monkeypatch.setattr(*target, boom)
    with pytest.raises(OSError, match="No space"):
        write_results(res_b, out, overwrite=True)
    monkeypatch.undo()
    assert _complete(out) == res.message
    assert _siblings(out) == []  # the temporary folder is removed


_KILL_SCRIPT = """
import dataclasses, os, signal, sys
import mobius_formation.results.atomic as atomic
import mobius_formation.results.write as results
from mobius_formation.results import load_results

old, out, stage = sys.argv[1], sys.argv[2], sys.argv[3]
res = dataclasses.replace(load_results(old), message="run B")

def die(*a, **k):
    os.kill(os.getpid(), signal.SIGKILL)

if stage == "savetxt":  # killed with the trajectory half written
    real = results.np.savetxt
    def half(fname, X, *a, **k):
        real(fname, X[: len(X) // 2], *a, **k)
        die()
    results.np.savetxt = half
elif stage == "mat":
    results.write_mat = die
elif stage == "before-install":
    atomic._install = die
elif stage == "after-exchange":  # the swap happened, the old folder is not deleted yet
    atomic.shutil.rmtree = die
elif stage == "between-renames":  # fallback path: old renamed aside, new not yet in place
    atomic._exchange = lambda a, b: False
    real_rename, real_install = os.rename, atomic._install
    armed = []
    def rename(a, b):
        real_rename(a, b)
        if armed and os.path.basename(b).startswith(".run.old-"):
            die()
    def install(tmp, out):
        armed.append(True)
        real_install(tmp, out)
    atomic.os.rename = rename
    atomic._install = install
results.write_results(res, out, overwrite=True)
"""


@pytest.mark.parametrize(
    "stage, expect",
    [
        ("savetxt", "old"),
        ("mat", "old"),
        ("before-install", "old"),
        ("after-exchange", "new"),
        ("between-renames", None),
    ],
)
def test_kill_during_write_leaves_one_complete_folder(res, tmp_path, stage, expect):
    """SIGKILL at each stage of a re-run into an existing folder: the target is the old
    complete folder or the new complete one, never a mix."""
    out = tmp_path / "run"
    write_results(res, out)
    src = tmp_path / "src"
    write_results(res, src)
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_KILL_SCRIPT), str(src), str(out), stage],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == -9, proc.stderr
    if expect == "old":
        assert _complete(out) == res.message
    elif expect == "new":
        assert _complete(out) == "run B"
    else:
        # Killed between the two renames of the fallback: nothing at the target, the new
        # complete folder (".run.tmp-*") and the old complete one (".run.old-*") beside it.
        assert not out.exists()
        new = [p for p in tmp_path.iterdir() if p.name.startswith(".run.tmp-")]
        old = [p for p in tmp_path.iterdir() if p.name.startswith(".run.old-")]
        assert len(new) == 1 and _complete(new[0]) == "run B"
        assert len(old) == 1 and _complete(old[0]) == res.message
        with pytest.raises(FileNotFoundError, match=r"killed while replacing it.*\.run\."):
            load_results(out)


# ---------------------------------------------------------------------------- mixed folders
def test_mixed_files_are_refused_naming_the_file(res, res_b, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    write_results(res, a)
    write_results(res_b, b)
    (a / "trajectory.csv").write_bytes((b / "trajectory.csv").read_bytes())
    with pytest.raises(ResultsMismatchError, match="trajectory.csv") as ei:
        load_results(a)
    assert ei.value.file.name == "trajectory.csv"


def test_truncated_file_is_refused(res, tmp_path):
    write_results(res, tmp_path)
    p = tmp_path / "results.nc"
    p.write_bytes(p.read_bytes()[:1000])
    with pytest.raises(ResultsMismatchError, match=r"results\.nc.*truncated"):
        load_results(tmp_path)


def test_leftover_file_not_in_manifest_is_refused(tmp_path, res):
    res_nosteps = dataclasses.replace(res, step_t=None, step_min_D_ratio=None)
    write_results(res_nosteps, tmp_path)
    (tmp_path / "steps.csv").write_text("t,min_D_ratio\n0,1\n")
    with pytest.raises(ResultsMismatchError, match=r"steps\.csv.*not listed"):
        load_results(tmp_path)


def test_newer_format_is_refused(res, tmp_path):
    write_results(res, tmp_path)
    m = json.loads((tmp_path / "manifest.json").read_text())
    m["format_version"] = FORMAT_VERSION + 1
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ResultsMismatchError, match="newer"):
        load_results(tmp_path)


def test_legacy_folder_mixed_like_the_reported_sigint_is_refused(res, res_b, tmp_path):
    """Format 1 (no manifest): the issue's mix — new summary.json and truncated
    trajectory.csv beside the old results.nc/.mat — is refused, naming a file."""
    old, new = tmp_path / "old", tmp_path / "new"
    write_results(res, old)
    write_results(dataclasses.replace(res_b, status="step_failed"), new)
    (old / "manifest.json").unlink()
    (old / "summary.json").write_bytes((new / "summary.json").read_bytes())
    with pytest.raises(ResultsMismatchError, match="summary.json.*different runs"):
        load_results(old)
    with pytest.raises(ResultsMismatchError, match="summary.json.*different runs"):
        load_results(old, "mat")
    lines = (new / "trajectory.csv").read_text().splitlines()
    (old / "trajectory.csv").write_text("\n".join(lines[: len(lines) // 2 + 2]) + "\n")
    with pytest.raises(ResultsMismatchError, match="trajectory.csv"):
        load_results(old, "csv")


def test_legacy_folder_without_manifest_still_loads(res, tmp_path):
    write_results(res, tmp_path)
    (tmp_path / "manifest.json").unlink()
    assert load_results(tmp_path).message == res.message


# ---------------------------------------------------------------------------- pre-flight
def test_parent_is_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ResultsFolderError, match="is a file, not a folder"):
        check_output_folder(tmp_path / "f" / "out")
    with pytest.raises(ResultsFolderError, match="exists and is not a folder"):
        check_output_folder(tmp_path / "f")


def test_name_too_long(tmp_path):
    with pytest.raises(ResultsFolderError, match="300 bytes.*allows 255"):
        check_output_folder(tmp_path / ("r" * 300))
    # a name that fits but whose temporary sibling would not is fine too: the temporary
    # name is cut to 64 characters
    assert check_output_folder(tmp_path / ("r" * 250)) == tmp_path / ("r" * 250)


@pytest.mark.parametrize(
    "err, text",
    [(errno.EROFS, "Read-only file system"), (errno.EACCES, "Permission denied")],
)
def test_unwritable_location(tmp_path, monkeypatch, err, text):
    """A read-only mount or a folder without write permission (injected: the tests may run
    as root, for whom permission bits do not apply)."""

    def refuse(*a, **k):
        raise OSError(err, os.strerror(err))

    monkeypatch.setattr(atomic.tempfile, "mkdtemp", refuse)
    with pytest.raises(ResultsFolderError, match=f"cannot create a folder in .*{text}"):
        check_output_folder(tmp_path / "mnt" / "usb" / "out")


def test_real_unwritable_location():
    ro = Path("/proc/1")
    if not ro.is_dir():  # pragma: no cover
        pytest.skip("no /proc")
    with pytest.raises(ResultsFolderError, match="cannot create a folder"):
        check_output_folder(ro / "out")


def test_missing_parents_are_fine_and_not_created_by_the_check(tmp_path):
    out = tmp_path / "a" / "b" / "c"
    assert check_output_folder(out) == out
    assert not (tmp_path / "a").exists()


def test_overwrite_refuses_the_current_folder(res, tmp_path, monkeypatch):
    out = tmp_path / "run"
    write_results(res, out)
    monkeypatch.chdir(out)
    with pytest.raises(ResultsFolderError, match="current folder"):
        write_results(res, ".", overwrite=True)
    assert _complete(out) == res.message

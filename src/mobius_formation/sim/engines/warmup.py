"""Compiling the numba kernels ahead of need.

* :func:`warm_up_all` compiles (or loads from numba's on-disk cache) every compiled engine's
  kernels; ``mobius-formation warmup`` calls it (for images and CI: run it once after
  installing).
* :func:`compile_in_background` starts that compile in a separate, detached process
  (``python -m mobius_formation.sim.engines.warmup``): a cold ``auto`` run that chose a reference
  engine (:func:`.handover.cold_start_plan`) starts it so that the *next* run finds the
  kernels compiled.  The run itself never waits for it.

Two compiles at once are safe: the background process holds an exclusive lock
(:data:`LOCK_NAME` beside the cache, ``fcntl.flock``) and a second one exits at once; numba
itself writes each cache file to a temporary name and renames it into place, so a reader
sees either no file or a whole one.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

__all__ = [
    "COMPILED_ENGINES",
    "LOCK_NAME",
    "warm_up_all",
    "compile_in_background",
    "compile_running",
    "cache_folder",
    "main",
]

#: The engines with compiled kernels, in the order :func:`warm_up_all` compiles them.
COMPILED_ENGINES = ("chart-numba", "radau-numba", "multirate")
#: Lock file of a running compile (in :func:`cache_folder`).
LOCK_NAME = ".mobius-warmup.lock"
#: Log of the last background compile (in :func:`cache_folder`).
LOG_NAME = ".mobius-warmup.log"

_MODULES = {
    "chart-numba": "chart_numba",
    "radau-numba": "radau_numba",
    "multirate": "multirate",
}


def cache_folder() -> Path:
    """Where numba caches this package's kernels (``NUMBA_CACHE_DIR`` or the engines'
    ``__pycache__``), which also holds the lock and the log of a background compile."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    return Path(env) if env else Path(__file__).resolve().parent / "__pycache__"


def warm_up_all(engines=COMPILED_ENGINES) -> dict[str, float]:
    """Compile (or load) the kernels of ``engines``; returns the seconds each took."""
    import importlib

    out = {}
    for name in engines:
        mod = importlib.import_module(f".{_MODULES[name]}", __package__)
        out[name] = float(mod.warm_up())
    return out


@contextlib.contextmanager
def _exclusive(path: Path):
    """Hold an exclusive, non-blocking ``flock`` on ``path``; yields whether it was got."""
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def compile_running() -> bool:
    """Whether a compile of :func:`main` holds the lock now."""
    try:
        with _exclusive(cache_folder() / LOCK_NAME) as got:
            return not got
    except OSError:
        return False


def compile_in_background() -> bool:
    """Start :func:`main` in a detached process, unless one is running or the cache folder
    cannot be written.  Returns whether a process was started (it logs to
    :data:`LOG_NAME` in :func:`cache_folder`)."""
    folder = cache_folder()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not os.access(folder, os.W_OK) or compile_running():
            return False
        log = open(folder / LOG_NAME, "ab")  # noqa: SIM115 -- handed to the child
    except OSError:
        return False
    with log:
        subprocess.Popen(
            [sys.executable, "-m", "mobius_formation.sim.engines.warmup", "--quiet"],
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=log,
            start_new_session=True,  # not killed with the run's terminal, never waited for
            close_fds=True,
        )
    return True


def main(argv: list[str] | None = None) -> int:
    """``python -m mobius_formation.sim.engines.warmup [--quiet]``: compile every kernel under
    the lock; exit 0 also when another process is compiling (it will finish the job)."""
    argv = sys.argv[1:] if argv is None else argv
    quiet = "--quiet" in argv
    with _exclusive(cache_folder() / LOCK_NAME) as got:
        if not got:
            if not quiet:
                print("warmup: another process is compiling the kernels; nothing to do")
            return 0
        t0 = time.perf_counter()
        times = warm_up_all()
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        line = ", ".join(f"{k} {v:.1f} s" for k, v in times.items())
        print(f"{stamp} warmup: kernels ready in {time.perf_counter() - t0:.1f} s ({line})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

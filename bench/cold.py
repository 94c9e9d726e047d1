"""Cold start: ``python -m bench cold`` (issue 26), ratios measured in one run.

An empty numba cache (a fresh ``NUMBA_CACHE_DIR``, what a fresh install has), then, each as a
user would run it (``mobius-formation run paper-sync --out DIR`` in a new process):

1. ``--method radau``: the scipy reference engine, which compiles nothing (the baseline);
2. ``run paper-sync`` on the empty cache: ``auto``'s cold-start plan (the reference engines,
   the kernels compiling in a background process);
3. wait for that background compile to finish; the *next* run (warm);
4. the warm run twice more (the baseline of 3);
5. for comparison, the cold run that compiles first (``MOBIUS_FORMATION_COLD_START=compile``,
   what every cold run did before), on another empty cache.

Targets: 2 within 2x of 1; 3 within 1.2x of 4's mean.  Writes its section of
bench/RESULTS.md.
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SECTION = "## Cold start (`python -m bench cold`)"


def _run(args: list[str], env: dict[str, str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "mobius_formation.cli.core", *args],
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise SystemExit(f"bench cold: {' '.join(args)} exited {out.returncode}:\n{out.stderr}")
    return wall, out.stderr


def main(argv: list[str] | None = None) -> None:
    from bench._common import Report, load_average, utc_date

    rep = Report()
    say = rep.out

    tmp = Path(tempfile.mkdtemp(prefix="bench-cold-"))
    base = {k: v for k, v in os.environ.items() if k not in ("MOBIUS_FORMATION_COLD_START",)}
    cache_a, cache_b = tmp / "cache-a", tmp / "cache-b"
    env = dict(base, NUMBA_CACHE_DIR=str(cache_a))
    say(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}; date: {utc_date()}; load average at start: "
        f"{load_average()}"
    )
    t_ref, _ = _run(["run", "paper-sync", "--method", "radau", "--out", str(tmp / "ref")], env)
    say(f"1. run paper-sync --method radau (no compile)            {t_ref:7.2f} s")
    t_cold, err = _run(["run", "paper-sync", "--out", str(tmp / "cold")], env)
    note = next((ln for ln in err.splitlines() if ln.startswith("note:")), "(no note)")
    say(f"2. run paper-sync, empty cache (auto's cold-start plan)  {t_cold:7.2f} s")
    say(f"   {note[:150]}")
    os.environ["NUMBA_CACHE_DIR"] = str(cache_a)
    from mobius_formation.sim.engines.warmup import compile_running

    t0 = time.perf_counter()
    time.sleep(1.0)
    while compile_running():
        time.sleep(0.5)
    say(f"   background compile finished {time.perf_counter() - t0 + t_cold:.0f} s after run 2")
    t_next, _ = _run(["run", "paper-sync", "--out", str(tmp / "next")], env)
    say(f"3. the next run (kernels compiled in the background)     {t_next:7.2f} s")
    warm = [_run(["run", "paper-sync", "--out", str(tmp / f"warm{i}")], env)[0] for i in (1, 2)]
    t_warm = sum(warm) / len(warm)
    say(f"4. warm runs {', '.join(f'{w:.2f}' for w in warm)} s, mean          {t_warm:7.2f} s")
    env_b = dict(base, NUMBA_CACHE_DIR=str(cache_b), MOBIUS_FORMATION_COLD_START="compile")
    t_compile, _ = _run(["run", "paper-sync", "--out", str(tmp / "compile")], env_b)
    say(f"5. run paper-sync, empty cache, compiling first (before) {t_compile:7.2f} s")
    r1, r2 = t_cold / t_ref, t_next / t_warm
    say(f"cold run / radau run:  {r1:.2f}x (target <= 2: {'met' if r1 <= 2 else 'NOT met'})")
    say(f"next run / warm run:   {r2:.2f}x (target <= 1.2: {'met' if r2 <= 1.2 else 'NOT met'})")
    say(f"compile-first cold run / cold-start plan: {t_compile / t_cold:.1f}x")
    rep.write(SECTION)


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])

"""The engine panel (issue 10 item 5): ``python -m bench panel [--quick] [--cases a,b]
[--engines x,y] [--no-loaded] [--cap-scale F]`` (``--quick``: the five small cases; a run with
``--cases`` writes its own sub-section of bench/RESULTS.md).

Every engine and ``auto`` on every case of :mod:`bench.cases`, first on the machine as it is
("idle") and then with a busy neighbour process that this script starts itself (one Python
process spinning on one core, like another user's job); each run's wall time is capped
(``wall_time_exceeded`` counts as not successful); a successful run under ``SHORT_RUN`` is
repeated and its median kept.  For each case and load it prints each
engine's time relative to the fastest *successful* engine in the same series, and whether
``auto`` is within ``AUTO_TARGET`` of it.  The section is written into bench/RESULTS.md.
Absolute times on a shared machine are noise; the ratios within one series are the figure.
"""

from __future__ import annotations

import contextlib
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench._common import load_average as _load
from bench._common import utc_date

#: ``auto`` must be within this factor of the fastest successful engine (issue 10).
AUTO_TARGET = 1.5

#: Engines of the panel (``auto`` is the rule of ``engines.handover``).
ENGINES = ("auto", "chart-numba", "radau-numba", "multirate", "radau", "chart")

#: The numpy reference engines step from Python, ``O(N)`` numpy work per step: beyond this
#: many agents they only burn the cap.
REFERENCE_MAX_AGENTS = 50

#: A successful run shorter than this [s] is repeated (``SHORT_REPEATS`` runs in all) and its
#: median wall time kept: a 0.05-s run is otherwise one scheduler hiccup from a 1.8x "miss".
SHORT_RUN = 1.0
SHORT_REPEATS = 5

#: Wall-time cap per run [s] by case (default ``DEFAULT_CAP``).
CAPS = {"ring-1000": 90.0, "ring-10000": 150.0}
DEFAULT_CAP = 40.0

SECTION = "## Engine panel (`python -m bench panel`)"


@contextlib.contextmanager
def busy_neighbour():
    """A process that keeps one core busy for the duration of the block."""
    proc = subprocess.Popen(
        [sys.executable, "-c", "while True:\n    pass"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        time.sleep(0.5)
        yield proc.pid
    finally:
        proc.kill()
        proc.wait()


def _warm_up(engines) -> None:
    from bench.cases import CASES
    from mobius_formation import simulate

    p = CASES["paper-sync"]().replace(t_final=1.0, samples=2)
    for e in engines:
        simulate(p, method=e, progress=False)
    # auto's large-N legs: block Newton chart-numba, multirate
    q = CASES["complete-12"]().replace(t_final=1.0, samples=2)
    simulate(q, progress=False)
    simulate(q, method="multirate", progress=False)


def run_series(names, engines, cap_scale: float = 1.0) -> dict:
    """``{case: {engine: (wall s, status, t reached, method label)}}`` for one load."""
    from bench.cases import CASES
    from mobius_formation import simulate

    out: dict[str, dict] = {}
    for name in names:
        p = CASES[name]()
        cap = CAPS.get(name, DEFAULT_CAP) * cap_scale
        row = {}
        for e in engines:
            if e in ("radau", "chart") and p.n > REFERENCE_MAX_AGENTS:
                row[e] = (None, "skipped", 0.0, "")
                continue
            walls = []
            while True:
                t0 = time.perf_counter()
                r = simulate(p, method=e, progress=False, max_wall_time=cap, check=False)
                walls.append(time.perf_counter() - t0)
                if r.status != "success" or walls[0] >= SHORT_RUN or len(walls) == SHORT_REPEATS:
                    break
            w = float(np.median(walls))
            tr = r.stop_time if r.stop_time is not None else float(r.t[-1])
            row[e] = (w, r.status, tr, r.engine.get("method", ""))
            d = r.diagnostics
            print(
                f"    {name:16s} {e:12s} {w:8.2f} s  {r.status:22s} t = {tr:8.1f}  steps "
                f"{d.n_steps}  RHS {d.rhs_evaluations}"
                + (f"  (median of {len(walls)})" if len(walls) > 1 else ""),
                flush=True,
            )
        out[name] = row
    return out


def _table(series: dict, load: str, lines: list[str]) -> list[str]:
    """Rows relative to the fastest successful engine; where none succeeded within the cap,
    relative to the fastest progress (simulated seconds per wall second), marked "(rate)"."""
    verdicts = []
    for name, row in series.items():
        ok = {e: v[0] for e, v in row.items() if v[1] == "success"}
        best = min(ok.values()) if ok else None
        rates = {
            e: v[2] / v[0]
            for e, v in row.items()
            if v[0] and v[1] in ("success", "wall_time_exceeded")
        }
        best_rate = max(rates.values()) if rates else None
        lines.append(f"  {name} ({load}):")
        for e, (w, st, tr, label) in row.items():
            if w is None:
                lines.append(f"    {e:12s}      -      ({st})")
                continue
            if best and st == "success":
                rel = f"{w / best:6.2f}x"
            elif best is None and e in rates and rates[e] > 0:
                rel = f"{best_rate / rates[e]:6.2f}x (rate)"
            else:
                rel = "   -   "
            extra = f" [{label}]" if e == "auto" else ""
            lines.append(f"    {e:12s} {w:8.2f} s {rel}  {st} (t = {tr:.1f} s){extra}")
        a = row.get("auto")
        if a is None or a[0] is None:
            continue
        if best:
            good = a[1] == "success" and a[0] <= AUTO_TARGET * best
            verdicts.append((name, load, good, a[0] / best if a[1] == "success" else None, ""))
        elif rates.get("auto"):
            ratio = best_rate / rates["auto"]
            verdicts.append((name, load, ratio <= AUTO_TARGET, ratio, " (by rate, all capped)"))
    return verdicts


_POLICY_RUN = """
import sys, time
sys.path.insert(0, {root!r})
from bench.cases import CASES
from mobius_formation import simulate
p = CASES["circulant-40"]()
simulate(p.replace(t_final=1.0, samples=2), method="multirate", progress=False)
t0 = time.perf_counter()
r = simulate(p, method="multirate", progress=False, check=False)
print(time.perf_counter() - t0, r.status, r.engine["n_sweeps"], r.engine["threads"])
"""


def wait_policy_check(lines: list[str]) -> None:
    """multirate on circulant-40 with a busy neighbour, in fresh processes: GNU OpenMP's
    spinning wait policy (the old behaviour) against the passive one the package sets, and
    one thread (the 'per core obtained' yardstick)."""
    root = str(Path(__file__).resolve().parent.parent)
    code = _POLICY_RUN.format(root=root)
    rows = []
    with busy_neighbour():
        for label, env in (
            ("OMP_WAIT_POLICY=ACTIVE, 2 threads", {"OMP_WAIT_POLICY": "ACTIVE"}),
            ("OMP_WAIT_POLICY=PASSIVE, 2 threads", {"OMP_WAIT_POLICY": "PASSIVE"}),
            ("1 thread", {"NUMBA_NUM_THREADS": "1"}),
        ):
            e = dict(os.environ, **env)
            cp = subprocess.run(
                [sys.executable, "-c", code], env=e, capture_output=True, text=True, timeout=900
            )
            w, st, sweeps, thr = cp.stdout.split()[-4:]
            rows.append((label, float(w), st, sweeps))
    one = rows[-1][1]
    lines.append("  multirate, circulant-40, with a busy neighbour (fresh process each):")
    for label, w, st, sweeps in rows:
        lines.append(
            f"    {label:36s} {w:7.2f} s ({st}, {sweeps} sweeps), {w / one:5.2f}x one thread"
        )


def main(argv: list[str]) -> None:
    quick = "--quick" in argv
    from bench.cases import CASES

    def opt(flag, default):
        return argv[argv.index(flag) + 1].split(",") if flag in argv else default

    names = opt("--cases", list(CASES)[:5] if quick else list(CASES))
    engines = opt("--engines", list(ENGINES))
    cap_scale = float(opt("--cap-scale", ["1"])[0])
    loads = ["idle"] if "--no-loaded" in argv else ["idle", "loaded"]
    t_start = time.perf_counter()
    load0 = _load()
    _warm_up([e for e in engines if e != "auto"])
    results = {}
    for load in loads:
        print(f"  series: {load}", flush=True)
        if load == "loaded":
            with busy_neighbour():
                results[load] = run_series(names, engines, cap_scale)
        else:
            results[load] = run_series(names, engines, cap_scale)
    title = SECTION if "--cases" not in argv else f"{SECTION}: {', '.join(names)}"
    lines = [
        title,
        "",
        "```",
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}; each run capped ({DEFAULT_CAP:.0f} s, ring-1000 "
        f"{CAPS['ring-1000']:.0f} s, ring-10000 {CAPS['ring-10000']:.0f} s, x{cap_scale:g}); "
        f"successful runs under {SHORT_RUN:g} s: median of {SHORT_REPEATS}; "
        f"times relative to the fastest successful engine of the same case and load; "
        f"'loaded' = one busy neighbour process started by the bench",
        f"date: {utc_date()}; command: python -m bench "
        f"panel {' '.join(argv)}; load average at start {load0}, at the end {_load()} (other "
        f"jobs on the machine)",
    ]
    verdicts = []
    for load in loads:
        verdicts += _table(results[load], load, lines)
    lines.append("")
    for name, load, good, ratio, how in verdicts:
        r = f"{ratio:.2f}x" if ratio is not None else "did not succeed"
        lines.append(
            f"  auto on {name} ({load}): {r} of the fastest{how} -> "
            f"{'met' if good else 'MISSED'} (target {AUTO_TARGET}x)"
        )
    lines.append("")
    if "--no-loaded" not in argv:
        wait_policy_check(lines)
    lines.append(f"\npanel wall time: {time.perf_counter() - t_start:.0f} s")
    lines.append("```")
    text = "\n".join(lines)
    print(text)
    _write_section(text, title)


def _write_section(text: str, title: str = SECTION) -> None:
    """Replace (or append) the section ``title`` of bench/RESULTS.md."""
    path = Path(__file__).with_name("RESULTS.md")
    old = path.read_text() if path.exists() else "# Benchmark results\n"
    if title + "\n" in old:
        head, rest = old.split(title + "\n", 1)
        nxt = rest.find("\n## ")
        tail = rest[nxt:] if nxt >= 0 else ""
        new = head + text + "\n" + tail
    else:
        new = old.rstrip("\n") + "\n\n" + text + "\n"
    path.write_text(new)

"""Random-scenario campaign: seeded feasible scenarios run through the real CLI.

Every seed becomes a scenario file
(:func:`mobius_formation.design.random_scenarios.random_scenario`,
written with ``to_toml``) that is run as a new user would::

    mobius-formation run OUT/scenarios/seed-000042.toml --out OUT/runs/seed-000042

in a subprocess (``--method`` is passed on when given; ``auto`` is the CLI's default).  Per
seed it records the exit code, the status in ``summary.json``, whether the results folder
exists and loads (:func:`mobius_formation.results.load_results`), the wall time, the engine
path (``engine.method`` and any hand-over), and whether the closest approach that
``summary.json`` reports is at least as close as every sample of ``trajectory.csv``
(``min_D_ratio`` and ``min_fence_clearance_m`` not above the samples' minima,
``max_speed_error_ratio`` not below their maximum, each to the rounding of the samples).

Outcomes: the ``summary.json`` status (``success``, ``barrier_resolution_lost``,
``step_failed``, ``wall_time_exceeded``, ``interrupted``); without results, ``crash``
(a traceback), ``crash_after_handover`` (the known ``TypeError: Object of type ChartModes is
not JSON serializable`` of ``write_results`` after ``auto``'s shared step failed and
``multirate`` continued), ``refused`` (exit 1), ``invalid`` (exit 2) or ``no_results``.  A run
past ``--timeout`` is sent SIGINT (the CLI then keeps its partial result, status
``interrupted``) and marked ``timeout``.

The per-seed records go to ``OUT/campaign.json`` and ``OUT/campaign.csv``, rewritten atomically
after every seed (an interrupt keeps every seed finished); ``--resume`` skips the seeds
already there.  At the end (or on Ctrl-C) it prints counts by outcome, exit code and engine
path, and the seeds that did not succeed.  Results folders of successful runs are deleted
after their checks unless ``--keep all`` (they take a few MB each).

Examples::

    .venv/bin/python scripts/campaign.py --seeds 0:1000 --jobs 1 --out /tmp/campaign
    .venv/bin/python scripts/campaign.py --seeds 0:50 --method multirate --out /tmp/c-mr
    .venv/bin/python scripts/campaign.py --report /tmp/campaign/campaign.json
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

import numpy as np

import mobius_formation
from mobius_formation.design.random_scenarios import random_scenario, scenario_features, to_toml

#: Exit code of ``mobius-formation run`` for each status (cli.py).
EXIT_CODE = {"success": 0, "barrier_resolution_lost": 3, "interrupted": 130}
STATUSES = ("success", "barrier_resolution_lost", "step_failed", "wall_time_exceeded")
HANDOVER_CRASH = "is not JSON serializable"

#: Columns of campaign.csv, in order (a record may hold more: they go to the JSON only).
CSV_FIELDS = (
    "seed",
    "method",
    "outcome",
    "status",
    "exit_code",
    "expected_exit_code",
    "exit_code_ok",
    "timeout",
    "results_exist",
    "loads",
    "engine_path",
    "engine_method",
    "handoff_reason",
    "handoff_t",
    "wall_s",
    "engine_wall_s",
    "n",
    "kind",
    "pattern",
    "root",
    "direction",
    "plane",
    "frame",
    "agents",
    "t_final",
    "t_reached",
    "stop_time",
    "stop_agent",
    "n_steps",
    "min_log10_D_ratio",
    "min_D_ratio",
    "sample_min_D_ratio",
    "min_fence_clearance_m",
    "sample_min_fence_clearance_m",
    "max_speed_error_ratio",
    "sample_max_speed_error_ratio",
    "violation_D",
    "violation_fence",
    "violation_speed",
    "error",
    "message",
)


def cli_executable() -> list[str]:
    """``mobius-formation`` next to this interpreter (the venv's), else on ``PATH``."""
    here = Path(sys.executable).with_name("mobius-formation")
    if here.exists():
        return [str(here)]
    found = shutil.which("mobius-formation")
    if found:
        return [found]
    return [sys.executable, "-m", "mobius_formation.cli.core"]


def parse_seeds(text: str) -> list[int]:
    """``"0:1000"`` (half-open), ``"5"`` or ``"1,4,9"`` (and combinations: ``"0:10,42"``)."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if ":" in part:
            a, b = part.split(":", 1)
            seeds += range(int(a), int(b))
        else:
            seeds.append(int(part))
    return seeds


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


# ---------------------------------------------------------------------------- checks
def sample_extremes(folder: Path, summary: dict, res=None) -> dict:
    """Closest approach over the samples of ``trajectory.csv`` and whether ``summary.json``'s
    closest approach (over every accepted step) is at least as close, to the rounding of the
    samples (``D`` from ``rho`` and ``gamma`` carries about ``eps |sigma| / delta_T``).

    ``res`` (the loaded result) gives the geometry for the fence clearance; without it the
    circle in ``summary.json`` is used.
    """
    data = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
    with open(folder / "trajectory.csv", encoding="utf-8") as fh:
        header = fh.readline().strip().split(",")
    col = {name: data[:, i] for i, name in enumerate(header)}
    sigma, delta_T = float(summary["sigma"]), float(summary["delta_T"])
    gains = summary["gains"]
    E = np.abs(col["rho_x"] + 1j * col["rho_y"] + 1j * sigma * np.exp(1j * col["gamma"]))
    D = (delta_T - E) * (delta_T + E) / delta_T**2
    spr = np.abs(col["s"] - gains["s_d"]) / gains["delta_S"]
    p = col["x"] + 1j * col["y"]
    if res is not None:
        geom = res.problem.geometry
        clr = geom.fence_clearance(p)
        scale = abs(geom.orbit_center) + geom.orbit_radius + abs(geom.fence_center)
        scale += geom.fence_radius
    else:
        g = summary["geometry"]
        d = np.abs(p - complex(*g["fence_center"]))
        clr = g["fence_radius"] - d if g["nesting"] == "geofence" else d - g["fence_radius"]
        scale = abs(complex(*g["orbit_center"])) + g["orbit_radius"]
        scale += abs(complex(*g["fence_center"])) + g["fence_radius"]
    tol_D = 1e-12 * (1.0 + abs(sigma) / delta_T)
    tol_m = 1e-12 * scale
    tol_s = 1e-12
    out = {
        "sample_min_D_ratio": float(D.min()),
        "sample_min_fence_clearance_m": float(clr.min()),
        "sample_max_speed_error_ratio": float(spr.max()),
    }
    sD, sc, ss = (
        summary.get("min_D_ratio"),
        summary.get("min_fence_clearance_m"),
        summary.get("max_speed_error_ratio"),
    )
    out["violation_D"] = bool(sD is not None and out["sample_min_D_ratio"] < sD - tol_D)
    out["violation_fence"] = bool(
        sc is not None and out["sample_min_fence_clearance_m"] < sc - tol_m
    )
    out["violation_speed"] = bool(
        ss is not None and out["sample_max_speed_error_ratio"] > ss + tol_s
    )
    # how far the samples go beyond the summary (relative to it; > 0 only for a violation)
    if out["violation_D"]:
        i = int(np.argmin(D))
        out["violation_D_at"] = {"t": float(col["t"][i]), "agent": int(col["agent"][i])}
        out["violation_D_excess"] = (sD - out["sample_min_D_ratio"]) / max(sD, 1e-300)
    if out["violation_fence"]:
        i = int(np.argmin(clr))
        out["violation_fence_at"] = {"t": float(col["t"][i]), "agent": int(col["agent"][i])}
        out["violation_fence_excess_m"] = sc - out["sample_min_fence_clearance_m"]
    if out["violation_speed"]:
        out["violation_speed_excess"] = out["sample_max_speed_error_ratio"] - ss
    return out


def classify(rc: int | None, summary: dict | None, stderr: str, timed_out: bool) -> str:
    """The outcome of one run (see the module docstring)."""
    if summary is not None and summary.get("status"):
        return str(summary["status"])
    if "Traceback" in stderr:
        if HANDOVER_CRASH in stderr and "ChartModes" in stderr:
            return "crash_after_handover"
        return "crash"
    if timed_out:
        return "timeout"
    if rc == 1:
        return "refused"
    if rc == 2:
        return "invalid"
    return "no_results"


def exception_line(stderr: str) -> str:
    """The exception of a traceback in ``stderr`` (its last ``SomeError: ...`` line)."""
    lines = [ln.rstrip() for ln in stderr.splitlines() if ln.strip()]
    for ln in reversed(lines):
        head = ln.split(":", 1)[0]
        if not ln[0].isspace() and head.isidentifier() and head.endswith(("Error", "Exception")):
            return ln[:500]
    return lines[-1][:500] if lines else ""


def engine_path(summary: dict | None) -> str:
    """``engine.method``, with the hand-over's reason when a second engine continued."""
    if not summary:
        return ""
    eng = summary.get("engine") or {}
    label = str(eng.get("method", "?"))
    choice = str(eng.get("choice", ""))
    if eng.get("requested_method") == "auto" and not label.startswith("auto"):
        label = f"auto: {label}"
    elif choice.startswith("auto") and not label.startswith("auto"):
        label = f"auto: {label}"
    h = summary.get("handoff")
    if h:
        label += f" [{h.get('engine', '?')} {h.get('reason', '?')} -> {h.get('continued_with')}]"
    return label


# ---------------------------------------------------------------------------- one seed
def run_seed(
    seed: int,
    out: Path,
    *,
    method: str | None = None,
    max_wall: float | None = None,
    timeout: float = 180.0,
    keep: str = "failed",
    ranges: dict | None = None,
    scenario: dict | None = None,
    register=None,
    cli: list[str] | None = None,
) -> dict:
    """Generate, write and run one seed through the CLI; return its record.

    Parameters
    ----------
    seed : int
    out : Path
        Campaign folder: ``scenarios/``, ``runs/`` and ``logs/`` are made inside it.
    method : str or None
        ``--method`` for the CLI (``None``: not passed, the CLI's ``auto``).
    max_wall : float or None
        ``--max-wall`` for the CLI (``None``: not passed).
    timeout : float
        Wall seconds after which the run is sent SIGINT (then killed 60 s later).
    keep : {"all", "failed", "none"}
        Which results folders to keep after the checks.
    ranges : dict or None
        Overrides of the generator's ranges (``random_scenario(seed, **ranges)``).
    scenario : dict or None
        Run this mapping instead of generating one from ``seed``.
    cli : list of str or None
        The command that is ``mobius-formation`` (default :func:`cli_executable`).
    register : callable or None
        Called as ``register(popen, True)`` when the run starts and ``register(popen, False)``
        when it has ended, so that a caller can stop the runs in progress.
    """
    from mobius_formation.results import load_results

    tag = f"seed-{seed:06d}"
    for sub in ("scenarios", "runs", "logs"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    rec: dict = {"seed": seed, "method": method or "auto"}
    try:
        data = scenario if scenario is not None else random_scenario(seed, **(ranges or {}))
    except Exception as exc:  # the generator itself: recorded, not fatal to the campaign
        rec.update(outcome="generator_error", error=f"{type(exc).__name__}: {exc}")
        return rec
    rec.update(scenario_features(data))
    rec["t_final"] = data["simulation"]["t_final"]
    path = out / "scenarios" / f"{tag}.toml"
    _atomic_write(path, to_toml(data))
    folder = out / "runs" / tag
    if folder.exists():
        shutil.rmtree(folder)
    cmd = [*(cli or cli_executable()), "run", str(path), "--out", str(folder), "--no-progress"]
    if method:
        cmd += ["--method", method]
    if max_wall is not None:
        cmd += ["--max-wall", f"{max_wall:g}"]
    rec["command"] = " ".join(cmd)
    log_out, log_err = out / "logs" / f"{tag}.out", out / "logs" / f"{tag}.err"
    t0 = time.perf_counter()
    timed_out = False
    with open(log_out, "w") as fo, open(log_err, "w") as fe:
        # the compiled engines' paths are what the campaign tests: a cold numba cache must
        # compile, not fall back to the reference engines (issue 26's cold-start plan)
        env = dict(os.environ, MOBIUS_FORMATION_COLD_START="compile")
        proc = subprocess.Popen(cmd, stdout=fo, stderr=fe, start_new_session=True, env=env)
        if register is not None:
            register(proc, True)
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            timed_out = True
            proc.send_signal(signal.SIGINT)  # the CLI keeps its partial result
            try:
                rc = proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                rc = proc.wait()
        finally:
            if register is not None:
                register(proc, False)
    rec["wall_s"] = round(time.perf_counter() - t0, 3)
    rec["exit_code"] = rc
    rec["timeout"] = timed_out
    stderr = log_err.read_text(errors="replace")
    summary = None
    rec["results_exist"] = folder.is_dir()
    if (folder / "summary.json").is_file():
        try:
            summary = json.loads((folder / "summary.json").read_text())
        except (OSError, ValueError) as exc:
            rec["error"] = f"summary.json: {exc}"
    rec["outcome"] = outcome = classify(rc, summary, stderr, timed_out)
    if outcome.startswith("crash"):
        rec["error"] = exception_line(stderr)
    if summary is not None:
        status = summary.get("status")
        eng = summary.get("engine") or {}
        h = summary.get("handoff") or {}
        rec.update(
            status=status,
            expected_exit_code=EXIT_CODE.get(status, 4),
            engine_method=eng.get("method"),
            engine_path=engine_path(summary),
            handoff_reason=h.get("reason"),
            handoff_t=h.get("t"),
            t_reached=summary.get("t_reached"),
            stop_time=summary.get("stop_time"),
            stop_agent=summary.get("stop_agent"),
            n_steps=summary.get("n_steps"),
            engine_wall_s=summary.get("wall_time_s"),
            min_log10_D_ratio=summary.get("min_log10_D_ratio"),
            min_D_ratio=summary.get("min_D_ratio"),
            min_fence_clearance_m=summary.get("min_fence_clearance_m"),
            max_speed_error_ratio=summary.get("max_speed_error_ratio"),
            message=str(summary.get("message", ""))[:400],
            n_newton_failures=eng.get("n_newton_failures"),
            n_rejected_error=eng.get("n_rejected_error"),
        )
        rec["exit_code_ok"] = rc == rec["expected_exit_code"]
    else:
        rec["exit_code_ok"] = None
    res = None
    if rec["results_exist"]:
        try:
            res = load_results(folder)
            rec["loads"] = True
        except Exception as exc:
            rec["loads"] = False
            rec["error"] = f"load_results: {type(exc).__name__}: {exc}"[:500]
    else:
        rec["loads"] = False
    if summary is not None and (folder / "trajectory.csv").is_file():
        try:
            rec.update(sample_extremes(folder, summary, res))
        except Exception as exc:
            rec["error"] = f"sample check: {type(exc).__name__}: {exc}"[:500]
    if keep == "none" or (keep == "failed" and outcome == "success" and rec.get("loads")):
        shutil.rmtree(folder, ignore_errors=True)
        with contextlib.suppress(OSError):
            log_out.unlink()
        with contextlib.suppress(OSError):
            log_err.unlink()
        rec["results_kept"] = False
    else:
        rec["results_kept"] = rec["results_exist"]
    return rec


# ---------------------------------------------------------------------------- campaign
def _git(*args: str) -> str:
    try:
        return subprocess.run(
            ["git", *args],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parents[1],
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def save(out: Path, meta: dict, records: list[dict]) -> None:
    """Write ``campaign.json`` and ``campaign.csv`` atomically (sorted by seed)."""
    records = sorted(records, key=lambda r: r["seed"])
    _atomic_write(out / "campaign.json", json.dumps({"meta": meta, "records": records}, indent=1))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in records:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_FIELDS})
    _atomic_write(out / "campaign.csv", buf.getvalue())


def report(records: list[dict], file=None) -> str:
    """Counts by outcome, exit code and engine path, the checks, and the seeds that did not
    succeed (also returned as text)."""
    lines: list[str] = []
    put = lines.append
    n = len(records)
    put(f"{n} seeds")

    def table(title: str, counter: Counter) -> None:
        put(f"\n{title}:")
        for key, c in sorted(counter.items(), key=lambda kv: (-kv[1], str(kv[0]))):
            put(f"  {c:6d}  {key}")

    table("by outcome", Counter(r.get("outcome") for r in records))
    table("by exit code", Counter(r.get("exit_code") for r in records))
    table("by engine path", Counter(r.get("engine_path") or "(no summary)" for r in records))
    table(
        "by outcome x requested method",
        Counter(f"{r.get('outcome')}  ({r.get('method')})" for r in records),
    )
    put("\nchecks:")
    with_summary = [r for r in records if r.get("status")]
    bad_rc = [r["seed"] for r in with_summary if r.get("exit_code") != r.get("expected_exit_code")]
    put(f"  exit code != status's ({len(with_summary)} with summary.json): {len(bad_rc)} {bad_rc}")
    no_load = [r["seed"] for r in records if r.get("results_exist") and not r.get("loads")]
    put(f"  results folder exists but load_results fails: {len(no_load)} {no_load}")
    missing = [r["seed"] for r in records if not r.get("results_exist")]
    put(f"  no results folder: {len(missing)} {missing[:50]}")
    slow = [r["seed"] for r in records if r.get("timeout")]
    put(f"  stopped by --timeout (SIGINT; status interrupted): {len(slow)} {slow}")
    for key, what in (
        ("violation_D", "summary min_D_ratio above a sample's"),
        ("violation_fence", "summary min_fence_clearance_m above a sample's"),
        ("violation_speed", "summary max_speed_error_ratio below a sample's"),
    ):
        bad = [r["seed"] for r in records if r.get(key)]
        put(f"  {what}: {len(bad)} {bad[:50]}")
    walls = [r["wall_s"] for r in records if r.get("wall_s") is not None]
    if walls:
        put(
            f"\nwall time per seed: total {sum(walls):.0f} s, mean {np.mean(walls):.2f} s, "
            f"median {np.median(walls):.2f} s, max {max(walls):.1f} s"
        )
    bad = [r for r in records if r.get("outcome") != "success"]
    if bad:
        put("\nseeds that did not succeed:")
        for r in sorted(bad, key=lambda r: r["seed"]):
            detail = r.get("error") or r.get("message") or ""
            put(
                f"  {r['seed']:6d} {r.get('outcome')} rc={r.get('exit_code')} "
                f"{r.get('engine_path') or ''} t={r.get('t_reached')}/{r.get('t_final')} "
                f"n={r.get('n')} {r.get('kind')} {r.get('pattern')} {r.get('root')} "
                f"{r.get('direction')} {r.get('plane')} {r.get('frame')}: {detail[:160]}"
            )
    text = "\n".join(lines)
    print(text, file=file or sys.stdout, flush=True)
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0:100", help="e.g. 0:1000 (half-open), 5, 1,4,9")
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time (default 1)")
    ap.add_argument("--out", type=Path, default=Path("campaign-out"), help="campaign folder")
    ap.add_argument("--method", default=None, help="--method for every run (default: auto)")
    ap.add_argument("--max-wall", type=float, default=None, help="--max-wall for every run")
    ap.add_argument("--timeout", type=float, default=180.0, help="SIGINT a run after this [s]")
    ap.add_argument(
        "--keep", choices=("all", "failed", "none"), default="failed", help="results to keep"
    )
    ap.add_argument("--resume", action="store_true", help="skip seeds already in campaign.json")
    ap.add_argument(
        "--range",
        action="append",
        default=[],
        metavar="NAME=LO:HI",
        help="override a generator range, e.g. t_final_s=5:30 (repeatable)",
    )
    ap.add_argument(
        "--cli",
        default=None,
        help="the mobius-formation command (default: the venv's console script), e.g. "
        "'python -m mobius_formation.cli.core' for a source tree on PYTHONPATH",
    )
    ap.add_argument("--report", type=Path, default=None, help="only print a campaign.json's counts")
    args = ap.parse_args(argv)

    if args.report is not None:
        report(json.loads(args.report.read_text())["records"])
        return 0
    ranges = {}
    for item in args.range:
        name, _, span = item.partition("=")
        lo, _, hi = span.partition(":")
        ranges[name.strip()] = (float(lo), float(hi))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    seeds = parse_seeds(args.seeds)
    records: dict[int, dict] = {}
    if args.resume and (out / "campaign.json").is_file():
        for r in json.loads((out / "campaign.json").read_text())["records"]:
            if r.get("method") == (args.method or "auto"):
                records[r["seed"]] = r
    todo = [s for s in seeds if s not in records]
    meta = {
        "command": " ".join([sys.executable, *sys.argv]),
        "seeds": args.seeds,
        "method": args.method or "auto",
        "ranges": ranges,
        "max_wall": args.max_wall,
        "timeout": args.timeout,
        "package": str(Path(mobius_formation.__file__).parent),
        "pythonpath": os.environ.get("PYTHONPATH", ""),
        "git_head": _git("rev-parse", "HEAD"),
        "git_dirty_files": _git("status", "--porcelain", "--untracked-files=no").splitlines(),
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }
    print(f"campaign: {len(todo)} seeds to run ({len(records)} done) into {out}", flush=True)
    running: set = set()
    lock = threading.Lock()

    def register(proc, alive):
        with lock:
            (running.add if alive else running.discard)(proc)

    def on_term(signum, frame):  # SIGTERM: stop like Ctrl-C (the runs are in own sessions)
        raise KeyboardInterrupt

    in_main = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, on_term) if in_main else None

    def one(seed):
        rec = run_seed(
            seed,
            out,
            method=args.method,
            max_wall=args.max_wall,
            timeout=args.timeout,
            keep=args.keep,
            ranges=ranges,
            register=register,
            cli=shlex.split(args.cli) if args.cli else None,
        )
        return rec

    t0 = time.perf_counter()
    done = 0
    interrupted = False
    pool = ThreadPoolExecutor(max_workers=max(1, args.jobs))
    pending = iter(todo)
    futures: dict = {}
    try:
        for _ in range(max(1, args.jobs)):
            s = next(pending, None)
            if s is not None:
                futures[pool.submit(one, s)] = s
        while futures:
            finished, _ = wait(futures, return_when=FIRST_COMPLETED)
            for f in finished:
                futures.pop(f)
                rec = f.result()
                records[rec["seed"]] = rec
                done += 1
                meta["updated"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
                save(out, meta, list(records.values()))
                print(
                    f"[{done}/{len(todo)} {time.perf_counter() - t0:7.0f} s] seed {rec['seed']}: "
                    f"{rec.get('outcome')} rc={rec.get('exit_code')} "
                    f"{rec.get('engine_path') or ''} {rec.get('wall_s', 0):.1f} s",
                    flush=True,
                )
                s = next(pending, None)
                if s is not None:
                    futures[pool.submit(one, s)] = s
    except KeyboardInterrupt:
        interrupted = True
        print("\ninterrupted: stopping the runs in progress (their seeds are not recorded)")
        with lock:
            for proc in list(running):
                if proc.poll() is None:
                    proc.kill()
        pool.shutdown(wait=True, cancel_futures=True)
    else:
        pool.shutdown(wait=True)
    finally:
        if in_main:
            signal.signal(signal.SIGTERM, old_term)
    meta["finished" if not interrupted else "interrupted"] = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    save(out, meta, list(records.values()))
    report([records[s] for s in seeds if s in records])
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())

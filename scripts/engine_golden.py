"""Golden outputs of every engine on the built-in scenarios, to prove a refactor changed nothing.

``--save`` runs every engine x built-in scenario x plane (horizons below; long enough on
paper-balancing for the barrier chart to be entered) and writes one compact ``.npz`` per case
to ``tests/data/golden/``: sampled states, the last accepted state, status, closest approach,
``V``, and the integer counters (steps, nfev, njev, nlu, rejections, Newton failures, chart
switches).  ``--compare`` reruns and prints, per case, the counter differences and the largest
state difference; it exits non-zero when a counter differs or a state differs by more than
``--tol`` (default 1e-12).  ``--engines``/``--scenarios`` select a subset; ``--time`` prints
wall times (best of ``--repeat``); ``--dir`` reads or writes another folder (e.g. goldens
saved from another branch in the same environment).

The closest-approach figures (``min_D_ratio``, ``max_speed_error_ratio``,
``min_fence_clearance_m``: :data:`CLOSEST`) are compared like the other floats, unless
``--closer-ok``: then a figure that moved in the *safe-reporting* direction only (margin or
clearance lower, speed ratio higher: a change that finds more of the closest approach, e.g.
between the steps) is listed apart as ``closer`` and does not fail the case; one that moved the
other way still does, and the states and counters are checked exactly as without the option.
Goldens saved before ``min_fence_clearance_m`` was recorded compare without it.

The outputs depend on the numpy, scipy and numba builds, not only on this code: in a new
environment even the scipy ``radau`` reference differs in its last digits (and its counters
by a few).  Each file records the versions it was saved with, and ``--compare`` says when
they differ from the running ones; to prove that a change changed nothing, save the goldens
from the code before it *in the same environment* and compare against those.

Run with the worktree's venv: ``.venv/bin/python scripts/engine_golden.py --compare``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from mobius_formation import load_scenario
from mobius_formation.model.planes import to_transformed
from mobius_formation.sim.engines import ENGINES

GOLDEN = Path(__file__).resolve().parents[1] / "tests" / "data" / "golden"
SCENARIOS = ("paper-sync", "paper-balancing", "gentle-balancing", "paper-experiment")
PLANES = ("original", "transformed")
#: horizon [s] per (engine kind, scenario); the scipy-stepped references are slow
HORIZON_COMPILED = {
    "paper-sync": 300.0,
    "paper-balancing": 100.0,
    "gentle-balancing": 200.0,
    "paper-experiment": 100.0,
}
HORIZON_REFERENCE = {
    "paper-sync": 60.0,
    "paper-balancing": 70.0,
    "gentle-balancing": 40.0,
    "paper-experiment": 40.0,
}
REFERENCE_ENGINES = ("radau", "chart")
N_SAMPLES = 21
RTOL, ATOL, FLOOR = 1e-9, 1e-12, 1e-12
COUNTERS = (
    "n_steps",
    "nfev",
    "njev",
    "nlu",
    "n_rejected_barrier",
    "n_rejected_error",
    "n_newton_failures",
    "n_chart_switches",
    "n_out",
)
FLOATS = (
    "t_last",
    "min_D_ratio",
    "V_initial",
    "V_final",
    "max_speed_error_ratio",
    "min_fence_clearance_m",
)
#: The closest-approach figures and the sign of their safe-reporting direction (-1: lower is
#: closer, +1: higher is closer); see the module docstring's ``--closer-ok``.
CLOSEST = {"min_D_ratio": -1, "max_speed_error_ratio": +1, "min_fence_clearance_m": -1}


def _versions() -> str:
    import numba
    import scipy

    return f"numpy {np.__version__}, scipy {scipy.__version__}, numba {numba.__version__}"


def _engines() -> list[str]:
    return sorted(ENGINES)


def _y0(p, plane):
    r0, v0, th0 = p.initial_normalised()
    if plane == "transformed":
        rho, s, g = to_transformed(p.geometry, r0, v0, th0)
        return np.column_stack([rho.real, rho.imag, s, g]).ravel()
    return np.column_stack([r0.real, r0.imag, v0, th0]).ravel()


def run_case(engine: str, scenario: str, plane: str) -> tuple[dict, float]:
    """Run one case; returns ``(record, wall seconds)``."""
    horizon = (HORIZON_REFERENCE if engine in REFERENCE_ENGINES else HORIZON_COMPILED)[scenario]
    p = load_scenario(scenario)
    ts = np.linspace(0.0, horizon, N_SAMPLES)
    y0 = _y0(p, plane)
    w0 = time.perf_counter()
    run = ENGINES[engine](p.law, plane, y0, ts, rtol=RTOL, atol=ATOL, resolution_floor=FLOOR)
    wall = time.perf_counter() - w0
    info = run.info or {}
    rec = {
        "status": np.array(run.status),
        "ys": np.asarray(run.ys, float),
        "n_steps": run.n_steps,
        "nfev": run.nfev,
        "njev": run.njev,
        "nlu": run.nlu,
        "n_rejected_barrier": run.n_rejected_barrier,
        "n_rejected_error": int(info.get("n_rejected_error", -1)),
        "n_newton_failures": int(info.get("n_newton_failures", -1)),
        "n_chart_switches": int(info.get("n_chart_switches", -1)),
        "n_out": run.n_out,
        "t_last": np.nan if run.t_last is None else float(run.t_last),
        "min_D_ratio": run.min_D_ratio,
        "V_initial": run.V_initial,
        "V_final": run.V_final,
        "max_speed_error_ratio": run.max_speed_error_ratio,
        "min_fence_clearance_m": run.min_fence_clearance_m,
        "versions": np.array(_versions()),
    }
    if run.y_last is not None:
        rec["y_last"] = np.asarray(run.y_last, float)
    if run.resume is not None:
        rec["final_mixed_state"] = np.asarray(run.resume.mixed_state, float)
    return rec, wall


def _path(folder: Path, engine, scenario, plane) -> Path:
    return folder / f"{engine}__{scenario}__{plane}.npz"


def _state_diff(a, b) -> float:
    if a.shape != b.shape:
        return np.inf
    if a.size == 0:
        return 0.0
    scale = np.maximum(1.0, np.abs(a))
    return float(np.max(np.abs(a - b) / scale))


def compare(rec: dict, gold, closer_ok: bool = False) -> tuple[list[str], float, list[str]]:
    """Counter differences (text, with the largest difference per float field when it exceeds
    1e-12), the largest relative difference of the sampled and final states, and (with
    ``closer_ok``) the closest-approach figures that moved in the safe-reporting direction
    only (:data:`CLOSEST`; text, kept out of the first two)."""
    diffs = []
    closer = []
    if str(rec["status"]) != str(gold["status"]):
        diffs.append(f"status {gold['status']} -> {rec['status']}")
    for c in COUNTERS:
        if int(rec[c]) != int(gold[c]):
            diffs.append(f"{c} {int(gold[c])} -> {int(rec[c])}")
    dmax = 0.0
    for key in ("ys", "y_last", "final_mixed_state"):
        if key in gold.files and key in rec:
            d = _state_diff(gold[key], rec[key])
            dmax = max(dmax, d)
            if key != "ys" and d > 1e-12:
                diffs.append(f"{key} {d:.1e}")
    for key in FLOATS:
        if key not in gold.files:  # saved before the figure was recorded
            continue
        a, b = float(gold[key]), float(rec[key])
        if np.isfinite(a) or np.isfinite(b):
            d = abs(a - b) / max(1.0, abs(a))
            if key in ("min_D_ratio", "min_fence_clearance_m"):
                d = abs(a - b) / max(abs(a), 1e-300)
            if closer_ok and key in CLOSEST and d > 1e-12 and CLOSEST[key] * (b - a) > 0:
                closer.append(f"{key} {a:.9g} -> {b:.9g} ({d:.1e})")
                continue
            dmax = max(dmax, d)
            if d > 1e-12:
                diffs.append(f"{key} {d:.1e}")
    return diffs, dmax, closer


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", action="store_true")
    g.add_argument("--compare", action="store_true")
    ap.add_argument("--engines", nargs="*", default=None)
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    ap.add_argument("--planes", nargs="*", default=list(PLANES))
    ap.add_argument("--tol", type=float, default=1e-12)
    ap.add_argument("--time", action="store_true", help="print wall times")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--dir", type=Path, default=GOLDEN, help="folder of the golden files")
    ap.add_argument(
        "--closer-ok",
        action="store_true",
        help="closest-approach figures that moved in the safe direction only are reported "
        "as 'closer', not failures (states and counters still checked exactly)",
    )
    args = ap.parse_args(argv)
    engines = args.engines or _engines()
    folder = args.dir
    if args.save:
        folder.mkdir(parents=True, exist_ok=True)
    elif not folder.is_dir():
        ap.error(f"--dir: no such folder {str(folder)!r}")
    running = _versions()
    print(f"{'saving to' if args.save else 'comparing with'} {folder}; running {running}")
    seen_versions: set[str] = set()
    bad = 0
    n_closer = 0
    for engine in engines:
        # compile (or load the cache) outside the timing
        run_case(engine, "paper-sync", "original") if args.time else None
        for scenario in args.scenarios:
            for plane in args.planes:
                walls = []
                for _ in range(max(1, args.repeat)):
                    rec, wall = run_case(engine, scenario, plane)
                    walls.append(wall)
                tag = f"{engine:12s} {scenario:17s} {plane:11s}"
                ttxt = f" {min(walls):8.3f} s" if args.time else ""
                if args.save:
                    np.savez_compressed(_path(folder, engine, scenario, plane), **rec)
                    print(f"saved {tag} {str(rec['status']):24s} steps {rec['n_steps']}{ttxt}")
                    continue
                path = _path(folder, engine, scenario, plane)
                if not path.exists():
                    print(f"MISSING {tag}")
                    bad += 1
                    continue
                with np.load(path) as gold:
                    saved = str(gold["versions"]) if "versions" in gold.files else "not recorded"
                    if saved != running and saved not in seen_versions:
                        seen_versions.add(saved)
                        print(f"note: {path.name} was saved with {saved} (running {running})")
                    diffs, dmax, closer = compare(rec, gold, args.closer_ok)
                    ys_d = _state_diff(gold["ys"], rec["ys"])
                ok = not diffs and dmax <= args.tol
                bad += not ok
                n_closer += bool(closer) and ok
                flag = "DIFF" if not ok else ("ok* " if closer else "ok  ")
                print(f"{flag} {tag} samples {ys_d:.1e} max {dmax:.1e}{ttxt} {'; '.join(diffs)}")
                if closer:
                    print(f"     closer: {'; '.join(closer)}")
    if args.compare and args.closer_ok:
        print(f"{n_closer} case(s) ok with the closest approach moved closer only (ok*)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

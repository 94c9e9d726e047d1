"""``python -m bench tune``: the gain tuner on random lab arenas it has not seen, and its
time for a fixed number of trials locally against a 2-worker Dask ``LocalCluster``.

1. For each of ``--arenas`` random arenas (:func:`mobius_formation.design.tune.random_lab_arena`:
   convex polygons of 5-8 sides, 3-8 Khepera IV on a ring with offset synchronization at even
   spacing, the orbit off the centre of ``C'``, a 4-minute horizon), :func:`tune` with its
   defaults except the options printed (trials, start sets, separation): the first feasible
   trial, the winner's worst time to converge over every start set (sampled loop, 10
   substeps), and :func:`~mobius_formation.robot.preflight.preflight` itself on the winner's
   tightest start set(s) (GO / NO-GO, closest two centres).
2. The same search (``--compare-trials`` trials on the first arena, the random sampler so that
   both runs evaluate the same gains) once in this process and once on ``LocalCluster`` of 2
   single-threaded workers, in the same run: wall times and their ratio.

The section is written into bench/RESULTS.md (numbers live there only).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
from pathlib import Path

from bench._common import Report, commit, utc_date
from bench._common import load_average as _load

SECTION = "## Gain tuner on random arenas (`python -m bench tune`)"
SECTION_FILTER = (
    "## Gain tuner on random arenas, the loop with the safety filter "
    "(`python -m bench tune --safety-filter`)"
)


def _problem(seed: int):
    from mobius_formation.config.scenario import scenario_from_dict, to_problem
    from mobius_formation.design.tune import random_lab_arena

    data = random_lab_arena(seed)
    return data, to_problem(scenario_from_dict(data), source=data)


def main(argv: list[str]) -> None:
    from mobius_formation.cli.tune import preflight_verdicts
    from mobius_formation.config.arena import arena_of
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.design.tune import StartSets, TuneError, physical_from_gains, tune

    ap = argparse.ArgumentParser(prog="python -m bench tune")
    ap.add_argument("--arenas", type=int, default=5)
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--search-starts", type=int, default=16)
    ap.add_argument("--starts", type=int, default=100)
    ap.add_argument("--separation", type=float, default=None)
    ap.add_argument("--preflight", type=int, default=1, help="tightest start sets re-run")
    ap.add_argument("--compare-trials", type=int, default=40)
    ap.add_argument("--compare-starts", type=int, default=16)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument(
        "--safety-filter",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="tune for the loop with the QP filter (default: as `tune` decides, "
        "design.tune.filter_by_default: on when robots keep a separation)",
    )
    ap.add_argument("--tag", default="", help="write the section under its title + ', TAG'")
    ap.add_argument("--no-compare", action="store_true", help="skip the local vs Dask part")
    a = ap.parse_args(argv)
    from mobius_formation.design.tune import filter_by_default
    from mobius_formation.sim.safety_filter import SafetyFilter

    def filt_kw(p) -> dict:
        on = a.safety_filter
        if on is None:  # the tuner command's default
            on = filter_by_default(p, KHEPERA4, a.separation)
        return {"safety_filter": SafetyFilter()} if on else {}

    rep = Report()
    out, lines = rep.out, rep.lines
    t_bench = time.perf_counter()
    out(
        f"date {utc_date()}; commit {commit()}; "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; load at start "
        f"{_load()}"
    )
    out(f"command: python -m bench tune {' '.join(argv)}")
    out(
        f"tuner: trials {a.trials}, search start sets {a.search_starts} of {a.starts}, "
        f"separation {'default (2 * radius)' if a.separation is None else a.separation} m, "
        "margin 0.05 m, 50 Hz, horizon 240 s, Khepera IV; the QP safety filter in the loop: "
        + {True: "yes", False: "no", None: "as `tune` decides (filter_by_default)"}[a.safety_filter]
    )
    ok_all = True
    for seed in range(a.first_seed, a.first_seed + a.arenas):
        data, p = _problem(seed)
        arena = arena_of(p)
        out(f"\narena {seed}: {data['description']}")
        out(
            f"  sigma {p.geometry.sigma:.4g}, delta_T {p.geometry.delta_T:.4g}, N {p.n}, "
            f"safety filter {'on' if filt_kw(p) else 'off'}"
        )
        ss = StartSets.parse(f"random:{a.starts}", p.n, 0)
        t0 = time.perf_counter()
        try:
            res = tune(
                p,
                KHEPERA4,
                ss,
                trials=a.trials,
                search_starts=a.search_starts,
                horizon=240.0,
                arena=arena,
                separation=a.separation,
                **filt_kw(p),
            )
        except TuneError as exc:
            out(f"  refused: {exc}")
            ok_all = False
            continue
        wall = time.perf_counter() - t0
        first = res.info["first_trials"][0]
        out(
            f"  first enqueued trial (linearised {first['predicted_time_to_converge']:.4g} s): "
            f"orbit speed {first['orbit_speed_m_s']:.3g} m/s, barrier rate "
            f"{first['barrier_rate_per_s']:.3g}/s, phase rate {first['phase_rate_per_s']:.3g}/s"
        )
        feas = int(res.trials["feasible"].sum()) if len(res.trials) else 0
        out(
            f"  {len(res.trials)} trials in {wall:.0f} s: {feas} feasible, first feasible trial "
            f"{res.info['first_feasible_trial']}"
        )
        conf = res.info.get("confirmed", [])
        if conf:
            out(
                "  confirmation (fastest feasible first): "
                + ", ".join(
                    f"trial {c['trial']} {c['run']} {'pass' if c['passed'] else 'fail'}"
                    for c in conf
                )
            )
        if res.best is None:
            out(f"  NO GAINS: {res.reason}")
            ok_all = False
            continue
        ev = res.best_eval
        ph = physical_from_gains(res.best)
        out(
            f"  winner (trial {res.info.get('winner_trial')}): orbit speed "
            f"{ph['orbit_speed_m_s']:.3g} m/s, barrier rate {ph['barrier_rate_per_s']:.3g}/s, "
            f"phase rate {ph['phase_rate_per_s']:.3g}/s, speed tau {ph['speed_tau_s']:.3g} s"
        )
        out(
            f"  over all {ss.count} start sets: worst time to converge "
            f"{ev['worst_time_to_converge']:.4g} s (median {ev['median_time_to_converge']:.4g}),"
            f" body clearance >= {ev['min_body_clearance_m']:.4g} m, closest centres "
            f"{ev['min_pair_distance_m']:.4g} m, crossed {ev['crossed']}"
        )
        converged = math.isfinite(ev["worst_time_to_converge"])
        checks = preflight_verdicts(res, KHEPERA4, a.preflight, arena)
        for c in checks:
            rep = c["report"]
            contact = "no contact" if c["no_contact"] else "CONTACT"
            out(
                f"  preflight on {c['label']}: {'GO' if rep.ok else 'NO-GO'}; closest centres "
                f"{c['min_pair_distance_m']:.4g} m ({contact}); verdict "
                f"{'GO' if c['go'] else 'NO-GO'}"
            )
        first_ok = res.info["first_feasible_trial"] is not None and (
            res.info["first_feasible_trial"] < 10
        )
        ok_all &= converged and all(c["go"] for c in checks) and first_ok
    out(f"\nevery arena: gains found, converged, GO, feasible within 10 trials: {ok_all}")

    if a.no_compare:
        out(f"\nbench wall time {time.perf_counter() - t_bench:.0f} s; load at the end {_load()}")
        _write(lines, _title(a))
        return
    # 2. local vs LocalCluster(2), same trials
    data, p = _problem(a.first_seed)
    arena = arena_of(p)
    ss = StartSets.parse(f"random:{a.compare_starts}", p.n, 0)
    times = {}
    for label, kw in (("local (1 process)", {}), ("LocalCluster, 2 workers", {"dask": "local:2"})):
        t0 = time.perf_counter()
        res = tune(
            p,
            KHEPERA4,
            ss,
            trials=a.compare_trials,
            search_starts=a.compare_starts,
            horizon=240.0,
            arena=arena,
            separation=a.separation,
            sampler="random",
            **kw,
            **filt_kw(p),
        )
        times[label] = time.perf_counter() - t0
        out(
            f"\n{label}: {a.compare_trials} trials ({a.compare_starts} start sets, arena "
            f"{a.first_seed}) in {times[label]:.1f} s wall (search {res.info['search_time_s']:.1f}"
            f" s), {int(res.trials['feasible'].sum())} feasible; load {_load()}"
        )
    lo, da = times.values()
    out(f"speed-up of the 2-worker LocalCluster over one process: {lo / da:.2f}x")
    out(f"\nbench wall time {time.perf_counter() - t_bench:.0f} s; load at the end {_load()}")
    _write(lines, _title(a))


def _title(a) -> str:
    base = SECTION_FILTER if a.safety_filter else SECTION
    return base + (f", {a.tag}" if a.tag else "")


def _write(lines: list[str], title: str = SECTION) -> None:
    path = Path(__file__).with_name("RESULTS.md")
    old = path.read_text() if path.exists() else ""
    body = title + "\n\n```\n" + "\n".join(lines) + "\n```\n"
    if title + "\n" in old:
        head, rest = old.split(title + "\n", 1)
        nxt = rest.find("\n## ")
        old = head + (rest[nxt + 1 :] if nxt >= 0 else "")
    path.write_text(old.rstrip() + "\n\n" + body)

"""``python -m bench filter-campaign``: the safety filter's "done when" measurement (issue 23).

For every spaced target (a built-in scenario: its geometry, gains and pattern; by default
``offset-sync-robots`` and ``splay-robots``, both on the complete graph of ``N``: the spaced
targets with the gains for robots under the filter; ``offset-sync`` and ``splay-balancing``
with ``--targets``, ``offset-sync`` on a ring of ``N`` as its scenario says), every ``N`` and
every command latency, from ``--starts`` random
feasible starts with the robots apart (:func:`bench.filter.spaced_start`, seeds ``0 ..
K - 1``):

1. the unfiltered continuous-time closed loop of each start
   (:func:`~mobius_formation.sim.batch.simulate_batch`, ``simulate``'s engines) gives its
   time to converge ``ttc_c``;
2. the filtered sampled loop of all starts at once
   (:func:`~mobius_formation.sim.sampled.sampled_batch` with ``safety_filter``, tied to the
   pre-flight's ``ControlLoop`` by ``tests/test_sampled.py``) runs at 50 Hz with Khepera IV
   limits, the filter's default settings (standstill breaker included), the plant's command
   latency equal to the filter's ``latency_s``, margins measured at ``--substeps`` points per
   tick (default 4: the filter's checkpoints), for ``T = min(cap, max over the starts of 1.25
   ttc_c + 2 orbit periods)``.

Per cell it reports the smallest pair distance (against ``2 radius + 0.02``) and body-to-fence
clearance over every measured point, the smallest ``D / delta_T^2`` and largest ``|s~| /
delta_S``, the fleets stopped (barrier left, speed barrier reached, non-finite control), the
infeasible ticks (share, longest run), the standstill escapes, the share of starts converged
(sampled rule: orbit error <= 5 % ``r_d`` and ``||q| - target| <= 0.01`` from then on)
within ``1.25 ttc_c``, the median ``ttc / ttc_c``, and how many starts had no filter
intervention in the run's last orbit period.  Every start that misses a criterion gets a
line.  The section is written into bench/RESULTS.md.

Usage: ``python -m bench filter-campaign [--starts K] [--first S] [--n 4,5,8] [--targets
offset-sync-robots,splay-robots] [--latency 0,0.02] [--cap SECONDS] [--substeps S] [--jobs J]
[--tag TEXT] [--offset-order index|start]`` (seeds ``S .. S + K - 1``: a campaign can be run in
shards; ``--tag`` writes its own RESULTS section, the title followed by the tag;
``--offset-order start`` gives offset synchronization's offsets in each start's order, as
``control.offset_order = "start"`` does, references included).
"""

from __future__ import annotations

import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

SECTION = "## Safety filter campaign: issue 23's done-when (`python -m bench filter-campaign`)"
# plant points per tick at which everything is measured: 4 = the filter's checkpoints (at
# latency 0 and 20 ms = one tick, the checkpoints t + L + k dt / 4 are these points)
SUBSTEPS = 4


def _arg(argv, name, default):
    if name in argv:
        i = argv.index(name)
        if i + 1 >= len(argv):
            raise SystemExit(f"{name}: needs a value")
        return argv[i + 1]
    return default


def _numbers(argv, name, default, kind, low, rule, one=False):
    """The comma-separated numbers of option ``name``, each ``>= low`` (exactly one with
    ``one``; ``SystemExit`` naming the option and the rule otherwise)."""
    text = _arg(argv, name, default)
    try:
        vals = [kind(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"{name}: {rule}, got {text!r}") from None
    if (one and len(vals) != 1) or any(not (v >= low) for v in vals):  # also NaN
        raise SystemExit(f"{name}: {rule}, got {text!r}")
    return vals


def _check_targets(targets: list[str]) -> None:
    """Each target a built-in scenario (or a scenario file) with a spaced pattern: offset
    synchronization or splay balancing (``SystemExit`` naming ``--targets`` otherwise)."""
    from mobius_formation.config.scenario import ScenarioError, load_scenario

    for name in targets:
        try:
            base = load_scenario(name)
        except (ScenarioError, OSError) as exc:
            raise SystemExit(f"--targets: {name!r}: {exc}") from None
        if base.phase_offsets is None and base.pattern != "splay":
            raise SystemExit(
                f"--targets: {name!r} is not a spaced target (pattern {base.pattern!r} without "
                "phase offsets): the campaign runs offset synchronization or splay balancing"
            )


def centre_fence(base, profile):
    """The scenario with its fence shrunk by the body radius, and the profile with radius 0:
    the paper's barrier then keeps the whole body inside the physical fence (the arena's
    convention, :mod:`mobius_formation.config.arena`), and the body clearance the runs
    measure (radius 0 against the shrunk fence) is the body's against the physical one."""
    import dataclasses

    from mobius_formation.model.geometry import Geometry

    g = base.geometry
    g2 = Geometry.from_circles(
        g.orbit_center, g.orbit_radius, g.fence_center, g.fence_radius - profile.radius_m,
        g.root, g.direction,
    )  # fmt: skip
    return base.replace(geometry=g2), dataclasses.replace(profile, radius_m=0.0)


def _problem(name: str, n: int, initial):
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.model.graphs import complete, ring

    base = load_scenario(name)
    offsets = None
    if base.phase_offsets is not None:
        offsets = 2 * np.pi * np.arange(n) / n
    # splay: the complete graph its analysis needs; a scenario on the complete graph keeps it
    # (offset-sync-robots: no stable twisted states, which rings of N >= 5 have); else a ring
    graph = complete(n) if base.pattern == "splay" or base.graph.kind == "complete" else ring(n)
    from mobius_formation.model.problem import segment_gains

    gains = segment_gains(base.gains, base.pattern, n)  # splay: floor(N/2) harmonics
    return base.replace(
        graph=graph, phase_offsets=offsets, gains=gains, initial=initial, name=f"{name}-{n}"
    )


def cell(
    name: str,
    n: int,
    starts: int,
    latencies: list[float],
    cap: float,
    first: int = 0,
    substeps: int = SUBSTEPS,
    offset_order: str = "index",
) -> dict:
    """One (target, N): the continuous references, then the filtered loop per latency
    (``offset_order = "start"``: offset synchronization's offsets in each start's order,
    :func:`~mobius_formation.model.problem.offsets_in_start_order`, one problem per start)."""
    from bench.filter import spaced_start
    from mobius_formation.analysis.convergence import orbit_period
    from mobius_formation.analysis.separation import SEPARATION_MARGIN_M, contact_distance
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.sim.batch import simulate_batch
    from mobius_formation.sim.safety_filter import SafetyFilter
    from mobius_formation.sim.sampled import sampled_batch

    t0 = time.perf_counter()
    c0 = time.process_time()
    from mobius_formation.config.scenario import load_scenario

    base = load_scenario(name)
    floor = contact_distance(KHEPERA4.radius_m) + SEPARATION_MARGIN_M
    seeds = range(first, first + starts)
    inits = [spaced_start(base.geometry, base.gains, n, s, floor, KHEPERA4) for s in seeds]
    prob0 = _problem(name, n, inits[0])
    period = orbit_period(prob0.geometry.sigma, prob0.gains.s_d)
    offs = [prob0.phase_offsets] * len(inits)
    if offset_order == "start" and prob0.phase_offsets is not None:
        from mobius_formation.model.problem import offsets_in_start_order

        offs = [
            offsets_in_start_order(prob0.geometry, i.x, i.y, prob0.phase_offsets) for i in inits
        ]
    probs = [
        prob0.replace(initial=i, t_final=cap, samples=int(cap) + 1, phase_offsets=o)
        for i, o in zip(inits, offs, strict=True)
    ]
    ref = simulate_batch(probs)
    ttc_c = np.array(
        [
            np.nan if r.get("time_to_converge") is None else r["time_to_converge"]
            for r in ref.summaries
        ],
        dtype=float,
    )
    T = (
        float(min(cap, np.nanmax(np.append(1.25 * ttc_c + 2 * period, -np.inf))))
        if np.isfinite(ttc_c).any()
        else cap
    )
    X = np.stack([i.x for i in inits])
    Y = np.stack([i.y for i in inits])
    TH = np.stack([i.theta for i in inits])
    V = np.stack([i.v for i in inits])
    out = {
        "name": name,
        "n": n,
        "period": period,
        "T": T,
        "ttc_c": ttc_c,
        "floor": floor,
        "first": first,
        "lat": {},
    }
    for lat in latencies:
        filt = SafetyFilter(latency_s=lat)
        # one batch, or one per start when the offsets differ between starts
        groups = [np.arange(len(inits))] if offset_order == "index" else [
            np.array([b]) for b in range(len(inits))
        ]  # fmt: skip
        cols, t_end = [], 0.0
        for g in groups:
            o = sampled_batch(
                prob0.replace(t_final=T, phase_offsets=offs[g[0]]), X[g], Y[g], TH[g],
                KHEPERA4, 50.0, T, v0=V[g], latency_s=lat, substeps=substeps,
                safety_filter=filt,
            )  # fmt: skip
            cols.append(
                {k: np.atleast_1d(v) for k, v in o.as_columns().items() if not isinstance(v, float)}
            )
            t_end = max(t_end, o.t_end)
        out["lat"][lat] = {k: np.concatenate([c[k] for c in cols]) for k in cols[0]}
        out["lat"][lat]["t_end"] = t_end
    out["wall_s"] = time.perf_counter() - t0
    out["cpu_s"] = time.process_time() - c0
    return out


def _lines(res: dict) -> list[str]:
    from mobius_formation.config.robots import KHEPERA4

    lines = []
    ttc_c = res["ttc_c"]
    for lat, o in res["lat"].items():
        ticks = int(round(o["t_end"] * 50.0)) + 1
        stopped = np.isfinite(o["crossed_at"])
        ratio = o["time_to_converge"] / ttc_c
        conv = np.nan_to_num(ratio, nan=np.inf) <= 1.25
        ref_ok = np.isfinite(ttc_c)
        quiet = ~(o["filter_last_t"] > o["t_end"] - res["period"])
        inf = o["filter_infeasible_ticks"]
        body = o["min_fence_clearance_m"] - KHEPERA4.radius_m
        lines.append(
            f"{res['name']:<18} {res['n']:>2} {lat:>5.2f} {len(ttc_c):>4} {res['T']:>6.0f} "
            f"{np.min(o['min_pair_distance_m']):>10.4f} {np.min(body):>10.4f} "
            f"{np.min(o['min_D_ratio']):>7.4f} {np.max(o['max_speed_error_ratio']):>7.3f} "
            f"{int(stopped.sum()):>4} {int(inf.sum()):>5} ({inf.sum() / (ticks * len(inf)):.3%}) "
            f"{int(np.max(o['filter_infeasible_run'])):>3} {int(o['filter_escapes'].sum()):>4} "
            f"{int(conv[ref_ok].sum()):>3}/{int(ref_ok.sum()):<3} "
            f"{np.nanmedian(ratio) if np.isfinite(ratio).any() else np.nan:>6.2f} "
            f"{int(quiet.sum()):>3}/{len(quiet):<3} {res['wall_s']:>6.0f} {res['cpu_s']:>6.0f}"
        )
        for s in range(len(ttc_c)):
            bad = []
            if o["min_pair_distance_m"][s] < res["floor"] - 1e-9:
                bad.append(f"min pair {o['min_pair_distance_m'][s]:.5f} m")
            if body[s] < 0:
                bad.append(f"body {body[s]:.4f} m")
            if stopped[s]:
                bad.append(f"stopped at {o['crossed_at'][s]:.2f} s (D {o['min_D_ratio'][s]:.3g}, "
                           f"|s~|/dS {o['max_speed_error_ratio'][s]:.3f})")  # fmt: skip
            if o["filter_infeasible_run"][s] >= 2:
                bad.append(f"{o['filter_infeasible_run'][s]} infeasible ticks in a row")
            if ref_ok[s] and not conv[s]:
                bad.append(f"ttc {o['time_to_converge'][s]:.1f} s vs 1.25 x {ttc_c[s]:.1f} s")
            if not ref_ok[s]:
                bad.append(f"continuous reference did not converge by the cap (sampled ttc "
                           f"{o['time_to_converge'][s]:.1f} s)")  # fmt: skip
            if not quiet[s]:
                bad.append(f"last intervention at {o['filter_last_t'][s]:.1f} s")
            if o["filter_escapes"][s]:
                bad.append(f"{o['filter_escapes'][s]} standstill escapes")
            if bad:
                lines.append(f"    seed {s + res['first']}: " + "; ".join(bad))
    return lines


def main(argv: list[str]) -> None:
    from bench._common import Report, header, load_average

    if "--help" in argv or "-h" in argv:
        print(__doc__)
        return

    (starts,) = _numbers(argv, "--starts", "100", int, 1, "one integer >= 1", one=True)
    sizes = _numbers(argv, "--n", "4,5,8", int, 2, "comma-separated integers >= 2")
    targets = _arg(argv, "--targets", "offset-sync-robots,splay-robots").split(",")
    _check_targets(targets)
    lats = _numbers(argv, "--latency", "0,0.02", float, 0.0, "comma-separated seconds >= 0")
    (cap,) = _numbers(argv, "--cap", "1500", float, 1e-9, "one number of seconds > 0", one=True)
    (first,) = _numbers(argv, "--first", "0", int, 0, "one integer >= 0", one=True)
    (subs,) = _numbers(argv, "--substeps", str(SUBSTEPS), int, 1, "one integer >= 1", one=True)
    tag = _arg(argv, "--tag", "")
    (jobs,) = _numbers(argv, "--jobs", "1", int, 1, "one integer >= 1", one=True)
    order = _arg(argv, "--offset-order", "index")
    if order not in ("index", "start"):
        raise SystemExit(f"--offset-order: 'index' or 'start', got {order!r}")
    rep = Report()
    out = rep.out
    out(header(f"filter-campaign {' '.join(argv)}"))
    out(
        f"starts per cell {starts} (seeds {first}..{first + starts - 1}), 50 Hz, Khepera IV, "
        f"{subs} substeps per tick, run length T = min(cap {cap:.0f} s, max 1.25 x continuous "
        "ttc + 2 orbit periods); pair floor 2 radius + 0.02 m; filter defaults; offsets "
        f"(offset-sync) by {order}"
    )
    out(
        f"{'target':<18} {'N':>2} {'lat s':>5} {'runs':>4} {'T s':>6} {'min pair m':>10} "
        f"{'min body m':>10} {'min D':>7} {'max |s~|':>7} {'stop':>4} {'infeasible ticks':>16} "
        f"{'run':>3} {'esc':>4} {'conv<=1.25x':>11} {'med ratio':>6} {'quiet':>7} {'wall s':>6} "
        f"{'cpu s':>6}"
    )
    todo = [(name, n) for name in targets for n in sizes]
    title = SECTION + (f", {tag}" if tag else "")
    # each cell printed (and the section written) as it finishes: an interrupted campaign
    # keeps the cells it computed
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as ex:
            futs = [
                ex.submit(cell, name, n, starts, lats, cap, first, subs, order) for name, n in todo
            ]
            for f in as_completed(futs):
                for s in _lines(f.result()):
                    out(s)
                rep.write(title)
    else:
        for name, n in todo:
            for s in _lines(cell(name, n, starts, lats, cap, first, subs, order)):
                out(s)
            rep.write(title)
    out(f"load average at end: {load_average()}")
    rep.write(title)


if __name__ == "__main__":
    main(sys.argv[1:])

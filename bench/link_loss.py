"""Random link loss (issue 24): ``python -m bench link-loss [--quick] [--ps 0,0.1,...]
[--seeds S] [--horizon H] [--figure PATH] [--offsets 1,2] [--no-stop] [--save RUNS.json]``
(``--offsets``: the base graph's circulant offsets, a section of its own in bench/RESULTS.md;
``--no-stop``: every ``p`` asked for, see :data:`STOP_AFTER_MISSES`; ``--save``: the runs as
JSON), and ``python -m bench link-loss --plot A.json,B.json --figure PATH`` draws saved runs
in one figure.

Eight robots balance on a ring plus chords (the circulant graph {1, 2}: every robot coupled to
its two ring neighbours and to the two next-but-one), with the gains of
``examples/leave-rejoin-balancing.toml``.  From ``t = SLOT`` on, the time axis is cut into
slots of ``SLOT`` seconds, and in every slot each edge of the base graph is down,
independently of the other edges and of the other slots, with probability ``p`` (seeded).
The first slot has every edge up (the start satisfies Theorem 1's hypotheses).  A slot whose
set of edges differs from the previous one's is a switch of the schedule
(:class:`~mobius_formation.model.topology.TopologySchedule`): ``drop_edges`` when edges only
go down, ``add_edges`` when they only come back, a ``graph`` event of kind ``edges`` (the edge
set of the slot) when both happen at once (a schedule allows one event per switch time).  A
disconnected slot is integrated component by component (``on_disconnect = "components"``), and
balancing runs on graphs that are not circulant (``allow_noncirculant_balancing``): neither is
covered by Theorem 1, which is the point of the measurement.

For every ``p`` and seed: the convergence time over the whole run, by the criteria of
:func:`mobius_formation.analysis.convergence.time_to_converge` (``|q| <= 0.01`` and orbit
error ``<= 0.05`` m from some time to the end of the horizon, held at least one orbit period),
the number of switches and the fraction of slots whose graph was connected.  The table prints
the median over the seeds and how many converged within the horizon; ``p = 0`` (no switch) is
the baseline measured in the same run.  The section is written into bench/RESULTS.md.
"""

from __future__ import annotations

import math
import os
import platform
import time

import numpy as np

#: Slot length [s]: each edge is up or down for a whole slot.
SLOT = 1.0

#: Samples per slot: the convergence test needs samples at most 1/20 of an orbit period apart
#: (17.5 s with these gains).
SAMPLES_PER_SLOT = 2

#: Chord offsets of the base graph (with the ring, offset 1).
OFFSETS = (1, 2)

#: Robots.
N_ROBOTS = 8

#: The sweep over p stops after this many consecutive p at which no seed converged (the
#: runs get slower with p: a disconnected slot is one simulate() call per component).
STOP_AFTER_MISSES = 2

SECTION = "## Random link loss (`python -m bench link-loss`)"


def base_problem(seed: int, horizon: float, offsets=OFFSETS):
    """The 8 robots on the circulant graph of ``offsets``, balancing, a random start inside
    ``W_delta`` (seeded), ``SAMPLES_PER_SLOT`` samples per slot up to ``horizon``."""
    import dataclasses

    from mobius_formation import load_scenario
    from mobius_formation.model.graphs import circulant
    from mobius_formation.model.problem import Problem, random_feasible_state

    base = load_scenario("gentle-balancing")
    gains = dataclasses.replace(base.gains, s_d=0.18, delta_S=0.18, kappa1=0.3, K=0.3)
    init = random_feasible_state(base.geometry, gains, N_ROBOTS, seed=seed)
    return Problem(
        base.geometry,
        circulant(N_ROBOTS, list(offsets)),
        gains,
        init,
        "balancing",
        float(horizon),
        int(round(horizon / SLOT)) * SAMPLES_PER_SLOT + 1,
        allow_noncirculant_balancing=True,
        name=f"link-loss seed {seed}",
    )


def loss_schedule(edges: np.ndarray, p: float, horizon: float, seed: int):
    """The schedule of random link loss on ``edges`` (shape ``(E, 2)``, global indices).

    Returns
    -------
    schedule : TopologySchedule
    up : ndarray (slots, E) of bool
        Which edge is up in each slot (slot 0: all).
    """
    from mobius_formation.model.topology import TopologyEvent, TopologySchedule

    n_slots = int(round(horizon / SLOT))
    rng = np.random.default_rng(seed)
    up = rng.random((n_slots, len(edges))) >= p
    up[0] = True
    pairs = [tuple(int(a) for a in e) for e in edges]
    events = []
    for k in range(1, n_slots):
        went = [pairs[j] for j in np.flatnonzero(up[k - 1] & ~up[k])]
        came = [pairs[j] for j in np.flatnonzero(~up[k - 1] & up[k])]
        t = k * SLOT
        if went and came:
            now = tuple(pairs[j] for j in np.flatnonzero(up[k]))
            events.append(TopologyEvent(t, "graph", graph_kind="edges", graph_edges=now))
        elif went:
            events.append(TopologyEvent(t, "drop_edges", edges=tuple(went)))
        elif came:
            events.append(TopologyEvent(t, "add_edges", edges=tuple(came)))
    return TopologySchedule(tuple(events), on_disconnect="components"), up


def connected_fraction(edges: np.ndarray, up: np.ndarray) -> float:
    """Fraction of the slots whose graph of up edges connects all ``N_ROBOTS`` robots."""
    from mobius_formation.model.graphs import from_edges

    ok = [from_edges(N_ROBOTS, [tuple(e) for e in edges[row]]).is_connected() for row in up]
    return float(np.mean(ok))


def run_case(p: float, seed: int, horizon: float, offsets=OFFSETS) -> dict:
    """One run: convergence time over the whole horizon and the schedule's figures."""
    from mobius_formation import simulate
    from mobius_formation.analysis.convergence import (
        converged_from,
        orbit_period,
        time_to_converge,
    )

    prob = base_problem(seed, horizon, offsets)
    edges = prob.graph.edges
    sched, up = loss_schedule(edges, p, horizon, seed=10_000 + seed)
    if sched.events:
        prob = prob.replace(schedule=sched)
    t0 = time.perf_counter()
    r = simulate(prob, progress=False)
    wall = time.perf_counter() - t0
    geom = prob.geometry
    p_pos = r.x + 1j * r.y
    orbit_err = np.abs(np.abs(p_pos - geom.orbit_center) - geom.orbit_radius)
    verdict = time_to_converge(
        r.t,
        orbit_err,
        r.q,
        orbit_tol=0.05 * geom.orbit_radius,
        q_tol=0.01,
        q_target=0.0,
        period=orbit_period(geom.sigma, prob.gains.s_d),
        t_final=horizon,
    )
    period = orbit_period(geom.sigma, prob.gains.s_d)
    with np.errstate(invalid="ignore"):
        q_good = np.abs(r.q) <= 0.01
    q_only = converged_from(r.t, q_good, period=period, t_final=horizon)
    tail = r.t >= r.t[-1] - period
    return {
        "status": r.status,
        "t_conv": verdict.time,
        "t_q": q_only.time,
        "switches": len(sched.events),
        "connected": connected_fraction(edges, up),
        "q_tail": float(np.nanmax(np.abs(r.q[tail]))),
        "min_margin": float(r.diagnostics.min_D_ratio),
        "V_ok": bool(r.diagnostics.lyapunov_nonincreasing),
        "wall": wall,
    }


def _times(cases: list[dict], key: str) -> list[float | None]:
    return [c[key] for c in cases]


def _median(times: list[float | None]) -> float:
    ok = [t for t in times if t is not None]
    return float(np.median(ok)) if ok else float("nan")


def figure(datasets: list[dict], path: str) -> None:
    """Convergence time (left) and the largest ``|q|`` over the last orbit period (right)
    against ``p``, one colour per base graph; ``datasets``: what ``--save`` wrote (runs of
    the same base graph are drawn as one series)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    merged: dict[tuple, dict] = {}  # runs of the same base graph in one series
    for d in datasets:
        m = merged.setdefault(tuple(d["offsets"]), {**d, "rows": {}})
        m["rows"].update({float(p): cs for p, cs in d["rows"].items()})
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.0, 3.9))
    horizon = max(d["horizon"] for d in datasets)
    for i, d in enumerate(merged.values()):
        rows = {float(p): cs for p, cs in d["rows"].items()}
        ps = sorted(rows)
        graph = f"circulant {{{', '.join(map(str, d['offsets']))}}}"
        for key, style, what in (("t_conv", "-", "|q| and orbit error"), ("t_q", ":", "|q|")):
            color = f"C{2 * i + (key == 't_q')}"
            for p in ps:
                tc = _times(rows[p], key)
                ok = [t for t in tc if t is not None]
                ax.plot([p] * len(ok), ok, "o", color=color, alpha=0.4, ms=4)
                miss = len(tc) - len(ok)
                if miss:
                    ax.plot([p], [horizon], "x", color=color, ms=7)
            med = [_median(_times(rows[p], key)) for p in ps]
            ax.plot(ps, med, style, color=color, label=f"{graph}: {what}")
        for p in ps:
            bx.semilogy([p] * len(rows[p]), [c["q_tail"] for c in rows[p]], "o", color=f"C{2 * i}")
        bx.plot([], [], "o", color=f"C{2 * i}", label=graph)
    ax.axhline(horizon, color="0.4", lw=0.8, ls="--")
    ax.text(0.0, horizon, " horizon (x: a seed did not converge)", va="bottom", fontsize=8)
    ax.set_xlabel("p: probability that an edge is down in a 1-s slot")
    ax.set_ylabel("convergence time [s] (line: median)")
    ax.set_ylim(0, horizon * 1.12)
    ax.legend(fontsize=7, loc="center right")
    bx.axhline(0.01, color="0.4", lw=0.8, ls="--")
    bx.text(0.0, 0.01, " |q| tolerance", va="bottom", fontsize=8)
    bx.set_xlabel("p")
    bx.set_ylabel("max |q| over the last orbit period")
    bx.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"{N_ROBOTS} robots, balancing, random link loss (python -m bench link-loss)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str]) -> None:
    from bench._common import commit, utc_date
    from bench._common import load_average as _load
    from bench.panel import _write_section

    def opt(flag, default):
        if flag not in argv:
            return default
        i = argv.index(flag) + 1
        if i >= len(argv) or argv[i].startswith("--"):
            raise SystemExit(f"link-loss: {flag} needs a value")
        return argv[i]

    def numbers(flag, default, kind=float):
        text = opt(flag, default)
        try:
            return [kind(x) for x in text.split(",")]
        except ValueError:
            raise SystemExit(f"link-loss: {flag}: comma-separated numbers, got {text!r}") from None

    from mobius_formation.sim.engines.handover import COLD_START_ENV

    # every segment is a simulate() call: compile (once) rather than check the numba cache
    # for a cold start at each of them
    os.environ[COLD_START_ENV] = "compile"
    quick = "--quick" in argv
    default_ps = "0,0.1,0.3" if quick else "0,0.02,0.05,0.1,0.15,0.2,0.3,0.4,0.5"
    ps = numbers("--ps", default_ps)
    if not all(0.0 <= p_ <= 1.0 for p_ in ps):
        raise SystemExit(f"link-loss: --ps: probabilities must be in [0, 1], got {ps}")
    seeds = range(int(opt("--seeds", "2" if quick else "3")))
    horizon = float(opt("--horizon", "300" if quick else "600"))
    fig_path = opt("--figure", None)
    if "--plot" in argv:  # the figure from saved runs only
        import json

        if fig_path is None:
            raise SystemExit("link-loss: --plot needs --figure PATH (where to write the figure)")

        figure([json.loads(open(f).read()) for f in opt("--plot", "").split(",")], fig_path)
        return
    save = opt("--save", None)
    offsets = tuple(numbers("--offsets", ",".join(map(str, OFFSETS)), int))
    stop_after = math.inf if "--no-stop" in argv else STOP_AFTER_MISSES
    title = SECTION if offsets == OFFSETS else f"{SECTION}: circulant {set(offsets)}"
    if "--ps" in argv:  # a sub-section of its own, as the panel's --cases
        title += f", p = {opt('--ps', '')}"
    t_start = time.perf_counter()
    load0 = _load()
    rows: dict[float, list[dict]] = {}
    lines = [
        title,
        "",
        "```",
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}; {N_ROBOTS} robots, circulant {set(offsets)}, balancing "
        f"(leave-rejoin-balancing's gains), horizon {horizon:g} s, slots of {SLOT:g} s, each "
        f"edge down with probability p per slot; t_conv: |q| <= 0.01 and orbit error <= 0.05 m "
        f"to the end, t_q: |q| <= 0.01 alone (each held >= one orbit period before the end)",
        f"date: {utc_date()}; command: python -m bench "
        f"link-loss {' '.join(argv)}; commit {commit()}; load average at start {load0}",
    ]
    skipped = ""
    misses = 0  # consecutive p at which no seed converged by either criterion
    for p in ps:
        if misses >= stop_after:
            skipped = f"  p >= {p:g} not run: no seed converged at the {STOP_AFTER_MISSES} p below"
            break
        rows[p] = []
        for s in seeds:
            c = run_case(p, s, horizon, offsets)
            rows[p].append(c)

            def show(t):
                return "-" if t is None else f"{t:.0f} s"

            print(
                f"  p = {p:4.2f} seed {s}: t_conv {show(c['t_conv']):7s} t_q {show(c['t_q']):7s}"
                f" {c['status']}, {c['switches']} switches, connected {c['connected']:.2f} of "
                f"the slots, max |q| over the last period {c['q_tail']:.3g}, min D/dT^2 "
                f"{c['min_margin']:.2g}, V non-increasing per segment {c['V_ok']}, "
                f"{c['wall']:.1f} s wall",
                flush=True,
            )
        hit = any(c["t_conv"] is not None or c["t_q"] is not None for c in rows[p])
        misses = 0 if hit else misses + 1
    ps = list(rows)
    lines.append(
        "     p   t_conv: converged, median (each seed)   t_q: converged, median (each seed)"
        "   switches  connected  max|q| last period  min D/dT^2  V non-incr."
    )
    never = {}
    for p in ps:
        cs = rows[p]
        cols = []
        for key in ("t_conv", "t_q"):
            tcs = _times(cs, key)
            n_ok = sum(t is not None for t in tcs)
            each = ", ".join("-" if t is None else f"{t:.0f}" for t in tcs)
            med = "  -  " if n_ok == 0 else f"{_median(tcs):5.0f}"
            cols.append(f"{n_ok} of {len(cs)}, {med} s ({each})")
            if key not in never and 2 * n_ok < len(cs):
                never[key] = p
        lines.append(
            f"  {p:4.2f}   {cols[0]:38s} {cols[1]:38s}"
            f" {np.mean([c['switches'] for c in cs]):6.0f}  "
            f"{np.mean([c['connected'] for c in cs]):9.2f}  "
            f"{max(c['q_tail'] for c in cs):18.3g}  {min(c['min_margin'] for c in cs):10.2g}  "
            f"{sum(c['V_ok'] for c in cs)} of {len(cs)}"
        )
    lines.append(
        "  (switches, connected: mean over the seeds of the number of switches and of the "
        "fraction of slots whose graph is connected; max|q| last period: over the seeds; "
        "min D/dT^2: the closest approach to the barrier over all seeds; V non-incr.: runs "
        "whose V was non-increasing within every segment)"
    )
    if skipped:
        lines.append(skipped)
    for key in ("t_conv", "t_q"):
        if key in never:
            lines.append(
                f"  {key}: smallest p measured at which fewer than half the seeds converge "
                f"within {horizon:g} s: {never[key]:g}"
            )
        else:
            lines.append(
                f"  {key}: at every p measured at least half the seeds converge within "
                f"{horizon:g} s"
            )
    data = {"offsets": list(offsets), "horizon": horizon, "rows": rows}
    if save:
        import json

        with open(save, "w") as fh:
            json.dump(data, fh, indent=1)
        lines.append(f"  runs saved to {save}")
    if fig_path:
        figure([data], fig_path)
        lines.append(f"  figure: {fig_path}")
    lines.append(
        f"\nwall time: {time.perf_counter() - t_start:.0f} s; load average at the end {_load()}"
    )
    lines.append("```")
    text = "\n".join(lines)
    print(text)
    _write_section(text, title)

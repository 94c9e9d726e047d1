"""Filtered sampled-loop runs of a few spaced starts of a filter-campaign cell, one line each.

Usage: ``python scripts/filter_start.py TARGET N SEEDS SECONDS AFTER [LATENCY [SUBSTEPS
[CLAMP]]]``, e.g. ``python scripts/filter_start.py splay-balancing 4 0,1 550 1.0 0 4``: the
target, graph and starts as ``python -m bench filter-campaign`` builds them
(``bench.filter.spaced_start``), Khepera IV, 50 Hz, the filter's defaults with
``standstill_after_s = AFTER`` (``off``: no breaker), the plant's latency ``LATENCY`` [s]
(default 0), ``SUBSTEPS`` plant points per tick (default 4), ``speed_state_fraction = CLAMP``
(default ``off``). Environment switches (session 13's experiments): ``ORDER=start`` hands the
offsets out in the start order (``offsets_in_start_order``, one problem per start); ``SHRINK=1``
runs the controller on the fence shrunk by the body radius
(``bench.filter_campaign.centre_fence``); ``STEER=W`` sets ``pair_steer_weight``; ``ESC=S`` sets
``standstill_escape_s``. Prints per start: time to converge, crossing time, closest pair, lowest
body clearance, largest ``|s~|/delta_S``, filter ticks, infeasible ticks (and longest run),
escapes, stop-fallback ticks, clamped ticks, lowest ``D/delta_T^2`` and when, final ``|q|`` and
orbit error. The single-start numbers of bench/RESULTS.md's "Safety filter: the speed state, a
late command, and breaking standstills" and "... offset synchronization's failures looked at
(session 13)" come from it. Run from the repository root with ``PYTHONPATH=.``.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from bench.filter import spaced_start
from bench.filter_campaign import _problem, centre_fence
from mobius_formation.analysis.separation import SEPARATION_MARGIN_M, contact_distance
from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import load_scenario
from mobius_formation.model.problem import offsets_in_start_order
from mobius_formation.sim.safety_filter import SafetyFilter
from mobius_formation.sim.sampled import sampled_batch


class _Cat:
    """The outcomes of one-start runs, indexed like one batch."""

    def __init__(self, outs):
        self._o = outs

    def __getattr__(self, k):
        return np.concatenate([np.atleast_1d(getattr(o, k)) for o in self._o])


def main(argv: list[str]) -> None:
    name, n, T = argv[0], int(argv[1]), float(argv[3])
    seeds = [int(s) for s in argv[2].split(",")]
    after = None if argv[4] == "off" else float(argv[4])
    lat = float(argv[5]) if len(argv) > 5 else 0.0
    subs = int(argv[6]) if len(argv) > 6 else 4
    base = load_scenario(name)
    floor = contact_distance(KHEPERA4.radius_m) + SEPARATION_MARGIN_M
    profile = KHEPERA4
    if os.environ.get("SHRINK") == "1":  # the centres' fence: C' shrunk by the body radius
        base, profile = centre_fence(base, KHEPERA4)
    inits = [spaced_start(base.geometry, base.gains, n, s, floor, profile) for s in seeds]
    prob = _problem(name, n, inits[0]).replace(geometry=base.geometry)
    X, Y, TH, V = (np.stack([getattr(i, k) for i in inits]) for k in ("x", "y", "theta", "v"))
    clamp = None if len(argv) <= 7 or argv[7] == "off" else float(argv[7])
    extra = {}
    if "ESC" in os.environ:  # else the filter's own default
        try:
            extra["standstill_escape_s"] = float(os.environ["ESC"])
        except ValueError:
            raise SystemExit(f"ESC: a number of seconds, got {os.environ['ESC']!r}") from None
    filt = SafetyFilter(
        latency_s=lat,
        standstill_after_s=after,
        speed_state_fraction=clamp,
        min_separation_m=floor,
        pair_steer_weight=float(os.environ.get("STEER", "1e3")),
        **extra,
    )
    t0 = time.perf_counter()
    if os.environ.get("ORDER") == "start":  # offsets in the start order: one problem per start
        outs = []
        for b in range(len(seeds)):
            off = offsets_in_start_order(prob.geometry, X[b], Y[b], prob.phase_offsets)
            outs.append(
                sampled_batch(
                    prob.replace(t_final=T, phase_offsets=off), X[b : b + 1], Y[b : b + 1],
                    TH[b : b + 1], profile, 50.0, T, v0=V[b : b + 1], latency_s=lat,
                    substeps=subs, safety_filter=filt,
                )
            )  # fmt: skip
        o = _Cat(outs)
    else:
        o = sampled_batch(
            prob.replace(t_final=T), X, Y, TH, profile, 50.0, T, v0=V, latency_s=lat,
            substeps=subs, safety_filter=filt,
        )  # fmt: skip
    for b, s in enumerate(seeds):
        print(
            f"seed {s}: ttc {o.time_to_converge[b]:.1f} crossed {o.crossed_at[b]} "
            f"minP {o.min_pair_distance_m[b]:.5f} minBody {o.min_body_clearance_m[b]:.4f} "
            f"maxS {o.max_speed_error_ratio[b]:.3f} fticks {o.filter_ticks[b]} "
            f"inf {o.filter_infeasible_ticks[b]} run {o.filter_infeasible_run[b]} "
            f"last {o.filter_last_t[b]:.1f} esc {o.filter_escapes[b]} "
            f"fall {o.filter_fallback_ticks[b]} clamps {o.filter_clamps[b]} "
            f"minD {o.min_D_ratio[b]:.5f} "
            f"minDt {o.min_D_time[b]} |q| {o.final_q[b]:.3f} err {o.final_orbit_error_m[b]:.3f}"
        )
    print(f"wall {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main(sys.argv[1:])

"""Why does the safety filter intervene?  One spaced start of a filter-campaign cell through the
pre-flight's loop with the filter, every intervention classified by the rows the nominal
command broke (D: barrier margin, C: body clearance, P: pair distance, psi: the soft steering
rows of pairs and fence), per 50-s window, then the last tick's poses and commands.

Usage: ``python scripts/filter_why.py TARGET N SEED SECONDS`` (e.g. ``splay-balancing 4 0 500``;
the target, graph and start as ``python -m bench filter-campaign`` builds them).  The diagnosis
behind bench/RESULTS.md's "Safety filter campaign: why splay balancing did not converge".
"""

from __future__ import annotations

import os
import sys

import numpy as np

import mobius_formation.robot.loop as loop_mod
from bench.filter import spaced_start
from bench.filter_campaign import _problem, centre_fence
from mobius_formation.analysis.separation import SEPARATION_MARGIN_M, contact_distance
from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import load_scenario
from mobius_formation.robot.preflight import preflight
from mobius_formation.sim import safety_filter as sfm


def main(argv: list[str]) -> None:
    name, n, seed, T = argv[0], int(argv[1]), int(argv[2]), float(argv[3])
    base = load_scenario(name)
    floor = contact_distance(KHEPERA4.radius_m) + SEPARATION_MARGIN_M
    profile = KHEPERA4
    if os.environ.get("SHRINK") == "1":  # the centres' fence: C' shrunk by the body radius
        base, profile = centre_fence(base, KHEPERA4)
    prob = _problem(name, n, spaced_start(base.geometry, base.gains, n, seed, floor, profile))
    prob = prob.replace(geometry=base.geometry)
    clamp = os.environ.get("CLAMP")
    filt = sfm.SafetyFilter(
        min_separation_m=floor, speed_state_fraction=None if clamp is None else float(clamp)
    )
    rec: list = []
    orig = sfm.filter_commands

    def wrapped(f, ctrl, prof, x0, y0, yaw0, v, w, dt, active=None):
        r = orig(f, ctrl, prof, x0, y0, yaw0, v, w, dt, active)
        hit = None
        if r.changed.any() or r.infeasible.any():
            act = np.ones(np.size(x0), bool) if active is None else np.asarray(active, bool)
            args = (np.asarray(a, float) for a in (x0, y0, yaw0, v, w))
            tk = sfm._Tick(f, ctrl, prof, *args, dt, act)  # the numpy reference rows
            ev = tk.evaluate(np.asarray(v, float), np.asarray(w, float))
            psi = min(ev["psi"].min(initial=np.inf), ev["psiC"].min(initial=np.inf))
            worst = {"D": ev["sD"].min(), "C": ev["sC"].min(), "P": ev["sP"].min(initial=np.inf)}
            hit = {k: bool(val < 0) for k, val in {**worst, "psi": psi}.items()}
            hit["dv"] = float(np.abs(r.v - np.asarray(v)).max())
            hit["dw"] = float(np.abs(r.omega - np.asarray(w)).max())
        rec.append((hit, np.asarray(v, float), r.v))
        return r

    loop_mod.filter_commands = wrapped
    try:
        rep = preflight(prob, profile, 50.0, duration=T, safety_filter=filt)
    finally:
        loop_mod.filter_commands = orig
    win = 2500  # ticks per 50-s window at 50 Hz
    for lo in range(0, len(rec), win):
        hits = [h for h, _, _ in rec[lo : lo + win] if h is not None]
        cnt = {k: sum(h[k] for h in hits) for k in ("D", "C", "P", "psi")}
        dv = np.mean([h["dv"] for h in hits]) if hits else 0.0
        dw = np.mean([h["dw"] for h in hits]) if hits else 0.0
        print(f"t {lo / 50:5.0f}-{(lo + win) / 50:4.0f} s: changed {len(hits):5d} {cnt} "
              f"mean|dv| {dv:.4f} mean|dw| {dw:.4f}")  # fmt: skip
    a = rep.recorder.tick_arrays()
    z = a["x"][-1] + 1j * a["y"][-1]
    d = np.abs(z[:, None] - z[None])
    np.fill_diagonal(d, np.inf)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    print("last tick: positions", np.round(z, 3))
    print(f"  closest pair ({i}, {j}) {d[i, j]:.6f} m; body clearance",
          np.round(a["fence_clearance_m"][-1] - profile.radius_m, 4))  # fmt: skip
    print("  nominal v", np.round(rec[-1][1], 4), "sent v", np.round(rec[-1][2], 4))


if __name__ == "__main__":
    main(sys.argv[1:])

"""Re-check tuned gains with the pre-flight itself (the real ControlLoop + FleetModel) on every
start set the tuner used.

    python scripts/verify_tuned.py out/tune/tuned.toml --starts random:100 --seed 0 --rate 50

For each start set: the pre-flight verdict, the closest approach of a robot body to the walls
(arena polygon edges at the ticks, or C' minus the robot radius) and the time to converge (the
sampled loop's criterion on the ticks).  Prints the worst case and the GO count.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np


def main() -> int:
    from mobius_formation.config.arena import arena_of
    from mobius_formation.config.robots import get_profile
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.design.tune import StartSets
    from mobius_formation.model.problem import InitialState
    from mobius_formation.robot.preflight import preflight
    from mobius_formation.sim.sampled import convergence_criteria, convergence_time

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("scenario")
    ap.add_argument("--starts", default="random:100")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--robot", default="khepera4")
    ap.add_argument("--limit", type=int, default=None, help="stop before this start set")
    ap.add_argument("--first", type=int, default=0, help="begin with this start set")
    a = ap.parse_args()
    prob = load_scenario(a.scenario)
    profile = get_profile(a.robot)
    arena = arena_of(prob)
    pf_profile = dataclasses.replace(profile, radius_m=0.0) if arena is not None else profile
    ss = StartSets.parse(a.starts, prob.n, a.seed)
    x, y, th = ss.poses(prob)
    geom, g = prob.geometry, prob.gains
    target = 1.0 if g.K < 0 else 0.0
    go, body, ttc = [], [], []
    B = ss.count if a.limit is None else min(a.limit, ss.count)
    for b in range(a.first, B):
        v = g.s_d * geom.orbit_radius / np.abs(geom.f_prime(geom.to_normalised(x[b] + 1j * y[b])))
        pb = prob.replace(initial=InitialState(x[b], y[b], v, th[b]))
        rep = preflight(pb, pf_profile, a.rate)
        t = rep.recorder.tick_arrays()
        if arena is not None:
            bc = float(arena.body_clearance(t["x"], t["y"]).min())
        else:
            bc = rep.summary["min_fence_clearance_m"] - profile.radius_m
        good, _, _ = convergence_criteria(
            geom, t["x"], t["y"], t["v_state"], t["yaw"], target, 0.05, 0.01
        )
        tc = float(convergence_time(t["t"], good[:, None])[0])
        go.append(rep.ok)
        body.append(bc)
        ttc.append(tc)
        print(
            f"start set {b:3d}: {'GO   ' if rep.ok else 'NO-GO'} body clearance {bc:.4f} m, "
            f"time to converge {tc:.2f} s",
            flush=True,
        )
    ttc_a = np.array(ttc)
    print(
        f"{sum(go)} of {len(go)} GO; worst body clearance {min(body):.4f} m; time to converge: "
        f"worst {np.nanmax(ttc_a) if np.isfinite(ttc_a).any() else float('nan'):.2f} s, "
        f"median {np.nanmedian(ttc_a):.2f} s, not converged {int(np.isnan(ttc_a).sum())}"
    )
    return 0 if all(go) else 1


if __name__ == "__main__":
    sys.exit(main())

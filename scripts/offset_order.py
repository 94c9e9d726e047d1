"""Offsets by index against offsets in the start order (``control.offset_order``), in
continuous time, unfiltered.

Usage: ``PYTHONPATH=. python scripts/offset_order.py [STARTS]`` (default 32).  Prints (1) the
built-in ``offset-sync`` scenario run to 900 s both ways: the robots' cyclic order along the
orbit at the start and at the end, the time to converge and the closest pair; (2) over
``STARTS`` random spaced starts (``bench.filter.spaced_start``, as ``python -m bench
filter-campaign`` builds them: even offsets, ring graph) for N = 4, 5, 8, to 1,500 s: the starts
whose closest pair came below body contact (0.14 m, Khepera IV) and below the filter's pair floor
(0.16 m), the median closest pair, and the time to converge (median, largest, not converged).
The numbers behind bench/RESULTS.md's "Safety filter: offset synchronization's failures looked
at (session 13)".
"""

from __future__ import annotations

import sys
import tomllib
from importlib.resources import files

import numpy as np

from bench.filter import spaced_start
from bench.filter_campaign import _problem
from mobius_formation import simulate
from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import load_scenario, scenario_from_dict, to_problem
from mobius_formation.model.problem import offsets_in_start_order
from mobius_formation.sim.batch import simulate_batch


def _order(geom, x, y) -> list[int]:
    psi = np.mod(np.angle(geom.f(geom.to_normalised(x + 1j * y))), 2 * np.pi)
    o = np.argsort(psi)
    return [int(k) for k in np.roll(o, -int(np.argmin(o)))]


def builtin() -> None:
    src = files("mobius_formation.config") / "scenarios" / "offset-sync.toml"
    d = tomllib.loads(src.read_text())
    for order in ("index", "start"):
        d["control"]["offset_order"] = order
        p = to_problem(scenario_from_dict(d)).replace(t_final=900.0, samples=901)
        r = simulate(p)
        s = r.summary()
        print(
            f"offset-sync (Table I start), offset_order {order}: offsets "
            f"{np.round(np.degrees(p.phase_offsets)).astype(int).tolist()} deg; order along the "
            f"orbit at the start {_order(p.geometry, r.x[0], r.y[0])}, at 900 s "
            f"{_order(p.geometry, r.x[-1], r.y[-1])}; time to converge "
            f"{s['time_to_converge']} s; closest pair {s['min_pair_distance_m']:.4f} m"
        )


def random_starts(starts: int) -> None:
    name = "offset-sync"
    for n in (4, 5, 8):
        base = load_scenario(name)
        inits = [
            spaced_start(base.geometry, base.gains, n, s, 0.16, KHEPERA4) for s in range(starts)
        ]
        p0 = _problem(name, n, inits[0])
        for order in ("index", "start"):
            probs = []
            for i in inits:
                off = p0.phase_offsets
                if order == "start":
                    off = offsets_in_start_order(p0.geometry, i.x, i.y, off)
                probs.append(p0.replace(initial=i, t_final=1500, samples=3001, phase_offsets=off))
            ref = simulate_batch(probs)
            d = np.array([r["min_pair_distance_m"] for r in ref.summaries])
            t = np.array(
                [
                    np.nan if r.get("time_to_converge") is None else r["time_to_converge"]
                    for r in ref.summaries
                ]
            )
            print(
                f"{name} N = {n}, offset_order {order:5s}: closest pair < 0.14 m in "
                f"{np.sum(d < 0.14)}/{d.size}, < 0.16 m in {np.sum(d < 0.16)}, median closest "
                f"pair {np.median(d):.3f} m; time to converge median {np.nanmedian(t):.0f} s, "
                f"largest {np.nanmax(t):.0f} s, not converged by 1,500 s {int(np.isnan(t).sum())}",
                flush=True,
            )


if __name__ == "__main__":
    builtin()
    random_starts(int(sys.argv[1]) if len(sys.argv) > 1 else 32)

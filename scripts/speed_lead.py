"""The sampled loop's orbit error over long runs (bench/RESULTS.md, "Sampled loop: the one-tick
speed lead").

Random lab arena 0 (:func:`mobius_formation.design.tune.random_lab_arena`, offset
synchronization of 5 Khepera IV on an orbit 0.21 m off the centre of C') with the tuner's
first enqueued gains (:func:`~mobius_formation.design.tune.first_trials`), 8 random starts
(the tuner's ``random:8``, centres >= 0.14 m apart), unfiltered
:func:`~mobius_formation.sim.sampled.sampled_batch` with one substep: the largest and median
final orbit error per rate and horizon, against the convergence tolerance 5 % r_d.

Usage: ``PYTHONPATH=src python scripts/speed_lead.py`` (run it on two commits to compare).
"""

from __future__ import annotations

import dataclasses
import subprocess
import time

import numpy as np

from mobius_formation.config.robots import KHEPERA4
from mobius_formation.config.scenario import scenario_from_dict, to_problem
from mobius_formation.design.tune import StartSets, _with, first_trials, random_lab_arena
from mobius_formation.sim.sampled import sampled_batch


def main() -> None:
    data = random_lab_arena(0)
    p = to_problem(scenario_from_dict(data), source=data)
    q = _with(p, first_trials(p, KHEPERA4, horizon=240.0)[0][0])
    ss = dataclasses.replace(StartSets.parse("random:8", q.n, 0), min_separation=0.14)
    x, y, th = ss.poses(q)
    prof = dataclasses.replace(KHEPERA4, radius_m=0.0)
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    print(f"commit {rev.stdout.strip()}; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(f"tolerance 5 % r_d = {0.05 * q.geometry.orbit_radius:.4f} m")
    for rate, T in ((50.0, 300.0), (50.0, 1200.0), (100.0, 300.0)):
        o = sampled_batch(q, x, y, th, prof, rate, T, substeps=1)
        e = o.final_orbit_error_m
        conv = int(np.isfinite(o.time_to_converge).sum())
        print(
            f"{rate:5.0f} Hz  T {T:6.0f} s  final orbit error max {e.max():.4f} m  median "
            f"{np.median(e):.4f} m  converged {conv}/{e.size}",
            flush=True,
        )


if __name__ == "__main__":
    main()

"""chart-numba's shared-step Newton on the three cases where the block-diagonal Newton failed.

Runs, for each ``linear`` in ``--linear`` (default: schur block): the 40-agent
near-barrier ring at rtol 1e-11 (tests/conftest.near_barrier_swarm), a 24-agent ring at the
paper's gains (balancing, random feasible start, seed 4) to T = 120 s, and
``examples/swarm-ring-1000.toml``, and the random 4-agent scenario seed 1004 of
docs/baselines.md to T = 60 s (two agents at gaps 1e-21 and 1.8e-27, where one dense LU of the
whole Newton matrix loses convergence: the case that made the Schur path the default at every
size); prints status, t reached, steps, Newton failures, LU count and wall time.  Each run is
capped at ``--cap`` seconds of wall time.  ``--skip-1000`` leaves the 1,000-agent ring out;
``--linear schur dense`` compares those two.  (``band``, a banded LU of the whole Jacobian, was
retired: slower than ``schur`` on every case here, 0.32 vs 0.18 s, 0.15 vs 0.13 s, 17.5 vs
8.4 s, and failing on seed 1004 with a step-size underflow at t = 19.6 s.)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from conftest import near_barrier_swarm  # noqa: E402

from mobius_formation import load_scenario  # noqa: E402
from mobius_formation.model.control import ControlLaw, Gains  # noqa: E402
from mobius_formation.model.graphs import ring  # noqa: E402
from mobius_formation.model.planes import physical_to_normalised_state  # noqa: E402
from mobius_formation.model.problem import random_feasible_state, random_ring_problem  # noqa: E402
from mobius_formation.sim.engines.chart_numba import integrate_chart_numba, warm_up  # noqa: E402
from mobius_formation.sim.simulate import initial_state_vector  # noqa: E402


def _cases(skip_1000: bool):
    law, y0 = near_barrier_swarm()
    yield "40-ring rtol 1e-11", law, "transformed", y0, np.linspace(0, 60, 7), 1e-11, 1e-14
    base = load_scenario("paper-balancing")
    g = base.gains
    gains = Gains(g.s_d, g.delta_S, g.kappa1, g.kappa2, 0.04)
    s0 = random_feasible_state(base.geometry, gains, 24, seed=4)
    r, v, th = physical_to_normalised_state(base.geometry, s0.x, s0.y, s0.v, s0.theta)
    y24 = np.column_stack([r.real, r.imag, v, th]).ravel()
    law24 = ControlLaw(base.geometry, gains, ring(24))
    yield "24-ring paper gains", law24, "original", y24, np.linspace(0, 120, 13), 1e-9, 1e-12
    if not skip_1000:
        p = load_scenario(ROOT / "examples" / "swarm-ring-1000.toml")
        r0, v0, th0 = p.initial_normalised()
        y1 = np.column_stack([r0.real, r0.imag, v0, th0]).ravel()
        ts = np.linspace(0, p.t_final, p.samples)
        yield "swarm-ring-1000", p.law, "original", y1, ts, 1e-8, 1e-11
    p = random_ring_problem(1004, 60.0, 61)
    ts = np.linspace(0.0, p.t_final, p.samples)
    yield "random seed 1004", p.law, p.plane, initial_state_vector(p), ts, 1e-9, 1e-12


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--linear", nargs="*", default=["schur", "block"])
    ap.add_argument("--skip-1000", action="store_true")
    ap.add_argument("--cap", type=float, default=60.0, help="wall-time cap per run [s]")
    args = ap.parse_args(argv)
    print(f"compile/load: {warm_up():.1f} s")
    for name, law, plane, y0, ts, rtol, atol in _cases(args.skip_1000):
        for lin in args.linear:
            w0 = time.perf_counter()
            r = integrate_chart_numba(
                law, plane, y0, ts, rtol=rtol, atol=atol, linear=lin, max_wall_time=args.cap
            )
            wall = time.perf_counter() - w0
            print(
                f"{name:20s} {lin:6s} {r.status:18s} t = {r.t_last:6.2f} steps {r.n_steps:7d} "
                f"newton_fail {r.info['n_newton_failures']:5d} nlu {r.nlu:6d} {wall:7.2f} s "
                f"{r.message}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Why a campaign seed stops with ``step_failed``: the barrier chart's rounding floor of ``P``.

For each seed (generated as ``scripts/campaign.py`` does) or scenario file: ``chart-numba``
alone to its stop; at its last accepted state, per agent in its chart, ``ell = ln eps``,
``P = sin(psi)/eps`` and the precision to which the arithmetic fixes ``P`` at all,

    sigma_P = u (|Omega| + |w| C/a) / |dG/dP|,   dG/dP = -kappa1 (c a/sigma + C)/b,

(``P`` relaxes at rate ``~ kappa1/eps`` to its slow manifold ``G = Omega - c w C/a = 0``, a
balance of terms of size ``|Omega|``; its rounding, divided by ``eps``, is the noise of
``dP/dt``), against the Newton tolerance on the scale ``atol + rtol |P|`` that the Radau step
asks of it.  Where ``sigma_P / scale`` is above ``newton_tol`` no Newton iteration can converge
at any step size.  Then ``multirate`` from that state (what ``auto``'s rescue does) and from
``t = 0``.

Examples::

    .venv/bin/python scripts/campaign_diagnose.py --seeds 8,101
    .venv/bin/python scripts/campaign_diagnose.py /tmp/campaign/scenarios/seed-000008.toml
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from mobius_formation.config.scenario import load_scenario, scenario_from_dict, to_problem
from mobius_formation.config.settings import DEFAULT_SOLVER
from mobius_formation.design.random_scenarios import random_scenario
from mobius_formation.model.chart import MixedTerms
from mobius_formation.sim.engines import ENGINES
from mobius_formation.sim.simulate import initial_state_vector

U = 2.0**-53


def newton_tol(rtol: float) -> float:
    """scipy's Radau Newton tolerance (``_radau_step._newton_tol``)."""
    return max(10 * 2.220446049250313e-16 / rtol, min(0.03, rtol**0.5))


def p_floor(law, y, modes, rtol, atol) -> list[dict]:
    """Per chart agent: ``ell``, ``P``, ``sigma_P`` and ``sigma_P / (atol + rtol |P|)``."""
    t = MixedTerms(law, y, modes)
    g, geom = law.gains, law.geometry
    rows = []
    for k in np.flatnonzero(t.ch):
        c = modes.branch[k]
        dG = abs(g.kappa1 * (c * t.a[k] / geom.sigma + t.C[k]) / t.b[k])
        sp = U * (abs(t.Omega[k]) + abs(t.w[k]) * t.C[k] / t.a[k]) / max(dG, 1e-300)
        scale = atol + rtol * abs(t.P[k])
        rows.append(dict(agent=int(k), ell=t.ell[k], P=t.P[k], sigma_P=sp, ratio=sp / scale))
    return rows


def diagnose(name: str, problem, rtol: float, atol: float) -> None:
    law, g, geom = problem.law, problem.gains, problem.geometry
    print(
        f"{name}: {problem.n} agents, {problem.graph.kind}, {problem.pattern}, "
        f"{problem.plane} plane; kappa1 = {g.kappa1:.3g}, K = {g.K:.3g}, "
        f"delta_T = {geom.delta_T:.3g}, sigma = {geom.sigma:.3g}"
    )
    y0 = initial_state_vector(problem)
    ts = np.linspace(0.0, problem.t_final, problem.samples)
    kw = dict(rtol=rtol, atol=atol, resolution_floor=DEFAULT_SOLVER.resolution_floor)
    t0 = time.perf_counter()
    run = ENGINES["chart-numba"](law, problem.plane, y0, ts, **kw)
    print(
        f"  chart-numba: {run.status} at t = {run.t_last:.6g} s ({run.message or 'ok'}); "
        f"{run.n_steps} steps, {run.info.get('n_newton_failures')} Newton failures, "
        f"{time.perf_counter() - t0:.1f} s"
    )
    if run.status != "step_failed" or run.resume is None:
        return
    y, modes = run.resume.mixed_state, run.resume.modes
    tol = newton_tol(rtol)
    rows = sorted(p_floor(law, y, modes, rtol, atol), key=lambda r: -r["ratio"])
    ells = [r["ell"] for r in rows]
    print(
        f"  at its last state: {len(rows)} agents in their chart, smallest ln eps = "
        f"{min(ells) if ells else math.nan:.1f} (the chart's arithmetic overflows near -700); "
        f"Newton tolerance {tol:.2g}"
    )
    for r in rows[:3]:
        flag = "  <-- above the Newton tolerance" if r["ratio"] > tol else ""
        print(
            f"    agent {r['agent']:3d}: ln eps = {r['ell']:8.1f}, P = {r['P']:10.3g}, "
            f"sigma_P = {r['sigma_P']:.2g}, sigma_P/(atol + rtol|P|) = {r['ratio']:.2g}{flag}"
        )
    rest = np.concatenate([[run.t_last], ts[ts > run.t_last]])
    r2 = ENGINES["multirate"](law, problem.plane, y, rest, initial_modes=modes, **kw)
    print(
        f"  multirate from there (auto's rescue): {r2.status} ({r2.message or 'ok'}), "
        f"{r2.info.get('n_windows')} windows"
    )
    r3 = ENGINES["multirate"](law, problem.plane, y0, ts, **kw)
    print(f"  multirate from t = 0: {r3.status} ({r3.message or 'ok'})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", type=Path, help="scenario files")
    ap.add_argument("--seeds", default="", help="campaign seeds, e.g. 8,101")
    ap.add_argument("--rtol", type=float, default=DEFAULT_SOLVER.rtol)
    ap.add_argument("--atol", type=float, default=DEFAULT_SOLVER.atol)
    args = ap.parse_args(argv)
    cases = []
    for s in filter(None, (x.strip() for x in args.seeds.split(","))):
        data = random_scenario(int(s))
        cases.append((f"seed {s}", to_problem(scenario_from_dict(data))))
    for f in args.files:
        tomllib.loads(f.read_text())  # a clear error for a file that is not TOML
        cases.append((str(f), load_scenario(f)))
    if not cases:
        ap.error("give --seeds or scenario files")
    for name, problem in cases:
        diagnose(name, problem, args.rtol, args.atol)
    return 0


if __name__ == "__main__":
    sys.exit(main())

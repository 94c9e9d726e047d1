"""Why a tuner candidate does not converge on one start set of a random lab arena: the
first enqueued trial's gains (the linearisation's fastest) on start set ``B`` of the bench's
100, in the pre-flight's loop with the safety filter (Khepera IV centres, 50 Hz, 4 substeps,
240 s), printed every 20 s (per robot the distance to the orbit [m], the closest two centres);
then from the state at ``T0`` s (default 120) the same loop without the filter and the
continuous-time closed loop (``simulate``), 600 s each, per robot the largest distance to the
orbit over 30-s windows. Unfiltered from the start, for comparison, last.

Usage: ``PYTHONPATH=. python scripts/tuner_slow_mode.py ARENA_SEED B [T0]`` (e.g. ``2 92``);
``... ARENA_SEED jac``: only the decay rates of the closed loop linearised at the target's
circular motion (the model's own ``jac_transformed`` in the frame turning with the orbit), for
the first trial's gains with ``kappa2 = 1 / tau`` (the mapping before 47ca681) and with
``kappa2 = 1 / (tau delta_S^2)`` (since), against ``kappa2 delta_S^2``.
The numbers behind bench/RESULTS.md's "Gain tuner: a slow mode of the closed loop on arena 2
(session 19)".
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from bench.tune import _problem
from mobius_formation.config.robots import KHEPERA4
from mobius_formation.design import tune as T
from mobius_formation.model.problem import InitialState
from mobius_formation.robot.preflight import preflight
from mobius_formation.sim.safety_filter import SafetyFilter
from mobius_formation.sim.simulate import simulate


def _err(g, x, y):
    return np.abs(np.abs(x + 1j * y - g.orbit_center) - g.orbit_radius)


def _rates(prob) -> np.ndarray:
    """Decay rates [1/s] (sorted, the neutral rotation's 0 first) of the closed loop linearised
    at the target's circular motion: ``rho_k = -i sigma e^{i gamma_k}``, ``gamma_k = phi_k``,
    ``s = s_d``, in the frame turning at ``Omega_0`` (where that motion is an equilibrium)."""
    from mobius_formation.model.dynamics import jac_transformed, rhs_transformed

    law = prob.law() if callable(prob.law) else prob.law
    n, sig = prob.n, prob.geometry.sigma
    phi = law.phase_offsets if law.phase_offsets is not None else np.zeros(n)
    rho = -1j * sig * np.exp(1j * phi)
    y = np.stack([rho.real, rho.imag, np.full(n, prob.gains.s_d), phi], axis=1).ravel()
    w0 = rhs_transformed(law, y).reshape(n, 4)[0, 3]
    G = np.zeros((4 * n, 4 * n))
    for k in range(n):
        G[4 * k, 4 * k + 1], G[4 * k + 1, 4 * k] = -1.0, 1.0
    J = np.asarray(jac_transformed(law, y, sparse=False)) - w0 * G
    return np.sort(-np.linalg.eigvals(J).real)


def main(argv: list[str]) -> None:
    if len(argv) > 1 and argv[1] == "jac":
        _, p = _problem(int(argv[0]))
        base = p.replace(t_final=240.0)
        (params, _), *_ = T.first_trials(base, KHEPERA4, rate_hz=50.0, horizon=240.0)
        prob = T._with(base, params)
        g = prob.gains
        tau = params["speed_tau_s"]
        for label, k2 in (("1/tau", 1.0 / tau), ("1/(tau delta_S^2)", 1.0 / (tau * g.delta_S**2))):
            pr = prob.replace(gains=dataclasses.replace(g, kappa2=k2))
            r = _rates(pr)
            print(f"kappa2 = {label} = {k2:.6g}: kappa2 delta_S^2 = {k2 * g.delta_S**2:.4g}/s; "
                  f"slowest decay rates {np.round(r[:4], 6)} /s (slowest nonzero: time "
                  f"constant {1 / r[r > 1e-9][0]:.4g} s)")  # fmt: skip
        return
    seed, b = int(argv[0]), int(argv[1])
    t0 = float(argv[2]) if len(argv) > 2 else 120.0
    _, p = _problem(seed)
    ss = T.StartSets.parse("random:100", p.n, 0)
    ss = dataclasses.replace(ss, min_separation=T._default_separation(KHEPERA4))
    base = p.replace(t_final=240.0)
    (params, pred), *_ = T.first_trials(
        base, KHEPERA4, rate_hz=50.0, horizon=240.0, error_fraction=ss.error_fraction
    )
    box = T.search_box(base, KHEPERA4, rate_hz=50.0, horizon=240.0)
    params = {k: min(max(v, box[k][0]), box[k][1]) for k, v in params.items()}
    prob = T._with(base, params)
    g = prob.geometry
    print(f"arena {seed}, {ss.label(b)}; first trial {params}, linearised {pred:.1f} s")
    x, y, th = ss.pick([b]).poses(prob)
    x, y, th = x[0], y[0], th[0]
    v = prob.gains.s_d * g.orbit_radius / np.abs(g.f_prime(g.to_normalised(x + 1j * y)))
    centres = dataclasses.replace(KHEPERA4, radius_m=0.0)  # as tune.evaluate on an arena
    sf = SafetyFilter()  # as tune.evaluate: the filter's own floor for the robot
    filt = dataclasses.replace(sf, min_separation_m=sf.separation(KHEPERA4))
    run = prob.replace(initial=InitialState(x=x, y=y, v=v, theta=th))
    a = preflight(run, centres, 50.0, duration=240.0, substeps=4, safety_filter=filt)
    a = a.recorder.tick_arrays()
    e = _err(g, a["x"], a["y"])
    for i in range(0, len(a["t"]), 1000):
        z = a["x"][i] + 1j * a["y"][i]
        d = np.abs(z[:, None] - z[None])
        np.fill_diagonal(d, np.inf)
        print(f"filtered t {a['t'][i]:5.0f} s: orbit error {np.round(e[i], 4)}, "
              f"closest {d.min():.3f}")  # fmt: skip
    i0 = int(round(t0 * 50))
    st = InitialState(x=a["x"][i0], y=a["y"][i0], v=a["v_state"][i0], theta=a["yaw"][i0])
    rest = prob.replace(initial=st, t_final=600.0)
    r2 = preflight(rest, centres, 50.0, duration=600.0, substeps=4, v0=a["v_state"][i0])
    b2 = r2.recorder.tick_arrays()
    e2 = _err(g, b2["x"], b2["y"])
    for i in range(0, len(b2["t"]), 7500):
        print(f"from {t0:g} s, unfiltered 50 Hz, +{b2['t'][i]:3.0f}-{b2['t'][i] + 30:3.0f} s: "
              f"max error {np.round(e2[i : i + 1500].max(axis=0), 4)}")  # fmt: skip
    res = simulate(rest)
    ec = _err(g, res.x, res.y)
    for t in (0.0, 150.0, 300.0, 450.0, 570.0):
        w = (res.t >= t) & (res.t < t + 30)
        print(f"from {t0:g} s, continuous time, +{t:3.0f}-{t + 30:3.0f} s: "
              f"max error {np.round(ec[w].max(axis=0), 4)}")  # fmt: skip
    spread = np.angle(np.exp(1j * (res.gamma[-1] - prob.phase_offsets)))
    print(f"  continuous, at 600 s: gamma_k - phi_k spread {np.ptp(spread):.2e} rad")
    u = preflight(run, centres, 50.0, duration=240.0, substeps=4).recorder.tick_arrays()
    eu = _err(g, u["x"], u["y"])
    print(f"unfiltered from the start: orbit error at 60 s {np.round(eu[3000], 4)}, at 240 s "
          f"{np.round(eu[-1], 4)}")  # fmt: skip


if __name__ == "__main__":
    main(sys.argv[1:])

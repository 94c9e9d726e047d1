"""Gain tuner: the fastest formation whose robots keep a body margin in the *sampled* loop.

The paper sets its gains "empirically" and names choosing gains for safety margins and actuator
limits as future work.  :func:`tune` searches the gains *in physical terms* -- the quantities
that decide whether a formation can converge in a given arena (the closed forms ``check``
prints, :func:`~mobius_formation.analysis.feasibility.gains_scaling`):

``barrier_rate_per_s``
    ``a = kappa1 / delta_T^2`` [1/s]: the rate of the barrier term of the turn-rate law
    (eq. ``curvature_control_transformed_plane``; ``delta_T`` of eq. ``delta_transformed``);
``speed_tau_s``
    ``1 / (kappa2 delta_S^2)`` [s]: the time constant of the speed loop (eq.
    ``velocity_control_transformed_plane``);
``phase_rate_per_s``
    ``c = |K| lambda_max / sigma^2`` [1/s]: the phase-coupling rate (``sigma`` of eq.
    ``error_transformed_plane``; the sign of ``K`` comes from the pattern, Theorem 1);
``orbit_speed_m_s``
    the physical speed at the fastest point of the orbit at ``s_d``, ``max r_d s_d / |f'(z)|``
    [m/s] (eq. ``position_derivative_mobius_mapping``);
``delta_S_fraction``
    ``delta_S / s_d`` (Corollary 1 needs ``<= 1``).

:func:`gains_from_physical` is the one place that maps them back to ``(s_d, delta_S, kappa1,
kappa2, K)``; :func:`physical_from_gains` reads them off ``gains_scaling`` (``check``'s
numbers), so the two round-trip.  The search box (:func:`search_box`) is derived from the
geometry and the robot: the orbit speed between the slowest that still closes four orbits in
the horizon and 0.6 of the robot's speed, wheel and turn-rate limits on the orbit; the rates
around the orbit's turn rate ``w0 = s_d / |sigma|`` and below a tenth of the loop rate.  The
first trials are enqueued at gains whose linearised closed loop (``gains_scaling``'s
``3 x 3`` system) converges fastest (:func:`linearised_time_to_converge`), at three orbit
speeds.

Constraints (worst case over the start sets, in the pre-flight's sampled-data loop
:func:`~mobius_formation.sim.sampled.sampled_batch`: ZOH at ``rate_hz``, command latency,
saturation):

* closest approach of a robot *body* to the walls ``>= margin`` [m];
* the barrier never crossed and the speed barrier kept;
* requested forward speed, turn rate and wheel speeds within the robot's limits;
* converged within the horizon (orbit error ``<= 5 %`` of ``r_d`` and ``|q|`` within 0.01 of
  its target, as ``simulate``);
* two robot centres never closer than ``separation`` [m] (default ``2 radius`` of the robot,
  body contact, which the pre-flight fails on).

The search is Optuna's multi-objective TPE (objectives: worst time to converge, minus worst body
clearance), run through Optuna's ask-and-tell interface: the study (in memory or a journal
file, ``storage``, so a search resumes) lives in the calling process, and trials are evaluated
there, in ``jobs`` local processes or on a Dask cluster (``dask``).  When no trial is feasible,
:attr:`TuneResult.reason` says which constraint failed in how many trials, on which start set,
and what to relax.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mobius_formation.config.robots import RobotProfile
from mobius_formation.model.control import Gains
from mobius_formation.model.geometry import Geometry
from mobius_formation.model.problem import Problem, random_feasible_state

__all__ = [
    "TuneError",
    "StartSets",
    "TuneResult",
    "PHYSICAL",
    "tune",
    "evaluate",
    "search_box",
    "gains_from_physical",
    "physical_from_gains",
    "linearised_time_to_converge",
    "first_trials",
    "random_lab_arena",
    "filter_by_default",
]

#: The search parameters (see the module docstring), in this order.
PHYSICAL = (
    "orbit_speed_m_s",
    "barrier_rate_per_s",
    "phase_rate_per_s",
    "speed_tau_s",
    "delta_S_fraction",
)

#: Fraction of the robot's limits the orbit speed may use at most (room for transients).
SPEED_SHARE = 0.6
#: The horizon must hold at least this many orbit periods (one is the convergence rule's).
MIN_PERIODS = 4.0
#: Rates (barrier, phase, 1/speed_tau) stay below this fraction of the loop rate.
RATE_SHARE = 0.1


class TuneError(ValueError):
    """Invalid tuner input; the message names the option or field and the rule."""

    def __init__(self, message: str, field: str):
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass(frozen=True)
class StartSets:
    """Start poses: ``B`` sets of ``N`` robots.

    Either fixed physical poses (``x, y, theta`` arrays ``(B, N)``, e.g. measured), or random
    feasible ones (``seeds``): drawn by
    :func:`~mobius_formation.model.problem.random_feasible_state`
    for the geometry at hand (so they stay feasible when the orbit is tuned too).  With
    ``min_separation`` [m] > 0 a random draw whose closest two centres are nearer than that is
    replaced by the next draw of the same seed (a start set that already touches cannot keep a
    separation, whatever the gains).  The loop's initial speed state is ``s_d`` (zero speed
    error) for every robot.
    """

    x: np.ndarray | None = None
    y: np.ndarray | None = None
    theta: np.ndarray | None = None
    seeds: tuple[int, ...] = ()
    error_fraction: float = 0.6
    min_separation: float = 0.0

    @property
    def count(self) -> int:
        return len(self.seeds) if self.seeds else int(self.x.shape[0])

    def label(self, b: int) -> str:
        """How start set ``b`` is named in reports."""
        return f"start set {b} (seed {self.seeds[b]})" if self.seeds else f"start set {b}"

    def poses(self, problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x, y, theta`` arrays ``(B, N)`` for this problem's geometry.

        Raises
        ------
        TuneError
            Field ``--separation``: no draw of some seed keeps ``min_separation``.
        """
        if not self.seeds:
            return self.x, self.y, self.theta
        from mobius_formation.analysis.separation import min_pair_distance

        xs, ys, ts = [], [], []
        for s in self.seeds:
            for k in range(200):
                seed = s if k == 0 else int(np.random.SeedSequence([s, k]).generate_state(1)[0])
                st = random_feasible_state(
                    problem.geometry, problem.gains, problem.n, seed, self.error_fraction
                )
                if self.min_separation <= 0 or problem.n < 2:
                    break
                if float(min_pair_distance(st.x, st.y).distance_m) >= self.min_separation:
                    break
            else:
                raise TuneError(
                    f"no random start of {problem.n} robots near the orbit keeps centres "
                    f"{self.min_separation:g} m apart in 200 draws (seed {s}); lower the "
                    "separation, use fewer robots or a larger orbit",
                    "--separation",
                )
            order = _slot_order(problem, st)
            xs.append(st.x[order])
            ys.append(st.y[order])
            ts.append(st.theta[order])
        return np.stack(xs), np.stack(ys), np.stack(ts)

    def subset(self, k: int) -> StartSets:
        """The first ``k`` start sets."""
        return self.pick(range(min(k, self.count)))

    def pick(self, indices) -> StartSets:
        """The start sets ``indices`` (in that order), e.g. the ones a candidate failed."""
        import dataclasses

        idx = [int(i) for i in indices]
        if self.seeds:
            return dataclasses.replace(self, seeds=tuple(self.seeds[i] for i in idx))
        return dataclasses.replace(self, x=self.x[idx], y=self.y[idx], theta=self.theta[idx])

    @classmethod
    def parse(cls, spec: str, n: int, seed: int = 0) -> StartSets:
        """``random:B`` or a CSV file with columns ``start, agent, x, y, theta_deg``.

        Raises
        ------
        TuneError
            Field ``--starts``.
        """
        if spec.startswith("random:"):
            try:
                b = int(spec[len("random:") :])
                if b < 1:
                    raise ValueError
            except ValueError:
                raise TuneError(
                    f"expected random:B with B >= 1 start sets, got {spec!r}", "--starts"
                ) from None
            ss = np.random.SeedSequence(seed)
            return cls(seeds=tuple(int(c.generate_state(1)[0]) for c in ss.spawn(b)))
        p = Path(spec)
        if not p.is_file():
            raise TuneError(f"no such file {spec!r} (or give random:B)", "--starts")
        import pandas as pd

        try:
            df = pd.read_csv(p)
        except Exception as exc:  # noqa: BLE001 - any parse error is a bad file
            raise TuneError(f"{p}: cannot read as CSV ({exc})", "--starts") from None
        need = {"start", "agent", "x", "y", "theta_deg"}
        if not need <= set(df.columns):
            raise TuneError(
                f"{p}: needs columns {sorted(need)}, has {list(df.columns)}", "--starts"
            )
        if not np.isfinite(df[["x", "y", "theta_deg"]].to_numpy(float)).all():
            raise TuneError(f"{p}: x, y, theta_deg must be finite", "--starts")
        df = df.sort_values(["start", "agent"])
        groups = [g for _, g in df.groupby("start")]
        if any(len(g) != n for g in groups):
            raise TuneError(f"{p}: every start set needs {n} robots (the scenario's N)", "--starts")
        x = np.stack([g["x"].to_numpy(float) for g in groups])
        y = np.stack([g["y"].to_numpy(float) for g in groups])
        th = np.radians(np.stack([g["theta_deg"].to_numpy(float) for g in groups]))
        return cls(x, y, th)


def _slot_order(problem: Problem, st) -> np.ndarray:
    """Labels of a random start for offset synchronization: robot ``k`` (offset ``phi_k``) is
    the robot whose transformed-plane heading ``gamma`` has the same rank as ``phi_k`` among
    the offsets, so the robots' order around the orbit is the target's (identical robots take
    the slot they are nearest in order; otherwise reaching the target makes robots overtake,
    i.e. pass through one another).  Identity for the other patterns."""
    if problem.phase_offsets is None:
        return np.arange(problem.n)
    from mobius_formation.model.planes import to_transformed

    geom = problem.geometry
    _, _, gamma = to_transformed(
        geom,
        geom.to_normalised(st.x + 1j * st.y),
        st.v / geom.orbit_radius,
        geom.heading_to_normalised(st.theta),
    )
    g = np.mod(gamma - gamma[0], 2 * np.pi)
    phi = np.mod(np.asarray(problem.phase_offsets, float), 2 * np.pi)
    order = np.empty(problem.n, dtype=int)
    order[np.argsort(phi, kind="stable")] = np.argsort(g, kind="stable")
    return order


# ------------------------------------------------------------------ physical parameters
def _K_sign(problem: Problem) -> float:
    return -1.0 if problem.pattern == "synchronization" else 1.0


def _speed_per_unit_s(problem: Problem) -> float:
    """``max r_d / |f'(z)|`` on the orbit [m per unit ``s``]: the orbit speed's factor."""
    from mobius_formation.analysis.feasibility import orbit_speed_range

    return float(orbit_speed_range(problem, 1.0)[1])


def gains_from_physical(problem: Problem, phys: dict) -> Gains:
    """The raw gains of physical parameters :data:`PHYSICAL` on ``problem``'s geometry and graph.

    ``s_d = v / max(r_d / |f'|)``, ``delta_S = f s_d``, ``kappa1 = a delta_T^2``,
    ``kappa2 = 1 / (tau delta_S^2)``, ``K = -+ c sigma^2 / lambda_max`` (``-`` for synchronization);
    the inverse of :func:`physical_from_gains`.
    """
    geom = problem.geometry
    s_d = phys["orbit_speed_m_s"] / _speed_per_unit_s(problem)
    delta_S = phys["delta_S_fraction"] * s_d
    K = _K_sign(problem) * phys["phase_rate_per_s"] * geom.sigma**2 / problem.graph.lambda_max
    return Gains(
        s_d,
        delta_S,
        phys["barrier_rate_per_s"] * geom.delta_T**2,
        1.0 / (phys["speed_tau_s"] * delta_S**2),
        K,
        problem.gains.harmonics,  # splay balancing: the pattern's harmonics, not a gain
    )


def physical_from_gains(problem: Problem) -> dict:
    """The physical parameters :data:`PHYSICAL` of ``problem``'s gains, as ``check`` prints
    them (:func:`~mobius_formation.analysis.feasibility.gains_scaling`: ``tau_barrier_s = 2 /
    a``, ``tau_speed_s``, ``phase_rate_per_s``, the fastest ``speed_on_orbit_m_s``)."""
    from mobius_formation.analysis.feasibility import gains_scaling

    gs = gains_scaling(problem)
    g = problem.gains
    return {
        "orbit_speed_m_s": gs["speed_on_orbit_m_s"][1],
        "barrier_rate_per_s": 2.0 / gs["tau_barrier_s"],
        "phase_rate_per_s": gs["phase_rate_per_s"],
        "speed_tau_s": gs["tau_speed_s"],
        "delta_S_fraction": g.delta_S / g.s_d,
    }


def linearised_time_to_converge(
    problem: Problem, error_fraction: float = 0.6, orbit_tol: float = 0.05, q_tol: float = 0.01
) -> float:
    """Time [s] to converge that ``check``'s linearisation predicts (an estimate, not a bound).

    The slowest mode of :func:`~mobius_formation.analysis.feasibility.gains_scaling`'s linear
    system, over the Laplacian eigenvalues ``lambda_2`` (slowest phase coupling) and
    ``lambda_max`` (slowest orbit error), must take an orbit error from ``error_fraction
    delta_T`` down to ``orbit_tol r_d`` (and a phase spread of ``pi`` down to ``sqrt(2
    q_tol)``), plus one orbit period (the convergence rule holds the bounds that long) and
    the speed loop's settling.
    """
    from mobius_formation.analysis.feasibility import gains_scaling

    gs = gains_scaling(problem)
    g, geom = problem.gains, problem.geometry
    taus = [gs["tau_orbit_slow_s"]]
    lam = problem.graph.laplacian_eigenvalues()
    if lam.size > 1 and lam[1] > 0:  # the slowest coupling: K lambda_2 in place of K lambda_max
        weak = problem.replace(gains=replace(g, K=g.K * float(lam[1]) / float(lam[-1])))
        taus.append(gains_scaling(weak)["tau_orbit_slow_s"])
    tau = max(taus)
    if not math.isfinite(tau):
        return math.inf
    e_tol = orbit_tol * geom.orbit_radius / gs["metres_per_unit_E"][1]
    decades = max(
        math.log(max(error_fraction * geom.delta_T / e_tol, 1.0)),
        math.log(math.pi / math.sqrt(2 * q_tol)),
    )
    return tau * decades + gs["orbit_period_s"] + 5.0 * gs["tau_speed_s"]


def _limits_speed(profile: RobotProfile, r_d: float) -> float:
    """Highest steady speed on a circle of radius ``r_d`` [m/s] within the robot's forward,
    wheel (``v (1 + b / (2 r_d))``) and turn-rate (``v / r_d``) limits."""
    return min(
        profile.v_max,
        profile.wheel_speed_max / (1.0 + profile.wheel_base_m / (2.0 * r_d)),
        profile.omega_max * r_d,
    )


def search_box(
    problem: Problem,
    profile: RobotProfile,
    orbit_radius: float | None = None,
    *,
    rate_hz: float = 50.0,
    horizon: float | None = None,
) -> dict[str, tuple[float, float, bool]]:
    """The search space of :func:`tune` in physical terms: ``name -> (low, high, log_scale)``.

    ``orbit_speed_m_s`` from the speed that fits :data:`MIN_PERIODS` orbit periods
    ``2 pi |sigma| / s_d`` into ``horizon`` (default ``problem.t_final``) up to
    :data:`SPEED_SHARE` of the robot's limits on the orbit (:func:`_limits_speed`);
    ``barrier_rate_per_s`` in ``[w0_lo / 10, 10 w0_hi]`` with ``w0 = s_d / |sigma|`` the turn
    rate of the orbit over that speed range; ``phase_rate_per_s`` in ``[1 / horizon, w0_hi]``;
    ``speed_tau_s`` in ``[1, max(10, cap / w0_hi)] / cap`` with ``cap = RATE_SHARE rate_hz``;
    each rate at most
    :data:`RATE_SHARE` ``rate_hz`` (the sampled loop's step); ``delta_S_fraction`` in ``[0.2,
    0.9]``.  ``orbit_radius`` [m]: the box for a concentric orbit of that radius
    (``--tune-orbit``).

    Raises
    ------
    TuneError
        Field ``--horizon`` when not even the robot's fastest orbit fits four periods into the
        horizon.
    """
    horizon = problem.t_final if horizon is None else float(horizon)
    if orbit_radius is not None:
        problem = _concentric(problem, orbit_radius)
    geom = problem.geometry
    k = _speed_per_unit_s(problem)  # m/s per unit s at the fastest point
    sig = abs(geom.sigma)
    v_hi = SPEED_SHARE * _limits_speed(profile, geom.orbit_radius)
    v_lo = MIN_PERIODS * 2 * math.pi * sig / horizon * k
    if not v_lo < v_hi:
        raise TuneError(
            f"{horizon:g} s is too short: {MIN_PERIODS:g} orbit periods need an orbit speed of "
            f"{v_lo:.3g} m/s, above {SPEED_SHARE:g} of what {profile.name} can hold on this "
            f"orbit ({v_hi:.3g} m/s); give a longer horizon (>= "
            f"{horizon * v_lo / v_hi:.4g} s) or a smaller orbit",
            "--horizon",
        )
    w0_lo, w0_hi = v_lo / k / sig, v_hi / k / sig
    cap = RATE_SHARE * rate_hz
    a_hi = min(10 * w0_hi, cap)
    c_hi = min(w0_hi, cap)
    return {
        "orbit_speed_m_s": (v_lo, v_hi, True),
        "barrier_rate_per_s": (min(w0_lo / 10, a_hi / 10), a_hi, True),
        "phase_rate_per_s": (min(1.0 / horizon, c_hi / 10), c_hi, True),
        "speed_tau_s": (1.0 / cap, max(1.0 / w0_hi, 10.0 / cap), True),
        "delta_S_fraction": (0.2, 0.9, False),
    }


def _concentric(problem: Problem, orbit_radius: float) -> Problem:
    geom = problem.geometry
    c, R = geom.fence_center, geom.fence_radius
    return problem.replace(
        geometry=Geometry.from_circles(c, orbit_radius, c, R, geom.root, geom.direction)
    )


def first_trials(
    problem: Problem,
    profile: RobotProfile,
    *,
    rate_hz: float = 50.0,
    horizon: float | None = None,
    error_fraction: float = 0.6,
    speeds: tuple[float, ...] = (0.6, 0.35, 0.85),
    grid: int = 15,
) -> list[tuple[dict, float]]:
    """Trials to enqueue first: per orbit speed (fractions ``speeds`` of the box's log range
    from low to high), the barrier and phase rates of the box that minimise
    :func:`linearised_time_to_converge` (a ``grid x grid`` log grid), with the speed time
    constant at twice the box's lowest and ``delta_S_fraction = 0.6``.

    Returns
    -------
    list of (params, predicted time to converge [s])
    """
    box = search_box(problem, profile, rate_hz=rate_hz, horizon=horizon)

    def at(name, u):
        lo, hi, _ = box[name]
        return float(lo * (hi / lo) ** u)

    out = []
    for fv in speeds:
        base = {
            "orbit_speed_m_s": at("orbit_speed_m_s", fv),
            # a fast speed loop: on an off-centre orbit the physical speed must follow |f'|
            # around it, and a slow loop leaves a steady orbit error the linearisation
            # (s = s_d) does not see
            "speed_tau_s": at("speed_tau_s", 0.0) * 2.0,
            "delta_S_fraction": 0.6,
        }
        best = (math.inf, None)
        for ua in np.linspace(0, 1, grid):
            for uc in np.linspace(0, 1, grid):
                p = {
                    **base,
                    "barrier_rate_per_s": at("barrier_rate_per_s", ua),
                    "phase_rate_per_s": at("phase_rate_per_s", uc),
                }
                t = linearised_time_to_converge(
                    problem.replace(gains=gains_from_physical(problem, p)), error_fraction
                )
                if t < best[0]:
                    best = (t, p)
        out.append((best[1], best[0]))
    return out


def _with(problem: Problem, params: dict, arena_circle=None) -> Problem:
    """``problem`` with the gains of physical ``params`` (and, with ``orbit_radius`` in them,
    the concentric orbit of that radius)."""
    if "orbit_radius" in params:
        problem = _concentric(problem, params["orbit_radius"])
    return problem.replace(gains=gains_from_physical(problem, params))


def evaluate(
    problem: Problem,
    profile: RobotProfile,
    starts: StartSets,
    *,
    rate_hz: float = 50.0,
    horizon: float | None = None,
    latency_s: float = 0.0,
    substeps: int = 4,
    arena=None,
    abort_below: float | None = None,
    safety_filter=None,
    faults=None,
    fault_seed: int = 0,
) -> dict:
    """Worst case over the start sets of the sampled loop with ``problem``'s gains.

    With ``safety_filter`` (a :class:`~mobius_formation.sim.safety_filter.SafetyFilter`)
    every start set runs through the QP filter; with ``faults`` (a
    :class:`~mobius_formation.config.faults.FaultModel`) start set ``b`` draws its faults
    from seed ``fault_seed + b`` (``latency_s`` must then be 0: the faults have their own).
    On an arena the filter's clearance rows act on the robot *centres* (``C'`` already keeps
    the body inside the polygon), its separation floor stays the robot's.

    Returns
    -------
    dict
        ``worst_time_to_converge`` [s] (``inf`` if some start set did not converge),
        ``min_body_clearance_m``, ``min_pair_distance_m`` (closest two centres),
        ``min_D_ratio``, ``crossed`` (count), ``max_v``, ``max_omega``, ``max_wheel``,
        ``not_converged`` (count; 0 when the run was aborted), ``worst_start`` (per
        constraint, the index of the start set that is worst for it) and the per-start
        outcome (``per_start``).
    """
    from mobius_formation.sim.sampled import sampled_batch

    x, y, th = starts.poses(problem)
    run_profile = profile
    if safety_filter is not None and arena is not None:
        safety_filter = replace(safety_filter, min_separation_m=safety_filter.separation(profile))
        run_profile = replace(profile, radius_m=0.0)
    o = sampled_batch(
        problem,
        x,
        y,
        th,
        run_profile,
        rate_hz,
        horizon,
        latency_s=latency_s,
        substeps=substeps,
        arena=arena,
        abort_below=abort_below,
        faults=faults,
        seeds=None if faults is None else fault_seed + np.arange(x.shape[0]),
        safety_filter=safety_filter,
    )
    ttc = o.time_to_converge
    conv = np.isfinite(ttc)
    crossed = np.isfinite(o.crossed_at)
    pair = o.min_pair_distance_m
    worst = {
        "margin": int(np.argmin(o.min_body_clearance_m)),
        "crossed": int(np.argmax(crossed)),
        "speed": int(np.argmax(o.max_v)),
        "turn_rate": int(np.argmax(o.max_omega)),
        "wheel": int(np.argmax(o.max_wheel)),
        "not_converged": int(np.argmin(conv)) if not conv.all() else int(np.argmax(ttc)),
        "separation": int(np.argmin(pair)),
    }
    return {
        "worst_time_to_converge": float(np.max(ttc)) if conv.all() else math.inf,
        "median_time_to_converge": float(np.median(ttc)) if conv.all() else math.inf,
        "min_body_clearance_m": float(o.min_body_clearance_m.min()),
        "min_fence_clearance_m": float(o.min_fence_clearance_m.min()),
        "min_pair_distance_m": float(pair.min()),
        "min_D_ratio": float(o.min_D_ratio.min()),
        "crossed": int(crossed.sum()),
        "max_v": float(o.max_v.max()),
        "max_omega": float(o.max_omega.max()),
        "max_wheel": float(o.max_wheel.max()),
        "not_converged": 0 if o.aborted_at is not None else int((~conv).sum()),
        "aborted_at": o.aborted_at,
        "filter_ticks": None if o.filter_ticks is None else int(o.filter_ticks.sum()),
        "filter_infeasible_ticks": (
            None if o.filter_ticks is None else int(o.filter_infeasible_ticks.sum())
        ),
        "worst_start": worst,
        "per_start": o,
    }


CONSTRAINTS = ("margin", "crossed", "speed", "turn_rate", "wheel", "not_converged", "separation")

#: What to relax when a constraint fails (``TuneResult.reason``).
RELAX = {
    "margin": "a smaller --margin, a smaller orbit, or a lower orbit speed (less overshoot)",
    "crossed": "a higher --rate or a lower orbit speed (the barrier is crossed between ticks)",
    "speed": "a lower orbit speed or a narrower speed band delta_S",
    "turn_rate": "a lower orbit speed or barrier rate (the turn-rate law asks for more)",
    "wheel": "a lower orbit speed",
    "not_converged": "a longer --horizon (or a higher orbit speed, which the robot limits cap)",
    "separation": (
        "a smaller --separation, fewer robots or a larger orbit; a synchronization or "
        "balancing target puts robots together (control.spacing = 'even' keeps them apart at "
        "steady state), and the unfiltered transient from random starts can too"
    ),
}


def _violations(
    ev: dict, profile: RobotProfile, margin: float, separation: float = 0.0
) -> list[float]:
    """Constraint values (:data:`CONSTRAINTS`), feasible when every one is ``<= 0``."""
    return [
        margin - ev["min_body_clearance_m"],
        float(ev["crossed"]),
        ev["max_v"] - profile.v_max,
        ev["max_omega"] - profile.omega_max,
        ev["max_wheel"] - profile.wheel_speed_max,
        float(ev["not_converged"]),
        separation - ev["min_pair_distance_m"] if separation > 0 else 0.0,
    ]


def _failing_starts(
    ev: dict, profile: RobotProfile, margin: float, separation: float = 0.0
) -> np.ndarray:
    """Indices of the start sets of :func:`evaluate`'s ``ev`` that break some constraint of
    :func:`_violations` on their own (sorted)."""
    o = ev["per_start"]
    bad = (
        (o.min_body_clearance_m < margin)
        | np.isfinite(o.crossed_at)
        | (o.max_v > profile.v_max)
        | (o.max_omega > profile.omega_max)
        | (o.max_wheel > profile.wheel_speed_max)
    )
    if o.aborted_at is None:
        bad |= ~np.isfinite(o.time_to_converge)
    if separation > 0:
        bad |= o.min_pair_distance_m < separation
    return np.flatnonzero(bad)


def _trial_row(
    problem: Problem,
    profile: RobotProfile,
    starts: StartSets,
    params: dict,
    settings: dict,
) -> dict:
    """One trial, evaluated (in this process, a worker process or a Dask worker): the row of
    ``TuneResult.trials`` as plain JSON-able data."""
    row: dict = {**params}
    try:
        prob = _with(problem, params).replace(t_final=settings["horizon"])
    except ValueError as exc:  # geometry or gains out of range
        row.update(error=str(exc), feasible=False, violations=[1.0] * len(CONSTRAINTS))
        return row
    g = prob.gains
    row.update(s_d=g.s_d, delta_S=g.delta_S, kappa1=g.kappa1, kappa2=g.kappa2, K=g.K)
    row["predicted_time_to_converge"] = linearised_time_to_converge(prob, starts.error_fraction)
    ev = evaluate(
        prob,
        profile,
        starts,
        rate_hz=settings["rate_hz"],
        horizon=settings["horizon"],
        latency_s=settings["latency_s"],
        substeps=settings["substeps"],
        arena=settings.get("arena"),
        abort_below=settings["margin"] if settings["abort_early"] else None,
        safety_filter=settings.get("safety_filter"),
        faults=settings.get("faults"),
        fault_seed=settings.get("fault_seed", 0),
    )
    cons = _violations(ev, profile, settings["margin"], settings["separation"])
    for k, v in ev.items():
        if k == "per_start":
            continue
        row[k] = v if isinstance(v, dict) or v is None else float(v)
    row["violations"] = [float(c) for c in cons]
    row["feasible"] = all(c <= 0 for c in cons)
    return row


@dataclass
class TuneResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    best : Problem or None
        The fastest feasible gains (``None`` if no trial met every constraint).
    best_eval : dict or None
        :func:`evaluate` of ``best`` on the full start set.
    trials : pandas.DataFrame
        Every finished trial: physical parameters, raw gains, worst time to converge, worst
        body clearance and pair distance, constraints, ``feasible``.
    pareto : pandas.DataFrame
        Non-dominated trials (body clearance vs time to converge) among those meeting every
        constraint except the margin.
    reason : str
        Why no gains were found, if so: per constraint the trials that failed it and the start
        set that failed it worst, and what to relax.
    wall_time_s : float
    failures : dict
        Per constraint: ``{"trials": count, "start": label of the worst start set}``.
    starts : StartSets or None
        The start sets used (with the separation they were drawn for).
    safety_filter : SafetyFilter or None
        The filter the trials ran with, as given (before any fault widening).
    faults : FaultModel or None
        The faults the trials ran under.
    """

    best: Problem | None
    best_eval: dict | None
    trials: object
    pareto: object
    reason: str = ""
    wall_time_s: float = 0.0
    info: dict = field(default_factory=dict)
    failures: dict = field(default_factory=dict)
    starts: StartSets | None = None
    safety_filter: object = None
    faults: object = None


def precheck(
    problem: Problem,
    profile: RobotProfile,
    margin: float,
    arena,
    tune_orbit: bool,
    separation: float = 0.0,
):
    """Refuse a margin or a separation no gains can give (:class:`TuneError` naming
    ``--margin`` or ``--separation``)."""
    if not (math.isfinite(margin) and margin >= 0):
        raise TuneError(f"must be a finite number of metres >= 0, got {margin!r}", "--margin")
    if not (math.isfinite(separation) and separation >= 0):
        raise TuneError(
            f"must be a finite number of metres >= 0, got {separation!r}", "--separation"
        )
    geom = problem.geometry
    if separation > 0 and problem.n >= 2:
        from mobius_formation.analysis.separation import steady_state_spacing

        sp = steady_state_spacing(
            geom, problem.n, problem.pattern, phase_offsets=problem.phase_offsets
        )
        if sp.collapses or (
            sp.guaranteed_m < separation and (problem.pattern != "balancing" or problem.n <= 3)
        ):
            raise TuneError(
                f"infeasible: {sp.explanation}; no gains keep centres {separation:g} m apart "
                "at steady state (use a spaced target: control.spacing = 'even', or lower it)",
                "--separation",
            )
        if sp.splay_m is not None and sp.splay_m < separation:
            raise TuneError(
                f"infeasible: even evenly spaced robots on this orbit are only {sp.splay_m:.4g} "
                f"m apart (< {separation:g} m); lower it or enlarge the orbit",
                "--separation",
            )
    if arena is not None:
        c, R = arena.fence_circle()
        # a body on C' is body_offset - robot_radius = safety_distance from the walls at least
        best = R + arena.safety_distance - (0.3 * R if tune_orbit else 0.0)
        orbit_margin = arena.orbit_body_clearance(geom.orbit_center, geom.orbit_radius)
    else:
        # body clearance of a robot on the orbit: distance orbit -> C' minus the radius
        d = geom.fence_radius - abs(geom.fence_center - geom.orbit_center) - geom.orbit_radius
        if geom.nesting != "geofence":
            d = abs(geom.fence_center - geom.orbit_center) - geom.orbit_radius - geom.fence_radius
            d = min(
                d,
                geom.orbit_radius - abs(geom.fence_center - geom.orbit_center) - geom.fence_radius,
            )
        orbit_margin = d - profile.radius_m
        best = orbit_margin
    if not tune_orbit and orbit_margin < margin:
        raise TuneError(
            f"infeasible: a robot on the orbit itself has body clearance {orbit_margin:.4g} m "
            f"< {margin:g} m, so no gains can keep {margin:g} m once the formation has "
            f"converged (short by {margin - orbit_margin:.4g} m); lower the margin, shrink "
            "the orbit or use --tune-orbit",
            "--margin",
        )
    if tune_orbit and best < margin:
        raise TuneError(
            f"infeasible: even the smallest orbit tried keeps bodies only {best:.4g} m from "
            f"the walls (< {margin:g} m)",
            "--margin",
        )


# ------------------------------------------------------------------ where trials run
def parse_dask(spec: str) -> tuple[str, int | str]:
    """``local:N`` -> ``("local", N)``; ``tcp://host:port`` (or ``tls://``, ``ws://``, ...)
    -> ``("address", spec)``.

    Raises
    ------
    TuneError
        Field ``--dask``.
    """
    if spec.startswith("local:"):
        try:
            n = int(spec[len("local:") :])
            if n < 1:
                raise ValueError
        except ValueError:
            raise TuneError(
                f"expected local:N with N >= 1 worker processes, got {spec!r}", "--dask"
            ) from None
        return "local", n
    if "://" in spec and spec.split("://", 1)[1]:
        return "address", spec
    raise TuneError(
        f"expected local:N or a scheduler address such as tcp://host:8786, got {spec!r}",
        "--dask",
    )


def connect_dask(spec: str):
    """A ``distributed.Client`` for ``spec`` (:func:`parse_dask`), by the sweeps' helper
    (:func:`mobius_formation.design.sweep.parse_dask`): a new ``LocalCluster`` of N
    single-threaded worker processes, or the scheduler at the address.

    Raises
    ------
    TuneError
        Field ``--dask``: distributed not installed, or no scheduler answers.
    """
    from mobius_formation.design.sweep import SweepError
    from mobius_formation.design.sweep import parse_dask as connect

    parse_dask(spec)
    try:
        client, _cluster = connect(spec)
    except SweepError as exc:
        why = "; ".join(m for _, m in exc.errors)
        raise TuneError(
            f"{why}; start a scheduler (dask scheduler) or use local:N", "--dask"
        ) from None
    return client


def _default_separation(profile: RobotProfile) -> float:
    from mobius_formation.analysis.separation import contact_distance

    return contact_distance(profile.radius_m) if profile.radius_m > 0 else 0.0


def filter_by_default(problem: Problem, profile: RobotProfile, separation: float | None) -> bool:
    """Whether the tuner's command runs its trials through the QP safety filter when neither
    ``--safety-filter`` nor ``--no-safety-filter`` is given: when two or more robots must keep
    a separation (``separation`` [m], ``None``: the default, body contact ``2 radius``).

    Gains alone do not keep robots apart in the transient from random starts (measured on
    every random arena, bench/RESULTS.md, "Gain tuner on random arenas"), so a tuner asked for
    a separation tunes the loop that keeps it: ``robots --safety-filter``.
    """
    sep = _default_separation(profile) if separation is None else float(separation)
    return problem.n >= 2 and sep > 0


def _space(trial, problem, profile, settings) -> dict:
    """Suggest one trial's physical parameters (and the orbit radius with ``tune_orbit``)."""
    p: dict = {}
    prob = problem
    if settings["tune_orbit"]:
        R = problem.geometry.fence_radius
        p["orbit_radius"] = trial.suggest_float("orbit_radius", 0.3 * R, 0.95 * R)
        prob = _concentric(problem, p["orbit_radius"])
    box = search_box(prob, profile, rate_hz=settings["rate_hz"], horizon=settings["horizon"])
    for name in PHYSICAL:
        lo, hi, log_scale = box[name]
        p[name] = trial.suggest_float(name, lo, hi, log=log_scale)
    return p


def _settings_key(problem, profile, sub: StartSets, settings: dict) -> dict:
    """What a stored study must match to be resumed (JSON-able)."""
    if sub.seeds:
        starts = [int(s) for s in sub.seeds]
    else:
        starts = [float(np.round(np.sum(a), 9)) for a in (sub.x, sub.y, sub.theta)]
    keep = ("margin", "rate_hz", "horizon", "latency_s", "substeps", "separation", "tune_orbit")
    filt, fm = settings.get("safety_filter"), settings.get("faults")
    return {
        "scenario": problem.name,
        "n": problem.n,
        "profile": profile.name,
        "starts": starts,
        "error_fraction": sub.error_fraction,
        **{k: settings[k] for k in keep},
        "safety_filter": None if filt is None else filt.summary(),
        "faults": None if fm is None else fm.summary(),
    }


def _failures(df, starts: StartSets) -> dict:
    """Per constraint: how many trials failed it, and the start set most often worst for it."""
    out: dict = {}
    if not len(df):
        return out
    V = np.array(df["violations"].tolist(), dtype=float)
    for i, name in enumerate(CONSTRAINTS):
        bad = V[:, i] > 0
        if not bad.any():
            continue
        ws = [r.get(name) for r in df["worst_start"][bad] if isinstance(r, dict) and name in r]
        entry = {"trials": int(bad.sum())}
        if ws:
            b = int(np.bincount(np.asarray(ws, dtype=int)).argmax())
            entry["start"] = starts.label(b)
        out[name] = entry
    return out


def _reason(df, failures: dict, horizon: float) -> str:
    if not len(df):
        return "no trial finished"
    parts = []
    for name, f in sorted(failures.items(), key=lambda kv: -kv[1]["trials"]):
        where = f" (worst: {f['start']})" if "start" in f else ""
        parts.append(f"{name} failed in {f['trials']} of {len(df)} trials{where}")
    text = "no trial met every constraint: " + "; ".join(parts)
    if failures:
        top = max(failures, key=lambda k: failures[k]["trials"])
        text += f". Relax: {RELAX[top]}"
    if "predicted_time_to_converge" in df:
        fastest = float(np.nanmin(df["predicted_time_to_converge"].to_numpy(float)))
        if fastest > horizon:
            text += (
                f". The linearisation predicts no trial converges within the {horizon:g}-s "
                f"horizon (fastest predicted {fastest:.4g} s): give --horizon >= {fastest:.4g}"
            )
    return text


def _open_study(optuna, storage, sampler, seed, trials):
    if sampler == "tpe":
        smp = optuna.samplers.TPESampler(
            seed=seed, multivariate=True, n_startup_trials=min(10, trials), constant_liar=True
        )
    else:
        smp = optuna.samplers.RandomSampler(seed=seed)
    st = None
    if storage is not None:
        p = Path(storage)
        if not p.parent.is_dir():
            raise TuneError(f"folder {p.parent} does not exist", "--storage")
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        try:
            st = JournalStorage(JournalFileBackend(str(p)))
        except Exception as exc:  # noqa: BLE001 - any failure to open is a bad file
            raise TuneError(f"{p}: cannot open as an Optuna journal ({exc})", "--storage") from None
    return optuna.create_study(
        study_name="mobius-formation-tune",
        storage=st,
        directions=["minimize", "minimize"],
        sampler=smp,
        load_if_exists=True,
    )


def tune(
    problem: Problem,
    profile: RobotProfile,
    starts: StartSets,
    *,
    margin: float = 0.05,
    rate_hz: float = 50.0,
    horizon: float | None = None,
    latency_s: float = 0.0,
    trials: int = 40,
    search_starts: int | None = 16,
    substeps: int = 4,
    tune_orbit: bool = False,
    seed: int = 0,
    timeout_s: float | None = None,
    arena=None,
    progress: bool = False,
    abort_early: bool = True,
    log=None,
    sampler: str = "tpe",
    separation: float | None = None,
    jobs: int = 1,
    dask: str | None = None,
    storage: str | Path | None = None,
    confirm_substeps: int = 10,
    safety_filter=None,
    faults=None,
) -> TuneResult:
    """Search gains in physical terms (and optionally the orbit radius); see the module
    docstring.

    Parameters
    ----------
    problem : Problem
        Base scenario (geometry, graph, pattern).
    profile : RobotProfile
    starts : StartSets
    margin : float
        Required body clearance to the walls [m], worst case.
    rate_hz, latency_s : float
        Loop rate [Hz] and command latency [s] of the sampled loop.
    horizon : float or None
        Convergence must happen within this [s] (default ``problem.t_final``).
    trials : int
        Optuna trials (a resumed study runs until it holds this many finished trials).
    search_starts : int or None
        Trials evaluate the first this many start sets (all if ``None``); the winner is then
        checked on every start set and, if it fails there, the next best is tried.
    substeps : int
        Substeps per tick at which margins are measured during the search (the final check
        uses ``confirm_substeps``, 10 as the pre-flight).
    tune_orbit : bool
        Also search the orbit radius (concentric with ``C'``).
    seed : int
        Sampler seed.
    timeout_s : float or None
        Wall-time budget of the search (no new trial starts after it).
    arena : Arena or None
    progress : bool
        Unused (kept for callers); trials are reported through ``log``.
    abort_early : bool
        Stop a trial's simulation as soon as one start set crosses the barrier or comes
        closer than ``margin`` (it cannot be feasible).
    log : callable or None
        Called with each trial's row (a dict) as it finishes.
    sampler : str
        ``"tpe"`` (Optuna's multivariate TPE, the default) or ``"random"``.
    separation : float or None
        Reject trials whose sampled runs bring two robot centres closer than this [m]
        (default: ``2 radius`` of ``profile``, body contact; 0 turns it off).
    jobs : int
        Trials evaluated at once in local worker processes (1: in this process).
    dask : str or None
        ``local:N`` or a scheduler address ``tcp://host:port``: evaluate trials on Dask
        (``jobs`` is then the number of trials in flight, default the worker count).
    storage : path or None
        Optuna journal file: the study is stored there and a second call with the same
        settings resumes it.
    confirm_substeps : int
        Substeps of the winner's check on every start set.
    safety_filter : SafetyFilter or None
        Tune for the loop with the QP safety filter (the loop ``robots --safety-filter``
        runs): every trial's start sets run through it (its latency is ``latency_s`` unless
        it has a larger one; with ``faults``, its floors are widened by their bounds,
        :func:`~mobius_formation.robot.preflight.fault_tightened_filter`).
    faults : FaultModel or None
        Tune under a lab's faults: start set ``b`` draws its faults from seed ``seed + b``
        (``latency_s`` must be 0; the faults carry the command latency).

    Returns
    -------
    TuneResult

    Raises
    ------
    TuneError
        Bad input, naming the option, before any trial runs.
    """
    try:
        import optuna
    except ImportError:
        raise TuneError(
            "the tuner needs optuna: pip install 'mobius-formation[tune]'", "tune"
        ) from None
    import pandas as pd

    if sampler not in ("tpe", "random"):
        raise TuneError(f"must be 'tpe' or 'random', got {sampler!r}", "sampler")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise TuneError(f"must be an integer >= 1, got {jobs!r}", "--jobs")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise TuneError(f"must be an integer >= 1, got {trials!r}", "--trials")
    horizon = problem.t_final if horizon is None else float(horizon)
    if not (math.isfinite(horizon) and horizon > 0):
        raise TuneError(f"must be > 0 s, got {horizon!r}", "--horizon")
    if dask is not None:
        parse_dask(dask)
    sep = _default_separation(profile) if separation is None else float(separation)
    precheck(problem, profile, margin, arena, tune_orbit, sep)
    if faults is not None and latency_s:
        raise TuneError(
            f"must be 0 with faults (their cmd_latency_s is the latency), got {latency_s}",
            "--latency",
        )
    if faults is not None:
        faults.check_rate(rate_hz)
    filt = safety_filter
    if filt is not None:
        from mobius_formation.robot.preflight import fault_tightened_filter

        if latency_s > filt.latency_s:
            filt = replace(filt, latency_s=latency_s)
        filt = fault_tightened_filter(filt, faults, profile)
    search_box(problem, profile, rate_hz=rate_hz, horizon=horizon)  # --horizon too short?
    import dataclasses

    starts = dataclasses.replace(starts, min_separation=sep)
    sub = starts if search_starts is None else starts.subset(min(search_starts, starts.count))
    sx, sy, _ = sub.poses(problem)  # a start set that cannot keep the separation: refused now
    if sep > 0 and not starts.seeds and problem.n >= 2:
        from mobius_formation.analysis.separation import min_pair_distance

        d0 = min_pair_distance(sx, sy).distance_m
        if (d0 < sep).any():
            b = int(np.argmin(d0))
            raise TuneError(
                f"start set {b} already has two robot centres {d0[b]:.4g} m apart, closer than "
                f"the separation {sep:g} m: no gains can keep it",
                "--starts",
            )
    settings = {
        "margin": margin,
        "rate_hz": rate_hz,
        "horizon": horizon,
        "latency_s": latency_s,
        "substeps": substeps,
        "separation": sep,
        "tune_orbit": tune_orbit,
        "abort_early": abort_early,
        "arena": arena,
        "safety_filter": filt,
        "faults": faults,
        "fault_seed": seed,
    }
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = _open_study(optuna, storage, sampler, seed, trials)
    key = _settings_key(problem, profile, sub, settings)
    prev = study.user_attrs.get("settings")
    if prev is not None and prev != key:
        diff = sorted(k for k in key if prev.get(k) != key[k])
        raise TuneError(
            f"{storage} holds a study with other settings ({', '.join(diff)}); use another "
            "file to start a new study",
            "--storage",
        )
    base = problem.replace(t_final=horizon)
    firsts: list[tuple[dict, float]] = []
    if prev is None:
        study.set_user_attr("settings", key)
        pb = base
        if tune_orbit:
            R = problem.geometry.fence_radius
            r0 = min(max(problem.geometry.orbit_radius, 0.3 * R), 0.95 * R)
            pb = _concentric(base, r0)
        firsts = first_trials(
            pb, profile, rate_hz=rate_hz, horizon=horizon, error_fraction=starts.error_fraction
        )
        box = search_box(pb, profile, rate_hz=rate_hz, horizon=horizon)
        for params, _ in firsts:
            params = {k: min(max(v, box[k][0]), box[k][1]) for k, v in params.items()}
            if tune_orbit:
                params["orbit_radius"] = pb.geometry.orbit_radius
            study.enqueue_trial(params)
    else:  # resuming: trials left running by a killed search are failed, then re-run
        for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
            study.tell(t.number, state=optuna.trial.TrialState.FAIL)
    done = len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)))
    todo = max(0, trials - done)

    client = executor = None
    t0 = time.perf_counter()
    try:
        if dask is not None:
            client = connect_dask(dask)
            executor = client.get_executor(pure=False)
            slots = jobs if jobs > 1 else max(1, len(client.scheduler_info()["workers"]))
        elif jobs > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            executor = ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn"))
            slots = jobs
        else:
            slots = 1
        _ask_tell(study, todo, slots, executor, base, profile, sub, settings, timeout_s, t0, log)
    finally:
        if executor is not None:
            executor.shutdown(wait=True)
        if client is not None:
            cluster = client.cluster
            client.close()
            if cluster is not None:
                cluster.close()
    search_time = time.perf_counter() - t0

    rows = [
        {"trial": t.number, **t.user_attrs["row"]}
        for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        if "row" in t.user_attrs
    ]
    df = pd.DataFrame(rows)
    info = {
        "margin": margin,
        "separation": sep,
        "rate_hz": rate_hz,
        "horizon": horizon,
        "latency_s": latency_s,
        "trials": len(df),
        "search_starts": sub.count,
        "starts": starts.count,
        "profile": profile.name,
        "safety_filter": None if filt is None else filt.summary(),
        "faults": None if faults is None else faults.summary(),
        "fault_seed": seed,
        "search_time_s": search_time,
        "first_trials": [{**p, "predicted_time_to_converge": t} for p, t in firsts],
        "first_feasible_trial": (
            int(df.loc[df["feasible"], "trial"].min()) if len(df) and df["feasible"].any() else None
        ),
    }
    if not len(df):
        return TuneResult(
            None, None, df, df, "no trial finished", search_time, info, {}, starts,
            safety_filter, faults,
        )  # fmt: skip
    fails = _failures(df, sub)
    # the Pareto front among trials meeting every constraint but the margin
    V = np.array(df["violations"].tolist(), dtype=float)
    ok_other = (
        pd.Series(
            (V[:, [i for i, c in enumerate(CONSTRAINTS) if c != "margin"]] <= 0).all(axis=1),
            index=df.index,
        )
        & df["worst_time_to_converge"].notna()
    )
    cand = df[ok_other].sort_values(
        ["worst_time_to_converge", "min_body_clearance_m"], ascending=[True, False]
    )
    front, best_c = [], -math.inf
    for _, r in cand.iterrows():
        if r["min_body_clearance_m"] > best_c:
            front.append(r)
            best_c = r["min_body_clearance_m"]
    pareto = pd.DataFrame(front).reset_index(drop=True) if front else df.iloc[:0]
    # winner: fastest feasible on the search set, confirmed on every start set.  Every
    # feasible trial is a candidate, fastest first; the start sets that failed a faster one
    # ("hard") screen each later one before its full run (a few start sets instead of all)
    best, best_eval, reason = None, None, ""
    feas = df[df["feasible"]].sort_values("worst_time_to_converge")
    pnames = list(PHYSICAL) + (["orbit_radius"] if tune_orbit else [])
    confirm_fails: dict = {}
    hard: list[int] = []
    confirmed: list[dict] = []

    def run(prob, which):
        return evaluate(
            prob,
            profile,
            which,
            rate_hz=rate_hz,
            horizon=horizon,
            latency_s=latency_s,
            substeps=confirm_substeps,
            arena=arena,
            safety_filter=settings["safety_filter"],
            faults=faults,
            fault_seed=seed,
        )

    for _, r in feas.iterrows():
        params = {k: float(r[k]) for k in pnames}
        prob = _with(base, params)
        if hard:
            ev_h = run(prob, starts.pick(hard))
            cons = _violations(ev_h, profile, margin, sep)
            if any(c > 0 for c in cons):
                confirmed.append({"trial": int(r["trial"]), "run": "screen", "passed": False})
                for i, name in enumerate(CONSTRAINTS):
                    if cons[i] > 0:
                        confirm_fails.setdefault(
                            name, starts.label(hard[ev_h["worst_start"][name]])
                        )
                continue
        ev = run(prob, starts)
        cons = _violations(ev, profile, margin, sep)
        ok = all(c <= 0 for c in cons)
        confirmed.append({"trial": int(r["trial"]), "run": "full", "passed": ok})
        if ok:
            best, best_eval = prob, ev
            info["winner_trial"] = int(r["trial"])
            break
        for i, name in enumerate(CONSTRAINTS):
            if cons[i] > 0:
                confirm_fails.setdefault(name, starts.label(ev["worst_start"][name]))
        hard = sorted(set(hard) | {int(b) for b in _failing_starts(ev, profile, margin, sep)})
    info["confirmed"] = confirmed
    if best is None:
        if feas.empty:
            reason = _reason(df, fails, horizon)
        else:
            what = "; ".join(f"{k} (worst: {v})" for k, v in confirm_fails.items())
            relax = RELAX[next(iter(confirm_fails))] if confirm_fails else "a smaller margin"
            n_full = sum(c["run"] == "full" for c in confirmed)
            reason = (
                f"all {len(feas)} feasible trials failed on the full {starts.count} start sets "
                f"({n_full} run on all of them, {len(feas) - n_full} screened out on the "
                f"{len(hard)} start sets that failed the faster ones): {what}. Relax: search "
                f"on more start sets (--search-starts), or {relax}"
            )
    return TuneResult(
        best, best_eval, df, pareto, reason, time.perf_counter() - t0, info, fails, starts,
        safety_filter, faults,
    )  # fmt: skip


def _ask_tell(study, todo, slots, executor, problem, profile, sub, settings, timeout_s, t0, log):
    """Run ``todo`` trials, ``slots`` at a time: ask in this process, evaluate here or on the
    executor, tell the result (constraints, the row as a user attribute)."""
    from concurrent.futures import FIRST_COMPLETED, wait

    import optuna

    def finish(trial, row):
        for name, v in zip(CONSTRAINTS, row["violations"], strict=True):
            trial.set_constraint(name, float(v))
        trial.set_user_attr("row", row)
        ttc = row.get("worst_time_to_converge", math.inf)
        clear = row.get("min_body_clearance_m", -math.inf)
        values = [
            ttc if math.isfinite(ttc) else 2 * settings["horizon"],
            -clear if math.isfinite(clear) else 1e9,
        ]
        study.tell(trial, values)
        if log is not None:
            log({"trial": trial.number, **row})

    asked = 0
    pending: dict = {}
    while asked < todo or pending:
        timed_out = timeout_s is not None and time.perf_counter() - t0 > timeout_s
        while asked < todo and len(pending) < slots and not timed_out:
            trial = study.ask()
            params = _space(trial, problem, profile, settings)
            asked += 1
            if executor is None:
                finish(trial, _trial_row(problem, profile, sub, params, settings))
                break
            fut = executor.submit(_trial_row, problem, profile, sub, params, settings)
            pending[fut] = trial
        if timed_out and not pending:
            break
        if not pending:
            continue
        finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
        for fut in finished:
            trial = pending.pop(fut)
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - a failed trial is recorded, not fatal
                trial.set_user_attr("error", f"{type(exc).__name__}: {exc}")
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
                continue
            finish(trial, row)


def tuned_scenario(base: dict, best: Problem, starts: StartSets, info: dict) -> dict:
    """The base scenario mapping with the tuned gains, orbit and the first start set."""
    import copy

    data = copy.deepcopy(base)
    g = best.gains
    data["name"] = f"{base.get('name', 'scenario')}-tuned"
    data["description"] = (
        f"tuned for {info['profile']} at {info['rate_hz']:g} Hz, body margin "
        f">= {info['margin']:g} m over {info['starts']} start sets"
        + (
            " in the loop with the safety filter (run robots/preflight with --safety-filter)"
            if info.get("safety_filter")
            else ""
        )
        + (f" under faults {info['faults']['name']!r}" if info.get("faults") else "")
    )
    data.setdefault("control", {}).update(
        s_d=g.s_d, delta_S=g.delta_S, kappa1=g.kappa1, kappa2=g.kappa2, K=g.K
    )
    geo = data.setdefault("geometry", {})
    geo["orbit_radius"] = best.geometry.orbit_radius
    if "fence_polygon" not in geo or "orbit_center" in geo:
        c = best.geometry.orbit_center
        geo["orbit_center"] = [c.real, c.imag]
    x, y, th = starts.subset(1).poses(best)
    from mobius_formation.model.control import Controller  # noqa: F401  (speed: s_d on the spot)

    r = best.geometry.to_normalised(x[0] + 1j * y[0])
    v = g.s_d * best.geometry.orbit_radius / np.abs(best.geometry.f_prime(r))
    data["agents"] = {
        "x": x[0].tolist(),
        "y": y[0].tolist(),
        "v": v.tolist(),
        "theta_deg": np.degrees(th[0]).tolist(),
    }
    data.setdefault("simulation", {})["t_final"] = info["horizon"]
    return data


def random_lab_arena(
    seed: int,
    *,
    sides: tuple[int, int] = (5, 8),
    robots: tuple[int, int] = (3, 8),
    horizon: float = 240.0,
    robot_radius: float = 0.07,
    safety_distance: float = 0.02,
) -> dict:
    """A random lab arena as a scenario mapping (for the tuner's measurement and tests).

    An irregular convex polygon of ``sides`` vertices (inclusive range) on an ellipse of
    semi-axes 1.3-2.0 m and 0.9-1.5 m, rotated, with vertex angles jittered by up to a third
    of their spacing; ``robots`` robots (inclusive range) of ``robot_radius`` on a ring graph
    with offset synchronization at even spacing (``control.spacing = "even"``, a target that
    keeps the robots apart); the orbit of radius 0.4-0.7 of ``C'``'s, its centre moved off
    ``C'``'s by 15-50 % of the room between them in a random direction; ``t_final =
    horizon``.  The gains are the arena example's (``examples/arena-rectangle.toml``), which
    the tuner does not start from.
    """
    from mobius_formation.config.arena import arena_from_geometry_table

    rng = np.random.default_rng([int(seed), 25])
    k = int(rng.integers(sides[0], sides[1] + 1))
    n = int(rng.integers(robots[0], robots[1] + 1))
    a, b = rng.uniform(1.3, 2.0), rng.uniform(0.9, 1.5)
    ang = 2 * np.pi * (np.arange(k) + rng.uniform(-1 / 3, 1 / 3, k)) / k
    rot = np.exp(1j * rng.uniform(0, np.pi))
    centre = complex(*rng.uniform(1.0, 3.0, 2))
    pts = centre + rot * (a * np.cos(ang) + 1j * b * np.sin(ang))
    geo: dict = {
        "fence_polygon": [[round(float(p.real), 6), round(float(p.imag), 6)] for p in pts],
        "robot_radius": robot_radius,
        "safety_distance": safety_distance,
    }
    c, R = arena_from_geometry_table(geo).fence_circle()
    r_d = R * rng.uniform(0.4, 0.7)
    off = (R - r_d) * rng.uniform(0.15, 0.5)
    oc = c + off * np.exp(1j * rng.uniform(-np.pi, np.pi))
    geo["orbit_center"] = [round(float(oc.real), 6), round(float(oc.imag), 6)]
    geo["orbit_radius"] = round(float(r_d), 6)
    return {
        "name": f"lab-arena-{seed}",
        "description": (
            f"random lab arena, seed {seed}: {k}-sided convex polygon, {n} robots, orbit "
            f"{off:.3g} m off the centre of C' (mobius_formation.design.tune.random_lab_arena)"
        ),
        "geometry": geo,
        "graph": {"kind": "ring"},
        "control": {
            "pattern": "synchronization",
            "spacing": "even",
            "s_d": 0.06,
            "delta_S": 0.05,
            "kappa1": 0.004,
            "kappa2": 10.0,
            "K": -0.04,
        },
        "agents": {"random": {"count": n, "seed": int(seed)}},
        "simulation": {"t_final": float(horizon)},
    }

"""Gain tuner: the fastest formation whose robots keep a body margin in the *sampled* loop.

The paper sets its gains "empirically" and names choosing gains for safety margins and actuator
limits as future work.  :func:`tune` searches ``(kappa1, kappa2, K, s_d, delta_S)`` -- and,
optionally, the orbit radius (concentric with ``C'``, the placement with the most clearance)
-- to minimise the worst-case time to converge over a set of start poses, subject to, for every
start set (worst case), in the pre-flight's sampled-data loop (:mod:`mobius_formation.sim.sampled`:
ZOH at ``rate_hz``, command latency, saturation):

* closest approach of a robot *body* to the walls ``>= margin`` [m] (to the polygon's edges
  for an arena, else to ``C'`` minus the robot radius);
* the barrier never crossed and the speed barrier kept;
* requested forward speed, turn rate and wheel speeds within the robot's limits;
* converged within the horizon (orbit error ``<= 5 %`` of ``r_d`` and ``|q|`` within 0.01 of
  its target, as ``simulate``).

The search is Optuna's multi-objective TPE (objectives: worst time to converge, minus worst body
clearance; constraints as above), so the trials also give the Pareto front of margin against
time to converge.  Search parameters: ``kappa1`` in ``[1e-3, 1]``, ``kappa2`` in
``[0.1, 50]``, ``|K|`` in ``[1e-3, 1]`` (log scales; sign from the pattern), ``s_d`` such that
the orbit speed stays within ``[0.05, 0.6] v_max``, ``delta_S = f s_d`` with ``f`` in
``[0.2, 0.95]`` (Corollary 1 needs ``delta_S <= s_d``), ``r_d`` in ``[0.3, 0.95] R'``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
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
    "tune",
    "evaluate",
    "search_box",
]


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
    for the geometry at hand (so they stay feasible when the orbit is tuned too).
    The loop's initial speed state is ``s_d`` (zero speed error) for every robot.
    """

    x: np.ndarray | None = None
    y: np.ndarray | None = None
    theta: np.ndarray | None = None
    seeds: tuple[int, ...] = ()
    error_fraction: float = 0.6

    @property
    def count(self) -> int:
        return len(self.seeds) if self.seeds else int(self.x.shape[0])

    def poses(self, problem: Problem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``x, y, theta`` arrays ``(B, N)`` for this problem's geometry."""
        if not self.seeds:
            return self.x, self.y, self.theta
        xs, ys, ts = [], [], []
        for s in self.seeds:
            st = random_feasible_state(
                problem.geometry, problem.gains, problem.n, s, self.error_fraction
            )
            xs.append(st.x)
            ys.append(st.y)
            ts.append(st.theta)
        return np.stack(xs), np.stack(ys), np.stack(ts)

    def subset(self, k: int) -> StartSets:
        if self.seeds:
            return StartSets(seeds=self.seeds[:k], error_fraction=self.error_fraction)
        return StartSets(self.x[:k], self.y[:k], self.theta[:k])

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


def _orbit_speed_factor(geom: Geometry) -> tuple[float, float]:
    """Min and max of ``r_d / |f'(z)|`` over the orbit: physical speed per unit ``s``."""
    z = np.exp(1j * np.linspace(0, 2 * np.pi, 721))
    k = geom.orbit_radius / np.abs(geom.f_prime(z))
    return float(k.min()), float(k.max())


def search_box(
    problem: Problem, profile: RobotProfile, orbit_radius: float | None = None
) -> dict[str, tuple[float, float, bool]]:
    """The gain search space of :func:`tune`: ``name -> (low, high, log_scale)``.

    ``kappa1`` in ``[1e-3, 1]``, ``kappa2`` in ``[0.1, 50]``, ``|K|`` in ``[1e-3, 1]`` (log
    scales), ``s_d`` such that the physical speed on the orbit stays within ``[0.05, 0.6]
    v_max`` of ``profile`` (log scale; on ``problem``'s orbit, or on the orbit of radius
    ``orbit_radius`` [m] concentric with ``C'`` when the orbit is tuned too) and the fraction
    ``delta_S / s_d`` in ``[0.2, 0.95]`` (Corollary 1 needs ``delta_S <= s_d``).
    """
    if orbit_radius is None:
        kmin, kmax = _orbit_speed_factor(problem.geometry)
    else:  # concentric: r_d / |f'| = r_d on the whole orbit
        kmin = kmax = orbit_radius
    return {
        "kappa1": (1e-3, 1.0, True),
        "kappa2": (0.1, 50.0, True),
        "K_abs": (1e-3, 1.0, True),
        "s_d": (0.05 * profile.v_max / kmin, 0.6 * profile.v_max / kmax, True),
        "delta_S_fraction": (0.2, 0.95, False),
    }


def _with(problem: Problem, params: dict, arena_circle) -> Problem:
    geom = problem.geometry
    if "orbit_radius" in params:
        c, R = arena_circle
        geom = Geometry.from_circles(c, params["orbit_radius"], c, R, geom.root, geom.direction)
    sign = -1.0 if problem.pattern == "synchronization" else 1.0
    gains = Gains(
        params["s_d"],
        params["delta_S_fraction"] * params["s_d"],
        params["kappa1"],
        params["kappa2"],
        sign * params["K_abs"],
    )
    return problem.replace(geometry=geom, gains=gains)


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
) -> dict:
    """Worst case over the start sets of the sampled loop with ``problem``'s gains.

    Returns
    -------
    dict
        ``worst_time_to_converge`` [s] (``inf`` if some start set did not converge),
        ``min_body_clearance_m``, ``min_D_ratio``, ``crossed`` (count), ``max_v``,
        ``max_omega``, ``max_wheel``, ``not_converged`` (count) and the per-start arrays
        (``per_start``).
    """
    from mobius_formation.sim.sampled import sampled_batch

    x, y, th = starts.poses(problem)
    o = sampled_batch(
        problem,
        x,
        y,
        th,
        profile,
        rate_hz,
        horizon,
        latency_s=latency_s,
        substeps=substeps,
        arena=arena,
        abort_below=abort_below,
    )
    ttc = o.time_to_converge
    return {
        "worst_time_to_converge": float(np.max(ttc)) if np.isfinite(ttc).all() else math.inf,
        "median_time_to_converge": float(np.median(ttc)) if np.isfinite(ttc).all() else math.inf,
        "min_body_clearance_m": float(o.min_body_clearance_m.min()),
        "min_fence_clearance_m": float(o.min_fence_clearance_m.min()),
        "min_D_ratio": float(o.min_D_ratio.min()),
        "crossed": int(np.isfinite(o.crossed_at).sum()),
        "max_v": float(o.max_v.max()),
        "max_omega": float(o.max_omega.max()),
        "max_wheel": float(o.max_wheel.max()),
        "not_converged": int((~np.isfinite(ttc)).sum()),
        "aborted_at": o.aborted_at,
        "per_start": o,
    }


CONSTRAINTS = ("margin", "crossed", "speed", "turn_rate", "wheel", "not_converged")


def _constrain(trial, values: list[float]) -> None:
    for name, v in zip(CONSTRAINTS, values, strict=True):
        trial.set_constraint(name, float(v))


def _violations(ev: dict, profile: RobotProfile, margin: float) -> list[float]:
    """Constraint values, feasible when every one is ``<= 0``."""
    return [
        margin - ev["min_body_clearance_m"],
        float(ev["crossed"]),
        ev["max_v"] - profile.v_max,
        ev["max_omega"] - profile.omega_max,
        ev["max_wheel"] - profile.wheel_speed_max,
        float(ev["not_converged"]),
    ]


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
        Every trial: parameters, worst time to converge, worst body clearance, constraints.
    pareto : pandas.DataFrame
        Non-dominated trials (body clearance vs time to converge) among those meeting every
        constraint except the margin.
    reason : str
        Why no gains were found, if so.
    wall_time_s : float
    """

    best: Problem | None
    best_eval: dict | None
    trials: object
    pareto: object
    reason: str = ""
    wall_time_s: float = 0.0
    info: dict = field(default_factory=dict)


def precheck(problem: Problem, profile: RobotProfile, margin: float, arena, tune_orbit: bool):
    """Refuse a margin no gains can give (raises :class:`TuneError` naming ``--margin``)."""
    if not (math.isfinite(margin) and margin >= 0):
        raise TuneError(f"must be a finite number of metres >= 0, got {margin!r}", "--margin")
    geom = problem.geometry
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
) -> TuneResult:
    """Search gains (and optionally the orbit radius); see the module docstring.

    Parameters
    ----------
    problem : Problem
        Base scenario (geometry, graph, pattern; its gains seed the first trial).
    profile : RobotProfile
    starts : StartSets
    margin : float
        Required body clearance to the walls [m], worst case.
    rate_hz, latency_s : float
        Loop rate [Hz] and command latency [s] of the sampled loop.
    horizon : float or None
        Convergence must happen within this [s] (default ``problem.t_final``).
    trials : int
        Optuna trials.
    search_starts : int or None
        Trials evaluate the first this many start sets (all if ``None``); the winner is then
        checked on every start set and, if it fails there, the next best is tried.
    substeps : int
        Substeps per tick at which margins are measured during the search (the final check
        uses 10, as the pre-flight).
    tune_orbit : bool
        Also search the orbit radius (concentric with ``C'``).
    seed : int
        Sampler seed.
    timeout_s : float or None
        Wall-time budget of the search.
    arena : Arena or None
    progress : bool
        Optuna's progress bar.
    abort_early : bool
        Stop a trial's simulation as soon as one start set crosses the barrier or comes
        closer than ``margin`` (it cannot be feasible); such trials are reported with their
        clearance so far and ``aborted_at``.
    log : callable or None
        Called with each trial's row (a dict) as it finishes.
    sampler : str
        ``"tpe"`` (Optuna's multivariate TPE, the default) or ``"random"`` (Optuna's random
        sampler: the baseline of ``scripts/tune_compare.py``).

    Returns
    -------
    TuneResult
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
    precheck(problem, profile, margin, arena, tune_orbit)
    t0 = time.perf_counter()
    horizon = problem.t_final if horizon is None else float(horizon)
    geom = problem.geometry
    circle = (geom.fence_center, geom.fence_radius)
    sub = starts if search_starts is None else starts.subset(min(search_starts, starts.count))
    g0 = problem.gains

    def space(trial) -> dict:
        box = search_box(problem, profile)
        p = {}
        for name in ("kappa1", "kappa2", "K_abs", "orbit_radius", "s_d", "delta_S_fraction"):
            if name == "orbit_radius":  # s_d's range then depends on the radius drawn
                if not tune_orbit:
                    continue
                p[name] = trial.suggest_float(name, 0.3 * circle[1], 0.95 * circle[1])
                box = search_box(problem, profile, p[name])
                continue
            lo, hi, log_scale = box[name]
            p[name] = trial.suggest_float(name, lo, hi, log=log_scale)
        return p

    rows: list[dict] = []

    def objective(trial):
        params = space(trial)
        try:
            prob = _with(problem, params, circle).replace(t_final=horizon)
        except ValueError as exc:  # geometry or gains out of range
            _constrain(trial, [1.0] * 6)
            trial.set_user_attr("error", str(exc))
            return math.inf, math.inf
        ev = evaluate(
            prob,
            profile,
            sub,
            rate_hz=rate_hz,
            horizon=horizon,
            latency_s=latency_s,
            substeps=substeps,
            arena=arena,
            abort_below=margin if abort_early else None,
        )
        cons = _violations(ev, profile, margin)
        _constrain(trial, cons)
        row = {"trial": trial.number, **params}
        row.update({k: v for k, v in ev.items() if k != "per_start"})
        row["feasible"] = all(c <= 0 for c in cons)
        rows.append(row)
        if log is not None:
            log(row)
        ttc = ev["worst_time_to_converge"]
        return (ttc if math.isfinite(ttc) else 2 * horizon), -ev["min_body_clearance_m"]

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if sampler == "tpe":
        smp = optuna.samplers.TPESampler(
            seed=seed, multivariate=True, n_startup_trials=min(10, trials)
        )
    else:
        smp = optuna.samplers.RandomSampler(seed=seed)
    study = optuna.create_study(directions=["minimize", "minimize"], sampler=smp)
    # the scenario's own gains first (if inside the search box)
    first = {
        "kappa1": g0.kappa1,
        "kappa2": g0.kappa2,
        "K_abs": abs(g0.K),
        "s_d": g0.s_d,
        "delta_S_fraction": min(max(g0.delta_S / g0.s_d, 0.2), 0.95),
    }
    if tune_orbit:
        first["orbit_radius"] = min(max(geom.orbit_radius, 0.3 * circle[1]), 0.95 * circle[1])
    study.enqueue_trial(first, skip_if_exists=True)
    study.optimize(objective, n_trials=trials, timeout=timeout_s, show_progress_bar=progress)
    df = pd.DataFrame(rows)
    # Pareto front of (time to converge, body clearance) among trials meeting all the other
    # constraints
    ok_other = (
        (df["crossed"] == 0)
        & (df["not_converged"] == 0)
        & (df["max_v"] <= profile.v_max)
        & (df["max_omega"] <= profile.omega_max)
        & (df["max_wheel"] <= profile.wheel_speed_max)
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
    # winner: fastest feasible on the search set, confirmed on every start set (10 substeps)
    best, best_eval, reason = None, None, ""
    feas = df[df["feasible"]].sort_values("worst_time_to_converge")
    pnames = [k for k in first]
    for _, r in feas.head(5).iterrows():
        params = {k: float(r[k]) for k in pnames}
        prob = _with(problem, params, circle).replace(t_final=horizon)
        ev = evaluate(
            prob,
            profile,
            starts,
            rate_hz=rate_hz,
            horizon=horizon,
            latency_s=latency_s,
            substeps=10,
            arena=arena,
        )
        if all(c <= 0 for c in _violations(ev, profile, margin)):
            best, best_eval = prob, ev
            break
    if best is None:
        if feas.empty:
            bc = df["min_body_clearance_m"].max() if len(df) else math.nan
            reason = (
                f"no trial met every constraint (best worst-case body clearance {bc:.4g} m vs "
                f"margin {margin:g} m; {int(ok_other.sum())} of {len(df)} trials met the "
                "limits, no crossing and convergence)"
            )
        else:
            reason = "the feasible trials failed on the full start set"
    return TuneResult(
        best,
        best_eval,
        df,
        pareto,
        reason,
        time.perf_counter() - t0,
        {
            "margin": margin,
            "rate_hz": rate_hz,
            "horizon": horizon,
            "latency_s": latency_s,
            "trials": len(df),
            "search_starts": sub.count,
            "starts": starts.count,
            "profile": profile.name,
        },
    )


def tuned_scenario(base: dict, best: Problem, starts: StartSets, info: dict) -> dict:
    """The base scenario mapping with the tuned gains, orbit and the first start set."""
    import copy

    data = copy.deepcopy(base)
    g = best.gains
    data["name"] = f"{base.get('name', 'scenario')}-tuned"
    data["description"] = (
        f"tuned for {info['profile']} at {info['rate_hz']:g} Hz, body margin "
        f">= {info['margin']:g} m over {info['starts']} start sets"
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

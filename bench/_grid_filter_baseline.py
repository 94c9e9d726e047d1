"""BENCHMARK BASELINE ONLY -- not used by the library.

A verbatim copy (renamed) of the grid-search safety filter that
``mobius_formation.sim.safety_filter`` had before the QP filter replaced it (commit 8e93d74):
the fence barrier margin and the body clearance only, by a 1-D search over turn rates at
decreasing speeds.  ``python -m bench filter`` times it on the same inputs as the QP filter.
Do not import it from ``src/``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mobius_formation.config.robots import RobotProfile
from mobius_formation.model.control import Controller
from mobius_formation.model.unicycle import arc_step
from mobius_formation.sim.safety_filter import _omega_limit, checkpoint_times


@dataclass(frozen=True)
class GridSafetyFilter:
    """Settings of the sampled-data safety filter.

    Attributes
    ----------
    min_barrier_margin : float
        Floor of the predicted ``D_k / delta_T^2`` (default 0.002, twice the live safety
        stop's default ``SafetyConfig.min_barrier_margin``, so that the filter acts first;
        0.02 converges much worse on the paper's experiment).
    min_body_clearance_m : float
        Floor of the predicted body clearance [m]: geofence clearance of the robot's centre
        minus the profile's ``radius_m`` (default 0.002 m: the body stays inside ``C'``, with
        2 mm for the motion between checkpoints).
    latency_s : float
        Command latency bound [s]: a command sent at ``t`` acts from ``t + latency_s``.
    checkpoints : int
        Prediction times per tick (equally spaced over the tick, the last one at its end).
    horizon_s : float
        Look-ahead [s]: the candidate, held, must also keep the floors at ``horizon_points``
        further times up to this horizon (default 0: one tick only, which is all the
        guarantee needs; the ``decay_per_tick`` condition already keeps robots from grazing a
        floor).  A longer look-ahead makes the filter act earlier; on the paper's experiment
        it converged worse, so it is off by default.
    horizon_points : int
        Checkpoints between the end of the tick and ``horizon_s``.
    n_omega : int
        Turn rates on the search grid per candidate speed: the nominal one and offsets from it,
        log-spaced from ``1e-4`` to twice the turn-rate limit, both ways.
    speed_fractions : tuple of float
        Candidate speeds as fractions of the commanded speed, highest first (1.0 included).
    refine_rounds : int
        Rounds of refinement of the turn rate between the best grid point and the nominal
        command (each divides the interval by 16).
    decay_per_tick : float
        Discrete-time barrier condition: above its floor, a margin ``h`` (``D_k / delta_T^2``
        or the body clearance, minus the floor) may shrink by at most this fraction per tick,
        ``h(t + tau) >= (1 - decay) ** (tau / dt) h(t)``, so robots approach a floor
        geometrically instead of grazing it (grazing leaves no admissible command later).
    """

    min_barrier_margin: float = 0.002
    min_body_clearance_m: float = 0.002
    latency_s: float = 0.0
    checkpoints: int = 4
    horizon_s: float = 0.0
    horizon_points: int = 8
    n_omega: int = 41
    speed_fractions: tuple[float, ...] = (1.0, 0.8, 0.6, 0.4, 0.2, 0.0)
    refine_rounds: int = 3
    decay_per_tick: float = 0.2

    def __post_init__(self) -> None:
        for f in ("min_barrier_margin", "min_body_clearance_m", "latency_s"):
            val = getattr(self, f)
            if not (isinstance(val, int | float) and math.isfinite(val)):
                raise ValueError(f"safety_filter.{f}: must be a finite number, got {val!r}")
        if not 0 <= self.min_barrier_margin < 1:
            raise ValueError(
                "safety_filter.min_barrier_margin: must be in [0, 1), got "
                f"{self.min_barrier_margin}"
            )
        if not 0 < self.decay_per_tick <= 1:
            raise ValueError(
                f"safety_filter.decay_per_tick: must be in (0, 1], got {self.decay_per_tick}"
            )
        if self.latency_s < 0:
            raise ValueError(f"safety_filter.latency_s: must be >= 0 s, got {self.latency_s}")
        if not (math.isfinite(self.horizon_s) and self.horizon_s >= 0):
            raise ValueError(f"safety_filter.horizon_s: must be >= 0 s, got {self.horizon_s}")
        for f in ("checkpoints", "n_omega", "horizon_points"):
            if not (isinstance(getattr(self, f), int) and getattr(self, f) >= 1):
                raise ValueError(f"safety_filter.{f}: must be an integer >= 1")
        fr = tuple(float(a) for a in self.speed_fractions)
        if not fr or fr[0] != 1.0 or any(not 0 <= a <= 1 for a in fr):
            raise ValueError(
                "safety_filter.speed_fractions: must start with 1.0 and lie in [0, 1], "
                f"got {self.speed_fractions}"
            )


@dataclass
class GridFilterResult:
    """Outcome of :func:`filter_commands`, arrays of shape ``(N,)``.

    ``v, omega``: commands to publish; ``changed``: the filter replaced the command;
    ``infeasible``: no admissible candidate (best effort sent); ``D_nominal, D_filtered``,
    ``C_nominal, C_filtered``: worst predicted margin / body clearance [m] over the tick
    under the nominal and the sent command; ``D_floor, C_floor``: the floors applied.
    """

    v: np.ndarray
    omega: np.ndarray
    changed: np.ndarray
    infeasible: np.ndarray
    D_nominal: np.ndarray
    D_filtered: np.ndarray
    C_nominal: np.ndarray
    C_filtered: np.ndarray
    D_floor: np.ndarray
    C_floor: np.ndarray


def grid_filter_commands(
    filt: GridSafetyFilter,
    ctrl: Controller,
    profile: RobotProfile,
    x0,
    y0,
    yaw0,
    v_nom,
    w_nom,
    dt: float,
    active=None,
) -> GridFilterResult:
    """Replace commands whose predicted margins over the next tick fall below the floors.

    Parameters
    ----------
    filt : SafetyFilter
    ctrl : Controller
    profile : RobotProfile
    x0, y0, yaw0 : ndarray, shape (N,)
        Predicted pose when the new command takes effect (see :func:`predict_pose`).
    v_nom, w_nom : ndarray, shape (N,)
        Nominal commands (within the profile's limits) [m/s], [rad/s].
    dt : float
        Tick [s].
    active : ndarray of bool or None
        Robots to filter (others keep their command).

    Returns
    -------
    FilterResult
    """
    x0, y0, yaw0, v_nom, w_nom = (np.asarray(a, float) for a in (x0, y0, yaw0, v_nom, w_nom))
    n = x0.size
    active = np.ones(n, bool) if active is None else np.asarray(active, bool)
    times = checkpoint_times(filt, dt)
    decay = (1.0 - filt.decay_per_tick) ** (times / dt)  # (T,)
    mm0 = ctrl.margins(x0, y0, v_nom, yaw0)
    D0 = np.where(np.isfinite(mm0["D_ratio"]), mm0["D_ratio"], -np.inf)
    C0 = mm0["fence_clearance_m"] - profile.radius_m
    D_floor = np.minimum(filt.min_barrier_margin, D0)
    C_floor = np.minimum(filt.min_body_clearance_m, C0)
    # per-checkpoint bounds (T, N): geometric approach to the floor, or "no worse" below it
    # (below a floor, "no worse" up to a rounding-level tolerance)
    bD = (
        D_floor
        + np.maximum(D0 - D_floor, 0.0) * decay[:, None]
        - 1e-6 * (D0 < filt.min_barrier_margin)
    )
    bC = (
        C_floor
        + np.maximum(C0 - C_floor, 0.0) * decay[:, None]
        - 1e-9 * (C0 < filt.min_body_clearance_m)
    )

    def evaluate(sel, v, w):
        """Worst slack over the checkpoints for robots ``sel`` under candidates ``v, w``
        (shape ``(K, ...)``): ``(D slack, C slack, min D, min C)``; all checkpoints in one
        vectorised evaluation (last axis)."""
        extra = (1,) * (np.ndim(v) - 1)
        x, y, th = (a[sel].reshape((-1, *extra, 1)) for a in (x0, y0, yaw0))
        v3, w3 = np.asarray(v)[..., None], np.asarray(w)[..., None]
        xj, yj, thj = arc_step(x, y, th, v3, w3, times)
        mm = ctrl.margins(xj, yj, np.broadcast_to(v3, xj.shape), thj)
        d = np.where(np.isfinite(mm["D_ratio"]), mm["D_ratio"], -np.inf)
        c = mm["fence_clearance_m"] - profile.radius_m
        sd = (d - bD[:, sel].T.reshape((-1, *extra, times.size))).min(axis=-1)
        sc = (c - bC[:, sel].T.reshape((-1, *extra, times.size))).min(axis=-1)
        return sd, sc, d.min(axis=-1), c.min(axis=-1)

    alls = np.arange(n)
    sDn, sCn, Dn, Cn = evaluate(alls, v_nom, w_nom)
    ok_nom = (sDn >= 0) & (sCn >= 0)
    need = active & ~ok_nom
    v_out, w_out = v_nom.copy(), w_nom.copy()
    Dout, Cout = Dn.copy(), Cn.copy()
    infeasible = np.zeros(n, bool)
    if need.any():
        idx = np.flatnonzero(need)
        K = idx.size
        fr = np.asarray(filt.speed_fractions, float)
        vc = v_nom[idx, None] * fr[None, :]  # (K, F)
        vc = np.where(vc > 0, np.maximum(vc, profile.v_min), vc)
        lim = _omega_limit(profile, vc)[..., None]  # (K, F, 1)
        # turn rates around the nominal one, log-spaced offsets (fine near it, up to the limits)
        half = max(filt.n_omega // 2, 1)
        offs = np.geomspace(1e-4, 2.0, half)
        offs = np.concatenate([-offs[::-1], [0.0], offs])  # (W,)
        wn = np.clip(w_nom[idx, None, None], -lim, lim)
        wc = np.clip(wn + lim * offs, -lim, lim)  # (K, F, W)
        if fr[-1] == 0.0:
            wc[:, -1, 0] = 0.0  # the stop (v = omega = 0): keeps both margins where they are
        vcc = np.broadcast_to(vc[..., None], wc.shape)
        sD, sC, _, _ = evaluate(idx, vcc, wc)
        ok = (sD >= 0) & (sC >= 0)
        # 1-D search on omega at the highest speed that admits one (speeds highest first)
        any_f = ok.any(axis=2)  # (K, F)
        f_best = np.argmax(any_f, axis=1)
        r = np.arange(K)
        dw = np.abs(wc - w_nom[idx, None, None])[r, f_best]  # (K, W+1)
        w_best = np.argmin(np.where(ok[r, f_best], dw, np.inf), axis=1)
        flat = lambda a: a.reshape(K, -1)  # noqa: E731
        any_ok = any_f.any(axis=1)
        best = f_best * wc.shape[2] + w_best
        # no admissible candidate: the one with the largest worst-case slack
        slack = np.minimum(sD, sC)
        best = np.where(any_ok, best, np.argmax(flat(slack), axis=1))
        vb, wb = flat(vcc)[r, best], flat(wc)[r, best]
        # refine omega between the admissible grid point and the nominal turn rate: rounds of
        # a fine grid (one vectorised evaluation each), keeping the admissible point nearest
        # to the nominal
        lim_b = _omega_limit(profile, vb)
        lo, hi = wb.copy(), np.clip(w_nom[idx], -lim_b, lim_b)
        frac = np.linspace(0.0, 1.0, 17)
        for _ in range(filt.refine_rounds if any_ok.any() else 0):
            wg = lo[:, None] + (hi - lo)[:, None] * frac  # (K, G)
            d, c, _, _ = evaluate(idx, np.broadcast_to(vb[:, None], wg.shape), wg)
            good = (d >= 0) & (c >= 0)
            good[:, 0] = True  # lo is admissible
            j = np.where(any_ok, good.shape[1] - 1 - np.argmax(good[:, ::-1], axis=1), 0)
            lo_new = wg[r, j]
            hi = np.where(any_ok, wg[r, np.minimum(j + 1, frac.size - 1)], hi)
            lo = np.where(any_ok, lo_new, lo)
        _, _, d, c = evaluate(idx, vb, lo)
        v_out[idx], w_out[idx] = vb, lo
        Dout[idx], Cout[idx] = d, c
        infeasible[idx] = ~any_ok
    changed = (v_out != v_nom) | (w_out != w_nom)
    return GridFilterResult(v_out, w_out, changed, infeasible, Dn, Dout, Cn, Cout, D_floor, C_floor)

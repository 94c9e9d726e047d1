"""Breaking a standstill of the safety filter (deadlock: robots that block one another).

The safety filter (:mod:`mobius_formation.sim.safety_filter`) returns the admissible command
nearest to the nominal one, tick by tick.  It has fixed points that are not the formation:
robots in a cluster, each at a floor (pair distance, body clearance, barrier margin) against
another or the fence, each nominal command driving into the cluster, each filtered command a
stop (measured: splay balancing of 4 robots against the fence; offset synchronization of 8 on
the pair floor).  At a stop the filter's steering rows have no turn-rate gradient (the closing
speed is zero whatever the heading), so the filter alone does not turn a robot out of it (its
stop fallback lets a robot turn in place, but at the nominal turn rate, which points into the
cluster).

The rule here changes the *nominal* command of a robot that stays blocked, never the filter:
every command is still the filter's, so safety is what the filter guarantees.

- A robot is **blocked** at a tick when the filter sent it ``v <= blocked_fraction v_nom``
  while its nominal speed ``v_nom`` was above ``v_min``.
- Blocked for ``after_s`` in a row, it **escapes** for ``escape_s``: its nominal turn rate
  becomes ``omega = turn_gain wrap(theta_free - theta)`` (clipped to ``max_turn``), towards the
  free heading ``theta_free`` nearest to its heading; its nominal speed stays the controller's.
- The **free heading**: the rows within ``band`` of their floor (pair distances, body
  clearance, barrier margin) each give an outward normal ``n_j`` at the robot's position (the
  direction that increases the row: away from the other robot, away from the fence, up the
  gradient of ``D_k`` in position); a heading ``e`` is free when ``e . n_j >= 0`` for all of
  them (moving along it does not decrease any of them to first order).  Of the free headings on
  a grid of ``headings`` directions, the one nearest to the current heading, ties to the right
  (a fixed hand, so that two robots facing each other turn the same way); if none is free, the
  heading that maximises ``min_j e . n_j``.

What is proved: nothing beyond the filter's own guarantee (the rule only edits the nominal).
What it does is measured (bench/RESULTS.md, "Safety filter: breaking standstills").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mobius_formation.config.robots import RobotProfile
from mobius_formation.model.control import Controller

__all__ = ["StandstillRule", "Standstill", "free_heading", "passes_quietly"]

_FD_M = 1e-6  # central-difference step of the barrier margin's gradient [m]


@dataclass(frozen=True)
class StandstillRule:
    """Settings of the standstill breaker.

    Attributes
    ----------
    after_s : float
        A robot blocked this long in a row [s] escapes (default 1 s).
    escape_s : float
        Length of an escape [s] (default 3 s).
    blocked_fraction : float
        Blocked: the filter sent at most this fraction of the nominal speed (default 0.1).
    v_min : float
        ... while the nominal speed was above this [m/s] (default 1e-3).
    band_m : float
        A pair distance or a body clearance within this of its floor [m] is a blocking row
        (default 0.02 m).
    band_margin : float
        A barrier margin ``D / delta_T^2`` within this of its floor is a blocking row
        (default 0.02).
    turn_gain : float
        Gain of the escape's turn rate [1/s] (default 3).
    max_turn : float
        Largest escape turn rate [rad/s] (default 1.5; and the profile's limit): a fast turn
        moves the barrier margin ``D_k``, which depends on the heading, by more than the
        filter's linearisation follows (measured: 9 rad/s escapes, 100 stop fallbacks in 30 s).
    headings : int
        Candidate headings on the circle (default 72: 5 degrees apart).
    """

    after_s: float = 1.0
    escape_s: float = 3.0
    blocked_fraction: float = 0.1
    v_min: float = 1e-3
    band_m: float = 0.02
    band_margin: float = 0.02
    turn_gain: float = 3.0
    max_turn: float = 1.5
    headings: int = 72

    def __post_init__(self) -> None:
        for f in ("after_s", "escape_s", "v_min", "band_m", "band_margin", "turn_gain", "max_turn"):
            val = getattr(self, f)
            if isinstance(val, bool) or not (isinstance(val, int | float) and math.isfinite(val)):
                raise ValueError(f"standstill.{f}: must be a finite number, got {val!r}")
            if val <= 0:
                raise ValueError(f"standstill.{f}: must be > 0, got {val!r}")
        if not 0 <= self.blocked_fraction < 1:
            raise ValueError(
                f"standstill.blocked_fraction: must be in [0, 1), got {self.blocked_fraction!r}"
            )
        if isinstance(self.headings, bool) or not (
            isinstance(self.headings, int) and self.headings >= 4
        ):
            raise ValueError(f"standstill.headings: must be an integer >= 4, got {self.headings!r}")

    def blocked(self, v_nom, v_sent, active=True) -> np.ndarray:
        """The robots blocked at a tick (the module's rule): active, nominal speed above
        ``v_min``, and the filter sent at most ``blocked_fraction`` of it; elementwise over
        arrays of any (broadcast) shape."""
        return (
            np.asarray(active, bool)
            & (v_nom > self.v_min)
            & (v_sent <= self.blocked_fraction * v_nom)
        )


def free_heading(yaw: float, normals: np.ndarray, headings: int = 72) -> float:
    """The free heading nearest to ``yaw`` [rad] given the blocking rows' outward normals.

    Parameters
    ----------
    yaw : float
        Current heading [rad].
    normals : ndarray, shape (M, 2)
        Unit outward normals ``n_j`` (the directions that increase each blocking row); ``M``
        may be 0 (then ``yaw`` itself is free).
    headings : int
        Candidates ``yaw + 2 pi k / headings``.

    Returns
    -------
    float
        A heading ``e`` with ``e . n_j >= 0`` for every ``j``, nearest to ``yaw`` (ties: the
        clockwise one, to the right); if none exists, the one maximising ``min_j e . n_j``.
    """
    normals = np.asarray(normals, float).reshape(-1, 2)
    if normals.shape[0] == 0:
        return float(yaw)
    k = np.arange(headings)
    # 0, -1, +1, -2, +2, ... steps: nearest first, the right-hand (clockwise) one first
    step = np.where(k % 2 == 1, -(k + 1) // 2, k // 2)
    cand = yaw + 2.0 * np.pi * step / headings
    e = np.stack([np.cos(cand), np.sin(cand)], axis=1)
    worst = (e @ normals.T).min(axis=1)
    free = np.flatnonzero(worst >= -1e-12)
    return float(cand[free[0]] if free.size else cand[int(np.argmax(worst))])


class Standstill:
    """The breaker's state for one run of ``N`` robots (see the module's description).

    Call :meth:`nominal` with the nominal commands before the filter, then :meth:`record` with
    what the filter sent (:meth:`record_passed` where it sent the nominal unchanged).
    """

    def __init__(self, rule: StandstillRule, n: int, dt: float):
        self.rule = rule
        self.dt = float(dt)
        self.blocked_for = np.zeros(n)  # [s] blocked in a row
        self.escape_until = np.full(n, -np.inf)  # [s]
        self.escapes = 0  # escapes started

    def escaping(self, t: float) -> np.ndarray:
        """Robots escaping at ``t``, shape ``(N,)``."""
        return t < self.escape_until - 1e-9

    def nominal(
        self,
        t: float,
        filt,
        ctrl: Controller,
        profile: RobotProfile,
        x,
        y,
        yaw,
        v_nom,
        w_nom,
        active,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The nominal commands with the escapes in force at ``t`` (copies).

        ``x, y, yaw`` are the poses the filter predicts for when the command takes effect,
        ``active`` the robots the filter may change (the others are obstacles).
        """
        w = np.array(w_nom, dtype=float)
        esc = self.escaping(t) & np.asarray(active, bool)
        if not esc.any():
            return np.array(v_nom, dtype=float), w
        x, y, yaw = (np.asarray(a, float) for a in (x, y, yaw))
        normals = blocking_normals(self.rule, filt, ctrl, profile, x, y, yaw)
        for k in np.flatnonzero(esc):
            target = free_heading(yaw[k], normals[k], self.rule.headings)
            err = math.remainder(target - yaw[k], 2.0 * math.pi)
            cap = min(self.rule.max_turn, profile.omega_max)
            w[k] = float(np.clip(self.rule.turn_gain * err, -cap, cap))
        return np.array(v_nom, dtype=float), w

    def record(self, t: float, v_nom, v_sent, active) -> np.ndarray:
        """Update the blocked timers with what the filter sent; the robots whose escape starts
        now, shape ``(N,)``."""
        r = self.rule
        v_nom, v_sent = np.asarray(v_nom, float), np.asarray(v_sent, float)
        blocked = r.blocked(v_nom, v_sent, active)
        blocked &= ~self.escaping(t)
        self.blocked_for = np.where(blocked, self.blocked_for + self.dt, 0.0)
        start = self.blocked_for >= r.after_s - 1e-9
        if start.any():
            self.escape_until[start] = t + r.escape_s
            self.blocked_for[start] = 0.0
            self.escapes += int(start.sum())
        return start

    def record_passed(self, t: float, v_nom, active) -> np.ndarray:
        """:meth:`record` for a tick whose nominal command the filter sent unchanged
        (``v_sent = v_nom``): the same state and the same return.

        On a quiet pass (:func:`passes_quietly`) no robot is blocked and no escape starts, so
        :meth:`record` only sets every timer to 0; that is done here directly.  Otherwise
        :meth:`record` runs.
        """
        v_nom = np.asarray(v_nom, float)
        if not passes_quietly(self.rule, v_nom, active):
            return self.record(t, v_nom, v_nom, active)
        self.blocked_for = np.zeros_like(self.blocked_for)
        return np.zeros(self.blocked_for.shape, dtype=bool)


def passes_quietly(rule: StandstillRule, v_nom, active=True) -> np.ndarray:
    """Per row of ``v_nom`` (shape ``(..., N)``): whether a tick whose nominal speeds ``v_nom``
    the filter sent unchanged is quiet, i.e. blocks no robot and starts no escape.

    With ``v_sent = v_nom`` a robot is blocked only if ``v > v_min`` and
    ``v <= blocked_fraction v``, i.e. never for finite ``v`` (``v_min > 0``,
    ``blocked_fraction < 1``; an infinite one can be); with nobody blocked every timer becomes 0,
    and a zero timer starts an escape only if ``after_s <= 1e-9``.
    """
    quiet = ~rule.blocked(v_nom, v_nom, active).any(axis=-1)
    return quiet & (not 0.0 >= rule.after_s - 1e-9)


def blocking_normals(rule, filt, ctrl, profile, x, y, yaw) -> list[np.ndarray]:
    """Per robot, the outward unit normals ``(M_k, 2)`` of its rows within the bands of their
    floors: pair distances (away from the other robot), body clearance (away from the fence:
    the clearance's gradient) and barrier margin (the gradient of ``D_k / delta_T^2`` in
    position at the robot's heading)."""
    n = x.size
    p = x + 1j * y
    sep = filt.separation(profile)
    d = np.abs(p[:, None] - p[None, :])
    np.fill_diagonal(d, np.inf)
    m0 = ctrl.margins(x, y, np.zeros(n), yaw)
    h = _FD_M
    mx = [ctrl.margins(x + s * h, y, np.zeros(n), yaw) for s in (1.0, -1.0)]
    my = [ctrl.margins(x, y + s * h, np.zeros(n), yaw) for s in (1.0, -1.0)]
    out = []
    for k in range(n):
        rows = []
        for j in np.flatnonzero(d[k] - sep < rule.band_m):
            u = p[k] - p[j]
            rows.append((u.real / abs(u), u.imag / abs(u)))
        for key, floor, band in (
            ("fence_clearance_m", filt.min_body_clearance_m + profile.radius_m, rule.band_m),
            ("D_ratio", filt.min_barrier_margin, rule.band_margin),
        ):
            if m0[key][k] - floor < band:
                g = np.array(
                    [
                        (mx[0][key][k] - mx[1][key][k]) / (2 * h),
                        (my[0][key][k] - my[1][key][k]) / (2 * h),
                    ]
                )
                ng = float(np.hypot(*g))
                if ng > 0 and np.isfinite(ng):
                    rows.append(tuple(g / ng))
        out.append(np.array(rows, dtype=float).reshape(-1, 2))
    return out

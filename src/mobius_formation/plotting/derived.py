"""Quantities the figures show that a result does not store, and the thinning of long runs:
barrier margins (full relative precision from ``D/delta_T^2``), fence clearance, the error of
``error_actual_plane``, robust axis limits and decimation to the pixel grid.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

__all__ = [
    "margin_from_D_ratio",
    "barrier_margin",
    "step_margin",
    "fence_clearance",
    "error_actual_plane_abs",
    "PIXEL_BINS",
    "RASTER_POINTS",
    "decimate",
    "robust_limits",
]

if TYPE_CHECKING:  # pragma: no cover
    from mobius_formation.sim.simulate import SimulationResult


# ---------------------------------------------------------------------------- derived data
def margin_from_D_ratio(d: np.ndarray) -> np.ndarray:
    """``1 - |E|/delta_T`` from ``D/delta_T^2 = 1 - |E|^2/delta_T^2``, without cancellation.

    ``1 - sqrt(1 - d) = d / (1 + sqrt(1 - d))``.
    """
    d = np.asarray(d, dtype=float)
    return d / (1.0 + np.sqrt(np.clip(1.0 - d, 0.0, None)))


def barrier_margin(res: SimulationResult) -> np.ndarray:
    """Barrier margin ``1 - |E_k|/delta_T`` at the samples, shape (T, N), dimensionless.

    ``|E_k| < delta_T`` (Theorem 1(c)) is the safety claim; this is its distance to 0.
    Uses ``res.barrier_gap`` when the result has it (the engine's value, which keeps its
    relative precision far below 1e-16), else ``1 - E_abs / delta_T``.
    """
    gap = getattr(res, "barrier_gap", None)
    if gap is not None:
        return np.asarray(gap, dtype=float)
    return 1.0 - np.asarray(res.E_abs) / res.problem.geometry.delta_T


def step_margin(res: SimulationResult) -> np.ndarray | None:
    """``min_k (1 - |E_k|/delta_T)`` at every accepted integrator step, shape (S,), or ``None``.

    From ``res.step_log_D_ratio`` when present (exact below 1e-308), else
    ``res.step_min_D_ratio``, through :func:`margin_from_D_ratio`.
    """
    if res.step_t is None:
        return None
    logd = getattr(res, "step_log_D_ratio", None)
    d = np.exp(np.asarray(logd, dtype=float)) if logd is not None else res.step_min_D_ratio
    return margin_from_D_ratio(d)


def fence_clearance(res: SimulationResult) -> np.ndarray:
    """Distance [m] from each agent to the geofence ``C'``, shape (T, N); positive = safe."""
    return res.problem.geometry.fence_clearance(np.asarray(res.x) + 1j * np.asarray(res.y))


def pair_distance(res: SimulationResult) -> np.ndarray:
    """Smallest centre distance [m] between two agents at each sample, shape (T,)
    (``+inf`` with one agent; :func:`mobius_formation.analysis.separation.min_pair_distance`)."""
    from mobius_formation.analysis.separation import min_pair_distance

    return min_pair_distance(np.asarray(res.x), np.asarray(res.y)).distance_m


def error_actual_plane_abs(res: SimulationResult) -> np.ndarray:
    """``|e_k|(t)`` [m], shape (T, N) (``error_actual_plane`` in the physical frame)."""
    from mobius_formation.results import error_actual_plane

    return np.abs(error_actual_plane(res))


#: Time series are decimated to this many bins along the time axis (at least the pixel width
#: of any time panel at 200 dpi): per bin and agent the first, last, smallest and largest
#: sample are kept (the M4 rule), so the drawn line is the same at the pixel grid, spikes
#: included, while 15,000-sample runs draw ~4 points per pixel column instead of ~15.
PIXEL_BINS = 1500


#: A collection or line with more points than this (after decimation) is rasterised in vector
#: formats (PDF): the file stays small and fast to open; axes, text and circles stay vector.
RASTER_POINTS = 50_000


def decimate(t: np.ndarray, Y: np.ndarray, bins: int = PIXEL_BINS) -> list[np.ndarray]:
    """Per-agent sample indices that keep a time series' shape at ``bins`` pixel columns.

    Parameters
    ----------
    t : ndarray (T,)
        Increasing sample times.
    Y : ndarray (T,) or (T, N)
    bins : int
        Number of equal-width time bins.

    Returns
    -------
    list of ndarray
        For each column of ``Y``, increasing indices into ``t``: the first and last sample of
        every bin, the samples equal to the bin's minimum and maximum (NaN ignored) and every
        NaN sample (a gap stays a gap).  All indices when ``T <= 4 bins``.
    """
    t = np.asarray(t, dtype=float)
    Y2 = np.asarray(Y, dtype=float).reshape(t.size, -1)
    T, n = Y2.shape
    if T <= 4 * bins or not (t[-1] > t[0]):
        return [np.arange(T)] * n
    b = np.minimum(((t - t[0]) / (t[-1] - t[0]) * bins).astype(np.int64), bins - 1)
    starts = np.flatnonzero(np.r_[True, np.diff(b) != 0])
    ends = np.r_[starts[1:] - 1, T - 1]
    with np.errstate(invalid="ignore"):
        lo = np.fmin.reduceat(Y2, starts, axis=0)[b[starts].searchsorted(b)]
        hi = np.fmax.reduceat(Y2, starts, axis=0)[b[starts].searchsorted(b)]
        keep = (Y2 == lo) | (Y2 == hi) | np.isnan(Y2)
    keep[starts] = True
    keep[ends] = True
    return [np.flatnonzero(keep[:, k]) for k in range(n)]


def robust_limits(
    t: np.ndarray, Y: np.ndarray, transient: float = 0.05, pct: tuple = (1.0, 99.0)
) -> tuple[float, float] | None:
    """y limits from the ``pct`` percentiles of ``Y`` after the first ``transient`` fraction
    of the run (padded by 15 % of their span; widened to take in every sample less than one
    span beyond), or ``None`` when every sample fits anyway.

    The controls ``u``, ``omega`` (and ``nu``, ``Omega``) start with a spike at ``t = 0``
    (e.g. +-13 rad/s in paper-sync) that would flatten the steady values to a line.
    """
    t, Y = np.asarray(t, dtype=float), np.asarray(Y, dtype=float)
    if t.size < 3:
        return None
    after = t >= t[0] + transient * (t[-1] - t[0])
    vals = Y[after]
    vals = vals[np.isfinite(vals)]
    if vals.size < 2:
        return None
    lo, hi = np.percentile(vals, pct)
    span = hi - lo
    if not span > 0:
        span = max(abs(hi), 1e-12)
    lo, hi = lo - 0.15 * span, hi + 0.15 * span
    # values less than one span beyond the percentiles are shown, not clipped: only spikes
    # that would more than double the range are
    allv = Y[np.isfinite(Y)]
    near = allv[(allv >= lo - span) & (allv <= hi + span)]
    hi = max(hi, float(near.max()) + 0.05 * span)
    lo = min(lo, float(near.min()) - 0.05 * span)
    if allv.min() >= lo and allv.max() <= hi:
        return None
    return float(lo), float(hi)

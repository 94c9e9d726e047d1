"""The paper's figure set (Section VII, Figs. 2-6) for any result, plus the safety figures.

Every function returns a :class:`matplotlib.figure.Figure` built without ``pyplot``, so it
renders headless (Agg) and never opens a window; in a notebook the figures display as usual.

Figures (the name is also the file stem written by :func:`plot_result`):

``fig_original_plane``
    Paper Figs. 2/3: trajectories in the physical plane with the orbit ``C`` and the geofence
    ``C'``, start/end markers; ``|e_k|(t)`` (``error_actual_plane``, metres); ``u_k(t)``
    (``u_k_original_plane``); ``omega_k(t)`` (``omega_k_original_plane``).
``fig_transformed_plane``
    Paper Figs. 4/5: trajectories ``rho_k`` with ``f(C)`` and ``f(C')``; ``|E_k|(t)``
    (``error_transformed_plane``) with ``delta_T`` marked; ``nu_k(t)``
    (``velocity_control_transformed_plane``); ``Omega_k(t)``
    (``curvature_control_transformed_plane``) with its steady value ``s_d / sigma``.
``fig_speeds``
    Paper Fig. 6: speeds ``v_k`` (physical) and ``s_k`` (transformed, with ``s_d`` and the
    band ``s_d +- delta_S`` of the speed barrier).
``fig_safety``
    What makes the safety claim visible: barrier margin ``1 - |E_k|/delta_T`` on a log axis
    (per agent at the samples, and the minimum over agents at every accepted integrator
    step), geofence clearance [m] on a log axis, the Lyapunov function ``V(t)`` (``V_s`` /
    ``V_b``) on a log axis, and ``|q(t)|`` (``shifted_order_parameter``).
``fig_mobius_mapping``
    Paper Fig. 4 of Section II (``fig_mobius_mapping``): how the regions inside, between and
    outside the two circles map under ``alpha_s`` and ``alpha_l``.
``fig_overview``
    A compact four-panel summary (both planes, the margin and ``|q|``), used in the README.

Conventions: agents are labelled ``1..N`` as in the paper (``agent`` index + 1); physical
quantities are in SI units; transformed-plane quantities are in the normalised frame
(orbit radius 1), where lengths are dimensionless and ``s_k`` is in 1/s.  Every data axis
has a ``gid`` naming the quantity it shows (e.g. ``"E_abs"``) and each agent's line is
labelled ``"agent k"``, so tests (and users) can find the plotted data.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from mobius_formation._progress import progress_bar

if TYPE_CHECKING:  # pragma: no cover
    from mobius_formation.model.geometry import Geometry
    from mobius_formation.sim.simulate import SimulationResult

__all__ = [
    "PALETTE",
    "FIGURES",
    "STYLE",
    "style",
    "agent_color",
    "agent_colors",
    "agent_label",
    "robust_limits",
    "COLORBAR_AGENTS",
    "barrier_margin",
    "step_margin",
    "margin_from_D_ratio",
    "fence_clearance",
    "error_actual_plane_abs",
    "fig_original_plane",
    "fig_transformed_plane",
    "fig_speeds",
    "fig_safety",
    "fig_mobius_mapping",
    "fig_overview",
    "plot_result",
    "save_figure",
    "decimate",
    "PIXEL_BINS",
]

#: Okabe & Ito's colour-blind-safe palette for the agents (yellow last: weak on white;
#: black is kept for the geofence and the barriers).  Beyond 7 agents the line style changes.
PALETTE: tuple[str, ...] = (
    "#0072B2",
    "#E69F00",
    "#009E73",
    "#CC79A7",
    "#56B4E9",
    "#D55E00",
    "#F0E442",
)
_LINESTYLES = ("-", "--", "-.", ":")

#: One consistent look for every figure (applied with :func:`style`).
STYLE: dict[str, Any] = {
    "font.size": 10,
    "axes.titlesize": 10.5,
    "axes.labelsize": 10,
    "legend.fontsize": 9,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "lines.linewidth": 1.4,
    "mathtext.fontset": "dejavusans",
    "figure.dpi": 100,
    "savefig.dpi": 150,
    # constrained layout already fits the figure; "tight" would draw every figure twice
    "savefig.bbox": "standard",
    "pdf.fonttype": 3,
    "axes.formatter.limits": (-3, 4),
    # plain tick labels: mathtext ones were parsed one by one (half of the save time)
    "axes.formatter.use_mathtext": False,
}

#: Names of the figures :func:`plot_result` makes by default, in order.
FIGURES: tuple[str, ...] = (
    "fig_original_plane",
    "fig_transformed_plane",
    "fig_speeds",
    "fig_safety",
    "fig_mobius_mapping",
    "fig_overview",
)

_C_COLOR = "0.35"  # the orbit C and f(C): grey, dashed
_CP_COLOR = "black"  # the geofence C', f(C') and the barriers: black
_C_LS = (0, (5, 3))


@contextmanager
def style():
    """Context manager applying :data:`STYLE` (matplotlib ``rc_context``)."""
    with mpl.rc_context(STYLE):
        yield


def agent_color(k: int) -> str:
    """Colour of agent ``k`` (0-based) for up to :data:`COLORBAR_AGENTS` agents; cycles
    through :data:`PALETTE` (then the line style changes)."""
    return PALETTE[k % len(PALETTE)]


#: Above this many agents, agents are coloured along a colour map with a colour bar
#: ("agent" index) instead of one legend entry each (a 12-entry legend wrapped among the
#: circle entries).
COLORBAR_AGENTS = 10
_AGENT_CMAP = "viridis"


def _agent_cmap():
    return mpl.colors.LinearSegmentedColormap.from_list(
        "agents", mpl.colormaps[_AGENT_CMAP](np.linspace(0.0, 0.88, 256))
    )


def agent_colors(n: int) -> list:
    """Colours of agents ``0..n-1``: :func:`agent_color` up to :data:`COLORBAR_AGENTS`
    agents, else evenly along a colour map (shown as a colour bar)."""
    if n <= COLORBAR_AGENTS:
        return [agent_color(k) for k in range(n)]
    cmap = _agent_cmap()
    return [cmap(x) for x in np.linspace(0.0, 1.0, n)]


def _agent_ls(k: int, n: int = 0) -> str:
    if n > COLORBAR_AGENTS:
        return "-"
    return _LINESTYLES[(k // len(PALETTE)) % len(_LINESTYLES)]


def agent_label(k: int) -> str:
    """Legend label of agent ``k``: 0-based, as in trajectory.csv, summary.json and messages."""
    return f"agent {k}"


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


def error_actual_plane_abs(res: SimulationResult) -> np.ndarray:
    """``|e_k|(t)`` [m], shape (T, N) (``error_actual_plane`` in the physical frame)."""
    from mobius_formation.results import error_actual_plane

    return np.abs(error_actual_plane(res))


# ---------------------------------------------------------------------------- helpers
def _new_figure(w: float, h: float) -> Figure:
    fig = Figure(figsize=(w, h), layout="constrained")
    return fig


def _title(res: SimulationResult, what: str) -> str:
    pr = res.problem
    g = pr.geometry
    alpha = (
        "identity map"
        if g.concentric
        else (rf"$\alpha_{{{'s' if g.root == 'small' else chr(0x2113)}}} = {g.alpha:.4g}$")
    )
    head = (
        f"{pr.name}: {what} — {pr.pattern}, N = {pr.n}, {alpha}, "
        rf"$\delta_T = {g.delta_T:.4g}$"
    )
    if res.status != "success":
        head += f"\n{_status_note(res)}"
    return head


def _status_note(res: SimulationResult) -> str:
    t_end = float(res.t[-1]) if np.size(res.t) else 0.0
    if res.status == "barrier_resolution_lost":
        return (
            f"run stopped at t = {t_end:.4g} s of {res.problem.t_final:g} s: barrier margin "
            f"below the resolution floor (agent {res.stop_agent or 0}); the barrier "
            "was never crossed"
        )
    return f"run stopped at t = {t_end:.4g} s of {res.problem.t_final:g} s: {res.status}"


def _circle(ax: Axes, center: complex, radius: float, **kw) -> Circle:
    c = Circle((center.real, center.imag), radius, fill=False, **kw)
    ax.add_patch(c)
    return c


#: Above this many agents the figures draw all agents as one collection per panel (colours
#: cycle) and the legend names no agents: a swarm's 1,000 legend entries and 4,000 artists
#: per panel took minutes and collapsed the layout.
MANY_AGENTS = 20


def _agent_colors(n: int) -> list:
    return agent_colors(n)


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


def _agent_lines(ax: Axes, t: np.ndarray, Y: np.ndarray, **kw) -> list[Any]:
    t = np.asarray(t)
    Y = np.asarray(Y)
    keep = decimate(t, Y)
    if Y.shape[1] > MANY_AGENTS:
        segs = [np.column_stack([t[i], Y[i, k]]) for k, i in enumerate(keep)]
        lc = LineCollection(
            segs,
            colors=_agent_colors(Y.shape[1]),
            linewidths=kw.get("lw", 0.8),
            alpha=0.6,
            gid="agents",
            rasterized=sum(i.size for i in keep) > RASTER_POINTS,
        )
        ax.add_collection(lc)
        ax.autoscale_view()
        return [lc]
    lines = []
    n = Y.shape[1]
    cols = agent_colors(n)
    for k in range(n):
        i = keep[k]
        (ln,) = ax.plot(
            t[i], Y[i, k], color=cols[k], ls=_agent_ls(k, n), label=agent_label(k), **kw
        )
        lines.append(ln)
    return lines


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


def _clip_to_robust(ax: Axes, t: np.ndarray, Y: np.ndarray) -> str:
    """Apply :func:`robust_limits` to ``ax``; mark each off-scale extreme with a triangle on
    the axes' edge (gid ``"off_scale"``); return a note for the title ("" if nothing clipped)."""
    lim = robust_limits(t, Y)
    if lim is None:
        return ""
    lo, hi = lim
    ax.set_ylim(lo, hi)
    Y = np.asarray(Y, dtype=float)
    notes = []
    for sign, edge, mk in ((1, hi, "^"), (-1, lo, "v")):
        j = np.nanargmax(sign * Y)
        i, k = np.unravel_index(j, Y.shape)
        v = Y[i, k] if Y.ndim == 2 else Y[i]
        if sign * v <= sign * edge:
            continue
        ax.plot(
            [t[i]],
            [edge],
            ls="none",
            marker=mk,
            color="black",
            ms=7,
            clip_on=False,
            zorder=7,
            gid="off_scale",
        )
        notes.append(f"{mk.replace('^', '▲').replace('v', '▼')} {v:+.3g} (t = {t[i]:.3g} s)")
    return "\noff scale: " + ", ".join(notes) if notes else ""


def _series(ax: Axes, t: np.ndarray, y: np.ndarray, **kw) -> Any:
    """One decimated line (:func:`decimate`), e.g. ``V(t)`` or ``|q(t)|``."""
    t, y = np.asarray(t), np.asarray(y)
    i = decimate(t, y)[0]
    return ax.plot(t[i], y[i], **kw)[0]


def _time_axis(ax: Axes, res: SimulationResult, gid: str, ylabel: str, title: str) -> None:
    ax.set_gid(gid)
    ax.set_ylabel(ylabel)
    ax.set_title(title, loc="left")
    if np.size(res.t):
        ax.set_xlim(float(res.t[0]), float(res.t[-1]))


def _scaled_axis(ax: Axes, data: np.ndarray, label: str, unit: str) -> None:
    """Tick labels in units of ``10^e`` (stated in the y label), data left unscaled."""
    amax = float(np.nanmax(np.abs(data))) if np.size(data) else 0.0
    e = math.floor(math.log10(amax)) if amax > 0 and math.isfinite(amax) else 0
    if -2 <= e <= 3:
        ax.set_ylabel(rf"{label} [{unit}]")
        return
    scale = 10.0**e
    ax.yaxis.set_major_formatter(mpl.ticker.FuncFormatter(lambda v, _: f"{v / scale:g}"))
    ax.set_ylabel(rf"{label} [$10^{{{e}}}$ {unit}]")


def _agent_legend(fig: Figure, n: int, extra: Sequence[Any] = ()) -> None:
    """Figure legend below the panels: one entry per agent, then the other artists; for more
    than :data:`COLORBAR_AGENTS` agents a colour bar of the agents (right) and a legend of the
    other artists."""
    extra = list(extra)
    if n > COLORBAR_AGENTS:
        norm = mpl.colors.BoundaryNorm(np.arange(n + 1) - 0.5, 256)
        sm = mpl.cm.ScalarMappable(norm=norm, cmap=_agent_cmap())
        cb = fig.colorbar(sm, ax=fig.axes, location="right", shrink=0.85, aspect=30, pad=0.01)
        cb.set_label(f"agent ({n} agents)")
        cb.ax.set_gid("agent_colorbar")
        cb.ax.yaxis.set_major_locator(mpl.ticker.MaxNLocator(integer=True, nbins=8))
        cb.ax.minorticks_off()
        if extra:
            fig.legend(
                handles=extra,
                loc="outside lower center",
                ncol=min(len(extra), 10),
                frameon=False,
            )
        return
    agents: list[Any] = [
        Line2D([], [], color=agent_color(k), ls=_agent_ls(k, n), lw=2, label=agent_label(k))
        for k in range(n)
    ]
    if n + len(extra) <= 8 or not extra:
        fig.legend(
            handles=agents + extra,
            loc="outside lower center",
            ncol=min(n + len(extra), 10),
            frameon=False,
        )
        return
    # Two rows (agents; the rest), filled column-major with invisible padding.
    ncol = max(min(n, 10), len(extra))
    blank = Line2D([], [], ls="none", label=" ")
    rows = [agents[:ncol] + [blank] * (ncol - min(n, ncol)), extra + [blank] * (ncol - len(extra))]
    for i in range(ncol, n, ncol):
        rows.insert(-1, agents[i : i + ncol] + [blank] * (ncol - len(agents[i : i + ncol])))
    handles = [rows[r][c] for c in range(ncol) for r in range(len(rows))]
    fig.legend(handles=handles, loc="outside lower center", ncol=ncol, frameon=False)


def _marker_handles() -> list[Line2D]:
    return [
        Line2D([], [], ls="none", marker="o", mfc="white", mec="0.3", ms=7, label="start"),
        Line2D([], [], ls="none", marker="s", color="0.3", ms=6, label="end"),
    ]


def _final_window(res: SimulationResult) -> int:
    """Index where the last steady period ``2 pi |sigma| / s_d`` of the run begins."""
    g = res.problem
    period = 2 * np.pi * abs(g.geometry.sigma) / g.gains.s_d
    t = np.asarray(res.t)
    if t.size < 2 or t[-1] - t[0] <= 1.5 * period:
        return t.size  # too short: no highlighted segment
    return int(np.searchsorted(t, t[-1] - period))


def _trajectories(ax: Axes, X: np.ndarray, Y: np.ndarray, gid: str, i_final: int) -> None:
    """Full paths (light; label ``agent k``), the last steady period bold (gid ``final k``),
    start (open circle) and end (square) markers."""
    ax.set_gid(gid)
    T = X.shape[0]
    faded = i_final < T
    n = X.shape[1]
    if n > MANY_AGENTS:  # a swarm: paths as one collection, start/end as two scatters
        cols = _agent_colors(n)
        ax.add_collection(
            LineCollection(
                list(np.stack([X.T, Y.T], axis=-1)),
                colors=cols,
                linewidths=0.6,
                alpha=0.35,
                gid="paths",
                rasterized=X.size > RASTER_POINTS,
            )
        )
        if faded:
            ax.add_collection(
                LineCollection(
                    list(np.stack([X[i_final:].T, Y[i_final:].T], axis=-1)),
                    colors=cols,
                    linewidths=1.2,
                    alpha=0.9,
                    zorder=4,
                    gid="final",
                    rasterized=X[i_final:].size > RASTER_POINTS,
                )
            )
        ax.scatter(X[0], Y[0], s=14, facecolors="white", edgecolors=cols, zorder=5, gid="start")
        ax.scatter(X[-1], Y[-1], s=12, marker="s", c=cols, zorder=6, gid="end")
        ax.autoscale_view()
        return
    cols = agent_colors(n)
    for k in range(n):
        col = cols[k]
        ax.plot(
            X[:, k],
            Y[:, k],
            color=col,
            ls=_agent_ls(k, n),
            lw=0.8 if faded else 1.1,
            alpha=0.45 if faded else 0.9,
            label=agent_label(k),
        )
        if faded:
            ax.plot(
                X[i_final:, k],
                Y[i_final:, k],
                color=col,
                ls=_agent_ls(k, n),
                lw=2.0,
                zorder=4,
                gid=f"final {k}",
            )
        ax.plot(
            X[0, k],
            Y[0, k],
            ls="none",
            marker="o",
            mfc="white",
            mec=col,
            mew=1.8,
            ms=7,
            zorder=5,
            gid=f"start {k}",
        )
        ax.plot(
            X[-1, k],
            Y[-1, k],
            ls="none",
            marker="s",
            color=col,
            ms=6,
            mec="white",
            mew=0.6,
            zorder=6,
            gid=f"end {k}",
        )
    ax.set_aspect("equal", adjustable="box")


_BAND_COLOR = "0.45"
_BAND_ALPHA = 0.13


def _band_handle() -> Patch:
    return Patch(
        color=_BAND_COLOR,
        alpha=2 * _BAND_ALPHA,
        lw=0,
        label=r"band allowed by $|\mathcal{E}_k| < \delta_T$",
    )


def _circle_handles(transformed: bool | None, keep_out: bool = False) -> list[Any]:
    """Legend entries of the two circles and the band; ``keep_out``: ``C'`` is a keep-out
    disc (the permitted region lies outside it), not a geofence."""
    what = "keep-out disc" if keep_out else "geofence"
    if transformed is None:
        c = r"$\mathcal{C}$, $f(\mathcal{C})$"
        cp = what + r" $\mathcal{C}'$, $f(\mathcal{C}')$"
    elif transformed:
        c, cp = r"$f(\mathcal{C})$", r"$f(\mathcal{C}')$"
    else:
        c, cp = r"orbit $\mathcal{C}$", what + r" $\mathcal{C}'$"
    return [
        Line2D([], [], color=_C_COLOR, ls=_C_LS, label=c),
        Line2D([], [], color=_CP_COLOR, lw=2, label=cp),
        _band_handle(),
    ]


def _physical_circles(
    ax: Axes, geom: Geometry, view: tuple[float, float, float, float], npix: int = 400
) -> list[Any]:
    """``C``, ``C'`` and the band ``rho_bounds`` pulled back to the physical plane
    (shaded by pixel: ``lo < |f(z(p))| < hi``)."""
    _circle(
        ax, geom.fence_center, geom.fence_radius, color=_CP_COLOR, lw=2.0, zorder=3, gid="fence"
    )
    _circle(
        ax,
        geom.orbit_center,
        geom.orbit_radius,
        color=_C_COLOR,
        lw=1.3,
        ls=_C_LS,
        zorder=3,
        gid="orbit",
    )
    lo, hi = geom.rho_bounds()
    gx = np.linspace(view[0], view[1], npix)
    gy = np.linspace(view[2], view[3], npix)
    P = gx[None, :] + 1j * gy[:, None]
    with np.errstate(all="ignore"):
        w = np.abs(geom.f(geom.to_normalised(P)))
    band = (w > lo) & (w < hi) & (geom.fence_clearance(P) > 0)
    rgba = np.zeros(band.shape + (4,))
    rgba[band] = mpl.colors.to_rgba(_BAND_COLOR, _BAND_ALPHA)
    ax.imshow(rgba, extent=view, origin="lower", interpolation="bilinear", zorder=0, aspect="auto")
    return _circle_handles(False, geom.nesting != "geofence")


def _transformed_circles(ax: Axes, geom: Geometry) -> list[Any]:
    _circle(ax, 0j, geom.image_fence_radius, color=_CP_COLOR, lw=2.0, zorder=3, gid="f(fence)")
    _circle(
        ax, 0j, geom.image_orbit_radius, color=_C_COLOR, lw=1.3, ls=_C_LS, zorder=3, gid="f(orbit)"
    )
    lo, hi = geom.rho_bounds()
    _annulus(ax, 0j, lo, hi, color=_BAND_COLOR, alpha=_BAND_ALPHA)
    return _circle_handles(True)


def _physical_view(res: SimulationResult, pad: float = 0.06) -> tuple[float, float, float, float]:
    geom = res.problem.geometry
    if geom.permitted_side_physical == "inside":
        c, r = geom.fence_center, geom.fence_radius
    else:
        c, r = geom.orbit_center, 1.2 * geom.orbit_radius
    X, Y = np.asarray(res.x), np.asarray(res.y)
    pts = [X.ravel(), Y.ravel()]
    if not geom.band_contains_infinity_image:
        # the band |E| < delta_T pulled back (for a keep-out disc it reaches beyond the orbit)
        w = np.exp(1j * np.linspace(0.0, 2 * np.pi, 181))
        with np.errstate(all="ignore"):
            band = geom.to_physical(
                geom.f_inv(np.concatenate([r_ * w for r_ in geom.rho_bounds()]))
            )
        band = band[np.isfinite(band)]
        pts = [np.concatenate([pts[0], band.real]), np.concatenate([pts[1], band.imag])]
    lo_x = min(c.real - r, float(np.nanmin(pts[0])))
    hi_x = max(c.real + r, float(np.nanmax(pts[0])))
    lo_y = min(c.imag - r, float(np.nanmin(pts[1])))
    hi_y = max(c.imag + r, float(np.nanmax(pts[1])))
    px, py = pad * (hi_x - lo_x), pad * (hi_y - lo_y)
    return lo_x - px, hi_x + px, lo_y - py, hi_y + py


def _fit_view(
    ax: Axes, center: complex, radius: float, X: np.ndarray, Y: np.ndarray, pad: float = 0.06
) -> None:
    lo_x = min(center.real - radius, float(np.nanmin(X)))
    hi_x = max(center.real + radius, float(np.nanmax(X)))
    lo_y = min(center.imag - radius, float(np.nanmin(Y)))
    hi_y = max(center.imag + radius, float(np.nanmax(Y)))
    px, py = pad * (hi_x - lo_x), pad * (hi_y - lo_y)
    ax.set_xlim(lo_x - px, hi_x + px)
    ax.set_ylim(lo_y - py, hi_y + py)


# ---------------------------------------------------------------------------- figures
def fig_original_plane(res: SimulationResult) -> Figure:
    """Paper Figs. 2/3: the original (physical) plane.

    Panels: (a) trajectories ``(x_k, y_k)`` [m] with ``C`` and ``C'``, start (open circle)
    and end (square); (b) ``|e_k|(t)`` [m] (``error_actual_plane``, gid ``"e_abs"``);
    (c) ``u_k(t)`` [m/s^2] (``u_k_original_plane``, gid ``"u"``); (d) ``omega_k(t)`` [rad/s]
    (``omega_k_original_plane``, gid ``"omega"``).
    """
    geom = res.problem.geometry
    with style():
        fig = _new_figure(11.5, 6.6)
        gs = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.25])
        ax = fig.add_subplot(gs[:, 0])
        view = _physical_view(res)
        circ = _physical_circles(ax, geom, view)
        _trajectories(ax, res.x, res.y, "trajectory", _final_window(res))
        ax.set_xlim(view[0], view[1])
        ax.set_ylim(view[2], view[3])
        ax.set_xlabel(r"$x$ [m]")
        ax.set_ylabel(r"$y$ [m]")
        ax.set_title("(a) trajectories", loc="left")
        axes = [fig.add_subplot(gs[i, 1]) for i in range(3)]
        for a in axes[1:]:
            a.sharex(axes[0])
        _agent_lines(axes[0], res.t, error_actual_plane_abs(res))
        _time_axis(
            axes[0],
            res,
            "e_abs",
            r"$|e_k|$ [m]",
            r"(b) position error $|e_k| = |r_k - c_d \pm i r_d e^{i\theta_k}|$",
        )
        axes[0].set_ylim(bottom=0)
        _agent_lines(axes[1], res.t, res.u)
        note = _clip_to_robust(axes[1], res.t, res.u)
        _time_axis(axes[1], res, "u", r"$u_k$ [m/s$^2$]", r"(c) acceleration control $u_k$" + note)
        _agent_lines(axes[2], res.t, res.omega)
        note = _clip_to_robust(axes[2], res.t, res.omega)
        _time_axis(
            axes[2],
            res,
            "omega",
            r"$\omega_k$ [rad/s]",
            r"(d) turn-rate control $\omega_k$" + note,
        )
        axes[2].set_xlabel(r"time $t$ [s]")
        for a in axes[:2]:
            a.tick_params(labelbottom=False)
        _agent_legend(fig, res.problem.n, circ + _marker_handles())
        fig.suptitle(_title(res, "original plane"))
    return fig


def fig_transformed_plane(res: SimulationResult) -> Figure:
    """Paper Figs. 4/5: the transformed plane (normalised frame).

    Panels: (a) trajectories ``rho_k`` with ``f(C)``, ``f(C')``; (b) ``|E_k|(t)``
    (``error_transformed_plane``, gid ``"E_abs"``) with ``delta_T``; (c) ``nu_k(t)`` [1/s^2]
    (``velocity_control_transformed_plane``, gid ``"nu"``); (d) ``Omega_k(t)`` [rad/s]
    (``curvature_control_transformed_plane``, gid ``"Omega"``) with ``s_d / sigma`` marked.
    """
    geom = res.problem.geometry
    gains = res.problem.gains
    with style():
        fig = _new_figure(11.5, 6.6)
        gs = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.25])
        ax = fig.add_subplot(gs[:, 0])
        circ = _transformed_circles(ax, geom)
        _trajectories(ax, res.rho.real, res.rho.imag, "trajectory", _final_window(res))
        R = max(geom.image_fence_radius, geom.image_orbit_radius)
        _fit_view(ax, 0j, R, res.rho.real, res.rho.imag)
        ax.set_xlabel(r"$\mathrm{Re}\,\rho_k$ (normalised)")
        ax.set_ylabel(r"$\mathrm{Im}\,\rho_k$ (normalised)")
        ax.set_title(r"(a) trajectories $\rho_k = f(r_k)$", loc="left")
        axes = [fig.add_subplot(gs[i, 1]) for i in range(3)]
        for a in axes[1:]:
            a.sharex(axes[0])
        _agent_lines(axes[0], res.t, res.E_abs)
        axes[0].axhline(geom.delta_T, color=_CP_COLOR, lw=1.2, ls="--", gid="delta_T")
        axes[0].set_ylim(0, 1.12 * geom.delta_T)
        _time_axis(
            axes[0],
            res,
            "E_abs",
            r"$|\mathcal{E}_k|$",
            r"(b) position error $|\mathcal{E}_k| = |\rho_k + i\sigma e^{i\gamma_k}|$"
            rf"; dashed: barrier $\delta_T = {geom.delta_T:.4g}$",
        )
        _agent_lines(axes[1], res.t, res.nu)
        note = _clip_to_robust(axes[1], res.t, res.nu)
        _time_axis(axes[1], res, "nu", "", r"(c) speed control $\nu_k$" + note)
        _scaled_axis(axes[1], res.nu, r"$\nu_k$", r"s$^{-2}$")
        _agent_lines(axes[2], res.t, res.Omega)
        note = _clip_to_robust(axes[2], res.t, res.Omega)
        steady = gains.s_d / geom.sigma
        axes[2].axhline(steady, color=_CP_COLOR, lw=1.2, ls="--", gid="Omega_steady")
        _time_axis(
            axes[2],
            res,
            "Omega",
            r"$\Omega_k$ [rad/s]",
            r"(d) turn-rate control $\Omega_k$; dashed: steady "
            rf"$s_d/\sigma = {steady:.4g}$ rad/s" + note,
        )
        axes[2].set_xlabel(r"time $t$ [s]")
        for a in axes[:2]:
            a.tick_params(labelbottom=False)
        _agent_legend(fig, res.problem.n, circ + _marker_handles())
        fig.suptitle(_title(res, "transformed plane"))
    return fig


def _annulus(ax: Axes, center: complex, r_in: float, r_out: float, **kw) -> None:
    th = np.linspace(0, 2 * np.pi, 361)
    outer = center + r_out * np.exp(1j * th)
    inner = center + r_in * np.exp(-1j * th)
    pts = np.concatenate([outer, inner])
    ax.fill(pts.real, pts.imag, lw=0, zorder=0, **kw)


def fig_speeds(res: SimulationResult) -> Figure:
    """Paper Fig. 6: speeds in both planes.

    Panels: (a) ``v_k(t)`` [m/s] (physical, gid ``"v"``); (b) ``s_k(t)`` [1/s]
    (transformed plane, ``s_k``, gid ``"s"``) with ``s_d`` and the speed-barrier band
    ``s_d +- delta_S`` (Corollary ``cor_positive_speeds``: both stay positive).
    """
    g = res.problem.gains
    with style():
        fig = _new_figure(10.5, 5.4)
        ax1, ax2 = fig.subplots(2, 1, sharex=True)
        _agent_lines(ax1, res.t, res.v)
        _time_axis(
            ax1,
            res,
            "v",
            r"$v_k$ [m/s]",
            r"(a) speed $v_k$ in the original plane (stays > 0, Cor. 2)",
        )
        ax1.axhline(0.0, color="0.2", lw=0.8)
        ax1.set_ylim(bottom=min(0.0, float(np.nanmin(res.v))) - 0.02 * float(np.nanmax(res.v)))
        ax1.tick_params(labelbottom=False)
        _agent_lines(ax2, res.t, res.s)
        ax2.axhline(g.s_d, color=_C_COLOR, lw=1.2, ls=_C_LS, gid="s_d")
        ax2.axhspan(
            g.s_d - g.delta_S, g.s_d + g.delta_S, color=_BAND_COLOR, alpha=_BAND_ALPHA, lw=0
        )
        for yb in (g.s_d - g.delta_S, g.s_d + g.delta_S):
            ax2.axhline(yb, color=_CP_COLOR, lw=1.0, ls="--")
        smax = float(np.nanmax(res.s))
        ax2.set_ylim(min(0.0, g.s_d - g.delta_S) - 0.03 * smax, max(g.s_d + g.delta_S, smax) * 1.05)
        _time_axis(
            ax2,
            res,
            "s",
            r"$s_k$ [s$^{-1}$] (normalised)",
            r"(b) speed $s_k = |f'(r_k)|\,v_k$ in the transformed plane; "
            rf"grey dashed: $s_d = {g.s_d:g}$; black dashed: speed barrier "
            rf"$s_d \pm \delta_S$ ($\delta_S = {g.delta_S:g}$)",
        )
        ax2.set_xlabel(r"time $t$ [s]")
        _agent_legend(fig, res.problem.n)
        fig.suptitle(_title(res, "speeds"))
    return fig


def fig_safety(res: SimulationResult) -> Figure:
    """The safety and convergence claims made visible.

    Panels: (a) barrier margin ``1 - |E_k|/delta_T`` (log axis, gid ``"margin"``): per agent
    at the samples, and ``min_k`` at every accepted integrator step (black, from
    ``res.step_min_D_ratio`` through :func:`margin_from_D_ratio`; label
    ``"min over agents, every step"``), with the engine's resolution floor; (b) distance to
    the geofence ``C'`` [m] (log axis, gid ``"clearance"``); (c) Lyapunov function ``V(t)``
    (``V_s`` / ``V_b``; log axis, gid ``"V"``); (d) ``|q(t)|`` (``shifted_order_parameter``,
    gid ``"q_abs"``) with the pattern's target (1: synchronisation, 0: balancing).
    """
    d = res.diagnostics
    with style():
        fig = _new_figure(11.5, 6.8)
        axs = fig.subplots(2, 2, sharex=True)
        (a, b), (c, e) = axs
        # (a) barrier margin
        m = barrier_margin(res)
        tiny = np.finfo(float).tiny
        _agent_lines(a, res.t, np.where(m > 0, m, np.nan), lw=1.1)
        extra: list[Any] = []
        env = step_margin(res)
        if env is not None and np.size(env):
            _series(
                a,
                res.step_t,
                np.where(env > 0, env, tiny),
                color="0.35",
                lw=3.5,
                alpha=0.35,
                label="min over agents, every step",
                zorder=1,
                solid_capstyle="butt",
            )
            extra.append(
                Line2D(
                    [],
                    [],
                    color="0.35",
                    lw=3.5,
                    alpha=0.35,
                    label="min over agents, every integrator step",
                )
            )
        handoff = getattr(d, "handoff", None)
        if handoff and handoff.get("t") is not None:
            a.axvline(float(handoff["t"]), color="0.3", ls=":", lw=1.2, gid="chart_handoff")
            extra.append(
                Line2D(
                    [],
                    [],
                    color="0.3",
                    ls=":",
                    lw=1.2,
                    label=f"hand-over to barrier charts (t = {float(handoff['t']):.4g} s)",
                )
            )
        floor = res.engine.get("resolution_floor") if res.engine else None
        if floor and res.status == "barrier_resolution_lost":
            fl = float(margin_from_D_ratio(floor))
            a.axhline(fl, color=_CP_COLOR, ls="--", lw=1.0, gid="resolution_floor")
            a.annotate(
                "resolution floor",
                (0.01, fl),
                xycoords=("axes fraction", "data"),
                ha="left",
                va="bottom",
                fontsize=8.5,
                color=_CP_COLOR,
            )
        a.set_yscale("log")
        closest = float(margin_from_D_ratio(d.min_D_ratio))
        _time_axis(
            a,
            res,
            "margin",
            r"$1 - |\mathcal{E}_k|/\delta_T$",
            r"(a) barrier margin $1 - |\mathcal{E}_k|/\delta_T$ (> 0: barrier holds)"
            f"\nclosest over every step: {_sci(closest)} "
            f"(agent {d.min_D_agent}, t = {d.min_D_time:.4g} s)",
        )
        # (b) geofence clearance
        cl = fence_clearance(res)
        _agent_lines(b, res.t, np.where(cl > 0, cl, np.nan), lw=1.1)
        b.set_yscale("log")
        sub = ""
        if math.isfinite(d.min_fence_clearance_m) and d.min_fence_clearance_m > 0:
            b.plot(
                [d.min_fence_clearance_time],
                [d.min_fence_clearance_m],
                ls="none",
                marker="v",
                color="black",
                ms=7,
                zorder=6,
                gid="min_clearance",
                clip_on=False,
            )
            sub = (
                f"\nsmallest over every step (▼): {_sci(d.min_fence_clearance_m)} m "
                f"(agent {d.min_fence_clearance_agent}, "
                f"t = {d.min_fence_clearance_time:.4g} s)"
            )
        _time_axis(
            b,
            res,
            "clearance",
            r"distance to $\mathcal{C}'$ [m]",
            r"(b) geofence clearance (> 0: inside $\mathcal{C}'$)" + sub,
        )
        # (c) Lyapunov function
        V = np.asarray(res.V, dtype=float)
        _series(c, res.t, np.where(V > 0, V, np.nan), color="black", lw=1.5, label="V")
        c.set_yscale("log")
        name = "V_s" if res.problem.gains.K < 0 else "V_b"
        # multirate checks V (a whole-swarm quantity) at its window ends, not at agent steps
        where = (
            "window end"
            if str((res.engine or {}).get("method", "")).startswith("multirate")
            else "step"
        )
        if d.lyapunov_nonincreasing:
            mono = f"non-increasing at every {where}"
        else:
            mono = (
                f"largest increase between {where}s {_sci(d.max_lyapunov_increase)} "
                f"(tolerance {_sci(d.lyapunov_tolerance)})"
            )
        _time_axis(c, res, "V", rf"${name}$", rf"(c) Lyapunov function ${name}(t)$" + f"\n{mono}")
        c.set_xlabel(r"time $t$ [s]")
        # (d) order parameter
        q = np.abs(res.q)
        _series(e, res.t, q, color="black", lw=1.5, label="|q|")
        target = 1.0 if res.problem.gains.K < 0 else 0.0
        e.axhline(target, color="#009E73", ls="--", lw=1.2, gid="q_target")
        e.set_ylim(-0.03, 1.05)
        _time_axis(
            e,
            res,
            "q_abs",
            r"$|q|$",
            rf"(d) order parameter $|q|$; dashed: target {target:g} "
            f"({res.problem.pattern})\nfinal |q| = {abs(res.q[-1]):.4f}",
        )
        e.set_xlabel(r"time $t$ [s]")
        a.tick_params(labelbottom=False)
        b.tick_params(labelbottom=False)
        _agent_legend(fig, res.problem.n, extra)
        fig.suptitle(_title(res, "safety and convergence"))
    return fig


def _sci(x: float) -> str:
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    e = math.floor(math.log10(abs(x)))
    if -3 <= e <= 3:
        return f"{x:.3g}"
    return rf"${x / 10**e:.2f}\times 10^{{{e}}}$"


# ---------------------------------------------------------------------------- Möbius map
_GRID_COLOR = "0.25"
_REGION_STYLE = {
    "inner": "#56B4E9",  # disc enclosed by the inner circle
    "band": "#009E73",  # between the circles
    "outer": "#BBBBBB",  # outside the outer circle
    "cprime": "#E69F00",  # inside C' when C' is beside C
}


def _regions(geom: Geometry) -> list[tuple[int, str, str]]:
    """``(code, label, colour)``, code = 1*[inside C] + 2*[inside C']."""
    C, Cp = r"$\mathcal{C}$", r"$\mathcal{C}'$"
    if geom.nesting == "geofence":
        return [
            (3, f"inside {C}", _REGION_STYLE["inner"]),
            (2, f"between {C} and {Cp} (permitted)", _REGION_STYLE["band"]),
            (0, f"outside {Cp} (forbidden)", _REGION_STYLE["outer"]),
        ]
    if geom.nesting == "keep_out_inside":
        return [
            (3, f"inside {Cp} (forbidden)", _REGION_STYLE["inner"]),
            (1, f"between {Cp} and {C} (permitted)", _REGION_STYLE["band"]),
            (0, f"outside {C}", _REGION_STYLE["outer"]),
        ]
    return [
        (1, f"inside {C}", _REGION_STYLE["inner"]),
        (2, f"inside {Cp} (forbidden)", _REGION_STYLE["cprime"]),
        (0, "outside both", _REGION_STYLE["outer"]),
    ]


def _classify(geom: Geometry, p: np.ndarray) -> np.ndarray:
    in_c = np.abs(p - geom.orbit_center) < geom.orbit_radius
    in_cp = np.abs(p - geom.fence_center) < geom.fence_radius
    return in_c.astype(int) + 2 * in_cp.astype(int)


def _region_image(
    ax: Axes,
    codes: np.ndarray,
    extent: tuple[float, float, float, float],
    regions: list[tuple[int, str, str]],
) -> None:
    rgba = np.ones(codes.shape + (4,))
    for code, _, col in regions:
        rgba[codes == code] = mpl.colors.to_rgba(col, 0.55)
    ax.imshow(rgba, extent=extent, origin="lower", interpolation="nearest", zorder=0)


def _grid_curves(geom: Geometry, R: float) -> list[np.ndarray]:
    """A polar grid about the orbit centre (physical, complex): circles and rays."""
    c, rd = geom.orbit_center, geom.orbit_radius
    th = np.linspace(0, 2 * np.pi, 721)
    curves = [c + rd * f * np.exp(1j * th) for f in (0.5, 1.5, 2.0, 2.5) if rd * f < R * 1.4]
    rr = np.linspace(0, R * 1.5, 400)
    curves += [c + rr * np.exp(1j * a) for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)]
    return curves


def _break_far(w: np.ndarray, lim: float) -> np.ndarray:
    w = w.astype(complex).copy()
    w[~np.isfinite(w) | (np.abs(w) > 4 * lim)] = np.nan
    return w


def fig_mobius_mapping(geometry: Geometry | SimulationResult, npix: int = 500) -> Figure:
    """Paper Fig. ``fig_mobius_mapping``: the regions of the two circles under both roots.

    Left: the physical plane with ``C``, ``C'`` and the three regions they bound (coloured),
    a polar grid about the orbit centre, and the pole ``-1/alpha`` of each map (sent to
    infinity).  Middle/right: the transformed plane (normalised frame) under ``alpha_s``
    (preserves the interior-exterior relation) and ``alpha_l`` (reverses it): each pixel is
    coloured by the region of its preimage ``f^{-1}(w)``, and the grid is drawn mapped;
    ``f(C): |w| = |alpha|`` and ``f(C'): |w| = |(lambda + alpha)/mu|`` are concentric.

    Parameters
    ----------
    geometry : Geometry or SimulationResult
        The circles (a result's ``problem.geometry`` is used).
    npix : int
        Resolution of the region images (pixels per side).
    """
    from mobius_formation.model.geometry import Geometry as _G

    geom = geometry if isinstance(geometry, _G) else geometry.problem.geometry
    regions = _regions(geom)
    if geom.concentric:
        maps = [("identity", geom)]
    else:
        maps = [
            (
                r,
                _G.from_circles(
                    geom.orbit_center,
                    geom.orbit_radius,
                    geom.fence_center,
                    geom.fence_radius,
                    r,
                    geom.direction,
                ),
            )
            for r in ("small", "large")
        ]
    with style():
        fig = _new_figure(4.4 * (1 + len(maps)), 5.6)
        axs = fig.subplots(1, 1 + len(maps))
        ax = axs[0]
        ax.set_gid("z_plane")
        # physical plane
        pts = [
            geom.orbit_center + geom.orbit_radius * np.exp(1j * np.linspace(0, 6.3, 64)),
            geom.fence_center + geom.fence_radius * np.exp(1j * np.linspace(0, 6.3, 64)),
        ]
        pts += [np.atleast_1d(g.to_physical(g.pole)) for _, g in maps if g.pole is not None]
        allp = np.concatenate(pts)
        cen = 0.5 * (
            complex(allp.real.min(), allp.imag.min()) + complex(allp.real.max(), allp.imag.max())
        )
        R = 1.12 * max(allp.real.max() - allp.real.min(), allp.imag.max() - allp.imag.min()) / 2
        ext = (cen.real - R, cen.real + R, cen.imag - R, cen.imag + R)
        gx = np.linspace(ext[0], ext[1], npix)
        gy = np.linspace(ext[2], ext[3], npix)
        P = gx[None, :] + 1j * gy[:, None]
        _region_image(ax, _classify(geom, P), ext, regions)
        curves = _grid_curves(geom, R)
        for cv in curves:
            ax.plot(cv.real, cv.imag, color=_GRID_COLOR, lw=0.5, alpha=0.6, zorder=1)
        _circle(
            ax, geom.orbit_center, geom.orbit_radius, color=_C_COLOR, lw=1.8, ls=_C_LS, zorder=3
        )
        _circle(ax, geom.fence_center, geom.fence_radius, color=_CP_COLOR, lw=2.0, zorder=3)
        for (root, g), mk in zip(maps, ("X", "P"), strict=False):
            if g.pole is None:
                continue
            pp = g.to_physical(g.pole)
            sub = "s" if root == "small" else "\u2113"
            ax.plot(
                pp.real,
                pp.imag,
                ls="none",
                marker=mk,
                color="black",
                ms=8,
                zorder=5,
                label=rf"pole $-1/\alpha_{sub}$ ↦ ∞",
            )
        ax.set_xlim(ext[0], ext[1])
        ax.set_ylim(ext[2], ext[3])
        ax.set_aspect("equal")
        ax.set_xlabel(r"$x$ [m]")
        ax.set_ylabel(r"$y$ [m]")
        ax.set_title(r"original plane ($z$)", loc="left")
        if not geom.concentric:
            ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
        for ax, (root, g) in zip(axs[1:], maps, strict=True):
            ax.set_gid(f"w_plane_{root}")
            W = max(g.image_fence_radius, g.image_orbit_radius, 1.0) * 1.3
            wext = (-W, W, -W, W)
            wx = np.linspace(-W, W, npix)
            Wg = wx[None, :] + 1j * wx[:, None]
            with np.errstate(all="ignore"):
                pre = g.to_physical(g.f_inv(Wg))
            _region_image(ax, _classify(geom, pre), wext, regions)
            for cv in curves:
                with np.errstate(all="ignore"):
                    w = _break_far(g.f(g.to_normalised(cv)), W)
                ax.plot(w.real, w.imag, color=_GRID_COLOR, lw=0.5, alpha=0.6, zorder=1)
            _circle(ax, 0j, g.image_orbit_radius, color=_C_COLOR, lw=1.8, ls=_C_LS, zorder=3)
            _circle(ax, 0j, g.image_fence_radius, color=_CP_COLOR, lw=2.0, zorder=3)
            if not g.concentric:
                ax.plot(
                    1.0,
                    0.0,
                    ls="none",
                    marker="*",
                    color="black",
                    ms=10,
                    zorder=5,
                    label=r"$f(\infty) = 1$",
                )
                ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
            ax.set_xlim(-W, W)
            ax.set_ylim(-W, W)
            ax.set_aspect("equal")
            ax.set_xlabel(r"$\mathrm{Re}\,w$")
            ax.set_ylabel(r"$\mathrm{Im}\,w$")
            if root == "identity":
                ax.set_title("concentric circles: identity map", loc="left")
            else:
                sub = "s" if root == "small" else "\u2113"
                kind = "preserved" if root == "small" else "reversed"
                ax.set_title(
                    rf"$w = f(z)$, $\alpha_{sub} = {g.alpha:.4g}$: "
                    f"inside/outside {kind}",
                    loc="left",
                )
                ax.text(
                    0.98,
                    0.02,
                    rf"$|f(\mathcal{{C}})| = {g.image_orbit_radius:.4g}$"
                    "\n"
                    rf"$|f(\mathcal{{C}}')| = {g.image_fence_radius:.4g}$",
                    transform=ax.transAxes,
                    ha="right",
                    va="bottom",
                    fontsize=8.5,
                    bbox={"boxstyle": "round", "fc": "white", "ec": "0.8", "alpha": 0.9},
                )
        handles = [Patch(color=col, alpha=0.55, label=lab) for _, lab, col in regions]
        handles += [
            Line2D(
                [], [], color=_C_COLOR, lw=1.8, ls=_C_LS, label=r"$\mathcal{C}$, $f(\mathcal{C})$"
            ),
            Line2D(
                [],
                [],
                color=_CP_COLOR,
                lw=2,
                label=r"$\mathcal{C}'$, "
                r"$f(\mathcal{C}')$",
            ),
            Line2D(
                [],
                [],
                color=_GRID_COLOR,
                lw=0.8,
                alpha=0.6,
                label=r"polar grid about the centre of $\mathcal{C}$, and its images",
            ),
        ]
        fig.legend(handles=handles, loc="outside lower center", ncol=3, frameon=False)
        fig.suptitle(
            rf"Möbius map of the circles: $\lambda = {geom.lam:.4g}$, "
            rf"$\mu = {geom.mu:.4g}$ ({geom.nesting.replace('_', ' ')})"
        )
    return fig


# ---------------------------------------------------------------------------- overview
def fig_overview(res: SimulationResult) -> Figure:
    """Compact summary (README): both planes' trajectories, the barrier margin, ``|q|``.

    Panel gids: ``"trajectory_original"``, ``"trajectory_transformed"``, ``"margin"``,
    ``"q_abs"``.
    """
    geom = res.problem.geometry
    with style():
        fig = _new_figure(13.0, 3.9)
        axs = fig.subplots(1, 4, width_ratios=[1, 1, 1.25, 1.25])
        a = axs[0]
        view = _physical_view(res)
        _physical_circles(a, geom, view)
        _trajectories(a, res.x, res.y, "trajectory_original", _final_window(res))
        a.set_xlim(view[0], view[1])
        a.set_ylim(view[2], view[3])
        a.set_xlabel(r"$x$ [m]")
        a.set_ylabel(r"$y$ [m]")
        a.set_title("original plane", loc="left")
        b = axs[1]
        _transformed_circles(b, geom)
        _trajectories(b, res.rho.real, res.rho.imag, "trajectory_transformed", _final_window(res))
        Rw = max(geom.image_fence_radius, geom.image_orbit_radius)
        _fit_view(b, 0j, Rw, res.rho.real, res.rho.imag)
        b.set_xlabel(r"$\mathrm{Re}\,\rho$")
        b.set_ylabel(r"$\mathrm{Im}\,\rho$")
        b.set_title("transformed plane", loc="left")
        c = axs[2]
        m = barrier_margin(res)
        _agent_lines(c, res.t, np.where(m > 0, m, np.nan), lw=1.1)
        c.set_yscale("log")
        _time_axis(c, res, "margin", r"$1 - |\mathcal{E}_k|/\delta_T$", "barrier margin (log)")
        c.set_xlabel(r"time $t$ [s]")
        e = axs[3]
        _series(e, res.t, np.abs(res.q), color="black", lw=1.5)
        target = 1.0 if res.problem.gains.K < 0 else 0.0
        e.axhline(target, color="#009E73", ls="--", lw=1.2)
        e.set_ylim(-0.03, 1.05)
        _time_axis(e, res, "q_abs", r"$|q|$", rf"order parameter $|q|$ → {target:g}")
        e.set_xlabel(r"time $t$ [s]")
        _agent_legend(
            fig,
            res.problem.n,
            _circle_handles(None, geom.nesting != "geofence") + _marker_handles(),
        )
        fig.suptitle(_title(res, "overview"))
    return fig


# ---------------------------------------------------------------------------- driver
_MAKERS = {
    "fig_original_plane": fig_original_plane,
    "fig_transformed_plane": fig_transformed_plane,
    "fig_speeds": fig_speeds,
    "fig_safety": fig_safety,
    "fig_mobius_mapping": fig_mobius_mapping,
    "fig_overview": fig_overview,
}


def save_figure(
    fig: Figure,
    out_dir: str | Path,
    name: str,
    formats: Iterable[str] = ("png", "pdf"),
    dpi: float | None = None,
) -> list[Path]:
    """Save ``fig`` as ``out_dir/name.<fmt>`` for each format (PNG raster, PDF vector)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    formats = list(formats)
    # PNG first: one Agg draw lays the figure out and renders it (savefig would add a
    # layout-only draw first); the layout (figure fractions and points, the same at every
    # dpi) is then kept for the other formats instead of being solved again for each
    formats.sort(key=lambda f: f != "png")
    for fmt in formats:
        p = out / f"{name}.{fmt}"
        with style():
            if fmt == "png":
                _save_png(fig, p, dpi)
            else:
                meta = {"Creator": "mobius-formation"}
                if fmt == "pdf":
                    meta["CreationDate"] = None
                fig.savefig(p, format=fmt, dpi=dpi, metadata=meta)
        fig.set_layout_engine(None)
        paths.append(p)
    return paths


def _save_png(fig: Figure, path: Path, dpi: float | None) -> None:
    """Render ``fig`` once with Agg at ``dpi`` (default ``savefig.dpi``) and write the PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image, PngImagePlugin

    d = float(dpi if dpi is not None else mpl.rcParams["savefig.dpi"])
    old = fig.dpi
    canvas = FigureCanvasAgg(fig)
    try:
        fig.set_dpi(d)
        canvas.draw()
        img = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba())
    finally:
        fig.set_dpi(old)
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", "mobius-formation")
    img.save(path, format="png", pnginfo=info, dpi=(d, d))


def plot_result(
    res: SimulationResult,
    out_dir: str | Path | None = None,
    *,
    figures: Iterable[str] | None = None,
    formats: Iterable[str] = ("png", "pdf"),
    dpi: float | None = None,
    progress: bool | None = False,
) -> dict[str, Figure]:
    """Make the figure set of a result and optionally save it.

    Parameters
    ----------
    res : SimulationResult
    out_dir : str or Path or None
        Where to write ``<name>.png`` and ``<name>.pdf``; ``None``: do not save.
    figures : iterable of str or None
        Subset of :data:`FIGURES` (default: all).
    formats : iterable of str
        File formats (any matplotlib supports; default PNG and PDF).
    dpi : float or None
        Raster resolution (default 150).
    progress : bool or None
        Show a progress bar, one step per figure (``None``: when stderr is a terminal).

    Returns
    -------
    dict of str to Figure
        The figures, by name (in the order of :data:`FIGURES`).
    """
    names = list(FIGURES if figures is None else figures)
    unknown = [n for n in names if n not in _MAKERS]
    if unknown:
        raise ValueError(f"figures: unknown {unknown}; available: {list(FIGURES)}")
    formats = tuple(formats)
    out: dict[str, Figure] = {}
    bar = progress_bar(progress, len(names), "figures", "fig")
    try:
        for name in names:
            if bar is not None:
                bar.set_postfix_str(name)
            fig = _MAKERS[name](res)
            if out_dir is not None:
                save_figure(fig, out_dir, name, formats, dpi)
            out[name] = fig
            if bar is not None:
                bar.update()
    finally:
        if bar is not None:
            bar.close()
    return out

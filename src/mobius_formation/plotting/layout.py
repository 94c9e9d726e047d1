"""Building blocks of the figures: titles and status notes, agent lines and legends, time and
scaled axes, the circles of both planes and the views that frame them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from mobius_formation.plotting.derived import RASTER_POINTS, decimate, robust_limits
from mobius_formation.plotting.style import (
    _BAND_ALPHA,
    _BAND_COLOR,
    _C_COLOR,
    _C_LS,
    _CP_COLOR,
    COLORBAR_AGENTS,
    MANY_AGENTS,
    _agent_cmap,
    _agent_colors,
    _agent_ls,
    agent_color,
    agent_colors,
    agent_label,
)

__all__ = []

if TYPE_CHECKING:  # pragma: no cover
    from mobius_formation.model.geometry import Geometry
    from mobius_formation.sim.simulate import SimulationResult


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
    for ev in getattr(res.diagnostics, "events", None) or []:  # topology switches
        if ev.get("t") is not None:
            ax.axvline(
                float(ev["t"]), color="0.55", ls="--", lw=0.9, zorder=0.5, gid="topology_switch"
            )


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


def _annulus(ax: Axes, center: complex, r_in: float, r_out: float, **kw) -> None:
    th = np.linspace(0, 2 * np.pi, 361)
    outer = center + r_out * np.exp(1j * th)
    inner = center + r_in * np.exp(-1j * th)
    pts = np.concatenate([outer, inner])
    ax.fill(pts.real, pts.imag, lw=0, zorder=0, **kw)


def _sci(x: float) -> str:
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    e = math.floor(math.log10(abs(x)))
    if -3 <= e <= 3:
        return f"{x:.3g}"
    return rf"${x / 10**e:.2f}\times 10^{{{e}}}$"

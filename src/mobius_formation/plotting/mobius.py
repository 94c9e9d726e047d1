"""The Mobius map as a figure (:func:`fig_mobius_mapping`): both planes side by side, the
regions each circle bounds, and a grid carried across by the map.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import matplotlib as mpl
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from mobius_formation.plotting.layout import _circle, _new_figure
from mobius_formation.plotting.style import (
    _C_COLOR,
    _C_LS,
    _CP_COLOR,
    _GRID_COLOR,
    _REGION_STYLE,
    style,
)

__all__ = [
    "fig_mobius_mapping",
]

if TYPE_CHECKING:  # pragma: no cover
    from mobius_formation.model.geometry import Geometry
    from mobius_formation.sim.simulate import SimulationResult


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

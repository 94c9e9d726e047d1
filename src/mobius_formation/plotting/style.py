"""The figures' look: the paper's palette, line styles and rcParams (:func:`style`), and one
colour, line style and label per agent (a colormap beyond ``MANY_AGENTS``).
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import matplotlib as mpl
import numpy as np

__all__ = [
    "style",
    "agent_color",
    "COLORBAR_AGENTS",
    "agent_colors",
    "agent_label",
    "MANY_AGENTS",
]

if TYPE_CHECKING:  # pragma: no cover
    pass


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


#: Above this many agents the figures draw all agents as one collection per panel (colours
#: cycle) and the legend names no agents: a swarm's 1,000 legend entries and 4,000 artists
#: per panel took minutes and collapsed the layout.
MANY_AGENTS = 20


def _agent_colors(n: int) -> list:
    return agent_colors(n)


_BAND_COLOR = "0.45"


_BAND_ALPHA = 0.13


# ---------------------------------------------------------------------------- Möbius map
_GRID_COLOR = "0.25"


_REGION_STYLE = {
    "inner": "#56B4E9",  # disc enclosed by the inner circle
    "band": "#009E73",  # between the circles
    "outer": "#BBBBBB",  # outside the outer circle
    "cprime": "#E69F00",  # inside C' when C' is beside C
}

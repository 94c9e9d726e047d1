"""Figures and animations of results (the paper's figures, the Mobius figure,
sweeps).  May import: ``model``, ``config``, ``analysis``, ``results``, ``sim``.
"""

from mobius_formation.plotting.derived import (
    PIXEL_BINS,
    RASTER_POINTS,
    barrier_margin,
    decimate,
    error_actual_plane_abs,
    fence_clearance,
    margin_from_D_ratio,
    pair_distance,
    robust_limits,
    step_margin,
)
from mobius_formation.plotting.figures import (
    fig_original_plane,
    fig_overview,
    fig_safety,
    fig_speeds,
    fig_transformed_plane,
    plot_pair_distance,
    plot_result,
)
from mobius_formation.plotting.mobius import (
    fig_mobius_mapping,
)
from mobius_formation.plotting.save import (
    save_figure,
)
from mobius_formation.plotting.style import (
    COLORBAR_AGENTS,
    MANY_AGENTS,
    agent_color,
    agent_colors,
    agent_label,
    style,
)

__all__ = [
    "style",
    "agent_color",
    "COLORBAR_AGENTS",
    "agent_colors",
    "agent_label",
    "MANY_AGENTS",
    "margin_from_D_ratio",
    "barrier_margin",
    "step_margin",
    "fence_clearance",
    "pair_distance",
    "plot_pair_distance",
    "error_actual_plane_abs",
    "PIXEL_BINS",
    "RASTER_POINTS",
    "decimate",
    "robust_limits",
    "fig_mobius_mapping",
    "save_figure",
    "fig_original_plane",
    "fig_transformed_plane",
    "fig_speeds",
    "fig_safety",
    "fig_overview",
    "plot_result",
]

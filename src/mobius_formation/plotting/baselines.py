"""The baselines' figure: every method's trajectories side by side, one panel per method, with
the orbit, the true fence and (concentric panel) the shrunk fence (:func:`fig_compare`).  It
draws the plain data of a :class:`mobius_formation.design.baselines.Comparison` (the problem,
the runs' samples and metrics, the shrunk radius), so this layer need not import ``design``.
"""

from __future__ import annotations

from typing import Any

__all__ = ["fig_compare"]


def fig_compare(comp: Any, shrunk_radius: float | None = None):
    """All trajectories side by side: one panel per method, with the orbit ``C``, the true
    fence ``C'`` and (concentric panel) the shrunk fence; start and end marked.

    Parameters
    ----------
    comp : Comparison
        A :class:`mobius_formation.design.baselines.Comparison`, or any object with its plain
        data: ``problem`` (a :class:`~mobius_formation.model.problem.Problem`) and ``runs``
        (each with ``method``, ``label``, ``status``, ``ran``, ``x``, ``y``, ``metrics``).
    shrunk_radius : float, optional
        Radius [m] of the concentric design's shrunk fence, drawn about the orbit centre in
        the ``concentric`` panel; default the concentric run's ``metrics["radius_m"]``
        (:func:`~mobius_formation.design.baselines.concentric_area_lost`).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    from mobius_formation.plotting.style import agent_color, style

    geom = comp.problem.geometry
    if shrunk_radius is None:
        shrunk_radius = next(
            (r.metrics.get("radius_m") for r in comp.runs if r.method == "concentric"), None
        )
    n_m = len(comp.runs)
    with style():
        fig = Figure(figsize=(3.3 * n_m, 3.6), layout="constrained")
        axes = fig.subplots(1, n_m, squeeze=False)[0]
        R = geom.fence_radius
        c = geom.fence_center
        for ax, run in zip(axes, comp.runs, strict=True):
            ax.add_patch(Circle((c.real, c.imag), R, fill=False, color="black", lw=1.2))
            oc = geom.orbit_center
            ax.add_patch(
                Circle((oc.real, oc.imag), geom.orbit_radius, fill=False, color="0.35", ls="--")
            )
            if run.method == "concentric" and shrunk_radius is not None:
                ax.add_patch(
                    Circle(
                        (oc.real, oc.imag),
                        shrunk_radius,
                        fill=False,
                        color="#D55E00",
                        lw=1.2,
                        ls="-.",
                    )
                )
            s0 = comp.problem.initial
            for k in range(comp.problem.n):
                col = agent_color(k)
                if run.ran:
                    ax.plot(run.x[:, k], run.y[:, k], color=col, lw=0.9)
                    ax.plot(run.x[-1, k], run.y[-1, k], "o", color=col, ms=4)
                ax.plot(s0.x[k], s0.y[k], "x", color=col, ms=5)
            span = max(R, abs(c - oc) + R) * 1.12
            ax.set_xlim(c.real - span, c.real + span)
            ax.set_ylim(c.imag - span, c.imag + span)
            ax.set_aspect("equal")
            clear = run.metrics.get("min_fence_clearance_m")
            note = run.status.replace("_", " ")
            if clear is not None and run.ran:
                note += f"\nclosest to fence {clear:.2g} m"
            ax.set_title(f"{run.label}\n{note}", fontsize=9)
            ax.set_xlabel("x [m]")
        axes[0].set_ylabel("y [m]")
    return fig

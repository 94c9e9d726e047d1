"""Figures of sweeps and tuning: margin heat-maps, outcome distributions, the Pareto front,
and the arena (polygon, derived fence circle, orbit)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["margin_heatmap", "distributions", "pareto_figure", "arena_figure", "sweep_figures"]


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=120, bbox_inches="tight")
    tmp.replace(path)
    _plt().close(fig)
    return path


def margin_heatmap(table, x: str, y: str, path, value: str = "min_body_clearance_m"):
    """Worst case (min over replicates and other parameters) of ``value`` over two swept
    parameters ``x`` and ``y`` (column names of a sweep table)."""
    plt = _plt()
    piv = table.groupby([y, x])[value].min().unstack(x)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    im = ax.imshow(piv.to_numpy(float), origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(piv.shape[1]), [f"{v:.3g}" for v in piv.columns])
    ax.set_yticks(range(piv.shape[0]), [f"{v:.3g}" for v in piv.index])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    for i in range(piv.shape[0]):
        for j in range(piv.shape[1]):
            v = piv.iat[i, j]
            ax.text(j, i, f"{v:.3f}", ha="center", va="center", color="w", fontsize=8)
    fig.colorbar(im, ax=ax, label=f"worst {value}")
    ax.set_title(f"worst-case {value} over starts")
    return _save(fig, path)


def distributions(table, path):
    """Histograms of time to converge and of the closest body approach over all runs."""
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
    ttc = table["time_to_converge"].to_numpy(float)
    conv = np.isfinite(ttc)
    axs[0].hist(ttc[conv], bins=30, color="C0")
    axs[0].set_xlabel("time to converge [s]")
    axs[0].set_ylabel("runs")
    axs[0].set_title(f"converged: {conv.sum()} of {len(ttc)}")
    bc = table["min_body_clearance_m"].to_numpy(float)
    axs[1].hist(bc[np.isfinite(bc)], bins=30, color="C1")
    axs[1].set_xlabel("closest approach of a robot body to the walls [m]")
    axs[1].set_title(f"min {np.nanmin(bc):.4g} m")
    return _save(fig, path)


def pareto_figure(trials, pareto, margin: float, path):
    """Worst-case body clearance against worst-case time to converge of every tuner trial,
    the Pareto front and the required margin."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    if len(trials):
        t = trials["worst_time_to_converge"].to_numpy(float)
        c = trials["min_body_clearance_m"].to_numpy(float)
        fin = np.isfinite(t)
        ax.scatter(t[fin], c[fin], s=14, color="0.6", label="trials (converged)")
    if len(pareto):
        ax.plot(
            pareto["worst_time_to_converge"],
            pareto["min_body_clearance_m"],
            "o-",
            color="C3",
            label="Pareto front",
        )
    ax.axhline(margin, color="k", ls="--", lw=1, label=f"margin {margin:g} m")
    ax.set_xlabel("worst-case time to converge [s]")
    ax.set_ylabel("worst-case body clearance [m]")
    ax.legend(fontsize=8)
    ax.set_title("tuner: margin vs time to converge (sampled loop)")
    return _save(fig, path)


def arena_figure(arena, geometry, path, x0=None, y0=None):
    """The polygon (and keep-outs), the derived fence circle ``C'``, its body margin band,
    the orbit and optionally start positions."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 5))
    for k, ring in enumerate(arena.rings):
        r = np.vstack([ring, ring[:1]])
        ax.plot(r[:, 0], r[:, 1], "k-", lw=2 if k == 0 else 1.5)
    phi = np.linspace(0, 2 * np.pi, 400)
    c, R = geometry.fence_center, geometry.fence_radius
    ax.plot(*_xy(c + R * np.exp(1j * phi)), "C3-", label="fence circle C' (robot centres)")
    ax.plot(
        *_xy(c + (R + arena.robot_radius) * np.exp(1j * phi)),
        "C3:",
        label="body edge on C'",
    )
    oc, r = geometry.orbit_center, geometry.orbit_radius
    ax.plot(*_xy(oc + r * np.exp(1j * phi)), "C0-", label="orbit")
    if x0 is not None:
        ax.plot(x0, y0, "C2o", ms=4, label="starts")
    ax.set_aspect("equal")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return _save(fig, path)


def _xy(z):
    return z.real, z.imag


def sweep_figures(table, keys: list[str], out_dir) -> list[Path]:
    """The figure set of a sweep: distributions, and a heat-map over the first two numeric
    swept parameters with more than one value."""
    out = Path(out_dir)
    paths = [distributions(table, out / "distributions.png")]
    num = [
        k
        for k in keys
        if k in table and np.issubdtype(table[k].dtype, np.number) and table[k].nunique() > 1
    ]
    if len(num) >= 2:
        paths.append(margin_heatmap(table, num[0], num[1], out / "margin_heatmap.png"))
    return paths

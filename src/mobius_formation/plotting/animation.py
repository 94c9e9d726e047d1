"""Animation of a result: both planes side by side, headless.

Left: the physical plane with the orbit ``C`` and the geofence ``C'``; right: the transformed
plane (normalised frame) with ``f(C)`` and ``f(C')`` and the band allowed by
``|E_k| < delta_T``.  Each agent has a fading trail, a heading arrow (``e^{i theta_k}``
physical, ``e^{i gamma_k}`` transformed) and the time stamp is shown.

A GIF is always written (frames rendered with Agg, quantised to one shared palette and
assembled with Pillow, which keeps it small); an MP4 is written as well when ``ffmpeg`` is
available to matplotlib.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib import colors as mpl_colors
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from mobius_formation._progress import progress_bar
from mobius_formation.plotting.layout import (
    _circle_handles,
    _physical_circles,
    _physical_view,
    _transformed_circles,
)
from mobius_formation.plotting.style import MANY_AGENTS, agent_color, agent_label, style

if TYPE_CHECKING:  # pragma: no cover
    from mobius_formation.sim.simulate import SimulationResult

__all__ = ["animate_result", "frame_indices", "ffmpeg_available"]


def ffmpeg_available() -> bool:
    """Whether matplotlib can write MP4 (an ``ffmpeg`` executable is found)."""
    from matplotlib import animation as mpl_animation

    return bool(mpl_animation.writers.is_available("ffmpeg")) or shutil.which("ffmpeg") is not None


def frame_indices(t: np.ndarray, frames: int) -> np.ndarray:
    """Sample indices of ``frames`` frames evenly spaced in time (first and last included)."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        raise ValueError("the result has no samples to animate")
    frames = max(1, min(int(frames), t.size))
    targets = np.linspace(t[0], t[-1], frames)
    idx = np.clip(np.searchsorted(t, targets), 0, t.size - 1)
    return idx


class _Scene:
    """The figure and the artists updated frame by frame."""

    def __init__(
        self, res: SimulationResult, trail: float, width_px: int, dpi: int, blit: bool = True
    ):
        self.res = res
        self.blit = blit
        geom = res.problem.geometry
        self.trail = trail
        w_in = width_px / dpi
        self.fig = Figure(figsize=(w_in, w_in * 0.52), dpi=dpi, layout="constrained")
        FigureCanvasAgg(self.fig)
        axp, axt = self.fig.subplots(1, 2)
        view = _physical_view(res, pad=0.04)
        _physical_circles(axp, geom, view, npix=240)
        axp.set_xlim(view[0], view[1])
        axp.set_ylim(view[2], view[3])
        axp.set_aspect("equal", adjustable="box")
        axp.set_title("original plane", loc="left")
        axp.set_xlabel(r"$x$ [m]")
        axp.set_ylabel(r"$y$ [m]")
        _transformed_circles(axt, geom)
        R = max(geom.image_fence_radius, geom.image_orbit_radius) * 1.06
        rr = np.abs(res.rho)
        R = max(R, float(np.nanmax(rr)) * 1.04) if rr.size else R
        axt.set_xlim(-R, R)
        axt.set_ylim(-R, R)
        axt.set_aspect("equal", adjustable="box")
        axt.set_title(r"transformed plane $\rho = f(r)$", loc="left")
        axt.set_xlabel(r"$\mathrm{Re}\,\rho$")
        axt.set_ylabel(r"$\mathrm{Im}\,\rho$")
        for ax in (axp, axt):
            ax.grid(False)
        n = res.problem.n
        self.data = [
            (axp, np.asarray(res.x), np.asarray(res.y), np.asarray(res.theta)),
            (axt, res.rho.real, res.rho.imag, np.asarray(res.gamma)),
        ]
        # Arrow length: a fraction of each panel's span.
        self.swarm = n > MANY_AGENTS  # trails as one collection, one legend entry
        f = 0.3 if self.swarm else 1.0  # and smaller markers
        self.arrow_len = [0.07 * f * (view[1] - view[0]), 0.07 * f * 2 * R]
        self.trails, self.heads, self.arrows = [], [], []
        for ax, _, _, _ in self.data:
            if self.swarm:
                tr = [
                    ax.add_collection(
                        LineCollection(
                            [np.zeros((1, 2))] * n,
                            colors=[agent_color(k) for k in range(n)],
                            linewidths=0.8,
                            alpha=0.6,
                        )
                    )
                ]
            else:
                tr = [
                    ax.plot(
                        [], [], color=agent_color(k), lw=1.6, alpha=0.8, solid_capstyle="round"
                    )[0]
                    for k in range(n)
                ]
            hd = ax.scatter(
                np.zeros(n),
                np.zeros(n),
                s=36 * f,
                c=[agent_color(k) for k in range(n)],
                edgecolors="white",
                linewidths=0.8 * f,
                zorder=6,
            )
            ar = ax.quiver(
                np.zeros(n),
                np.zeros(n),
                np.ones(n),
                np.zeros(n),
                color=[agent_color(k) for k in range(n)],
                angles="xy",
                scale_units="xy",
                scale=1.0,
                width=0.012 * f,
                headwidth=3.2,
                headlength=3.5,
                headaxislength=3.2,
                zorder=7,
            )
            self.trails.append(tr)
            self.heads.append(hd)
            self.arrows.append(ar)
        self.stamp = self.fig.suptitle(self._stamp(0), fontsize=9.5, family="monospace")
        if self.swarm:
            handles = [Line2D([], [], color="0.4", lw=2, label=f"{n} agents (colours cycle)")]
        else:
            handles = [self.trails[0][k] for k in range(n)]
            for k, h in enumerate(handles):
                h.set_label(agent_label(k))
        extra = _circle_handles(None, geom.nesting != "geofence")[:2]
        items = len(handles) + len(extra)
        self.fig.legend(
            handles=handles + extra,
            loc="outside lower center",
            ncol=min(items, max(3, width_px // 130)),
            frameon=False,
            fontsize=8,
        )
        self.fig.get_layout_engine().set(h_pad=0.02, w_pad=0.02)
        # Lay out once, then freeze: the frames must not jitter.
        self.fig.canvas.draw()
        self.fig.set_layout_engine("none")
        if self.blit:
            # Draw the static part once (circles, band, axes, legend) and per frame only the
            # moving artists over a copy of it: ~10x fewer draw calls per frame.
            for a in self._frame_artists():
                a.set_animated(True)
            self.fig.canvas.draw()
            self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)

    def _moving(self) -> list:
        arts = [a for tr in self.trails for a in tr] + self.heads + self.arrows
        return arts + [self.stamp]

    def _frame_artists(self) -> list:
        """The moving artists and the static ones drawn above them (the circles, zorder 3,
        over the trails), in drawing order, so a blitted frame matches a full redraw."""
        low = min(a.get_zorder() for a in self._moving())
        over = [p for ax, *_ in self.data for p in ax.patches if p.get_zorder() > low]
        # (kept out of the background too, so they are drawn once per frame)
        return sorted(self._moving() + over, key=lambda a: a.get_zorder())

    def _stamp(self, i: int) -> str:
        t = np.asarray(self.res.t)
        q = abs(np.exp(1j * np.asarray(self.res.gamma[i])).mean())
        return f"{self.res.problem.name}   t = {t[i]:7.2f} s   |q| = {q:.3f}"

    def update(self, i: int) -> None:
        t = np.asarray(self.res.t)
        j0 = int(np.searchsorted(t, t[i] - self.trail)) if self.trail > 0 else 0
        for p, (_, X, Y, H) in enumerate(self.data):
            if self.swarm:
                self.trails[p][0].set_segments(
                    list(np.stack([X[j0 : i + 1].T, Y[j0 : i + 1].T], axis=-1))
                )
            else:
                for k, ln in enumerate(self.trails[p]):
                    ln.set_data(X[j0 : i + 1, k], Y[j0 : i + 1, k])
            self.heads[p].set_offsets(np.column_stack([X[i], Y[i]]))
            L = self.arrow_len[p]
            self.arrows[p].set_offsets(np.column_stack([X[i], Y[i]]))
            self.arrows[p].set_UVC(L * np.cos(H[i]), L * np.sin(H[i]))
        self.stamp.set_text(self._stamp(i))

    def rgba(self) -> np.ndarray:
        canvas = self.fig.canvas
        if self.blit:
            canvas.restore_region(self.background)
            for a in self._frame_artists():
                (a.axes or self.fig).draw_artist(a)
        else:
            canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def animate_result(
    res: SimulationResult,
    out: str | Path,
    *,
    frames: int = 120,
    fps: int = 15,
    trail: float | None = None,
    width_px: int = 900,
    dpi: int = 100,
    colors: int = 64,
    mp4: bool | None = None,
    hold_last: float = 1.5,
    progress: bool | None = False,
) -> list[Path]:
    """Animate a result; write a GIF (always) and an MP4 (when ffmpeg is present).

    Parameters
    ----------
    res : SimulationResult
    out : str or Path
        The GIF path (``.gif`` appended if missing), or a folder (then
        ``<folder>/animation.gif``).  The MP4 goes next to it with the suffix ``.mp4``.
    frames : int
        Number of distinct frames, evenly spaced in time over the run (clipped to the
        number of samples).  The GIF has exactly this many frames.
    fps : int
        Frames per second.
    trail : float or None
        Trail length [s]; ``None``: one steady orbit period ``2 pi |sigma| / s_d``;
        ``0``: the whole history.
    width_px, dpi : int
        Size of the frames in pixels (height is about half the width) and resolution.
    colors : int
        Size of the GIF's shared palette (2..256); fewer colours make a smaller file.
    mp4 : bool or None
        Write the MP4: ``None`` when ffmpeg is available; ``True`` requires it.
    hold_last : float
        Seconds the last frame stays on screen in the GIF (its display duration).
    progress : bool or None
        Show a progress bar, one step per frame (``None``: when stderr is a terminal).

    Returns
    -------
    list of Path
        The files written (GIF first).
    """
    from PIL import Image

    out = Path(out)
    if out.is_dir() or out.suffix == "":
        out = out / "animation.gif"
    elif out.suffix.lower() != ".gif":
        out = out.with_suffix(".gif")
    out.parent.mkdir(parents=True, exist_ok=True)
    want_mp4 = ffmpeg_available() if mp4 is None else bool(mp4)
    if want_mp4 and not ffmpeg_available():
        raise RuntimeError("mp4=True but ffmpeg is not available")
    if trail is None:
        pr = res.problem
        trail = 2 * np.pi * abs(pr.geometry.sigma) / pr.gains.s_d
    idx = frame_indices(res.t, frames)
    with style():
        # the MP4 writer grabs frames by redrawing the whole figure: no blitting then
        scene = _Scene(res, float(trail), width_px, dpi, blit=not want_mp4)
        images = []
        mp4_path = out.with_suffix(".mp4")
        writer = None
        if want_mp4:
            from matplotlib.animation import FFMpegWriter

            writer = FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
            ctx = writer.saving(scene.fig, str(mp4_path), dpi)
            ctx.__enter__()
        bar = progress_bar(progress, len(idx), "frames", "frame")
        try:
            for i in idx:
                scene.update(int(i))
                frame = scene.rgba()
                images.append(Image.fromarray(frame))
                if writer is not None:
                    writer.grab_frame()
                if bar is not None:
                    bar.update()
        finally:
            if bar is not None:
                bar.close()
            if writer is not None:
                ctx.__exit__(None, None, None)
    _write_gif(
        images, out, fps, colors, hold_last, [agent_color(k) for k in range(min(res.problem.n, 7))]
    )
    paths = [out]
    if want_mp4:
        paths.append(mp4_path)
    return paths


def _write_gif(
    images: Sequence,
    path: Path,
    fps: int,
    colors: int,
    hold_last: float,
    agent_colors: Sequence[str] = (),
) -> None:
    """Assemble the frames into a small GIF.

    One adaptive palette shared by all frames (from a mosaic of sample frames, no
    dithering); from the second frame on, pixels equal to the previous frame are made
    transparent (frame deltas), which LZW compresses to almost nothing.
    """
    from PIL import Image

    # Exact colours first (the agents' palette and its blends with white, greys), so the
    # colour-blind-safe palette survives quantisation; the rest adaptive.
    fixed: list[tuple[int, int, int]] = []
    for g in np.linspace(0, 255, 9):
        fixed.append((int(g),) * 3)
    for hexcol in agent_colors:
        rgb = np.array(mpl_colors.to_rgb(hexcol)) * 255
        for a in (1.0, 0.7, 0.45, 0.25):
            fixed.append(tuple(int(round(v)) for v in a * rgb + (1 - a) * 255))
    fixed = list(dict.fromkeys(fixed))
    colors = int(min(max(colors, len(fixed) + 2), 255))
    picks = list(images[:: max(1, len(images) // 6)][:6]) + [images[-1]]
    w, h = picks[0].size
    mosaic = Image.new("RGB", (w, h * len(picks)))
    for j, im in enumerate(picks):
        mosaic.paste(im, (0, j * h))
    adaptive = mosaic.quantize(
        colors=colors - len(fixed), method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
    )
    palette = [c for rgb in fixed for c in rgb]
    palette += adaptive.getpalette()[: 3 * (colors - len(fixed))]
    transparent = colors  # one extra palette entry, never produced by quantisation
    full_palette = palette + [255, 0, 255] + [0, 0, 0] * (255 - colors)
    pal_img = Image.new("P", (1, 1))
    pal_img.putpalette(palette + [palette[0], palette[1], palette[2]] * (256 - colors))
    idx = []
    for im in images:
        a = np.asarray(im.quantize(palette=pal_img, dither=Image.Dither.NONE))
        idx.append(np.where(a >= colors, 0, a))  # padding entries duplicate entry 0
    frames = []
    for j, a in enumerate(idx):
        b = a.copy()
        if j > 0:
            b[a == idx[j - 1]] = transparent
        fr = Image.fromarray(b.astype(np.uint8), mode="P")
        fr.putpalette(full_palette)
        fr.info["transparency"] = transparent
        frames.append(fr)
    dur = int(round(1000 / max(fps, 1)))
    durations = [dur] * len(frames)
    durations[-1] = max(dur, int(round(1000 * hold_last)))
    frames[0].save(
        path,
        save_all=True,
        append_images=frames[1:],
        duration=durations,
        loop=0,
        optimize=False,
        disposal=1,
        transparency=transparent,
    )

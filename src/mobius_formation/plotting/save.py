"""Saving figures (:func:`save_figure`): PNG (Pillow, compressed) and PDF, atomically."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib as mpl
from matplotlib.figure import Figure

from mobius_formation.plotting.style import style

__all__ = [
    "save_figure",
]

if TYPE_CHECKING:  # pragma: no cover
    pass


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

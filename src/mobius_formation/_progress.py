"""The one progress bar of the package (simulated seconds, figures, animation frames): a
``tqdm`` bar on stderr, or ``None`` when off.  A module of its own below every layer."""

from __future__ import annotations

import sys

__all__ = ["progress_bar"]


def progress_bar(
    enabled: bool | None, total: float, desc: str, unit: str, bar_format: str | None = None
):
    """A ``tqdm`` bar on stderr counting to ``total`` ``unit`` s, or ``None`` when
    ``enabled`` is false (``None``: when stderr is a terminal)."""
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return None
    from tqdm import tqdm

    kw = {} if bar_format is None else {"bar_format": bar_format}
    return tqdm(total=total, desc=desc, unit=unit, leave=False, file=sys.stderr, **kw)

"""Is a one-time numba compile about to happen?  (So the CLI can say so on screen.)

The compiled engines' kernels are cached on disk by numba (``cache=True``): an index file
``<module>.<function>-<line>.py<ver>.nbi`` per kernel in the module's ``__pycache__`` (or under
``NUMBA_CACHE_DIR``).  Numba recompiles when the index is missing or older than the source;
the first run after installing (or after a kernel's source changed) then spends tens of
seconds compiling, which looks like a hang unless it is announced.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["KERNEL_MODULES", "kernels_needing_compile", "compile_notice"]

#: Kernel modules each engine runs (the modules whose cached machine code it loads).
KERNEL_MODULES: dict[str, tuple[str, ...]] = {
    "radau-numba": ("_radau_kernels",),
    "chart-numba": ("_chart_kernels",),
    "multirate": ("_chart_kernels", "_multirate_kernels"),
    "radau": (),
    "chart": (),
}

_HERE = Path(__file__).resolve().parent


def _index_files(module_file: Path, pattern: str):
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:  # numba then caches only there, in a sub-folder named after the source folder
        root = Path(env)
        return root.rglob(pattern) if root.is_dir() else iter(())
    d = module_file.parent / "__pycache__"
    return d.glob(pattern) if d.is_dir() else iter(())


def _has_fresh_index(module: str) -> bool:
    src = _HERE / f"{module}.py"
    if not src.exists():
        return True
    stamp = src.stat().st_mtime
    tag = f"py{sys.version_info.major}{sys.version_info.minor}"
    return any(f.stat().st_mtime >= stamp for f in _index_files(src, f"{module}.*.{tag}.nbi"))


def kernels_needing_compile(engines) -> list[str]:
    """The kernel modules of ``engines`` (names of ``ENGINES``) without a fresh numba cache
    index: these will be compiled (not loaded) on first use."""
    mods: list[str] = []
    for e in engines:
        for m in KERNEL_MODULES.get(e, ()):
            if m not in mods and not _has_fresh_index(m):
                mods.append(m)
    return mods


def compile_notice(engines) -> str | None:
    """A one-line notice if a one-time compile is about to happen, else ``None``."""
    mods = kernels_needing_compile(engines)
    if not mods:
        return None
    return (
        f"note: compiling the numerical kernels ({', '.join(mods)}) once; this takes about a "
        "minute and is cached for later runs"
    )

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

__all__ = [
    "KERNEL_MODULES",
    "KERNEL_SOURCES",
    "kernels_needing_compile",
    "compile_notice",
    "invalidate_stale_caches",
]

#: Kernel modules each engine runs (the modules whose cached machine code it loads).
KERNEL_MODULES: dict[str, tuple[str, ...]] = {
    "radau-numba": ("_radau_step", "_radau_kernels"),
    "chart-numba": ("_radau_step", "_chart_kernels"),
    "multirate": ("_radau_step", "_chart_kernels", "_multirate_kernels"),
    "radau": (),
    "chart": (),
}

_HERE = Path(__file__).resolve().parent

#: What each kernel module's machine code compiles in directly (numba inlines/calls it, but
#: its cache is keyed on the kernel module's own file only), as paths from this folder (the
#: compiled model is :mod:`mobius_formation.model.compiled`); :data:`KERNEL_SOURCES` closes it.
_COMPILES_IN: dict[str, tuple[str, ...]] = {
    "_kernels": (
        "../../model/compiled/model",
        "../../model/compiled/params",
        "compiled/linalg",
        "compiled/slots",
    ),
    "_radau_step": ("_kernels",),
    "_radau_kernels": ("_radau_step",),
    "_chart_kernels": ("_radau_step",),
    "_multirate_kernels": ("_chart_kernels",),
}


def _closure(module: str) -> tuple[str, ...]:
    """``module`` and every source compiled into it, directly or through another."""
    out = [module]
    for m in out:
        out += [d for d in _COMPILES_IN.get(m, ()) if d not in out]
    return tuple(out)


#: Sources each kernel module compiles into its machine code (itself first).
KERNEL_SOURCES: dict[str, tuple[str, ...]] = {m: _closure(m) for m in _COMPILES_IN}


def _sources_stamp(module: str) -> float:
    """Newest modification time of the sources compiled into ``module``'s kernels."""
    stamps = [
        (_HERE / f"{m}.py").stat().st_mtime
        for m in KERNEL_SOURCES.get(module, (module,))
        if (_HERE / f"{m}.py").exists()
    ]
    return max(stamps) if stamps else 0.0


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
    stamp = _sources_stamp(module)
    tag = f"py{sys.version_info.major}{sys.version_info.minor}"
    return any(f.stat().st_mtime >= stamp for f in _index_files(src, f"{module}.*.{tag}.nbi"))


def invalidate_stale_caches() -> list[str]:
    """Delete numba's on-disk cache of every kernel module older than a source compiled into
    it (numba itself only checks the module's own file, so an edit of the compiled model
    would otherwise leave stale machine code in use).  Returns the modules invalidated;
    files that cannot be removed (read-only installs) are left alone."""
    done: list[str] = []
    if os.environ.get("NUMBA_CACHE_DIR"):
        return done  # a shared cache folder: leave it to its owner
    for module in KERNEL_SOURCES:
        src = _HERE / f"{module}.py"
        d = src.parent / "__pycache__"
        if not d.is_dir():
            continue
        stamp = _sources_stamp(module)
        files = [f for f in d.glob(f"{module}.*.nb[ic]") if f.stat().st_mtime < stamp]
        for f in files:
            try:
                f.unlink()
            except OSError:
                continue
        if files:
            done.append(module)
    return done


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

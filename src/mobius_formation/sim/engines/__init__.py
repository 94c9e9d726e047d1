"""Integration engines, by name (see :mod:`mobius_formation.sim.engines.base` for the contract).

``radau``: barrier-safe scipy Radau IIA with the analytic Jacobian and a numpy right-hand
side (the reference every other engine is checked against).
``radau-numba``: the same barrier-safe Radau IIA compiled with numba
(:mod:`.radau_numba`).
``chart``: barrier-safe Radau IIA on per-agent barrier charts (:mod:`.chart_radau`), which
resolve margins far below 1e-16; :func:`mobius_formation.simulate` hands a run of the reference
``radau`` over to it when the margin approaches double precision's limit.
``chart-numba``: the same barrier-chart engine compiled with numba (:mod:`.chart_numba`).
``multirate``: per-agent step sizes by waveform relaxation over windows, each agent in its
own barrier chart when near its barrier (:mod:`.multirate`); for large swarms, where one
agent near its barrier would otherwise set every agent's step.

Each engine's module is imported when the engine is first asked for (:data:`ENGINES` is a
lazy mapping), so a run of a compiled engine does not import ``scipy.integrate``.

``auto`` is not an engine but a rule (:func:`.handover.plan_run`): which engine starts a run
and which continues it near the barrier, from the number of agents.
"""

from __future__ import annotations

import os
from collections.abc import Callable

# numba's "omp" threading layer is GNU OpenMP, whose idle threads spin (OMP_WAIT_POLICY
# "active" for a while) at every parallel region's barrier.  On a machine where another
# process keeps a core busy, a spinning thread competes with it for that core at every
# multirate sweep, and a 2-second run took 76-80 s.  Passive waiting (threads sleep at once)
# removes that collapse; set here, before the first parallel region loads libgomp, unless the
# user chose a policy.  See docs/performance.md ("Under load").
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from mobius_formation.sim.engines.cache import invalidate_stale_caches  # noqa: E402

# before the kernel modules load their cached machine code: drop caches older than a source
# compiled into them (numba checks only each kernel module's own file)
invalidate_stale_caches()

import importlib  # noqa: E402
from collections.abc import Iterator, MutableMapping  # noqa: E402

from mobius_formation.sim.engines.base import EngineRun, StepObserver  # noqa: E402

#: Where each engine lives: name -> (module of this package, integrate function).
_ENGINE_SOURCES: dict[str, tuple[str, str]] = {
    "radau": ("radau", "integrate_radau"),
    "radau-numba": ("radau_numba", "integrate_radau_numba"),
    "chart": ("chart_radau", "integrate_chart"),
    "chart-numba": ("chart_numba", "integrate_chart_numba"),
    "multirate": ("multirate", "integrate_multirate"),
}

#: Public names of the engine modules, re-exported lazily (:func:`__getattr__`).
_LAZY_NAMES: dict[str, str] = {fn: mod for mod, fn in _ENGINE_SOURCES.values()}
_LAZY_NAMES["BarrierRadau"] = "radau"


class _EngineRegistry(MutableMapping):
    """``name -> integrate function``, importing an engine's module on first look-up.

    A mapping like the dict it replaces (``in``, ``keys()``, iteration, ``len`` and
    ``sorted`` see every registered name without importing anything; ``del`` and item
    assignment work, e.g. for ``monkeypatch.delitem``), but ``ENGINES["radau"]`` is what
    imports :mod:`.radau` and with it ``scipy.integrate``: a run of a compiled engine never
    loads the numpy/scipy reference engines.
    """

    def __init__(self, sources: dict[str, tuple[str, str]]) -> None:
        self._sources = dict(sources)
        self._loaded: dict[str, Callable[..., EngineRun]] = {}

    def __getitem__(self, name: str) -> Callable[..., EngineRun]:
        fn = self._loaded.get(name)
        if fn is None:
            module, attr = self._sources[name]  # KeyError for an unknown name, as a dict
            fn = getattr(importlib.import_module(f".{module}", __name__), attr)
            self._loaded[name] = fn
        return fn

    def __setitem__(self, name: str, fn: Callable[..., EngineRun]) -> None:
        self._sources.setdefault(name, ("", ""))
        self._loaded[name] = fn

    def __delitem__(self, name: str) -> None:
        del self._sources[name]
        self._loaded.pop(name, None)

    def __iter__(self) -> Iterator[str]:
        return iter(self._sources)

    def __len__(self) -> int:
        return len(self._sources)

    def __contains__(self, name: object) -> bool:
        return name in self._sources

    def __repr__(self) -> str:
        return f"ENGINES({sorted(self._sources)})"


#: Registered engines: name -> integrate function (the contract of ``engines.base``); each
#: engine's module is imported when the engine is first looked up.
ENGINES: MutableMapping[str, Callable[..., EngineRun]] = _EngineRegistry(_ENGINE_SOURCES)


def __getattr__(name: str):
    """The engine modules' public names, imported on first use (``BarrierRadau`` etc.)."""
    module = _LAZY_NAMES.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


__all__ = [
    "ENGINES",
    "EngineRun",
    "StepObserver",
    "BarrierRadau",
    "integrate_radau",
    "integrate_chart",
    "integrate_radau_numba",
    "integrate_chart_numba",
    "integrate_multirate",
]

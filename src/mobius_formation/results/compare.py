"""Comparing two runs of the same scenario (:func:`compare_runs`): state differences and
whether their verdicts agree (``run --tolerance-check``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from mobius_formation.results.data import SimulationResult

if TYPE_CHECKING:  # pragma: no cover
    pass

__all__ = [
    "compare_runs",
]


# ---------------------------------------------------------------------------- tolerance check
def compare_runs(a: SimulationResult, b: SimulationResult) -> dict[str, Any]:
    """How far two runs of one problem (e.g. at two tolerances) differ, and whether their
    verdicts agree.

    Parameters
    ----------
    a, b : SimulationResult
        Runs of the same problem on the same sample grid (``b`` usually at a tighter rtol).

    Returns
    -------
    dict
        ``rtol`` (both), ``t_compared`` [s] (the last sample both reached),
        ``final_position_difference_m`` (``max_k |p_k^a - p_k^b|`` there),
        ``final_speed_difference_m_s``, ``final_heading_difference_rad`` (wrapped to
        ``(-pi, pi]``), ``max_position_difference_m`` (over every common sample),
        ``verdicts`` (``status``, ``lyapunov_nonincreasing``, ``converged``: the pair and
        whether they agree), ``verdicts_agree`` and the closest approach of each
        (``log10_D_ratio``).
    """
    m = min(a.t.size, b.t.size)
    if m == 0 or a.x.shape[1] != b.x.shape[1] or not np.array_equal(a.t[:m], b.t[:m]):
        raise ValueError("compare_runs: the runs are not on the same sample grid and agents")
    i = m - 1
    pa, pb = a.x[:m] + 1j * a.y[:m], b.x[:m] + 1j * b.y[:m]
    dpos = np.abs(pa - pb)
    dth = np.angle(np.exp(1j * (a.theta[i] - b.theta[i])))
    da, db = a.diagnostics, b.diagnostics
    verdicts = {}
    for name, va, vb in (
        ("status", a.status, b.status),
        ("lyapunov_nonincreasing", da.lyapunov_nonincreasing, db.lyapunov_nonincreasing),
        ("converged", da.time_to_converge is not None, db.time_to_converge is not None),
    ):
        verdicts[name] = {"a": va, "b": vb, "agree": va == vb}
    return {
        "rtol": [a.engine.get("rtol"), b.engine.get("rtol")],
        "atol": [a.engine.get("atol"), b.engine.get("atol")],
        "t_compared": float(a.t[i]),
        "final_position_difference_m": float(dpos[i].max()),
        "final_speed_difference_m_s": float(np.abs(a.v[i] - b.v[i]).max()),
        "final_heading_difference_rad": float(np.abs(dth).max()),
        "max_position_difference_m": float(dpos.max()),
        "verdicts": verdicts,
        "verdicts_agree": all(v["agree"] for v in verdicts.values()),
        "log10_D_ratio": [da.min_log10_D_ratio, db.min_log10_D_ratio],
    }

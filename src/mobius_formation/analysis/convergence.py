"""When has a run converged?  A verdict that holds to the end of the run, or says it is unknown.

The rule (:func:`time_to_converge`): the reported time ``t_c`` is the first sample from which
*every* later sample, up to the end of the run, has

* orbit error ``max_k | |p_k - c_d| - r_d | <= orbit_tol`` [m], and
* ``| |q| - target | <= q_tol`` (``target`` 1 for synchronisation, 0 for balancing),

and it is reported only if the bounds have held for at least one full steady orbit period
(:func:`orbit_period`) before the end.  The orbit error of a converging run is not monotone:
with the paper's gains it spikes once per orbit (in ``paper-sync`` an excursion of 0.42 m at
t = 273.6 s, 0.29 m at 325.8 s), so a window shorter than one orbit can miss the next spike
and a verdict drawn from it would be false.  With less than one period of good samples the
verdict is "not yet known" (``time = None`` and a reason).

The samples must resolve an orbit: the rule checks every sample, so an excursion shorter
than the sample spacing could pass unseen.  With a spacing above ``period /
MIN_SAMPLES_PER_PERIOD`` the verdict is "not yet known" as well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = [
    "MIN_SAMPLES_PER_PERIOD",
    "ConvergenceVerdict",
    "orbit_period",
    "time_to_converge",
]

#: Fewest samples per orbit period for which a verdict is given (spacing ``<= period / 20``).
MIN_SAMPLES_PER_PERIOD = 20


def orbit_period(sigma: float, s_d: float) -> float:
    """Period of the steady circular motion, ``T = 2 pi |sigma| / s_d`` [s].

    In the transformed plane an agent on its orbit moves on ``|rho| = |sigma|`` (``E_k = 0``
    in ``error_transformed_plane``) at speed ``s_d``, so one revolution takes
    ``2 pi |sigma| / s_d``.  The Möbius map sends the orbit ``C`` once round onto ``f(C)``
    and leaves time unchanged, so this is also the physical period, although the physical
    speed on the orbit, ``v = r_d s_d / |f'(z)|``, varies around ``C``:
    ``T = oint r_d |dz| / v = (1/s_d) oint |f'(z)| |dz| = length(f(C)) / s_d
    = 2 pi |alpha| / s_d`` with ``|alpha| = |sigma|`` (normalised frame; ``sigma = +-1``
    for the identity map of concentric circles, where ``v = r_d s_d`` and
    ``T = 2 pi r_d / v``).

    Parameters
    ----------
    sigma : float
        ``sigma`` of the geometry (radius of ``f(C)`` with the sense of rotation).
    s_d : float
        Desired transformed-plane speed [1/s].
    """
    return 2.0 * math.pi * abs(sigma) / s_d


@dataclass(frozen=True)
class ConvergenceVerdict:
    """Outcome of :func:`time_to_converge`.

    Attributes
    ----------
    status : {"converged", "not_converged", "not_yet_known"}
    time : float or None
        ``t_c`` [s] when ``status == "converged"``, else ``None``.
    reason : str
        Why there is no time (empty when converged).
    period : float
        The orbit period used [s].
    held_for : float
        How long the bounds have held at the end of the samples, ``t_end - t_c`` [s]
        (0 when they fail at the last sample).
    """

    status: Literal["converged", "not_converged", "not_yet_known"]
    time: float | None
    reason: str
    period: float
    held_for: float


def time_to_converge(
    t: np.ndarray,
    orbit_error: np.ndarray,
    q: np.ndarray,
    *,
    orbit_tol: float,
    q_tol: float,
    q_target: float,
    period: float,
    t_final: float | None = None,
) -> ConvergenceVerdict:
    """First time from which the convergence bounds hold to the end of the run.

    Parameters
    ----------
    t : ndarray (T,)
        Sample times [s], increasing.
    orbit_error : ndarray (T,) or (T, N)
        Orbit error [m]; for ``(T, N)`` the maximum over agents is used.
    q : ndarray (T,)
        Order parameter (complex ``q`` or ``|q|``).
    orbit_tol : float
        Tolerance on the orbit error [m].
    q_tol : float
        Tolerance on ``| |q| - q_target |``.
    q_target : float
        1 (synchronisation) or 0 (balancing).
    period : float
        Orbit period [s] (:func:`orbit_period`): the bounds must have held at least this
        long before the end.
    t_final : float or None
        The requested horizon; a run that stopped before it gets "not yet known".

    Returns
    -------
    ConvergenceVerdict
        See the module docstring for the rule.  NaN samples count as outside the bounds.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(orbit_error, dtype=float)
    if err.ndim == 2:
        err = err.max(axis=1) if err.shape[1] else np.zeros(t.size)
    qa = np.abs(np.asarray(q))
    with np.errstate(invalid="ignore"):
        good = (err <= orbit_tol) & (np.abs(qa - q_target) <= q_tol)
    reached = t.size > 0 and (t_final is None or t[-1] >= t_final * (1 - 1e-12))
    if reached and not good[-1]:  # the bounds that fail, spelled out
        return ConvergenceVerdict(
            "not_converged",
            None,
            f"not converged at the end (t = {t[-1]:.4g} s): orbit error {err[-1]:.3g} m "
            f"(tolerance {orbit_tol:.3g} m), ||q| - {q_target:g}| = "
            f"{abs(qa[-1] - q_target):.3g} (tolerance {q_tol:g})",
            period,
            0.0,
        )
    return converged_from(t, good, period=period, t_final=t_final)


def converged_from(
    t: np.ndarray, good: np.ndarray, *, period: float, t_final: float | None = None
) -> ConvergenceVerdict:
    """The rule of :func:`time_to_converge` on precomputed per-sample verdicts.

    Parameters
    ----------
    t : ndarray (T,)
        Sample times [s], increasing.
    good : ndarray of bool (T,)
        Whether every convergence bound holds at each sample.
    period : float
        Orbit period [s] (:func:`orbit_period`).
    t_final : float or None
        The requested horizon; a run that stopped before it gets "not yet known".

    Returns
    -------
    ConvergenceVerdict
    """
    t = np.asarray(t, dtype=float)
    good = np.asarray(good, dtype=bool)
    if t.size == 0:
        return ConvergenceVerdict("not_yet_known", None, "no samples", period, 0.0)
    if t_final is not None and t[-1] < t_final * (1 - 1e-12):
        return ConvergenceVerdict(
            "not_yet_known",
            None,
            f"the run stopped at t = {t[-1]:.4g} s, before t_final = {t_final:g} s",
            period,
            0.0,
        )
    if not good[-1]:
        return ConvergenceVerdict(
            "not_converged", None, f"not converged at the end (t = {t[-1]:.4g} s)", period, 0.0
        )
    bad = np.flatnonzero(~good)
    i_c = int(bad[-1]) + 1 if bad.size else 0
    t_c = float(t[i_c])
    held = float(t[-1] - t_c)
    if held < period:
        return ConvergenceVerdict(
            "not_yet_known",
            None,
            f"convergence not yet known: the bounds hold from t = {t_c:.4g} s, less than one "
            f"orbit period ({period:.4g} s) before the end at t = {t[-1]:.4g} s; the next "
            "orbit may break them (a longer horizon decides)",
            period,
            held,
        )
    if t.size - i_c > 1:
        spacing = float(np.max(np.diff(t[i_c:])))
        if spacing > period / MIN_SAMPLES_PER_PERIOD:
            return ConvergenceVerdict(
                "not_yet_known",
                None,
                f"convergence not yet known: samples {spacing:.3g} s apart do not resolve an "
                f"orbit period of {period:.4g} s (need <= {period / MIN_SAMPLES_PER_PERIOD:.3g} "
                "s; raise the number of samples)",
                period,
                held,
            )
    return ConvergenceVerdict("converged", t_c, "", period, held)

"""The SPL law: the unconstrained phase-coordination law of Sepulchre, Paley & Leonard
(circular formation about a fixed beacon with phase coupling) for unicycles, with the paper's
orbit, period, phase coupling and speed-loop rate (:class:`SPLGains`); the ``spl`` baseline and
the nominal input of the ``cbf`` one.  It knows nothing of the geofence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mobius_formation.model.graphs import Graph
from mobius_formation.model.problem import Problem

__all__ = ["SPLGains", "spl_center", "spl_controls"]


@dataclass(frozen=True)
class SPLGains:
    """Gains of the Sepulchre–Paley–Leonard circular-formation law, physical units.

    Attributes
    ----------
    omega0 : float
        Signed turn rate of the circular motion [rad/s] (``> 0`` anticlockwise); the circle
        radius at speed ``v0`` is ``v0 / |omega0|``.
    v0 : float
        Constant speed of the law [m/s].
    kappa : float
        Gain on the circle-centre error [1/m] (``> 0``).
    K : float
        Phase coupling [rad/s]: ``< 0`` synchronisation, ``> 0`` balancing.
    k_v : float
        Rate of the speed loop ``u = -k_v (v - v0)`` [1/s] that brings the scenario's initial
        speeds to ``v0`` (the original law is constant-speed).
    """

    omega0: float
    v0: float
    kappa: float
    K: float
    k_v: float

    @classmethod
    def from_problem(cls, problem: Problem, kappa: float = 1.0) -> SPLGains:
        """The SPL law with the paper's orbit, period, phase coupling and speed-loop rate.

        ``omega0 = +-s_d/|sigma|`` (the paper's mean angular rate on ``C``: its turn rate in the
        transformed plane, ``Omega = s_d/sigma``, is also the rate at which agents go round
        ``C``), ``v0 = r_d |omega0|`` (so the circle is ``C``), ``kappa = kappa / r_d``,
        ``K = K_paper / sigma^2`` (the phase term of ``curvature_control_transformed_plane``)
        and ``k_v = kappa2 delta_S^2`` (the paper's speed loop ``nu`` linearised at
        ``s~ = 0``).
        """
        geom, g = problem.geometry, problem.gains
        sign = 1.0 if geom.direction == "ccw" else -1.0
        omega0 = sign * g.s_d / abs(geom.sigma)
        return cls(
            omega0=omega0,
            v0=geom.orbit_radius * abs(omega0),
            kappa=kappa / geom.orbit_radius,
            K=g.K / geom.sigma**2,
            k_v=g.kappa2 * g.delta_S**2,
        )


def _phase_gradient(graph: Graph, theta: np.ndarray) -> np.ndarray:
    """``tau_k = <i e^{i theta_k}, L_k e^{i theta}>`` (``gradient``), shape ``(N,)``."""
    e = np.exp(1j * theta)
    return np.real(np.conj(1j * e) * graph.laplacian_times(e))


def spl_center(gains: SPLGains, p: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Centre of the circle each agent would travel at speed ``v0`` and rate ``omega0``:
    ``c_k = p_k + i (v0/omega0) e^{i theta_k}`` [m] (complex, shape ``(N,)``)."""
    return np.asarray(p) + 1j * (gains.v0 / gains.omega0) * np.exp(1j * np.asarray(theta))


def spl_controls(
    gains: SPLGains, graph: Graph, center: complex, p: np.ndarray, v: np.ndarray, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """SPL circular formation about a fixed beacon with phase coupling, for unicycles.

    ``omega_k = (v_k/v0) [omega0 (1 + kappa <p_k - c, e^{i theta_k}>) + K tau_k]`` and
    ``u_k = -k_v (v_k - v0)``.

    At ``v_k = v0`` this is the constant-speed law of Sepulchre, Paley & Leonard; with
    ``V = S + c U``, ``S = (1/2) sum |c_k - c|^2`` (:func:`spl_center`),
    ``c = -K v0 / (omega0^2 kappa)``, one finds
    ``dV/dt = -(omega0^2 kappa / v0) sum_k [ (v0/omega0) <p_k - c, e_k> - c tau_k ]^2``,
    so the agents settle on the circle of radius ``v0/|omega0|`` about ``c``, synchronised
    (``K < 0``) or balanced (``K > 0``, circulant graph).  The factor ``v_k/v0`` makes the
    path at speed ``v_k`` the same curve as at ``v0``.

    Parameters
    ----------
    gains : SPLGains
    graph : Graph
    center : complex
        Beacon (orbit centre) [m].
    p, v, theta : ndarray (N,)
        Positions (complex) [m], speeds [m/s], headings [rad].

    Returns
    -------
    u, omega : ndarray (N,)
        [m/s^2], [rad/s].
    """
    e = np.exp(1j * theta)
    m = np.real(np.conj(p - center) * e)
    w_hat = gains.omega0 * (1.0 + gains.kappa * m) + gains.K * _phase_gradient(graph, theta)
    return -gains.k_v * (v - gains.v0), (v / gains.v0) * w_hat

"""Agent models and the state maps between the original and the transformed plane.

Original plane (``model_actual_plane``), normalised frame:
    ``dr/dt = v e^{i theta}``, ``dv/dt = u``, ``dtheta/dt = omega``.
Transformed plane (``model_transformed_plane``):
    ``drho/dt = s e^{i gamma}``, ``ds/dt = nu``, ``dgamma/dt = Omega``.

The maps are ``rho = f(r)`` (``position_transformed_plane``), ``s = |f'(r)| v`` and
``gamma = theta + chi`` with ``chi = arg f'(r)`` (``s_k_gamma_k``, ``chi_argument_form``), and
back ``r = f^{-1}(rho)`` (``inverse_mobius_transformation``), ``v = |(f^{-1})'(rho)| s`` and
``theta = gamma + zeta`` with ``zeta = arg (f^{-1})'(rho)`` (``r_k_theta_k``,
``zeta_argument_form``).  Phase shifts use the argument of the derivative (two-argument angle),
never the arctan forms ``chi``/``zeta`` of the appendix, which lose the quadrant.

All functions are vectorised over agents: arrays of shape ``(N,)`` or ``(T, N)``.
"""

from __future__ import annotations

import numpy as np

from mobius_formation.model.geometry import Geometry

__all__ = [
    "position_transformed_plane",
    "mobius_phase_shift",
    "s_k_gamma_k",
    "inverse_mobius_transformation",
    "inverse_phase_shift",
    "r_k_theta_k",
    "to_transformed",
    "to_original",
    "physical_to_normalised_state",
    "normalised_to_physical_state",
]


def position_transformed_plane(geom: Geometry, r: np.ndarray) -> np.ndarray:
    """``rho_k = f(r_k)`` (``position_transformed_plane``); complex, normalised frame."""
    return geom.f(r)


def mobius_phase_shift(geom: Geometry, r: np.ndarray) -> np.ndarray:
    """Möbius phase shift ``chi_k = arg f'(r_k)`` [rad] (``chi_argument_form``)."""
    return np.angle(geom.f_prime(r))


def s_k_gamma_k(geom: Geometry, r: np.ndarray, v: np.ndarray, theta: np.ndarray):
    """Speed and heading in the transformed plane (``s_k_gamma_k``).

    Returns
    -------
    s : ndarray
        ``s_k = |f'(r_k)| v_k`` (eq. ``s_k``).
    gamma : ndarray
        ``gamma_k = theta_k + chi_k`` [rad] (eq. ``gamma_k``), not wrapped.
    """
    fp = geom.f_prime(r)
    return np.abs(fp) * np.asarray(v), np.asarray(theta) + np.angle(fp)


def inverse_mobius_transformation(geom: Geometry, rho: np.ndarray) -> np.ndarray:
    """``r_k = f^{-1}(rho_k)`` (``inverse_mobius_transformation``)."""
    return geom.f_inv(rho)


def inverse_phase_shift(geom: Geometry, rho: np.ndarray) -> np.ndarray:
    """``zeta_k = arg (f^{-1})'(rho_k)`` [rad] (``zeta_argument_form``)."""
    return np.angle(geom.f_inv_prime(rho))


def r_k_theta_k(geom: Geometry, rho: np.ndarray, s: np.ndarray, gamma: np.ndarray):
    """Speed and heading in the original plane from the transformed state (``r_k_theta_k``).

    Returns ``v_k = |(f^{-1})'(rho_k)| s_k`` (eq. ``v_k``) and
    ``theta_k = gamma_k + zeta_k`` (eq. ``theta_k``).
    """
    fp = geom.f_inv_prime(rho)
    return np.abs(fp) * np.asarray(s), np.asarray(gamma) + np.angle(fp)


def to_transformed(geom: Geometry, r, v, theta):
    """Original-plane state ``(r, v, theta)`` to ``(rho, s, gamma)`` (normalised frame)."""
    s, gamma = s_k_gamma_k(geom, r, v, theta)
    return position_transformed_plane(geom, r), s, gamma


def to_original(geom: Geometry, rho, s, gamma):
    """Transformed-plane state ``(rho, s, gamma)`` to ``(r, v, theta)`` (normalised frame)."""
    v, theta = r_k_theta_k(geom, rho, s, gamma)
    return inverse_mobius_transformation(geom, rho), v, theta


def physical_to_normalised_state(geom: Geometry, x, y, v, theta):
    """Physical ``(x [m], y [m], v [m/s], theta [rad])`` to normalised ``(r, v, theta)``."""
    r = geom.to_normalised(np.asarray(x) + 1j * np.asarray(y))
    return r, np.asarray(v, dtype=float) / geom.orbit_radius, geom.heading_to_normalised(theta)


def normalised_to_physical_state(geom: Geometry, r, v, theta):
    """Normalised ``(r, v, theta)`` to physical ``(x [m], y [m], v [m/s], theta [rad])``."""
    p = geom.to_physical(r)
    return p.real, p.imag, np.asarray(v) * geom.orbit_radius, geom.heading_to_physical(theta)

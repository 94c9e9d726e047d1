"""The paper's controllers, vectorised over agents, pure (states in, controls out).

Transformed plane (Theorem ``thm_control_transformed_plane``)::

    nu_k    = -(delta_S^2 - s~_k^2) [kappa1 m_k / D_k + kappa2 s~_k]
    Omega_k = (1/sigma) [s_d + kappa1 m_k / D_k + (K/sigma) tau_k]

(``velocity_control_transformed_plane``, ``curvature_control_transformed_plane``)

with ``E_k = rho_k + i sigma e^{i gamma_k}`` (``error_transformed_plane``),
``D_k = delta_T^2 - |E_k|^2``, ``m_k = <rho_k, e^{i gamma_k}>``, ``s~_k = s_k - s_d``
(``speed_error``) and ``tau_k = <i e^{i gamma_k}, L_k e^{i gamma}>`` (``gradient``).

Offset synchronization (beyond the paper; docs/spaced-targets.md): with constant phase offsets
``phi_k`` the potential acts on ``z_k = e^{i (gamma_k - phi_k)}``:
``tau_k = <i z_k, L_k z>``, computed in the heading frame as ``Im(conj(c_k) (L_phi c)_k)`` with
``L_phi c = e^{i phi} L (e^{-i phi} c)`` (:func:`phase_coupling`); the rest of the law is
unchanged, and so is the paper's proof of ``V' <= 0``.

Splay balancing (beyond the paper; docs/spaced-targets.md, "Splay balancing"): with
``M = Gains.harmonics > 1`` the potential is Sepulchre-Paley-Leonard's sum of Laplacian
potentials of the harmonics ``c^m = e^{i m gamma}``, ``U^M = sum_{m=1}^M W_m / m^2`` with
``W_m = (1/2) <c^m, L c^m>``, and ``tau_k = dU^M/dgamma_k = sum_m (1/m) <i c_k^m, L_k c^m>``
(:func:`phase_terms`); ``M = 1`` is the paper's law, ``M = floor(N/2)`` cancels every
harmonic that distinguishes evenly spaced phases from clusters.

Original plane, two equal expressions of the same controller:

* Theorem ``thm_actual_controllers_transformed_plane`` (``u_k_transformed_plane``,
  ``omega_k_transformed_plane``): in transformed-plane variables;
* Theorem ``thm_actual_controllers_original_plane`` (``u_k_original_plane``,
  ``omega_k_original_plane``): in original-plane variables.

Everything here is in the *normalised frame* of :mod:`mobius_formation.model.geometry`
(orbit ``|z| = 1``).  :class:`Controller` wraps it for physical units, for a real-time loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from mobius_formation.model.geometry import Geometry
from mobius_formation.model.graphs import Graph

__all__ = [
    "Gains",
    "GainsError",
    "ControlLaw",
    "TransformedTerms",
    "error_transformed_plane",
    "phase_coupling",
    "phase_terms",
    "harmonic_weight",
    "harmonic_cosines",
    "transformed_terms",
    "theorem1_law",
    "velocity_control_transformed_plane",
    "curvature_control_transformed_plane",
    "controls_transformed_plane",
    "controls_original_plane",
    "controls_original_plane_theorem3",
    "Controller",
]


class GainsError(ValueError):
    """Invalid controller parameter; ``field`` names the scenario field."""

    def __init__(self, message: str, field: str = "control"):
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass(frozen=True)
class Gains:
    """Design parameters of Theorem 1, in the transformed plane of the normalised frame.

    Attributes
    ----------
    s_d : float
        Desired transformed-plane speed ``s_d > 0`` [1/s in normalised units].
    delta_S : float
        Speed barrier half-width ``delta_S > 0`` (``blf_speed``).
    kappa1, kappa2 : float
        Positive gains on the position barrier and the speed error.
    K : float
        Phase coupling ``K``: ``< 0`` synchronisation, ``> 0`` balancing.
    harmonics : int
        Number ``M`` of phase harmonics the potential acts on, each with gain ``K_m = K``:
        ``1`` is the paper (``U = W_1``); splay balancing uses ``M = floor(N/2)``
        (``U^M = sum_{m<=M} W_m / m^2``, :func:`phase_terms`).
    """

    s_d: float
    delta_S: float
    kappa1: float
    kappa2: float
    K: float
    harmonics: int = 1

    def __post_init__(self) -> None:
        for name in ("s_d", "delta_S", "kappa1", "kappa2"):
            val = getattr(self, name)
            if not isinstance(val, int | float) or not math.isfinite(val) or val <= 0.0:
                raise GainsError(f"must be a finite number > 0, got {val!r}", f"control.{name}")
        if not isinstance(self.K, int | float) or not math.isfinite(self.K):
            raise GainsError(f"must be a finite number, got {self.K!r}", "control.K")
        M = self.harmonics
        if isinstance(M, bool) or not isinstance(M, int | np.integer) or M < 1:
            raise GainsError(
                f"the number of phase harmonics must be an integer >= 1, got {M!r}",
                "control.pattern",
            )

    @property
    def pattern(self) -> str:
        """``"synchronization"`` for ``K < 0``, ``"balancing"`` for ``K > 0`` (``"splay"``
        with more than one harmonic), else ``"none"``."""
        if self.K < 0:
            return "synchronization"
        if self.K > 0:
            return "splay" if self.harmonics > 1 else "balancing"
        return "none"


@dataclass(frozen=True)
class ControlLaw:
    """Everything the control law needs: geometry (for ``sigma``, ``delta_T`` and the map),
    gains, the interaction graph and, for offset synchronization, the phase offsets.

    Attributes
    ----------
    phase_offsets : ndarray (N,) or None
        Constant offsets ``phi_k`` [rad] of the transformed-plane phases the potential acts on
        (``z_k = e^{i (gamma_k - phi_k)}``); ``None``: the paper's law.
    """

    geometry: Geometry
    gains: Gains
    graph: Graph
    phase_offsets: np.ndarray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.phase_offsets is None:
            return
        if self.gains.harmonics > 1:
            raise GainsError(
                "phase offsets act with synchronization, not with splay balancing "
                f"({self.gains.harmonics} harmonics)",
                "control.phase_offsets_deg",
            )
        phi = np.asarray(self.phase_offsets, dtype=float).ravel()
        if phi.size != self.graph.n:
            raise GainsError(
                f"needs one offset per agent ({self.graph.n}), got {phi.size}",
                "control.phase_offsets_deg",
            )
        if not np.all(np.isfinite(phi)):
            raise GainsError("must be finite numbers", "control.phase_offsets_deg")
        object.__setattr__(self, "phase_offsets", phi)

    @property
    def n(self) -> int:
        return self.graph.n

    def phases(self, gamma: np.ndarray) -> np.ndarray:
        """The phases the potential acts on: ``gamma - phi`` (or ``gamma``), shape ``(..., N)``."""
        gamma = np.asarray(gamma, dtype=float)
        return gamma if self.phase_offsets is None else gamma - self.phase_offsets


def harmonic_weight(M: int) -> float:
    """``sum_{m=1}^M 1/m^2``: ``U^M <= (N lambda_max / 2) harmonic_weight(M)``, the constant
    of ``V_b`` for splay balancing (``1`` for the paper's ``M = 1``)."""
    return float(sum(1.0 / (m * m) for m in range(1, int(M) + 1)))


def phase_terms(law: ControlLaw, c: np.ndarray, derivative: bool = True):
    """The phase coupling of agent ``k``: ``(Lc_k, tau_k, d tau_k / d gamma_k)``.

    Parameters
    ----------
    law : ControlLaw
    c : complex ndarray, shape (N,) or (T, N)
        ``e^{i gamma}``.
    derivative : bool
        Whether to compute ``dtau_self`` (``None`` otherwise).

    Returns
    -------
    Lc, tau, dtau_self : ndarrays of the shape of ``c``
        ``Lc`` is the coupling seen from agent ``k``'s heading, with ``Im(conj(c_k) Lc_k) =
        tau_k`` and ``Re(conj(c_k) Lc_k) / 2`` agent ``k``'s share of the potential (its sum
        is :func:`~mobius_formation.model.lyapunov.potential_U`).

        * ``M = 1`` (the paper; with offsets, of ``z``): ``Lc = phase_coupling(law, c)``,
          ``tau_k = <i c_k, L_k c>`` (eq. ``gradient``), ``dtau_k = L_kk - Re(conj(c_k) Lc_k)``.
        * ``M > 1`` (splay balancing): with ``l_k^m = conj(c_k^m) (L c^m)_k``,
          ``tau_k = sum_m Im(l_k^m) / m``, ``dtau_k = sum_m (L_kk - Re(l_k^m))`` and
          ``Lc_k = c_k sum_m (Re(l_k^m) / m^2 + i Im(l_k^m) / m)``.

        Neighbours: ``d tau_k / d gamma_j = L_kj sum_m cos(m (gamma_j - gamma_k))``.
    """
    M = law.gains.harmonics
    diag = law.graph.laplacian.diagonal() if derivative or M > 1 else None
    if M <= 1:
        Lc = phase_coupling(law, c)
        tau = c.real * Lc.imag - c.imag * Lc.real  # Im(conj(c) L c)
        if not derivative:
            return Lc, tau, None
        return Lc, tau, diag - (c.real * Lc.real + c.imag * Lc.imag)
    re = np.zeros(c.shape)
    im = np.zeros(c.shape)
    dtau = np.zeros(c.shape)
    cm = np.ones_like(c)
    for m in range(1, M + 1):
        cm = cm * c
        lm = np.conj(cm) * law.graph.laplacian_times(cm)
        re += lm.real / (m * m)
        im += lm.imag / m
        dtau += diag - lm.real
    return c * (re + 1j * im), im, dtau


def harmonic_cosines(delta: np.ndarray, M: int) -> np.ndarray:
    """``sum_{m=1}^M cos(m delta)``: ``d tau_k / d gamma_j = L_kj`` times this at
    ``delta = gamma_j - gamma_k`` (:func:`phase_terms`); ``cos(delta)`` for ``M = 1``."""
    if M <= 1:
        return np.cos(delta)
    return sum(np.cos(m * delta) for m in range(1, M + 1))


def phase_coupling(law: ControlLaw, c: np.ndarray) -> np.ndarray:
    """``L c`` (the paper), or with phase offsets ``L_phi c = e^{i phi} L (e^{-i phi} c)``: the
    Laplacian of the offset phasors ``z = e^{-i phi} c`` seen from each agent's own heading, so
    that ``Im(conj(c_k) (L_phi c)_k) = <i z_k, L_k z>`` (eq. ``gradient`` on ``z``) and
    ``Re(conj(c_k) (L_phi c)_k) = Re(conj(z_k) (L z)_k)``.  ``c``: shape ``(N,)`` or ``(T, N)``."""
    if law.phase_offsets is None:
        return law.graph.laplacian_times(c)
    r = np.exp(1j * law.phase_offsets)
    return r * law.graph.laplacian_times(c * np.conj(r))


class TransformedTerms(NamedTuple):
    """Intermediate quantities of the transformed-plane controller, each shape ``(N,)``."""

    E: np.ndarray  #: error_transformed_plane (complex)
    D: np.ndarray  #: delta_T^2 - |E|^2
    m: np.ndarray  #: <rho, e^{i gamma}>
    B: np.ndarray  #: m / D (barrier term)
    s_err: np.ndarray  #: s~ = s - s_d
    P: np.ndarray  #: delta_S^2 - s~^2
    tau: np.ndarray  #: <i e^{i gamma_k}, L_k e^{i gamma}> (splay: phase_terms)
    c: np.ndarray  #: e^{i gamma} (complex)
    Lc: np.ndarray  #: L e^{i gamma} (complex; splay: the coupling of phase_terms)
    nu: np.ndarray  #: velocity_control_transformed_plane
    Omega: np.ndarray  #: curvature_control_transformed_plane


def error_transformed_plane(rho: np.ndarray, gamma: np.ndarray, sigma: float) -> np.ndarray:
    """``E_k = rho_k + i sigma e^{i gamma_k}`` (``error_transformed_plane``)."""
    return np.asarray(rho) + 1j * sigma * np.exp(1j * np.asarray(gamma))


def transformed_terms(law: ControlLaw, rho, s, gamma, B=None) -> TransformedTerms:
    """All terms of Theorem 1: at one instant (shapes ``(N,)``) or over time (``(T, N)``).

    ``B``, if given, overrides the barrier term ``m/D`` where it is finite (the barrier-chart
    engine supplies it for agents whose margin the usual coordinates cannot resolve).
    """
    g, geom = law.gains, law.geometry
    c = np.exp(1j * np.asarray(gamma, dtype=float))
    E = rho + 1j * geom.sigma * c
    D = geom.delta_T**2 - (E.real**2 + E.imag**2)
    m = rho.real * c.real + rho.imag * c.imag
    with np.errstate(divide="ignore", invalid="ignore"):
        B_usual = m / D
    B = B_usual if B is None else np.where(np.isfinite(B), B, B_usual)
    s_err = np.asarray(s) - g.s_d
    Lc, tau, _ = phase_terms(law, c, derivative=False)
    P, nu, Omega = theorem1_law(g, geom.sigma, B, s_err, tau)
    return TransformedTerms(E, D, m, B, s_err, P, tau, c, Lc, nu, Omega)


def theorem1_law(gains: Gains, sigma: float, B, s_err, tau):
    """The laws of Theorem 1 from their three ingredients: the numpy reference, written once.

    ``nu_k = -(delta_S^2 - s~_k^2)(kappa1 B_k + kappa2 s~_k)``
    (``velocity_control_transformed_plane``) and
    ``Omega_k = (s_d + kappa1 B_k + (K/sigma) tau_k) / sigma``
    (``curvature_control_transformed_plane``), with ``B_k = m_k/D_k`` the barrier term (or its
    value from the barrier chart), ``s~_k = s_k - s_d`` and ``tau_k = Im(conj(c_k) (L c)_k)``.
    Every numpy caller (:func:`transformed_terms`, the barrier chart) goes through here; the
    compiled twin is :func:`mobius_formation.model.compiled.model.transformed_law`.

    Returns
    -------
    P, nu, Omega : ndarray
        ``delta_S^2 - s~^2`` and the two laws, shapes of the inputs (normalised units).
    """
    P = gains.delta_S**2 - s_err**2
    nu = -P * (gains.kappa1 * B + gains.kappa2 * s_err)
    Omega = (gains.s_d + gains.kappa1 * B + (gains.K / sigma) * tau) / sigma
    return P, nu, Omega


def velocity_control_transformed_plane(law: ControlLaw, rho, s, gamma) -> np.ndarray:
    """``nu_k`` (``velocity_control_transformed_plane``), shape ``(N,)``."""
    return transformed_terms(law, rho, s, gamma).nu


def curvature_control_transformed_plane(law: ControlLaw, rho, s, gamma) -> np.ndarray:
    """``Omega_k`` (``curvature_control_transformed_plane``), shape ``(N,)``."""
    return transformed_terms(law, rho, s, gamma).Omega


def controls_transformed_plane(law: ControlLaw, rho, s, gamma) -> tuple[np.ndarray, np.ndarray]:
    """``(nu, Omega)`` of Theorem 1 from the transformed state (normalised frame)."""
    t = transformed_terms(law, rho, s, gamma)
    return t.nu, t.Omega


def controls_original_plane(law: ControlLaw, r, v, theta, B=None) -> tuple[np.ndarray, np.ndarray]:
    """``(u, omega)`` by Theorem 4 (``u_k_original_plane``, ``omega_k_original_plane``).

    Parameters
    ----------
    r : complex ndarray, shape (N,)
        Positions, normalised frame.
    v : ndarray, shape (N,)
        Speeds, normalised units (physical speed / ``r_d``).
    theta : ndarray, shape (N,)
        Headings [rad], normalised frame.

    Returns
    -------
    u, omega : ndarray, shape (N,)
        Acceleration (normalised units) and turn rate [rad/s].

    Notes
    -----
    With ``g = -f''/f' = 2 alpha / (1 + alpha r)`` the printed expressions read
    ``u = nu / |f'(r)| + v^2 Re(g e^{i theta})`` and ``omega = Omega + v Im(g e^{i theta})``;
    this is the form evaluated (it is literally eq. ``u_k_original_plane``:
    ``|(1+alpha r)^2 / (alpha (1-alpha^2))| nu + 2 alpha v <1 + alpha r, r'> / |1 + alpha r|^2``,
    and ``omega_k_original_plane``).  ``nu`` and ``Omega`` are ``nu_original_plane`` and
    ``Omega_original_plane``: Theorem 1's laws with ``h_k``, ``m_k``, ``n_k``, ``tau_k``.
    ``B`` optionally overrides the barrier term ``m_k/D_k`` (see :func:`transformed_terms`).
    """
    geom = law.geometry
    r = np.asarray(r, dtype=complex)
    v = np.asarray(v, dtype=float)
    theta = np.asarray(theta, dtype=float)
    fp = geom.f_prime(r)
    afp = np.abs(fp)
    rho = geom.f(r)
    s = afp * v
    gamma = theta + np.angle(fp)
    t = transformed_terms(law, rho, s, gamma, B)
    gc = geom.g(r) * np.exp(1j * theta)
    u = t.nu / afp + v * v * gc.real
    omega = t.Omega + v * gc.imag
    return u, omega


def controls_original_plane_theorem3(law: ControlLaw, r, v, theta, B=None):
    """``(u, omega)`` by Theorem 3 (``u_k_transformed_plane``, ``omega_k_transformed_plane``).

    Evaluated from the transformed state ``(rho, s, gamma)`` obtained from ``(r, v, theta)``:

    ``u = |(1-alpha^2)/alpha| (|rho-1|^2 nu - 2 s <rho-1, rho'>) / |rho-1|^4``,
    ``omega = Omega - (2 alpha v / (1-alpha^2)) (|rho| sin(gamma - psi) - sin gamma)``.

    For concentric circles (identity map) ``u = nu`` and ``omega = Omega``.  Must agree with
    :func:`controls_original_plane` to rounding at every state.

    Erratum: ``omega_k_transformed_plane`` is printed with the factor ``alpha/(1-alpha^2)``;
    differentiating ``zeta_argument_form`` gives ``|alpha/(1-alpha^2)|``.  They coincide for
    ``0 < alpha < 1`` (Example 1's small root) and differ in sign otherwise (the large root
    ``alpha = 2`` of Example 1, negative roots); the absolute value is used here.
    """
    geom = law.geometry
    r = np.asarray(r, dtype=complex)
    fp = geom.f_prime(r)
    rho = geom.f(r)
    s = np.abs(fp) * np.asarray(v, dtype=float)
    gamma = np.asarray(theta, dtype=float) + np.angle(fp)
    t = transformed_terms(law, rho, s, gamma, B)
    if geom.concentric:
        return t.nu.copy(), t.Omega.copy()
    a = geom.alpha
    w = rho - 1.0
    aw2 = w.real**2 + w.imag**2
    rho_dot = s * t.c
    inner = w.real * rho_dot.real + w.imag * rho_dot.imag
    u = abs((1.0 - a * a) / a) * (aw2 * t.nu - 2.0 * s * inner) / aw2**2
    v_from_rho = abs((1.0 - a * a) / a) * s / aw2  # eq. v_k
    psi = np.angle(rho)
    # zeta_dot = -2 s Im(e^{i gamma} conj(rho - 1)) / |rho - 1|^2
    #          = -2 v |alpha / (1 - alpha^2)| (|rho| sin(gamma - psi) - sin gamma).
    # As printed (eq. omega_k_transformed_plane) the factor is alpha/(1 - alpha^2) without the
    # absolute value: right for 0 < alpha < 1 (the paper's example), sign-flipped when
    # alpha/(1 - alpha^2) < 0 (e.g. the large root 2, or a negative small root).
    omega = t.Omega - (2.0 * abs(a / (1.0 - a * a)) * v_from_rho) * (
        np.abs(rho) * np.sin(gamma - psi) - np.sin(gamma)
    )
    return u, omega


class Controller:
    """Stand-alone controller in *physical* units, for a real-time loop.

    >>> ctrl = Controller(geometry, gains, graph)          # doctest: +SKIP
    >>> u, omega = ctrl(x, y, v, theta)                    # doctest: +SKIP

    Parameters
    ----------
    geometry : Geometry
    gains : Gains
        In the transformed plane of the normalised frame, as in the paper.
    graph : Graph
    phase_offsets : ndarray (N,) or None
        Offset synchronization's ``phi_k`` [rad] (:class:`ControlLaw`).

    Notes
    -----
    Inputs: positions ``x, y`` [m], speeds ``v`` [m/s], headings ``theta`` [rad], arrays of
    shape ``(N,)``, physical frame.  Outputs: ``u`` [m/s^2] (``u_k_original_plane`` scaled by
    ``r_d``) and ``omega`` [rad/s] (``omega_k_original_plane``).  No state is kept.
    """

    def __init__(self, geometry: Geometry, gains: Gains, graph: Graph, phase_offsets=None):
        self.law = ControlLaw(geometry, gains, graph, phase_offsets)

    def __call__(self, x, y, v, theta) -> tuple[np.ndarray, np.ndarray]:
        geom = self.law.geometry
        r = geom.to_normalised(np.asarray(x, float) + 1j * np.asarray(y, float))
        u, omega = controls_original_plane(
            self.law,
            r,
            np.asarray(v, float) / geom.orbit_radius,
            geom.heading_to_normalised(np.asarray(theta, float)),
        )
        return u * geom.orbit_radius, omega

    def margins(self, x, y, v, theta) -> dict[str, np.ndarray]:
        """Barrier margins at a physical state: ``D_k / delta_T^2``, ``|s~_k| / delta_S`` and
        the geofence clearance [m]."""
        geom, g = self.law.geometry, self.law.gains
        p = np.asarray(x, float) + 1j * np.asarray(y, float)
        r = geom.to_normalised(p)
        fp = geom.f_prime(r)
        rho = geom.f(r)
        s = np.abs(fp) * np.asarray(v, float) / geom.orbit_radius
        gamma = geom.heading_to_normalised(np.asarray(theta, float)) + np.angle(fp)
        E = error_transformed_plane(rho, gamma, geom.sigma)
        return {
            "D_ratio": 1.0 - (np.abs(E) / geom.delta_T) ** 2,
            "E_ratio": np.abs(E) / geom.delta_T,
            "speed_error_ratio": np.abs(s - g.s_d) / g.delta_S,
            "fence_clearance_m": geom.fence_clearance(p),
        }

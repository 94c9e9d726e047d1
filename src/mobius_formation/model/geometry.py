"""Geometry of the orbit and the boundary circle, and the Möbius map between the planes.

The paper (Lemma ``lem_mapping_of_circles``) works in a *normalised frame* in which the
desired orbit is ``C: |z| = 1`` and the boundary is ``C': |z - lambda| = mu`` with real
``lambda``.  A user gives both circles in physical coordinates (metres, any centres); this
module is the one place where the frame changes:

    z = exp(-i phi0) (p - c_d) / r_d,     phi0 = arg(c_b - c_d),
    lambda = |c_b - c_d| / r_d,           mu = R / r_d.

Positions, speeds and accelerations scale by ``r_d``; headings shift by ``phi0``; turn rates
and time are unchanged.  In the normalised frame the Möbius map (``mobius_transformation``
in the form of ``position_transformed_plane``)

    f(z) = alpha (z + alpha) / (1 + alpha z),

with ``alpha`` a root of ``mobius_roots``, sends both circles to circles centred at 0:
``f(C): |w| = |alpha|`` and ``f(C'): |w| = |(lambda + alpha) / mu|``.  Concentric circles
(``lambda = 0``) need no map: the identity is used.

The *permitted region* is the side of ``C'`` that contains the orbit ``C``: inside ``C'``
for a geofence (``mu > 1 + lambda``), outside ``C'`` for a keep-out disc inside the orbit
(``mu < 1 - lambda``) or beside it (``mu < lambda - 1``).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

__all__ = [
    "GeometryError",
    "Geometry",
    "mobius_roots",
    "delta_transformed",
]

Root = Literal["small", "large"]
Direction = Literal["ccw", "cw"]

#: Relative tolerance (in units of the orbit radius) below which two centres are concentric.
CONCENTRIC_TOL = 1e-12
#: Relative tolerance on the gap between the circles below which they are said to touch.
TOUCH_TOL = 1e-9
#: Supported range of the normalised fence radius ``mu = R/r_d`` and centre offset
#: ``lambda = |c_b - c_d|/r_d`` (at most ``RATIO_MAX``; ``mu`` at least ``1/RATIO_MAX``).
#: Beyond it the roots, ``delta_T`` and the map lose all their digits (or overflow).
RATIO_MAX = 1e6


class GeometryError(ValueError):
    """Invalid circles: they intersect, touch, or a parameter is out of range.

    ``field`` names the offending scenario field (e.g. ``"geometry.fence_radius"``);
    ``hypothesis`` names the hypothesis of the theorems that is broken (``"Assumption 1"``,
    ``"Corollary 1"``), ``None`` for plain invalid input.
    """

    def __init__(self, message: str, field: str = "geometry", hypothesis: str | None = None):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.hypothesis = hypothesis


def mobius_roots(lam: float, mu: float) -> tuple[float, float]:
    """Both real roots of ``mobius_roots``: ``lam a^2 + (lam^2 - mu^2 + 1) a + lam = 0``.

    Parameters
    ----------
    lam : float
        Signed offset of the boundary centre in the normalised frame (``lambda != 0``).
    mu : float
        Boundary radius in the normalised frame (``mu > 0``).

    Returns
    -------
    (alpha_small, alpha_large) : tuple of float
        The roots ordered by magnitude (``alpha_s`` and ``alpha_l`` of eqs. ``alpha_s``,
        ``alpha_l``).  Their product is 1 (Corollary ``cor_quadractic_roots``).

    Raises
    ------
    GeometryError
        If the discriminant is not positive (the circles intersect or touch), or ``lam == 0``.
    """
    if lam == 0.0:
        raise GeometryError(
            "lambda = 0: concentric circles have no Möbius roots (use the identity)"
        )
    if not (math.isfinite(lam) and math.isfinite(mu) and 0.0 < mu <= 1e150 and abs(lam) <= 1e150):
        raise GeometryError(
            f"lambda = {lam!r}, mu = {mu!r}: out of the range the roots can be computed in"
        )
    b = lam * lam - mu * mu + 1.0
    # Factored discriminant, free of cancellation: ((1-lam)^2 - mu^2)((1+lam)^2 - mu^2).
    disc = ((1.0 - lam) * (1.0 - lam) - mu * mu) * ((1.0 + lam) * (1.0 + lam) - mu * mu)
    if not math.isfinite(disc):
        raise GeometryError(
            f"lambda = {lam:.6g}, mu = {mu:.6g}: the discriminant overflows double precision"
        )
    if disc <= 0.0:
        raise GeometryError(
            f"discriminant {disc:.3g} <= 0 (lambda={lam:.6g}, mu={mu:.6g}): the circles intersect "
            "or touch, so no real Möbius map makes them concentric (Assumption 1)"
        )
    q = -0.5 * (b + math.copysign(math.sqrt(disc), b))
    a1 = q / lam
    a2 = lam / q
    small, large = (a1, a2) if abs(a1) <= abs(a2) else (a2, a1)
    return small, large


def delta_transformed(alpha: float, lam: float, mu: float) -> float:
    """Width ``delta_T`` of the barrier in the transformed plane (``delta_transformed``).

    ``delta_T = | |(lam + alpha)/mu| - |alpha| |``: the radial distance between the concentric
    images ``f(C')`` and ``f(C)``.  For the paper's geofence case this is
    ``|(lam+alpha_s)/mu| - |alpha_s|`` with the small root and ``|alpha_l| - |(lam+alpha_l)/mu|``
    with the large root, as printed; the absolute value also covers keep-out discs.
    """
    return abs(abs((lam + alpha) / mu) - abs(alpha))


@dataclass(frozen=True)
class Geometry:
    """Orbit ``C``, boundary ``C'``, the normalised frame and the Möbius map.

    Build it with :meth:`Geometry.from_circles`.  All attributes after the first six are
    derived.

    Attributes
    ----------
    orbit_center, orbit_radius : complex, float
        ``c_d`` [m] and ``r_d`` [m] of the desired orbit, physical frame.
    fence_center, fence_radius : complex, float
        ``c_b`` [m] and ``R`` [m] of the boundary circle ``C'``, physical frame.
    root : {"small", "large"}
        Which root of ``mobius_roots`` defines the map: ``"small"`` is problem P1
        (trajectory constraining), ``"large"`` problem P2 (obstacle avoidance).
    direction : {"ccw", "cw"}
        Sense of motion on the orbit in the physical plane.
    phi0 : float
        Rotation of the normalised frame [rad].
    lam, mu : float
        ``lambda`` and ``mu`` of Lemma ``lem_mapping_of_circles``.
    concentric_tol : float
        Centre offsets up to ``concentric_tol * r_d`` are treated as concentric (the identity
        map), conservatively: the boundary radius is shrunk (geofence) or grown (keep-out
        disc) by the offset, so the concentric barrier still keeps every agent on the
        permitted side of the true ``C'``.  Default :data:`CONCENTRIC_TOL`; at most 0.1.
        Just above the band the small root ``alpha ~ lambda / (mu^2 - 1)`` makes the
        transformed-plane gains mean physical speeds ``1/|alpha|`` times larger (see
        ``feasibility.ORBIT_RATE_MAX``), so a band such as ``1e-6`` turns a trap into a
        near-lossless identity.
    concentric : bool
        ``True`` when ``lambda <= concentric_tol``; the map is then the identity.
    concentric_offset : float
        The normalised centre offset ``lambda`` that was treated as concentric (0 if none).
    alpha_small, alpha_large : float or None
        Both roots (``None`` when concentric).
    alpha : float or None
        The root in use.
    sigma : float
        ``sigma = +-|alpha|`` of ``error_transformed_plane`` (radius of ``f(C)`` with the sign
        of the sense of rotation in the transformed plane; 1 for the identity map).
    image_orbit_radius, image_fence_radius : float
        Radii of ``f(C)`` and ``f(C')``.
    delta_T : float
        ``delta_transformed``.
    nesting : {"geofence", "keep_out_inside", "keep_out_outside"}
        How the circles sit: ``C'`` encloses ``C``; ``C'`` is inside ``C``; ``C'`` is beside
        ``C`` (outside it).
    permitted_side : {"inside", "outside"}
        Side of ``C'`` (physical) and of ``f(C')`` (transformed) that is permitted.
    """

    orbit_center: complex
    orbit_radius: float
    fence_center: complex
    fence_radius: float
    root: Root = "small"
    direction: Direction = "ccw"
    concentric_tol: float = CONCENTRIC_TOL
    phi0: float = field(init=False)
    concentric_offset: float = field(init=False)
    lam: float = field(init=False)
    mu: float = field(init=False)
    concentric: bool = field(init=False)
    alpha_small: float | None = field(init=False)
    alpha_large: float | None = field(init=False)
    alpha: float | None = field(init=False)
    sigma: float = field(init=False)
    image_orbit_radius: float = field(init=False)
    image_fence_radius: float = field(init=False)
    delta_T: float = field(init=False)
    nesting: str = field(init=False)
    permitted_side: str = field(init=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_circles(
        cls,
        orbit_center: complex | tuple[float, float] | list[float],
        orbit_radius: float,
        fence_center: complex | tuple[float, float] | list[float],
        fence_radius: float,
        root: Root = "small",
        direction: Direction = "ccw",
        concentric_tol: float = CONCENTRIC_TOL,
    ) -> Geometry:
        """Validate the circles and derive the normalised frame and the map.

        Raises
        ------
        GeometryError
            Naming the field: non-finite or non-positive radii, intersecting or touching
            circles (Assumption ``assumption_cicular_boundaries``), ``alpha = +-1``
            (Corollary ``cor_quadractic_roots``), unknown root or direction.
        """
        return cls(
            _as_complex(orbit_center, "geometry.orbit_center"),
            float(orbit_radius),
            _as_complex(fence_center, "geometry.fence_center"),
            float(fence_radius),
            root,
            direction,
            concentric_tol,
        )

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("orbit_radius", "fence_radius"):
            val = getattr(self, name)
            if not math.isfinite(val) or val <= 0.0:
                raise GeometryError(
                    f"must be a finite positive number of metres, got {val!r}", f"geometry.{name}"
                )
        if self.root not in ("small", "large"):
            raise GeometryError(f"must be 'small' or 'large', got {self.root!r}", "geometry.root")
        if self.direction not in ("ccw", "cw"):
            raise GeometryError(
                f"must be 'ccw' or 'cw', got {self.direction!r}", "geometry.direction"
            )
        offset = self.fence_center - self.orbit_center
        r_d = self.orbit_radius
        lam = abs(offset) / r_d
        mu = self.fence_radius / r_d
        if not (1.0 / RATIO_MAX <= mu <= RATIO_MAX):
            raise GeometryError(
                f"fence radius / orbit radius = {mu:.6g} is outside the supported range "
                f"[{1 / RATIO_MAX:g}, {RATIO_MAX:g}] (geometry.RATIO_MAX)",
                "geometry.fence_radius",
            )
        if not (math.isfinite(lam) and lam <= RATIO_MAX):
            raise GeometryError(
                f"centre distance / orbit radius = {lam:.6g} is above the supported "
                f"{RATIO_MAX:g} (geometry.RATIO_MAX)",
                "geometry.fence_center",
            )
        tol = self.concentric_tol
        if not (isinstance(tol, int | float) and math.isfinite(tol) and 0.0 <= tol <= 0.1):
            raise GeometryError(
                f"must be a number in [0, 0.1] (a centre offset in units of the orbit radius), "
                f"got {tol!r}",
                "geometry.concentric_tol",
            )
        concentric = lam <= max(float(tol), CONCENTRIC_TOL)
        phi0 = cmath.phase(offset) if not concentric else 0.0
        concentric_offset = 0.0
        if concentric:
            # conservative: the concentric circle of C' on the permitted side of the true C'
            concentric_offset = lam
            mu = mu - lam if mu > 1.0 else mu + lam
            lam = 0.0
        # Assumption 1: no common point.
        gap_geofence = mu - (1.0 + lam)  # > 0: C' encloses C
        gap_inside = (1.0 - lam) - mu  # > 0: C' inside C
        gap_beside = (lam - 1.0) - mu  # > 0: C' outside C, beside it
        if gap_geofence > TOUCH_TOL:
            nesting, permitted = "geofence", "inside"
        elif gap_inside > TOUCH_TOL:
            nesting, permitted = "keep_out_inside", "outside"
        elif gap_beside > TOUCH_TOL:
            nesting, permitted = "keep_out_outside", "outside"
        else:
            d = abs(offset)
            raise GeometryError(
                f"orbit (centre {_fmt_c(self.orbit_center)}, radius {r_d:g} m) and boundary "
                f"(centre {_fmt_c(self.fence_center)}, radius {self.fence_radius:g} m, centre "
                f"distance {d:g} m) intersect or touch; Assumption 1 needs |R - r_d| > distance "
                "or distance > R + r_d",
                "geometry.fence_radius",
                hypothesis="Assumption 1",
            )
        dir_sign = 1.0 if self.direction == "ccw" else -1.0
        if concentric:
            a_s = a_l = alpha = None
            image_orbit, image_fence = 1.0, mu
            sense = 1.0
            if self.root == "large":
                # The identity map has no second root; the large-root problem coincides.
                pass
        else:
            a_s, a_l = mobius_roots(lam, mu)
            for a in (a_s, a_l):
                if abs(abs(a) - 1.0) <= TOUCH_TOL:
                    raise GeometryError(
                        f"a root alpha = {a:.12g} is +-1, so the pole -1/alpha lies on a circle "
                        "(Corollary 1)",
                        "geometry.fence_radius",
                        hypothesis="Corollary 1",
                    )
            alpha = a_s if self.root == "small" else a_l
            image_orbit = abs(alpha)
            image_fence = abs((lam + alpha) / mu)
            # Lemma thm_velcoty_direction_transformed_plane: small root keeps the sense of
            # rotation, large root reverses it.
            sense = 1.0 if self.root == "small" else -1.0
        delta_T = abs(image_fence - image_orbit)
        set_(self, "phi0", float(phi0))
        set_(self, "lam", float(lam))
        set_(self, "mu", float(mu))
        set_(self, "concentric", bool(concentric))
        set_(self, "concentric_offset", float(concentric_offset))
        set_(self, "alpha_small", a_s)
        set_(self, "alpha_large", a_l)
        set_(self, "alpha", alpha)
        set_(self, "sigma", float(dir_sign * sense * image_orbit))
        set_(self, "image_orbit_radius", float(image_orbit))
        set_(self, "image_fence_radius", float(image_fence))
        set_(self, "delta_T", float(delta_T))
        set_(self, "nesting", nesting)
        set_(self, "permitted_side", "inside" if image_fence > image_orbit else "outside")
        # The physical permitted side is fixed by the nesting; sanity of the construction:
        assert permitted in ("inside", "outside")

    # ------------------------------------------------------------------ frames
    @property
    def frame_rotation(self) -> complex:
        """``exp(i phi0)``: rotation from the normalised to the physical frame."""
        return cmath.exp(1j * self.phi0)

    def to_normalised(self, p: np.ndarray) -> np.ndarray:
        """Physical positions ``p`` (complex, metres) to normalised ``z`` (dimensionless)."""
        return (np.asarray(p) - self.orbit_center) * (
            np.conj(self.frame_rotation) / self.orbit_radius
        )

    def to_physical(self, z: np.ndarray) -> np.ndarray:
        """Normalised positions ``z`` to physical positions (complex, metres)."""
        return self.orbit_center + self.orbit_radius * self.frame_rotation * np.asarray(z)

    def heading_to_normalised(self, theta: np.ndarray) -> np.ndarray:
        """Physical heading [rad] to the normalised frame: ``theta - phi0``."""
        return np.asarray(theta) - self.phi0

    def heading_to_physical(self, theta: np.ndarray) -> np.ndarray:
        """Normalised heading [rad] to the physical frame: ``theta + phi0``."""
        return np.asarray(theta) + self.phi0

    # ------------------------------------------------------------------ the map
    def f(self, z: np.ndarray) -> np.ndarray:
        """``position_transformed_plane``: ``rho = alpha (z + alpha) / (1 + alpha z)``."""
        z = np.asarray(z, dtype=complex)
        if self.concentric:
            return z.copy()
        a = self.alpha
        return a * (z + a) / (1.0 + a * z)

    def f_prime(self, z: np.ndarray) -> np.ndarray:
        """``position_derivative_mobius_mapping``: ``alpha (1 - alpha^2) / (1 + alpha z)^2``."""
        z = np.asarray(z, dtype=complex)
        if self.concentric:
            return np.ones_like(z)
        a = self.alpha
        return a * (1.0 - a * a) / (1.0 + a * z) ** 2

    def g(self, z: np.ndarray) -> np.ndarray:
        """Negative log-derivative of ``f'``: ``g = -f''/f' = 2 alpha / (1 + alpha z)``.

        ``d chi/dt = -v Im(g e^{i theta})`` (``chi_dot``) and
        ``d ln|f'|/dt = -v Re(g e^{i theta})``.
        """
        z = np.asarray(z, dtype=complex)
        if self.concentric:
            return np.zeros_like(z)
        a = self.alpha
        return 2.0 * a / (1.0 + a * z)

    def g_prime(self, z: np.ndarray) -> np.ndarray:
        """``dg/dz = -2 alpha^2 / (1 + alpha z)^2``."""
        z = np.asarray(z, dtype=complex)
        if self.concentric:
            return np.zeros_like(z)
        a = self.alpha
        return -2.0 * a * a / (1.0 + a * z) ** 2

    def f_inv(self, w: np.ndarray) -> np.ndarray:
        """``inverse_mobius_transformation``: ``z = (alpha^2 - w) / (alpha (w - 1))``."""
        w = np.asarray(w, dtype=complex)
        if self.concentric:
            return w.copy()
        a = self.alpha
        return (a * a - w) / (a * (w - 1.0))

    def f_inv_prime(self, w: np.ndarray) -> np.ndarray:
        """``position_derivative_inverse_mobius_mapping``: ``(1-alpha^2)/(alpha (w-1)^2)``."""
        w = np.asarray(w, dtype=complex)
        if self.concentric:
            return np.ones_like(w)
        a = self.alpha
        return (1.0 - a * a) / (a * (w - 1.0) ** 2)

    @property
    def pole(self) -> complex | None:
        """The point ``z = -1/alpha`` sent to infinity (normalised frame), or ``None``."""
        return None if self.concentric else complex(-1.0 / self.alpha)

    # ------------------------------------------------------------------ regions
    def fence_clearance(self, p: np.ndarray) -> np.ndarray:
        """Signed distance [m] from physical positions ``p`` to ``C'``, positive when permitted."""
        d = np.abs(np.asarray(p) - self.fence_center)
        if self.permitted_side_physical == "inside":
            return self.fence_radius - d
        return d - self.fence_radius

    @property
    def permitted_side_physical(self) -> str:
        """Side of ``C'`` in the physical plane that is permitted (the side containing ``C``)."""
        return "inside" if self.nesting == "geofence" else "outside"

    def rho_bounds(self) -> tuple[float, float]:
        """``rho_bounds`` (Theorem 1(c)): the open interval of ``|rho|`` allowed by
        ``|E| < delta_T``: ``(|alpha| - delta_T, |alpha| + delta_T)`` (lower end clipped at 0)."""
        a = self.image_orbit_radius
        return max(a - self.delta_T, 0.0), a + self.delta_T

    @property
    def band_contains_infinity_image(self) -> bool:
        """Whether ``f(infinity) = 1`` lies inside the band ``|rho| in rho_bounds``.

        Then a trajectory with ``|E| < delta_T`` may pass through physical infinity (the
        original-plane model blows up while the transformed one does not).  Happens only for
        keep-out discs; prefer the other root there.
        """
        if self.concentric:
            return False
        lo, hi = self.rho_bounds()
        return lo < 1.0 < hi

    def summary(self) -> dict:
        """Plain-data description (for ``check`` and ``summary.json``)."""
        lo, hi = self.rho_bounds()
        return {
            "orbit_center": [self.orbit_center.real, self.orbit_center.imag],
            "orbit_radius": self.orbit_radius,
            "fence_center": [self.fence_center.real, self.fence_center.imag],
            "fence_radius": self.fence_radius,
            "root": self.root,
            "direction": self.direction,
            "phi0_deg": math.degrees(self.phi0),
            "lambda": self.lam,
            "mu": self.mu,
            "concentric": self.concentric,
            "nesting": self.nesting,
            "alpha_small": self.alpha_small,
            "alpha_large": self.alpha_large,
            "alpha": self.alpha,
            "sigma": self.sigma,
            "image_orbit_radius": self.image_orbit_radius,
            "image_fence_radius": self.image_fence_radius,
            "delta_T": self.delta_T,
            "permitted_side_transformed": self.permitted_side,
            "permitted_side_physical": self.permitted_side_physical,
            "rho_band": [lo, hi],
            "band_contains_infinity_image": self.band_contains_infinity_image,
        }


def _as_complex(p, field_name: str) -> complex:
    if isinstance(p, complex | float | int) and not isinstance(p, bool):
        c = complex(p)
    else:
        try:
            seq = list(p)
        except TypeError as exc:
            raise GeometryError(f"must be [x, y] in metres, got {p!r}", field_name) from exc
        if len(seq) != 2:
            raise GeometryError(f"must be [x, y] (two numbers), got {len(seq)} values", field_name)
        c = complex(float(seq[0]), float(seq[1]))
    if not (math.isfinite(c.real) and math.isfinite(c.imag)):
        raise GeometryError(f"must be finite, got {p!r}", field_name)
    return c


def _fmt_c(c: complex) -> str:
    return f"({c.real:g}, {c.imag:g})"

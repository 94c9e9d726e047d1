"""The closest approach *between* accepted steps: the reference engines' helper (numpy, scipy).

Why.  The engine contract (:mod:`.base`) reports the closest approach -- the smallest barrier
margin ``D_k/delta_T^2`` (its logarithm in the barrier charts), the largest speed ratio
``|s~_k|/delta_S`` and the smallest geofence clearance [m] -- over every accepted step.  Taken
at the step ends only, it misses what happens inside a step: the dense output between steps
came closer in 97 of 294 random runs (clearance up to 7.4e-5 m too high, ``|E|/delta_T`` up to
4.5e-6 too low; issue 27).  Inside a step the engines' solution is the step's collocation
polynomial (Radau IIA: :func:`polynomial`, scipy's ``RadauDenseOutput``), and each figure is a
function of one agent's own four state components on it, so the extreme inside a step is a
one-dimensional search per agent and figure.

How (the rule, here and in the compiled twin :mod:`._closest`).  With ``x = (t - t_old)/h``
and the figures at the step ends known (``fo``, ``fn``), for every agent:

1. *Candidates* (:func:`candidates_ordinary`, :func:`candidates_mixed`): an agent is looked
   at for a figure only when its bounds on the step do not prove that the step's interior
   cannot beat the run's running extreme.  First the value bounds (:func:`limits_ordinary`,
   :func:`limits_mixed`): from the polynomial's coefficients each component moves by at most
   ``W = sum_j |a_j|`` from either end (:func:`variation`), and the figure by its Lipschitz
   constants along the path times that -- this rules out the agents far from the extremes.
   Then exact bounds of the figure's shape on the step: a second-derivative bound ``M``
   (the margin's from the polynomial of ``D`` to second order in the movement,
   :func:`margin_candidates`), with which a figure is strictly monotone if ``|g(1) - g(0)| >
   M`` and otherwise above the parabola ``(1 - x) g(0) + x g(1) - M x (1 - x)/2``
   (:func:`may_fall_below`), or the polynomial of the level set ``figure = running extreme``
   itself (clearance and speed, :func:`may_exceed`).  On an approach's monotone stretches and
   on orbits no agent is looked at; it is inside a step where a figure turns, near the
   extreme, that the polynomial is searched.  This keeps the cost small.
2. *Bracket*: a candidate's figures at the two interior collocation nodes ``c_1, c_2`` (the
   stage values ``y_old + Z_i``, exact points of the polynomial).  If the smallest of the four
   values at ``0, c_1, c_2, 1`` is at a node, its neighbours bracket a minimum.  If it is at
   an end, a minimum just inside that end shows as a slope into the step there, which two
   tests look for: the figure at a probe :data:`END_PROBE` inside the end below the end's
   value (exact, while the slope is above the figure's rounding over the probe's distance),
   or, where the probe does not show it, the cubic through the four values
   (:func:`cubic_coefficients`) sloping into the step and the figure at that cubic's
   minimum (:func:`cubic_argmin`) below the end's value (it sees slopes the probe cannot).
   Then the end and its nearer node bracket the minimum.
3. *Search*: Brent's bounded minimisation (golden section with parabolic steps; scipy's
   ``minimize_scalar(method="bounded")``, whose algorithm :mod:`._closest` transcribes) on
   the bracket, ``x`` to :data:`X_TOL`; the smaller of its result and the bracketed value
   updates the running extreme, with its time ``t_old + x h`` and agent.

The stepping is untouched: only the reported extremes (and their times and agents) can move,
and only in the safe-reporting direction (margins and clearance lower, speed ratio higher).

The reference engines (:mod:`.radau`, :mod:`.chart_radau`) call :class:`ClosestApproach`
after every accepted step; the compiled engines call :mod:`._closest`, which reads the
constants below.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from mobius_formation.model.chart import ChartModes

__all__ = [
    "FIG_MARGIN",
    "FIG_SPEED",
    "FIG_CLEARANCE",
    "END_PROBE",
    "X_TOL",
    "MAX_EVALS",
    "NODES",
    "POLY",
    "FOUR_POINTS",
    "PROBES",
    "polynomial",
    "cubic_coefficients",
    "cubic_argmin",
    "variation",
    "coefficients",
    "poly_sums",
    "chord_lower",
    "may_fall_below",
    "may_exceed",
    "margin_candidates",
    "limits_ordinary",
    "limits_mixed",
    "candidates_ordinary",
    "candidates_mixed",
    "step_extremes",
    "ClosestApproach",
]

#: Rows of the per-agent figures ``(3, N)``: barrier margin (``D_k/delta_T^2``, or its natural
#: logarithm in the barrier charts; minimised), speed ratio ``|s~_k|/delta_S`` (maximised),
#: geofence clearance [m] (minimised).
FIG_MARGIN, FIG_SPEED, FIG_CLEARANCE = 0, 1, 2
#: Offset of the end probes, as a fraction of the step: a minimum closer than this to a step
#: end is taken at the end (it differs from the end value by ``~ g'' (END_PROBE h)^2 / 2``).
END_PROBE = 1e-6
#: Absolute tolerance of the search in ``x = (t - t_old)/h`` (Brent adds ``sqrt(eps) |x|``):
#: the figure is found to ``~ g'' (1.5e-8 h)^2``, rounding level.
X_TOL = 1e-10
#: Largest number of figure evaluations of one search.
MAX_EVALS = 60
#: Radau IIA collocation nodes ``c_1, c_2, c_3 = 1`` and the dense-output matrix ``P``
#: (``y(x) = y_old + Z^T P (x, x^2, x^3)``; scipy's ``radau.C`` and ``radau.P``).
_S6 = 6.0**0.5
NODES = np.array([(4.0 - _S6) / 10.0, (4.0 + _S6) / 10.0, 1.0])
POLY = np.array(
    [
        [13.0 / 3.0 + 7.0 * _S6 / 3.0, -23.0 / 3.0 - 22.0 * _S6 / 3.0, 10.0 / 3.0 + 5.0 * _S6],
        [13.0 / 3.0 - 7.0 * _S6 / 3.0, -23.0 / 3.0 + 22.0 * _S6 / 3.0, 10.0 / 3.0 - 5.0 * _S6],
        [1.0 / 3.0, -8.0 / 3.0, 10.0 / 3.0],
    ]
)
#: The four points of a step whose figures are known or exact (fractions of the step): its
#: ends and interior collocation nodes.
FOUR_POINTS = np.array([0.0, NODES[0], NODES[1], 1.0])
#: The end probes (fractions of the step).
PROBES = np.array([END_PROBE, 1.0 - END_PROBE])


def polynomial(x: float, y_old: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """The step's collocation polynomial at ``x = (t - t_old)/h``: ``y_old + Z^T P (x, x^2,
    x^3)`` (scipy's ``RadauDenseOutput``; ``Z`` (3, m) the stage increments)."""
    return y_old + (Z.T @ POLY) @ np.array([x, x * x, x * x * x])


def variation(Z: np.ndarray) -> np.ndarray:
    """``W = sum_j |a_j|`` per component (m,): the polynomial's coefficients ``a_j = sum_r
    Z[r] P[r, j]`` bound its distance from either end, ``|y(x) - y(0)| <= W`` and
    ``|y(x) - y(1)| = |sum_j a_j (x^j - 1)| <= W`` on ``[0, 1]``, and its arc length."""
    return np.abs(POLY.T @ Z).sum(axis=0)


def cubic_coefficients(g) -> np.ndarray:
    """Coefficients ``(b_1, b_2, b_3)`` of the cubic ``g_0 + b_1 x + b_2 x^2 + b_3 x^3``
    through values ``g`` (4, ...) at :data:`FOUR_POINTS`: ``P^T (g_i - g_0)`` (the
    collocation polynomial's own construction, :func:`polynomial`)."""
    g = np.asarray(g, float)
    return np.tensordot(POLY.T, g[1:] - g[0], axes=1)


def cubic_argmin(b1: float, b2: float, b3: float, a: float, b: float) -> float:
    """Where ``b_1 x + b_2 x^2 + b_3 x^3`` is smallest among its stationary points inside
    ``(a, b)``; the midpoint if it has none there."""
    best_x, best_v = 0.5 * (a + b), np.inf
    A, B = 3.0 * b3, 2.0 * b2
    if A == 0.0:
        roots = [-b1 / B] if B != 0.0 else []
    else:
        disc = B * B - 4.0 * A * b1
        sq = np.sqrt(disc) if disc >= 0.0 else np.nan
        roots = [(-B - sq) / (2.0 * A), (-B + sq) / (2.0 * A)] if disc >= 0.0 else []
    for r in roots:
        if a < r < b:
            v = r * (b1 + r * (b2 + r * b3))
            if v < best_v:
                best_v, best_x = v, r
    return float(best_x)


def _objective(fig: int, value):
    """The figure as a quantity to minimise (the speed ratio is maximised)."""
    return -value if fig == FIG_SPEED else value


def chord_lower(g0, g1, M):
    """The smallest value on ``[0, 1]`` that a function with ends ``g0``, ``g1`` and ``|g''|
    <= M`` can take: ``min_x (1 - x) g0 + x g1 - M x (1 - x) / 2`` (it lies above that
    parabola); ``min(g0, g1)`` when ``M = 0``."""
    g0, g1, M = np.broadcast_arrays(*(np.asarray(a, float) for a in (g0, g1, M)))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = g1 - g0
        xs = np.clip(0.5 - d / M, 0.0, 1.0)
        low = g0 + d * xs - 0.5 * M * xs * (1.0 - xs)
    return np.where(M > 0.0, low, np.minimum(g0, g1))


def may_fall_below(g0, g1, M, r):
    """Whether a function with ends ``g0``, ``g1`` and ``|g''| <= M`` on ``[0, 1]`` can fall
    below ``r`` inside: not if ``|g1 - g0| > M`` (then it is strictly monotone, its extremes
    the ends) nor if its :func:`chord_lower` is at least ``r``."""
    with np.errstate(invalid="ignore"):
        return ~(np.abs(g1 - g0) > M) & ~(chord_lower(g0, g1, M) >= r)


# --------------------------------------------------------------- polynomials on [0, 1]
def _delta_poly(A):
    """Coefficients (4, ...) of ``y(x) - y(1) = sum_j a_j (x^j - 1)`` (``x^0`` first) from the
    step polynomial's ``a_j`` (3, ...) (:func:`coefficients`)."""
    return np.concatenate([-A.sum(axis=0, keepdims=True), A], axis=0)


def _mul(a, b):
    """Product of two polynomials (coefficients along axis 0, ``x^0`` first)."""
    shape = (a.shape[0] + b.shape[0] - 1,) + np.broadcast_shapes(a.shape[1:], b.shape[1:])
    out = np.zeros(shape, dtype=np.result_type(a, b))
    for i in range(a.shape[0]):
        out[i : i + b.shape[0]] += a[i] * b
    return out


def _pad(a, d: int):
    """``a`` (coefficients, ``x^0`` first) padded with zeros to ``d`` coefficients."""
    out = np.zeros((d,) + a.shape[1:], dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


def coefficients(Z: np.ndarray) -> np.ndarray:
    """The step polynomial's coefficients ``a_j`` (3, m): ``y(x) = y(0) + sum_j a_j x^j``
    (``j = 1..3``; ``a_j = sum_r Z[r] P[r, j]``)."""
    return POLY.T @ Z


def poly_sums(c):
    """``(sum |c_j|, sum j |c_j|, sum j (j - 1) |c_j|)`` over ``j >= 1`` of a polynomial's
    coefficients ``c`` (``x^0`` first, along axis 0; for complex ones ``|Re c_j| + |Im c_j|``):
    on ``[0, 1]`` bounds of ``|p(x) - p(e)|`` from either end ``e`` (``|x^j - 1| <= 1``), of
    ``|p'|`` and of ``|p''|``."""
    j = np.arange(c.shape[0], dtype=float).reshape((-1,) + (1,) * (c.ndim - 1))[1:]
    a = np.abs(c[1:].real) + np.abs(c[1:].imag)  # |c| <= |Re c| + |Im c|: no square roots
    return a.sum(axis=0), (j * a).sum(axis=0), (j * (j - 1.0) * a).sum(axis=0)


def may_exceed(c):
    """Whether the real polynomial ``p`` with coefficients ``c`` (along axis 0, ``x^0`` first)
    can exceed both its end values and 0 inside ``[0, 1]``: :func:`may_fall_below` of ``-p``
    below 0 with ``sup |p''|`` from :func:`poly_sums` (its ends are observed already)."""
    return may_fall_below(-c[0], -c.sum(axis=0), poly_sums(c)[2], 0.0)


# --------------------------------------------------------------- the figures' exact bounds
def margin_candidates(law, plane: str, A, Y1, d0, d1, r):
    """Agents (N,) whose ``D_k/delta_T^2`` (end values ``d0``, ``d1``) might fall below ``r``
    inside the step (``A`` (3, N, 4) the polynomial's coefficients, ``Y1`` (N, 4) its end;
    ``plane`` of the ordinary state), from the expansion
    about the end ``E = Y + Rem``, ``E = rho + i sigma e^{i gamma}``: ``Y = E_1 + Q`` with ``Q``
    a polynomial of degree 6, the movement to second order (``rho - rho_1`` and ``i sigma e_1
    (e^{i delta} - 1)`` to second order in ``delta = gamma - gamma_1``), and ``Rem`` of third
    order (``|e^{i delta} - 1 - i delta + delta^2/2| <= |delta|^3/6`` and, in the original
    plane, ``rho = f(z)``, ``gamma = theta + arg f'(z)``, the Taylor remainders of ``f`` and
    ``log f'`` about ``z_1``: ``|f^(3)| <= 3/2 |f'| |g|^2``, ``|(log f')^(3)| = |g|^3/2``,
    ``g = 2 alpha / (1 + alpha z)``, ``|1 + alpha z|`` bounded on the segments from ``z_1``).
    Then ``D = (delta_T^2 - |Y|^2) - 2 Re(conj(Y) Rem) - |Rem|^2``: the first part a polynomial
    of degree 12 whose exact coefficients bound its second derivative (:func:`poly_sums`) --
    near the barrier ``E`` runs along the circle ``|E| = delta_T`` and the terms of ``D''``
    cancel, which no bound of them one by one would see -- the rest by the product rule.  Not
    a candidate: ``|E - E_1| <= E_0`` keeps ``D >= D_1 - 2 |E_1| E_0 - E_0^2`` at or above
    ``r``, or that second-derivative bound ``M`` keeps it there (:func:`may_fall_below`)."""
    dT2 = law.geometry.delta_T**2
    Q, E1, (r0, r1, r2) = _margin_expansion(law, plane, A, Y1)
    Q0, Q1, Q2 = poly_sums(Q)
    with np.errstate(invalid="ignore", over="ignore"):
        aE1 = np.abs(E1)
        E0 = Q0 + r0
        near = ~(d1 - (2.0 * aE1 * E0 + E0 * E0) / dT2 >= r)
        Yc = Q.copy()
        Yc[0] = Yc[0] + E1
        PD = -_mul(Yc, np.conj(Yc)).real
        M = poly_sums(PD)[2] + 2.0 * (Q2 * r0 + 2.0 * Q1 * r1 + (aE1 + Q0) * r2)
        M = (M + 2.0 * (r1 * r1 + r0 * r2)) / dT2
    return near & may_fall_below(d0, d1, M, r)


def _margin_expansion(law, plane: str, A, Y1):
    """``(Q (7, N) complex, E_1 (N,), (r0, r1, r2))``: the expansion of :func:`margin_candidates`
    (``Q`` the polynomial, ``E_1`` the end value, bounds of ``Rem`` and of its first two
    derivatives)."""
    geom = law.geometry
    sig_s = geom.sigma
    sig = abs(sig_s)
    P = _delta_poly(A)  # (4, N, 4): y(x) - y(1)
    W, V1, V2 = poly_sums(P)  # (N, 4) each
    dp = P[:, :, 0] + 1j * P[:, :, 1]  # position (z or rho) minus its end value
    p1 = Y1[:, 0] + 1j * Y1[:, 1]
    if plane == "transformed" or geom.concentric:  # (concentric: rho = z, gamma = theta)
        e1 = np.exp(1j * Y1[:, 3])
        dg = P[:, :, 3]
        Q = _pad(dp, 7) - sig_s * e1 * _pad(dg, 7) - 0.5j * sig_s * e1 * _mul(dg, dg)
        G0, G1, G2 = W[:, 3], V1[:, 3], V2[:, 3]
        rem = (
            sig * G0**3 / 6.0,
            sig * G1 * G0 * G0 / 2.0,
            sig * (G2 * G0 * G0 / 2.0 + G1 * G1 * G0),
        )
        return Q, p1 + 1j * sig_s * e1, rem
    al = float(geom.alpha)
    w1 = 1.0 + al * p1
    fp1 = al * (1.0 - al * al) / w1**2
    g1 = 2.0 * al / w1
    e1 = np.exp(1j * (Y1[:, 3] + np.angle(fp1)))
    E1 = al * (p1 + al) / w1 + 1j * sig_s * e1
    Wz = np.hypot(W[:, 0], W[:, 1])
    Pz1 = np.hypot(V1[:, 0], V1[:, 1])
    Pz2 = np.hypot(V2[:, 0], V2[:, 1])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        den = np.abs(w1) - abs(al) * Wz
        F = np.where(den > 0, abs(al * (1.0 - al * al)) / (den * den), np.inf)
        G = np.where(den > 0, 2.0 * abs(al) / den, np.inf)
        dz2 = _mul(dp, dp)
        dlin = _pad(P[:, :, 3], 4) - (g1 * dp).imag  # delta to first order
        d2 = _pad(dlin, 7) + (0.25 * g1 * g1 * dz2).imag  # to second order
        Q = _pad(fp1 * dp, 7) - 0.5 * g1 * fp1 * dz2 - sig_s * e1 * d2
        Q = Q - 0.5j * sig_s * e1 * _mul(dlin, dlin)
        Rf = _third_order(1.5 * F * G * G, Wz, Pz1, Pz2)  # of f
        Rs = _third_order(0.5 * G**3, Wz, Pz1, Pz2)  # of log f'
        Gl = poly_sums(dlin)
        Gd = tuple(a + b for a, b in zip(poly_sums(d2), Rs, strict=True))
        h = 0.25 * G * G  # eta = delta - delta_lin = Im(g_1^2 dz^2 / 4) + Im(S_3)
        eta = (
            h * Wz * Wz + Rs[0],
            2.0 * h * Wz * Pz1 + Rs[1],
            2.0 * h * (Pz1 * Pz1 + Wz * Pz2) + Rs[2],
        )
        u = tuple(a + b for a, b in zip(Gd, Gl, strict=True))  # delta + delta_lin
        eu = (
            eta[0] * u[0],
            eta[1] * u[0] + eta[0] * u[1],
            eta[2] * u[0] + 2.0 * eta[1] * u[1] + eta[0] * u[2],
        )
        G0, G1, G2 = Gd
        r3 = (G0**3 / 6.0, G1 * G0 * G0 / 2.0, G2 * G0 * G0 / 2.0 + G1 * G1 * G0)
        rem = tuple(
            rf + sig * (rs + 0.5 * e + r) for rf, rs, e, r in zip(Rf, Rs, eu, r3, strict=True)
        )
    return Q, E1, rem


def _third_order(K, Wz, Pz1, Pz2):
    """Bounds (value, first, second derivative) of a Taylor remainder of second order,
    ``R = F(z) - [F_1 + F'_1 dz + F''_1 dz^2/2]``, along the path (``|F'''| <= K``, ``|dz| <=
    Wz``, ``|z'| <= Pz1``, ``|z''| <= Pz2``): ``R' = (F'(z) - F'_1 - F''_1 dz) z'``, ``R'' =
    (F''(z) - F''_1) z'^2 + (F'(z) - F'_1 - F''_1 dz) z''``."""
    return (
        K * Wz * Wz * Pz1 / 2.0,
        K * Wz * Wz * Pz1 / 2.0,
        K * (Wz * Pz1 * Pz1 + Wz * Wz * Pz2 / 2.0),
    )


def _with_end(A, Y1):
    """The polynomial itself (4, N, 4), ``x^0`` first: ``y(1) + (y(x) - y(1))``."""
    P = _delta_poly(A)
    P[0] = P[0] + Y1
    return P


def _clearance_candidates(law, plane: str, A, Y1, r: float):
    """Agents (N,) whose clearance can fall below ``r`` [m] inside the step, from the exact
    polynomial of the level set: ``c < r`` is ``|z - lambda| > mu - r/r_d`` (geofence) or
    ``< mu + r/r_d`` (keep-out disc), i.e. ``|z - lambda|^2 - K`` of one sign -- in the
    transformed plane, ``z = f^{-1}(w) = (alpha^2 - w)/(alpha (w - 1))``, ``|N(w)|^2 - K
    |alpha (w - 1)|^2`` with ``N(w) = alpha^2 + alpha lambda - (1 + alpha lambda) w``: degree 6
    in ``x`` (:func:`may_exceed`)."""
    geom = law.geometry
    rd, mu, lam = geom.orbit_radius, geom.mu, geom.lam
    geo = geom.nesting == "geofence"
    Kd = mu - r / rd if geo else mu + r / rd
    if not Kd > 0.0:
        return np.ones(Y1.shape[0], bool)
    P = _with_end(A, Y1)
    pos = P[:, :, 0] + 1j * P[:, :, 1]
    if plane == "original" or geom.concentric:
        a = pos.copy()
        a[0] = a[0] - lam
        Phi = _mul(a, np.conj(a)).real
        Phi[0] = Phi[0] - Kd * Kd
    else:
        al = float(geom.alpha)
        N = -(1.0 + al * lam) * pos
        N[0] = N[0] + al * al + al * lam
        Dn = al * pos
        Dn[0] = Dn[0] - al
        Phi = _mul(N, np.conj(N)).real - Kd * Kd * _mul(Dn, np.conj(Dn)).real
    return may_exceed(Phi) if geo else may_exceed(-Phi)


def _speed_candidates(law, plane: str, A, Y1, r: float, comp: int):
    """Agents (N,) whose speed ratio ``|s - s_d|/delta_S`` can exceed ``r`` inside the step:
    ``s`` (component ``comp``) is the polynomial itself, or in the original plane ``s = |f'(z)|
    v = |alpha (1 - alpha^2)| v / |1 + alpha z|^2``, whose level sets ``|alpha (1 - alpha^2)| v
    - (s_d +- T) |1 + alpha z|^2`` are polynomials of degree 6 (:func:`may_exceed`)."""
    geom, g = law.geometry, law.gains
    T = r * g.delta_S
    P = _with_end(A, Y1)
    if plane == "original" and not geom.concentric:
        al = float(geom.alpha)
        w = al * (P[:, :, 0] + 1j * P[:, :, 1])
        w[0] = w[0] + 1.0
        w2 = _mul(w, np.conj(w)).real
        kv = _pad(abs(al * (1.0 - al * al)) * P[:, :, 2], 7)
        return may_exceed(kv - (g.s_d + T) * w2) | may_exceed((g.s_d - T) * w2 - kv)
    above, below = P[:, :, comp].copy(), -P[:, :, comp]
    above[0] = above[0] - (g.s_d + T)  # s - s_d - T
    below[0] = below[0] + (g.s_d - T)  # s_d - s - T
    return may_exceed(above) | may_exceed(below)


def candidates_ordinary(law, plane: str, fo, fn, best, y_old, Z) -> np.ndarray:
    """Which (figure, agent) pairs (3, N) of a step of the ordinary state (``plane``
    ``"original"`` ``[x, y, v, theta]`` or ``"transformed"`` ``[Re rho, Im rho, s, gamma]``)
    might beat the running extremes ``best`` inside the step (the module docstring's rule 1):
    those that the value bounds (:func:`limits_ordinary`) do not exclude and then the exact
    ones do not: the margin's (:func:`margin_candidates`), the clearance's and speed's
    level-set polynomials
    (:func:`_clearance_candidates`, :func:`_speed_candidates`)."""
    fo, fn = np.asarray(fo, float), np.asarray(fn, float)
    cand = _value_screen(limits_ordinary(law, plane, fo, fn, y_old, Z), best)
    if not cand.any():
        return cand
    n = fo.shape[1]
    A = coefficients(Z).reshape(3, n, 4)
    Y1 = (np.asarray(y_old, float) + Z[2]).reshape(n, 4)
    if cand[FIG_MARGIN].any():
        cand[FIG_MARGIN] &= margin_candidates(
            law, plane, A, Y1, fo[FIG_MARGIN], fn[FIG_MARGIN], best[FIG_MARGIN]
        )
    if cand[FIG_SPEED].any():
        cand[FIG_SPEED] &= _speed_candidates(law, plane, A, Y1, best[FIG_SPEED], 2)
    if cand[FIG_CLEARANCE].any():
        cand[FIG_CLEARANCE] &= _clearance_candidates(law, plane, A, Y1, best[FIG_CLEARANCE])
    return cand


def candidates_mixed(law, modes: ChartModes, fo, fn, best, y_old, Z) -> np.ndarray:
    """As :func:`candidates_ordinary` for the mixed ordinary/chart state (:mod:`..chart`; the
    margin row is ``ln(D_k/delta_T^2)``) of the agents' ``modes`` during the step.  Ordinary
    agents: the transformed plane's tests (the margin's in ``D/delta_T^2``).  Chart agents
    ``(ell, beta, P, s)``: the margin ``ln(D/delta_T^2) = ell + ln(2 delta_T - eps) - 2 ln
    delta_T`` has ``d/d ell`` in ``[0, 1]`` and ``|d^2/d ell^2| <= 2 delta_T eps / (2 delta_T
    - eps)^2`` (``eps <= eps_U = exp(min end ell + W_ell) < delta_T``); the speed is the
    polynomial ``s``; the clearance keeps its value bound (:func:`limits_mixed`) and a
    second-derivative bound by the chain rule through ``rho(ell, beta, P)``
    (:func:`_chart_clearance_curvature`)."""
    geom = law.geometry
    fo, fn = np.asarray(fo, float), np.asarray(fn, float)
    cand = _value_screen(limits_mixed(law, modes, fo, fn, y_old, Z), best)
    if not cand.any():
        return cand
    n = fo.shape[1]
    ch = np.asarray(modes.mode, bool)
    A = coefficients(Z).reshape(3, n, 4)
    Y0 = np.asarray(y_old, float).reshape(n, 4)
    Y1 = Y0 + Z[2].reshape(n, 4)
    dT = geom.delta_T
    od = ~ch
    if cand[FIG_MARGIN].any():
        m = np.zeros(n, bool)
        rm = float(best[FIG_MARGIN])
        if od.any():  # in D/delta_T^2
            m[od] = margin_candidates(
                law, "transformed", A[:, od], Y1[od], np.exp(fo[FIG_MARGIN, od]),
                np.exp(fn[FIG_MARGIN, od]), np.exp(rm),
            )  # fmt: skip
        if ch.any():  # in ln(D/delta_T^2)
            W, V1, V2 = poly_sums(_delta_poly(A[:, ch]))
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                epsU = np.exp(np.minimum(Y0[ch, 0], Y1[ch, 0]) + W[:, 0])
                curv = 2.0 * dT * epsU / (2.0 * dT - epsU) ** 2
                M = np.where(epsU < dT, V2[:, 0] + curv * V1[:, 0] ** 2, np.inf)
            m[ch] = may_fall_below(fo[FIG_MARGIN, ch], fn[FIG_MARGIN, ch], M, rm)
        cand[FIG_MARGIN] &= m
    if cand[FIG_SPEED].any():
        q = np.zeros(n, bool)
        for mask, comp in ((od, 2), (ch, 3)):
            if mask.any():
                q[mask] = _speed_candidates(
                    law, "transformed", A[:, mask], Y1[mask], best[FIG_SPEED], comp
                )
        cand[FIG_SPEED] &= q
    if cand[FIG_CLEARANCE].any():
        c = np.ones(n, bool)
        if od.any():
            c[od] = _clearance_candidates(law, "transformed", A[:, od], Y1[od], best[FIG_CLEARANCE])
        if ch.any():
            Mc = _chart_clearance_curvature(law, A[:, ch], Y0[ch], Y1[ch], modes.branch[ch])
            c[ch] = may_fall_below(
                fo[FIG_CLEARANCE, ch], fn[FIG_CLEARANCE, ch], Mc, best[FIG_CLEARANCE]
            )
        cand[FIG_CLEARANCE] &= c
    return cand


def _value_screen(bounds, best) -> np.ndarray:
    """(3, N): the pairs whose value bounds ``(lb_margin, ub_speed, lb_clearance)`` do not
    prove that the step's interior cannot beat ``best``."""
    lb_m, ub_q, lb_c = bounds
    with np.errstate(invalid="ignore"):
        return np.stack(
            [
                ~(lb_m >= best[FIG_MARGIN]),
                ~(ub_q <= best[FIG_SPEED]),
                ~(lb_c >= best[FIG_CLEARANCE]),
            ]
        )


def _chart_clearance_curvature(law, A, Y0, Y1, branch):
    """``sup |c''|`` [m] of chart agents' clearance on the step (``A`` (3, M, 4), ends ``Y0``,
    ``Y1`` (M, 4) ``(ell, beta, P, s)``): the chain rule through ``rho = (delta_T - eps)
    e^{i beta} - i sigma e^{i gamma}``, ``gamma = beta + c pi/2 + asin(x)``, ``x = eps P`` to
    ``|rho'| <= R1``, ``|rho''| <= R2``, then through ``z = f^{-1}(rho)`` and ``|r''| <= |z''| +
    |z'|^2 / r`` for ``r = |z - lambda|`` (infinite when ``|x|`` may reach 1)."""
    geom = law.geometry
    sig, dT = abs(geom.sigma), geom.delta_T
    W, V1, V2 = poly_sums(_delta_poly(A))
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        epsU = np.exp(np.minimum(Y0[:, 0], Y1[:, 0]) + W[:, 0])
        e1 = epsU * V1[:, 0]  # |eps'|, |eps''| (eps' = eps ell')
        e2 = epsU * (V2[:, 0] + V1[:, 0] ** 2)
        PU = np.maximum(np.abs(Y0[:, 2]), np.abs(Y1[:, 2])) + W[:, 2]
        X1 = epsU * (V1[:, 0] * PU + V1[:, 2])
        X2 = epsU * ((V2[:, 0] + V1[:, 0] ** 2) * PU + 2.0 * V1[:, 0] * V1[:, 2] + V2[:, 2])
        x0 = np.abs(np.exp(Y0[:, 0]) * Y0[:, 2])
        xU = np.minimum(x0, np.abs(np.exp(Y1[:, 0]) * Y1[:, 2])) + X1
        ok = (xU < 1.0) & (epsU < dT)
        sq = np.sqrt(np.where(ok, 1.0 - xU * xU, 1.0))
        G1 = V1[:, 1] + X1 / sq
        G2 = V2[:, 1] + X2 / sq + xU * X1 * X1 / sq**3
        R1 = e1 + dT * V1[:, 1] + sig * G1
        R2 = e2 + 2.0 * e1 * V1[:, 1] + dT * (V2[:, 1] + V1[:, 1] ** 2) + sig * (G2 + G1 * G1)
        w0, w1 = _chart_positions(geom, Y0, branch), _chart_positions(geom, Y1, branch)
        if geom.concentric:
            h1, h2 = np.ones_like(R1), np.zeros_like(R1)
            z0, z1 = w0, w1
        else:
            al = float(geom.alpha)
            d = np.maximum(np.abs(w0 - 1.0), np.abs(w1 - 1.0)) - R1
            h1 = np.where(d > 0, abs(1.0 - al * al) / (abs(al) * d * d), np.inf)
            h2 = np.where(d > 0, 2.0 * h1 / d, np.inf)
            z0, z1 = geom.f_inv(w0), geom.f_inv(w1)
        Z1, Z2 = h1 * R1, h2 * R1 * R1 + h1 * R2
        dmin = np.maximum(np.abs(z0 - geom.lam), np.abs(z1 - geom.lam)) - Z1
        Mc = np.where(dmin > 0, geom.orbit_radius * (Z2 + Z1 * Z1 / dmin), np.inf)
        return np.where(ok, Mc, np.inf)


def limits_ordinary(law, plane: str, fo, fn, y_old, Z):
    """Rigorous bounds of each agent's figures inside a step of the ordinary state (``plane``
    ``"original"`` ``[x, y, v, theta]`` or ``"transformed"`` ``[Re rho, Im rho, s, gamma]``):
    ``(lower bound of D_k/delta_T^2, upper bound of |s~_k|/delta_S, lower bound of the
    clearance [m])``, each (N,), from the end figures ``fo``, ``fn`` (3, N) and the step's
    stage increments ``Z`` (3, 4N) (:func:`variation`).

    Lipschitz constants along the path, with ``W_p = W_x + W_y`` the arc-length bound of the
    position: transformed plane ``|dE| <= |d rho| + |sigma| |d gamma|``, ``|d s~| = |ds|``,
    clearance ``r_d |(f^{-1})'(w)| = r_d |1 - alpha^2| / (|alpha| |w - 1|^2)`` with ``|w - 1|``
    at least its larger end value minus ``W_p``; original plane ``rho = f(z)``, ``gamma = theta
    + arg f'(z)``, ``s = |f'(z)| v`` with ``|f'| = |alpha (1 - alpha^2)| / |1 + alpha z|^2`` and
    ``|f''/f'| = 2 |alpha| / |1 + alpha z|`` bounded through ``|1 + alpha z|`` likewise, and
    clearance ``r_d |dz|``; then ``D(x) >= max(D(0), D(1)) - (2 delta_T W_E + W_E^2)``."""
    geom, g = law.geometry, law.gains
    n = fo.shape[1]
    W = variation(Z).reshape(n, 4)
    Y0 = np.asarray(y_old, float).reshape(n, 4)
    Y1 = (np.asarray(y_old, float) + Z[2]).reshape(n, 4)
    Wp = W[:, 0] + W[:, 1]
    sig, dT, rd = abs(geom.sigma), geom.delta_T, geom.orbit_radius
    al = 0.0 if geom.concentric else float(geom.alpha)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        if plane == "transformed":
            WE = Wp + sig * W[:, 3]
            Ws = W[:, 2]
            w0, w1 = Y0[:, 0] + 1j * Y0[:, 1], Y1[:, 0] + 1j * Y1[:, 1]
            Lc = _clearance_lipschitz(geom, w0, w1, Wp)
        else:
            if geom.concentric:
                F, G = np.ones(n), np.zeros(n)
            else:
                q0 = np.hypot(1.0 + al * Y0[:, 0], al * Y0[:, 1])
                q1 = np.hypot(1.0 + al * Y1[:, 0], al * Y1[:, 1])
                den = np.maximum(q0, q1) - abs(al) * Wp
                F = np.where(den > 0, abs(al * (1.0 - al * al)) / (den * den), np.inf)
                G = np.where(den > 0, 2.0 * abs(al) / den, np.inf)
            WE = F * Wp + sig * (W[:, 3] + G * Wp)
            vmax = np.maximum(np.abs(Y0[:, 2]), np.abs(Y1[:, 2])) + W[:, 2]
            Ws = F * W[:, 2] + vmax * F * G * Wp
            Lc = np.full(n, rd)
        VD = (2.0 * dT * WE + WE * WE) / (dT * dT)
        lb_m = np.maximum(fo[FIG_MARGIN], fn[FIG_MARGIN]) - VD
        lb_c = np.maximum(fo[FIG_CLEARANCE], fn[FIG_CLEARANCE]) - Lc * Wp
    return lb_m, _upper_speed(fo, fn, Ws / g.delta_S), lb_c


def limits_mixed(law, modes: ChartModes, fo, fn, y_old, Z):
    """As :func:`limits_ordinary` for the mixed ordinary/chart state (:mod:`..chart`; the
    margin row is ``ln(D_k/delta_T^2)``) of the agents' ``modes`` during the step.

    Ordinary agents (transformed coordinates): the transformed-plane bounds, the margin's in
    ``D`` (``ln`` of ``exp(max end) - V_D``, ``-inf`` if that is not positive).  Chart agents
    ``(ell, beta, P, s)``: ``d ln(D/delta_T^2) / d ell = 1 - eps/(2 delta_T - eps)`` lies in
    ``[0, 1]`` (``0 < eps <= delta_T``), so the margin moves by at most ``W_ell``; ``|ds|`` as
    before; the position ``rho = (delta_T - eps) e^{i beta} - i sigma e^{i gamma}`` with
    ``gamma = beta + c pi/2 + asin(eps P)`` moves by at most ``eps_U W_ell + delta_T W_beta +
    |sigma| (W_beta + W_x / sqrt(1 - x_U^2))`` (``eps <= eps_U = exp(min end ell + W_ell)``,
    ``x = eps P`` moving by ``W_x = eps_U (P_U W_ell + W_P)`` and bounded by ``x_U``), and the
    clearance by ``r_d |(f^{-1})'|`` times that."""
    geom, g = law.geometry, law.gains
    n = fo.shape[1]
    W = variation(Z).reshape(n, 4)
    Y0 = np.asarray(y_old, float).reshape(n, 4)
    Y1 = (np.asarray(y_old, float) + Z[2]).reshape(n, 4)
    sig, dT = abs(geom.sigma), geom.delta_T
    ch = np.asarray(modes.mode, bool)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        em = np.maximum(fo[FIG_MARGIN], fn[FIG_MARGIN])
        Wp = W[:, 0] + W[:, 1]
        WE = Wp + sig * W[:, 3]
        lbD = np.exp(em) - (2.0 * dT * WE + WE * WE) / (dT * dT)
        lb_m = np.where(lbD > 0, np.log(np.where(lbD > 0, lbD, 1.0)), -np.inf)
        Ws = W[:, 2].copy()
        dpos = Wp.copy()
        w0 = Y0[:, 0] + 1j * Y0[:, 1]
        w1 = Y1[:, 0] + 1j * Y1[:, 1]
        if np.any(ch):
            lb_m[ch] = em[ch] - W[ch, 0]
            Ws[ch] = W[ch, 3]
            epsU = np.exp(np.minimum(Y0[ch, 0], Y1[ch, 0]) + W[ch, 0])
            PU = np.maximum(np.abs(Y0[ch, 2]), np.abs(Y1[ch, 2])) + W[ch, 2]
            Wx = epsU * (PU * W[ch, 0] + W[ch, 2])
            x0 = np.abs(np.exp(Y0[ch, 0]) * Y0[ch, 2])
            xU = np.minimum(x0, np.abs(np.exp(Y1[ch, 0]) * Y1[ch, 2])) + Wx
            root = np.sqrt(np.where(xU < 1.0, 1.0 - xU * xU, 1.0))
            dpos[ch] = np.where(
                xU < 1.0, epsU * W[ch, 0] + dT * W[ch, 1] + sig * (W[ch, 1] + Wx / root), np.inf
            )
            w0[ch] = _chart_positions(geom, Y0[ch], modes.branch[ch])
            w1[ch] = _chart_positions(geom, Y1[ch], modes.branch[ch])
        Lc = _clearance_lipschitz(geom, w0, w1, dpos)
        lb_c = np.maximum(fo[FIG_CLEARANCE], fn[FIG_CLEARANCE]) - Lc * dpos
    return lb_m, _upper_speed(fo, fn, Ws / g.delta_S), lb_c


def _clearance_lipschitz(geom, w0, w1, dpos):
    """``r_d |(f^{-1})'|`` bounded on a path whose ``rho`` moves by at most ``dpos`` from the
    ends ``w0``, ``w1`` (infinite when the bound reaches the pole ``w = 1``)."""
    rd = geom.orbit_radius
    if geom.concentric:
        return np.full(np.shape(w0), rd)
    al = float(geom.alpha)
    d = np.maximum(np.abs(w0 - 1.0), np.abs(w1 - 1.0)) - dpos
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(d > 0, rd * abs(1.0 - al * al) / (abs(al) * d * d), np.inf)


def _upper_speed(fo, fn, V_q):
    """Upper bound of the speed ratio inside the step: its smaller end value plus its
    movement bound (``|s~|/delta_S`` is ``1/delta_S``-Lipschitz in ``s``)."""
    return np.minimum(fo[FIG_SPEED], fn[FIG_SPEED]) + V_q


def _chart_positions(geom, Y: np.ndarray, branch: np.ndarray) -> np.ndarray:
    """``rho`` of chart agents ``Y`` (M, 4) ``(ell, beta, P, s)`` (:func:`..chart.from_chart`)."""
    eps = np.exp(Y[:, 0])
    gam = Y[:, 1] + branch * (np.pi / 2) + np.arcsin(np.clip(eps * Y[:, 2], -1.0, 1.0))
    return (geom.delta_T - eps) * np.exp(1j * Y[:, 1]) - 1j * geom.sigma * np.exp(1j * gam)


def step_extremes(
    figures, candidates, fo, fn, best, y_old, Z
) -> list[tuple[int, int, float, float]]:
    """The figures' extremes strictly inside one accepted step (the module docstring's rule).

    Parameters
    ----------
    figures : callable
        ``figures(y) -> (margin, speed ratio, clearance)``, each (N,), at a state ``y`` of the
        step's coordinates.
    candidates : callable
        ``candidates(fo, fn, best, y_old, Z) -> (3, N) bool`` (:func:`candidates_ordinary`,
        :func:`candidates_mixed` with their first arguments bound).
    fo, fn : ndarray (3, N)
        The figures at the step's start and end (rows ``FIG_...``).
    best : sequence of 3 floats
        The run's running extremes (smallest margin, largest speed ratio, smallest clearance).
    y_old, Z : ndarray (m,), (3, m)
        The step's start state and stage increments (:func:`polynomial`).

    Returns
    -------
    list of ``(figure, agent, value, x)``
        For every candidate (agent, figure) with a bracket: the extreme found (in the
        figure's own sense; at least as extreme as both ends) at ``x = (t - t_old)/h``.
    """
    fo = np.asarray(fo, float)
    fn = np.asarray(fn, float)
    n = fo.shape[1]
    cand = np.asarray(candidates(fo, fn, best, y_old, Z), bool)
    if not cand.any():
        return []
    agents = cand.any(axis=0)
    G = np.empty((4, 3, n))  # at FOUR_POINTS, as quantities to minimise
    G[0], G[3] = fo, fn
    G[1] = np.asarray(figures(y_old + Z[0]), float)  # the stage values
    G[2] = np.asarray(figures(y_old + Z[1]), float)
    G[:, FIG_SPEED] *= -1.0
    first = np.argmin(G, axis=0)  # (3, N)
    probe = np.full((2, 3, n), np.inf)
    for e, at in ((0, 0), (1, 3)):
        if (cand & (first == at)).any():
            probe[e] = np.asarray(figures(polynomial(PROBES[e], y_old, Z)), float)
            probe[e, FIG_SPEED] *= -1.0
    found = []
    for k in np.flatnonzero(agents):
        for f in range(3):
            if not cand[f, k]:
                continue

            def g(x, f=f, k=k):
                return float(_objective(f, figures(polynomial(x, y_old, Z))[f][k]))

            i = int(first[f, k])
            value, x = float(G[i, f, k]), float(FOUR_POINTS[i])
            if i in (1, 2):  # inside: its neighbours bracket a minimum
                a, b = FOUR_POINTS[i - 1], FOUR_POINTS[i + 1]
            else:  # at an end: a slope into the step there?
                at0 = i == 0
                a, b = (0.0, NODES[0]) if at0 else (NODES[1], 1.0)
                pv = probe[0 if at0 else 1, f, k]
                if pv < value:
                    value, x = float(pv), float(PROBES[0 if at0 else 1])
                else:
                    b1, b2, b3 = cubic_coefficients(G[:, f, k])
                    inward = b1 < 0.0 if at0 else b1 + 2.0 * b2 + 3.0 * b3 > 0.0
                    if not inward:
                        continue
                    xh = cubic_argmin(b1, b2, b3, a, b)
                    gh = g(xh)
                    if not gh < value:
                        continue
                    value, x = gh, xh
            res = minimize_scalar(
                g, bounds=(a, b), method="bounded", options={"xatol": X_TOL, "maxiter": MAX_EVALS}
            )
            if float(res.fun) < value:
                value, x = float(res.fun), float(res.x)
            found.append((f, int(k), float(_objective(f, value)), x))
    return found


class ClosestApproach:
    """The refinement of a :class:`.base.StepRecorder`'s closest approach between its steps
    (:func:`step_extremes`), for the engines that step from Python.

    Create it after the recorder's first observation; after every later accepted step, once
    the recorder has observed the step's end, call :meth:`after_step`.
    """

    def __init__(self, rec):
        self.rec = rec
        self._prev = np.array(rec.last_figures, float)

    def after_step(self, figures, candidates, t_old: float, t_new: float, y_old, Z) -> None:
        """Refine over the step ``[t_old, t_new]`` (``figures``, ``candidates`` as
        :func:`step_extremes` takes them, in the step's coordinates; ``y_old``, ``Z`` its
        start state and stage increments) and update the recorder's extremes."""
        rec, run = self.rec, self.rec.run
        new = np.array(rec.last_figures, float)
        best = [rec.min_margin, run.max_speed_error_ratio, run.min_fence_clearance_m]
        h = t_new - t_old
        for f, k, value, x in step_extremes(figures, candidates, self._prev, new, best, y_old, Z):
            t = t_old + x * h
            if f == FIG_MARGIN and value < rec.min_margin:
                rec.min_margin, run.min_D_time, run.min_D_agent = value, t, k
            elif f == FIG_SPEED and value > run.max_speed_error_ratio:
                run.max_speed_error_ratio = value
            elif f == FIG_CLEARANCE and value < run.min_fence_clearance_m:
                run.min_fence_clearance_m = value
                run.min_fence_clearance_time, run.min_fence_clearance_agent = t, k
        self._prev = new

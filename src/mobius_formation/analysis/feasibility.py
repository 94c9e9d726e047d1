"""Hypotheses of the theorems, checked on a problem, with a per-agent report.

Checked: Assumption 1 (by :class:`~mobius_formation.model.geometry.Geometry` on construction), the
sign conditions of Theorem 1 (``kappa1, kappa2 > 0``; ``K < 0`` synchronisation, ``K > 0``
balancing), Corollary 1 (``s_d >= delta_S``), connectivity, circulant graph for balancing
(Theorem 1(b) and the Remark after the simulations), and per agent the feasible set
``W_delta`` (``|E_k(0)| < delta_T``, ``|s~_k(0)| < delta_S``; in original-plane terms
``|n_k| < delta_T`` and ``|h_k| < delta_S``, Remark after Theorem 4), ``v_k(0) > 0`` and a
start inside the permitted region.  This reproduces Tables ``table_initial_condition`` and
``table_parameter_comparision`` for the paper's scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from mobius_formation.model.control import error_transformed_plane
from mobius_formation.model.lyapunov import lyapunov_V, post_design_bounds
from mobius_formation.model.planes import to_transformed
from mobius_formation.model.problem import Problem

if TYPE_CHECKING:
    from mobius_formation.config.robots import RobotProfile

__all__ = [
    "FeasibilityReport",
    "check_feasibility",
    "chi_appendix_form",
    "orbit_speed_range",
    "GAIN_RANGE",
    "ORBIT_RATE_MAX",
    "gains_scaling",
    "schedule_violations",
]

#: Documented range of every gain (``s_d``, ``delta_S``, ``kappa1``, ``kappa2`` and ``|K|``,
#: transformed plane of the normalised frame).  Outside it the terms of the law under- or
#: overflow in double precision (``K = 1e308`` overflows ``V``; ``kappa1 = 5e-324`` makes the
#: bound ``-2 V0/kappa1`` infinite) long before a run could mean anything.
GAIN_RANGE = (1e-9, 1e9)

#: Largest angular rate on the orbit [rad/s] that the gains may imply: ``v / r_d`` at the
#: desired transformed speed ``s_d`` and the point of the orbit where ``|f'|`` is smallest.
#: 100 rad/s is an orbit in 63 ms -- beyond any vehicle (Example 1's gains: 0.36 rad/s) --
#: and a run would need millions of steps.  Near-concentric circles (centre offsets just
#: above ``geometry.CONCENTRIC_TOL``) reach it: there the small root is
#: ``alpha ~ lambda / (mu^2 - 1)`` and the transformed-plane gains scale by ``1/|alpha|``.
ORBIT_RATE_MAX = 100.0


def chi_appendix_form(alpha: float, r: np.ndarray) -> np.ndarray:
    """Möbius phase shift from the appendix's closed form (Lemma ``lem_chi_zeta``, eq. ``chi``).

    The printed ``-arctan[...]`` loses the quadrant; here the same expression is evaluated
    with ``atan2`` and the constant phase ``arg(alpha (1 - alpha^2))`` (``pi`` for
    ``alpha (1 - alpha^2) < 0``, e.g. the large root 2 of Example 1, which the printed form
    omits) is added.  A second formulation of ``chi_argument_form`` used as a cross-check.
    """
    r = np.asarray(r, dtype=complex)
    m, ph = np.abs(r), np.angle(r)
    num = 2 * alpha * m * np.sin(ph) + alpha**2 * m**2 * np.sin(2 * ph)
    den = 1 + 2 * alpha * m * np.cos(ph) + alpha**2 * m**2 * np.cos(2 * ph)
    const = 0.0 if alpha * (1 - alpha**2) > 0 else math.pi
    return const - np.arctan2(num, den)


def gains_scaling(problem: Problem, v_max: float | None = None) -> dict:
    """What the transformed-plane gains mean physically in this geometry, and warnings.

    The gains act in the transformed plane of the normalised frame; the Möbius map scales
    lengths by ``|f'(z)|`` (which varies around the orbit) and the normalisation by ``r_d``,
    while time is unchanged.  Linearising Theorem 1's closed loop about the circular motion
    (``s_k = s_d``, ``E_k`` small, so ``D_k ~ delta_T^2``) in the heading frame
    ``E_k = e^{i gamma_k} (x_k + i y_k)``, with phases ``phi`` about their common value and a
    Laplacian eigenvalue ``l``::

        x' = -a x + b phi + w0 y,   y' = -w0 x,   sigma phi' = a x - b phi,

    where ``a = kappa1 / delta_T^2`` (barrier rate), ``w0 = s_d / |sigma|`` (turn rate of the
    orbit) and ``b = |K| l / |sigma|``.  Its characteristic polynomial is
    ``s^3 + (a + c) s^2 + w0^2 s + w0^2 c`` with ``c = |K| l / sigma^2``; for ``l = 0`` (all
    ``E_k`` alike) the orbit error decays at rate ``a / 2``, and for ``l > 0`` a slow pair
    near ``+-i w0`` decays at rate ``a w0^2 / (2 (w0^2 + (a + c)^2))`` (first order in ``a w0``
    over ``w0^2 + (a + c)^2``), slowest for ``l = lambda_max``; ``tau_orbit_slow_s`` is the
    inverse of the slowest decay rate of this 3 x 3 system at ``l = lambda_max``.  So a phase
    coupling ``|K|`` strong against ``sigma^2`` locks the phases and leaves the orbit error to
    decay slowly.
    (For balancing the same bound on the curvature of ``U``, ``lambda_max``, is used.)

    Parameters
    ----------
    problem : Problem
    v_max : float or None
        The robot's forward-speed limit [m/s]; the physical speeds are checked against it.

    Returns
    -------
    dict
        ``orbit_period_s`` (``2 pi |sigma| / s_d``), ``speed_on_orbit_m_s`` (``[min, max]`` of
        ``r_d s_d / |f'|`` around the orbit), ``speed_band_m_s`` (what the speed barrier
        ``|s - s_d| < delta_S`` allows on the orbit), ``metres_per_unit_E`` (``r_d / |f'|``
        range: one unit of ``|E_k|`` in metres), ``tau_speed_s`` (``1 / (kappa2 delta_S^2)``:
        ``nu_k`` linearised about ``s~_k = 0`` is ``-kappa2 delta_S^2 s~_k``),
        ``tau_barrier_s`` (``2 delta_T^2 / kappa1``), ``phase_rate_per_s`` (``|K| lambda_max
        / sigma^2``), ``tau_orbit_slow_s`` (the slow mode above) and ``warnings``.
    """
    from mobius_formation.analysis.convergence import orbit_period

    geom, g = problem.geometry, problem.gains
    speed = [float(v) for v in orbit_speed_range(problem)]
    band = [
        float(orbit_speed_range(problem, g.s_d - g.delta_S)[0]),
        float(orbit_speed_range(problem, g.s_d + g.delta_S)[1]),
    ]
    per_unit = [float(v) for v in orbit_speed_range(problem, 1.0)]  # r_d / |f'| range
    sig = abs(geom.sigma)
    a = g.kappa1 / geom.delta_T**2
    w0 = g.s_d / sig
    c = abs(g.K) * problem.graph.lambda_max / sig**2
    # slowest decay of the linear system in (x, y, sigma phi) for l = lambda_max (the closed
    # form above is its first-order value; the eigenvalues also cover weak coupling)
    M = np.array([[-a, w0, c], [-w0, 0.0, 0.0], [a, 0.0, -c]])
    linear = bool(np.isfinite(M).all())  # gains outside GAIN_RANGE: nothing to linearise
    period = tau_speed = tau_barrier = phase_rate = tau_slow = math.nan
    if linear:
        rates = -np.linalg.eigvals(M).real
        rates = rates[rates > 1e-12 * max(a, w0, c)]
        slow = float(rates.min()) if rates.size else 0.0
        tau_slow = 1.0 / slow if slow > 0 else math.inf
        period, tau_barrier = orbit_period(geom.sigma, g.s_d), 2.0 / a
        # velocity_control_transformed_plane: nu = -(delta_S^2 - s~^2)(kappa1 B + kappa2 s~),
        # so d nu / d s~ = -kappa2 delta_S^2 at s~ = 0 (not -kappa2)
        tau_speed = 1.0 / (g.kappa2 * g.delta_S**2)
        phase_rate = c
    out = {
        "orbit_period_s": period,
        "speed_on_orbit_m_s": speed,
        "speed_band_m_s": band,
        "metres_per_unit_E": per_unit,
        "tau_speed_s": tau_speed,
        "tau_barrier_s": tau_barrier,
        "phase_rate_per_s": phase_rate,
        "tau_orbit_slow_s": tau_slow,
        "warnings": [],
    }
    if not linear:
        return out
    warn = out["warnings"]
    if tau_slow > problem.t_final:
        warn.append(
            f"control: in this geometry (sigma = {geom.sigma:.4g}, delta_T = "
            f"{geom.delta_T:.4g}) the gains leave a slow orbit-error mode with time constant "
            f"~{tau_slow:.4g} s (linearised, gains_scaling), longer than the horizon "
            f"t_final = {problem.t_final:g} s: the orbit error may not converge within the run "
            f"(phase coupling |K| lambda_max / sigma^2 = {c:.3g}/s against the barrier rate "
            f"kappa1/delta_T^2 = {a:.3g}/s and the turn rate s_d/sigma = {w0:.3g} rad/s; a "
            "smaller |K| or a larger kappa1 speeds it up)"
        )
    if v_max is not None and band[1] > v_max:
        warn.append(
            f"control.s_d: on the orbit the speed barrier allows up to {band[1]:.3g} m/s "
            f"(steady {speed[0]:.3g} .. {speed[1]:.3g} m/s) but the robot's limit is "
            f"{v_max:g} m/s"
        )
    return out


@dataclass
class FeasibilityReport:
    """Result of :func:`check_feasibility`.

    Attributes
    ----------
    ok : bool
        No violation.
    violations : list of str
        Every broken hypothesis, each naming the field or agent and the rule.
    warnings : list of str
        Conditions outside the theorems' guarantees that do not block a run.
    agents : list of dict
        Per agent (0-based): physical ``r0``, ``abs_r0``, ``v0``, ``theta0_deg``,
        ``phi0_deg``; transformed ``rho0``, ``abs_rho0``, ``s0``, ``gamma0_deg``,
        ``psi0_deg``; ``abs_E0``, ``abs_s_err0`` (Table II, transformed), ``abs_n0``,
        ``abs_h0`` (Table II, original-plane formulas), ``fence_clearance_m``, ``feasible``
        and ``reasons``.
    V0 : float or None
        Initial Lyapunov value (``V_s`` or ``V_b``), if finite.
    bounds : dict or None
        Post-design bounds (Theorems 5/6) from ``V0``.
    """

    ok: bool
    violations: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    agents: list[dict] = field(default_factory=list)
    V0: float | None = None
    bounds: dict | None = None


def gain_range_violations(problem: Problem) -> list[str]:
    """Gains outside :data:`GAIN_RANGE`, each naming its field ``control.<name>``."""
    lo, hi = GAIN_RANGE
    out = []
    for name in ("s_d", "delta_S", "kappa1", "kappa2", "K"):
        val = getattr(problem.gains, name)
        mag = abs(val)
        if name == "K" and mag == 0.0:
            continue  # the sign rule of Theorem 1 reports K = 0
        if not (lo <= mag <= hi):
            what = "|K|" if name == "K" else name
            out.append(
                f"control.{name}: {what} = {mag:.6g} is outside the supported range "
                f"[{lo:g}, {hi:g}] (double precision cannot carry the law's terms there)"
            )
    return out


def orbit_speed_range(problem: Problem, s: float | None = None) -> tuple[float, float]:
    """Physical speeds [m/s] on the orbit ``C`` for transformed speed ``s`` (default ``s_d``).

    ``v = r_d s / |f'(z)|`` with ``|f'(z)| = |alpha (1 - alpha^2)| / |1 + alpha z|^2``
    (``position_derivative_mobius_mapping``) and ``|1 + alpha z|`` in ``[1 - |alpha|,
    1 + |alpha|]`` for ``|z| = 1``; ``r_d s`` for the identity map.
    """
    geom = problem.geometry
    s = problem.gains.s_d if s is None else s
    if geom.concentric:
        v = geom.orbit_radius * s
        return v, v
    a = abs(geom.alpha)
    den = abs(geom.alpha * (1.0 - geom.alpha * geom.alpha))
    return (
        geom.orbit_radius * s * (1.0 - a) * (1.0 - a) / den,
        geom.orbit_radius * s * (1.0 + a) * (1.0 + a) / den,
    )


def implied_speed_violations(problem: Problem) -> list[str]:
    """Gains that imply an orbit angular rate above :data:`ORBIT_RATE_MAX` (``control.s_d``)."""
    geom = problem.geometry
    vmin, vmax = orbit_speed_range(problem)
    rate = vmax / geom.orbit_radius
    if rate <= ORBIT_RATE_MAX:
        return []
    why = ""
    if not geom.concentric and abs(geom.alpha) < 1e-2:
        offset = geom.lam * geom.orbit_radius
        why = (
            f"; the centres are only {offset:.3g} m apart (geometry.fence_center), so the "
            f"small root alpha = {geom.alpha:.3g} shrinks f(C) to |w| = {abs(geom.alpha):.3g} "
            f"and the transformed-plane gains mean 1/|alpha| = {1 / abs(geom.alpha):.3g} times "
            "faster motion than for concentric circles (the identity map, used for offsets up "
            "to geometry.CONCENTRIC_TOL r_d); put the centres together or scale s_d and "
            "delta_S by |alpha|"
        )
    return [
        f"control.s_d: s_d = {problem.gains.s_d:g} means physical speeds {vmin:.3g} .. "
        f"{vmax:.3g} m/s on the orbit, an angular rate of up to {rate:.3g} rad/s (orbit period "
        f"{2 * math.pi / rate:.3g} s), above the sane bound {ORBIT_RATE_MAX:g} rad/s{why}"
    ]


def start_domain_violations(problem: Problem) -> list[str]:
    """Whether the closed loop can start: its right-hand side at the initial state is finite.

    ``simulate``'s engines refuse a start where it is not ("initial state is outside the
    barrier's domain"); this names the gain(s) responsible, found by replacing one gain at
    a time by 1 and seeing the right-hand side become finite.  Call only when every agent is
    inside ``W_delta``.
    """
    import dataclasses

    from mobius_formation.model.control import ControlLaw
    from mobius_formation.model.dynamics import rhs_original, rhs_transformed

    r0, v0, th0 = problem.initial_normalised()
    if problem.plane == "transformed":
        rho0, s0, g0 = to_transformed(problem.geometry, r0, v0, th0)
        y0 = np.column_stack([rho0.real, rho0.imag, s0, g0]).ravel()
        rhs = rhs_transformed
    else:
        y0 = np.column_stack([r0.real, r0.imag, v0, th0]).ravel()
        rhs = rhs_original

    def finite(gains) -> bool:
        law = ControlLaw(problem.geometry, gains, problem.graph)
        with np.errstate(all="ignore"):
            return bool(np.all(np.isfinite(rhs(law, y0))))

    if finite(problem.gains):
        return []
    g = problem.gains
    culprits = [
        name
        for name in ("kappa1", "kappa2", "K", "s_d")
        if finite(dataclasses.replace(g, **{name: math.copysign(1.0, getattr(g, name))}))
    ]
    fields = ", ".join(f"control.{c} = {getattr(g, c):g}" for c in culprits) or "the gains"
    head = f"control.{culprits[0]}" if culprits else "control"
    return [
        f"{head}: the closed loop's right-hand side at the initial state is not finite with "
        f"{fields} (the start leaves the barrier's domain in double precision); reduce it"
    ]


def two_colouring(graph) -> np.ndarray | None:
    """A proper 2-colouring of a connected ``graph`` (0/1 per agent), or ``None`` when it is
    not bipartite (an odd cycle)."""
    from scipy.sparse.csgraph import breadth_first_order

    order, pred = breadth_first_order(graph.laplacian, 0, directed=False)
    colour = np.zeros(graph.n, dtype=np.int64)
    for k in order[1:]:
        colour[k] = 1 - colour[pred[k]]
    lap = graph.laplacian.tocoo()
    off = lap.row != lap.col
    if np.any(colour[lap.row[off]] == colour[lap.col[off]]):
        return None
    return colour


#: Largest number of agents for which ``check`` compares splay's twisted states (``O(N |E|)``).
SPLAY_TWIST_CHECK_MAX_AGENTS = 2000


def twisted_state_potentials(graph, M: int) -> np.ndarray:
    """``U^M`` at the twisted states ``gamma_k = 2 pi p k / N``, ``p = 0 .. N-1`` (shape
    ``(N,)``), on the graph's edges: ``sum_edges g(2 pi p (k - j) / N)`` with
    ``g(d) = sum_{m<=M} (1 - cos m d) / m^2``.

    On a circulant graph each is an equilibrium (its harmonics are Fourier vectors).  For
    ``gcd(p, N) = 1`` it is a splay state (evenly spaced, in the order ``p``); otherwise
    ``gcd(p, N)`` robots share each of ``N / gcd(p, N)`` points."""
    lap = graph.laplacian.tocoo()
    up = lap.row < lap.col
    diff = (lap.col[up] - lap.row[up]).astype(float)
    n = graph.n
    out = np.zeros(n)
    for p in range(n):
        d = 2.0 * np.pi * p * diff / n
        out[p] = sum(((1.0 - np.cos(m * d)) / (m * m)).sum() for m in range(1, M + 1))
    return out


def splay_graph_violations(graph) -> list[str]:
    """Why splay balancing cannot run on ``graph`` (empty: it can).

    * Not circulant: the evenly spaced state is not an equilibrium of the splay potential in
      general (it is where every harmonic of it is an eigenvector of ``L``: a circulant
      graph, agents labelled in the circulant order).
    * A twisted cluster state (``gamma_k = 2 pi p k / N`` with ``gcd(p, N) > 1``,
      :func:`twisted_state_potentials`) has a potential at least that of every splay
      ordering ``p`` coprime to ``N``: then the evenly spaced state is not ``V``'s minimum
      and clusters of coincident robots compete with it.  On a bipartite graph (even rings;
      every offset odd) the two clusters are the global maximum of the potential
      (docs/spaced-targets.md, by the Fejér-Jackson inequality).  Checked up to
      :data:`SPLAY_TWIST_CHECK_MAX_AGENTS` agents.

    Two agents or more are needed.
    """
    n = graph.n
    if n < 2:
        return [f"control.pattern: splay balancing needs at least 2 agents, got {n}"]
    if not graph.is_circulant():
        return [
            f"graph.kind: splay balancing needs a circulant graph (ring, complete, circulant), "
            f"got {graph.kind!r}: on it the evenly spaced phases are not an equilibrium of "
            "the splay potential (control.pattern = 'splay')"
        ]
    if n > SPLAY_TWIST_CHECK_MAX_AGENTS or graph.num_edges == n * (n - 1) // 2:
        return []  # the complete graph: the splay set is V's global minimum (proved)
    U = twisted_state_potentials(graph, max(1, n // 2))
    p = np.arange(n)
    coprime = np.gcd(p, n) == 1
    best_splay = U[coprime].max()
    cl = np.flatnonzero(~coprime & (p > 0))
    if cl.size:
        worst = int(cl[np.argmax(U[cl])])
        if U[worst] >= best_splay * (1.0 - 1e-12):
            g = math.gcd(worst, n)
            return [
                f"graph.kind: splay balancing on this {graph.kind} graph of {n} agents: the "
                f"cluster state gamma_k = 2 pi {worst} k / {n} ({g} robots at each of "
                f"{n // g} points) has the splay potential {U[worst]:.6g} >= {best_splay:.6g} "
                "of the best evenly spaced ordering, so clusters of coincident robots compete "
                "with the evenly spaced state (two clusters are the global maximum when the "
                "graph is bipartite); use the complete graph or an odd ring "
                "(control.pattern = 'splay')"
            ]
    return []


def ring_twist_warnings(problem: Problem) -> list[str]:
    """Synchronization (plain or with offsets) on a ring of ``N >= 5``: the twisted states
    ``gamma_k - phi_k = 2 pi m k / N`` with ``0 < |m| < N / 4`` are stable equilibria.

    On the ring the phase potential is ``sum_edges cos(psi_j - psi_k)`` up to sign and
    constants (``psi = gamma - phi``); at a twisted state every edge difference is ``2 pi m /
    N``, so the gradient vanishes and the Hessian is ``cos(2 pi m / N)`` times the ring's
    Laplacian: a minimum of the synchronising potential when ``cos(2 pi m / N) > 0``.  LaSalle
    (Theorem 1) then gives convergence to the equilibria, not to synchrony from every start.
    """
    g = problem.graph
    n = g.n
    if problem.pattern != "synchronization" or g.kind != "ring" or n < 5:
        return []
    m = (n - 1) // 4  # largest m with m < N / 4
    return [
        f"graph: on a ring of N = {n} the twisted states (phases gamma_k - phi_k "
        f"{360.0 / n:.4g} m k deg apart, 0 < |m| <= {m}) are stable equilibria of the phase "
        "potential (its Hessian there is cos(2 pi m / N) times the ring's Laplacian), so "
        "synchronization is reached only from the starts in its own basin; the complete "
        "graph has no such state (docs/spaced-targets.md)"
    ]


def orbit_fence_clearance(geom, samples: int = 4096) -> tuple[float, float]:
    """The desired orbit's closest approach to the boundary ``C'``: ``(clearance_m, angle)``.

    ``clearance_m`` [m] is the smallest signed distance to ``C'`` (positive on the permitted
    side, :meth:`~mobius_formation.model.geometry.Geometry.fence_clearance`) over ``samples``
    points ``c_d + r_d e^{i angle}`` of the orbit ``C``, ``angle`` [rad] the physical angle of
    that point about ``c_d``.  A robot centred on the orbit there clears the fence by
    ``clearance_m - radius``: the theorems place the centre, not the body.  Sampling error
    ``<= r_d (1 - cos(pi / samples))`` (4e-7 m for ``r_d = 1`` m at the default).
    """
    ang = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    clear = geom.fence_clearance(geom.orbit_center + geom.orbit_radius * np.exp(1j * ang))
    k = int(np.argmin(clear))
    return float(clear[k]), float(ang[k])


def orbit_body_messages(geom, robot: RobotProfile) -> tuple[list[str], list[str]]:
    """``(violations, warnings)`` for a robot body on the desired orbit (``check --robot``).

    Violation when the orbit passes closer to ``C'`` than the body radius (a robot on its
    target has its body over the line); warning when the body would clear ``C'`` by less than
    :data:`~mobius_formation.analysis.separation.SEPARATION_MARGIN_M` (an outward orbit error
    of that size there meets the fence, where the safety filter's body floor can hold the robot
    off its target: bench/RESULTS.md, "offset synchronization's failures looked at").
    """
    from mobius_formation.analysis.separation import SEPARATION_MARGIN_M

    gap, ang = orbit_fence_clearance(geom)
    body = gap - robot.radius_m
    where = (
        f"the desired orbit passes {gap:.4g} m from the boundary at its closest point "
        f"({np.degrees(ang):.0f} deg about the orbit centre)"
    )
    if not body > 0:
        return [
            f"geometry: {where}, less than the {robot.name} body radius {robot.radius_m:g} m: a "
            "robot on its target orbit has its body over the line"
        ], []
    if body < SEPARATION_MARGIN_M:
        return [], [
            f"geometry: {where}: a {robot.name} body (radius {robot.radius_m:g} m) on the orbit "
            f"clears it by only {body:.4g} m (< {SEPARATION_MARGIN_M:g} m); an outward orbit "
            "error of that size there meets the fence, where a safety filter's body floor can "
            "hold the robot off its target"
        ]
    return [], []


def check_feasibility(problem: Problem, robot: RobotProfile | None = None) -> FeasibilityReport:
    """Check every hypothesis of Theorems 1-6 on ``problem``; see the module docstring.

    Parameters
    ----------
    problem : Problem
    robot : mobius_formation.config.robots.RobotProfile or None
        If given, also warn where the robot cannot follow the design: the speeds the speed
        barrier allows on the orbit above its ``v_max`` (:func:`gains_scaling`), and an agent
        whose centre starts closer to the fence than the body radius ``radius_m`` (the
        theorems keep the *centre* inside; the body is then already over the line).
    """
    geom, g, graph = problem.geometry, problem.gains, problem.graph
    violations: list[str] = gain_range_violations(problem)
    gains_ok = not violations
    if gains_ok:
        violations += implied_speed_violations(problem)
    warnings: list[str] = []
    # Theorem 1 sign conditions
    if problem.pattern == "synchronization" and not g.K < 0:
        violations.append(f"control.K: synchronization needs K < 0 (Theorem 1(a)), got K = {g.K}")
    if problem.pattern == "balancing" and not g.K > 0:
        violations.append(f"control.K: balancing needs K > 0 (Theorem 1(b)), got K = {g.K}")
    if problem.pattern == "splay" and not g.K > 0:
        violations.append(
            f"control.K: splay balancing needs K > 0 (docs/spaced-targets.md), got K = {g.K}"
        )
    # Corollary 1
    if g.s_d < g.delta_S:
        violations.append(
            f"control.delta_S: Corollary 1 needs s_d >= delta_S for positive speeds, got "
            f"s_d = {g.s_d}, delta_S = {g.delta_S}"
        )
    # Graph
    if not graph.is_connected():
        comps = graph.components()
        violations.append(
            f"graph: not connected (components {comps}); Theorem 1 needs a "
            "connected undirected graph"
        )
    if problem.pattern == "splay":
        bad = splay_graph_violations(graph)
        violations += bad
        if not bad and graph.num_edges < graph.n * (graph.n - 1) // 2:
            warnings.append(
                f"graph: splay balancing on this {graph.kind} graph: the evenly spaced state is "
                "an equilibrium, locally stable when every circulant offset is coprime to N, "
                "but only the complete graph makes it V's global minimum; other stable states "
                "are not excluded (docs/spaced-targets.md)"
            )
    warnings += ring_twist_warnings(problem)
    if problem.pattern == "balancing" and not graph.is_circulant():
        msg = (
            "graph: balancing is guaranteed only on circulant graphs (Theorem 1(b)); on "
            f"this {graph.kind} graph the agents reach the orbit but q = 0 is not ensured "
            "(Remark after the simulations)"
        )
        if problem.allow_noncirculant_balancing:
            warnings.append(msg + "; allowed by control.allow_noncirculant_balancing")
        else:
            violations.append(
                msg + "; set control.allow_noncirculant_balancing = true to run anyway"
            )
    if geom.band_contains_infinity_image:
        warnings.append(
            "geometry: the barrier band |rho| in "
            f"({geom.rho_bounds()[0]:.4g}, {geom.rho_bounds()[1]:.4g}) contains f(infinity) = 1, "
            "so |E| < delta_T does not keep the physical trajectory bounded; use the other root"
        )
    # Agents
    with np.errstate(all="ignore"):  # extreme starts: overflow is reported per agent
        r, v, th = problem.initial_normalised()
        rho, s, gamma = to_transformed(geom, r, v, th)
        E = error_transformed_plane(rho, gamma, geom.sigma)
        s_err = s - g.s_d
        # Original-plane formulas of Table II: n_k (error_original_plane) with chi from the
        # appendix form, h_k (speed_error_original_plane).
        if geom.concentric:
            n_k = r + 1j * geom.sigma * np.exp(1j * th)
            h_k = v - g.s_d
        else:
            a = geom.alpha
            chi = chi_appendix_form(a, r)
            n_k = a * (r + a) / (1 + a * r) + 1j * geom.sigma * np.exp(1j * (th + chi))
            h_k = np.abs(a * (1 - a * a) / (1 + a * r) ** 2) * v - g.s_d
        p = problem.initial.x + 1j * problem.initial.y
        clearance = geom.fence_clearance(p)
    table = {
        "abs_r0": np.abs(r),
        "abs_rho0": np.abs(rho),
        "s0": s,
        "gamma0": gamma,
        "abs_E0": np.abs(E),
        "abs_s_err0": np.abs(s_err),
        "abs_n0": np.abs(n_k),
        "abs_h0": np.abs(h_k),
    }
    finite = np.logical_and.reduce([np.isfinite(col) for col in table.values()])
    ini = problem.initial
    absE, abs_serr = np.abs(E), np.abs(s_err)
    bad_agent = (
        ~finite | ~(clearance > 0) | ~(ini.v > 0) | ~(absE < geom.delta_T) | ~(abs_serr < g.delta_S)
    )
    with np.errstate(all="ignore"):
        cols = {  # whole columns at once; the loop below only builds the rows
            "x": ini.x,
            "y": ini.y,
            "abs_r0": np.abs(r),
            "v0": ini.v,
            "theta0_deg": np.degrees(ini.theta),
            "phi0_deg": np.degrees(np.angle(r)),
            "rho_x": rho.real,
            "rho_y": rho.imag,
            "abs_rho0": np.abs(rho),
            "s0": s,
            "gamma0_deg": np.degrees(gamma),
            "psi0_deg": np.degrees(np.angle(rho)),
            "abs_E0": absE,
            "abs_s_err0": abs_serr,
            "abs_n0": np.abs(n_k),
            "abs_h0": np.abs(h_k),
            "fence_clearance_m": clearance,
        }
    rows = zip(*(np.asarray(c, dtype=float).tolist() for c in cols.values()), strict=True)
    agents = []
    for k, vals in enumerate(rows):
        c = dict(zip(cols, vals, strict=True))
        reasons = []
        if bad_agent[k]:
            if not finite[k]:
                bad = [name for name, col in table.items() if not np.isfinite(col[k])]
                reasons.append(
                    f"the initial state is beyond double precision in the normalised or "
                    f"transformed frame ({', '.join(bad)} not finite); it is far outside the orbit"
                )
            if not c["fence_clearance_m"] > 0:
                reasons.append(
                    f"starts outside the permitted region (clearance "
                    f"{c['fence_clearance_m']:.4g} m to the boundary; must be "
                    f"{geom.permitted_side_physical} C')"
                )
            if not c["v0"] > 0:
                reasons.append(f"v0 = {c['v0']:g} m/s: the model needs v_k(0) > 0")
            if not c["abs_E0"] < geom.delta_T:
                reasons.append(
                    f"|E_k(0)| = {c['abs_E0']:.6g} >= delta_T = {geom.delta_T:.6g} "
                    "(outside W_delta)"
                )
            if not c["abs_s_err0"] < g.delta_S:
                reasons.append(
                    f"|s_k(0) - s_d| = {c['abs_s_err0']:.6g} >= delta_S = {g.delta_S:.6g} "
                    "(outside W_delta)"
                )
            violations.extend(f"agents[{k}]: {msg}" for msg in reasons)
        agents.append(
            {
                "agent": k,
                "r0": [c["x"], c["y"]],
                "abs_r0": c["abs_r0"],
                "v0": c["v0"],
                "theta0_deg": c["theta0_deg"],
                "phi0_deg": c["phi0_deg"],
                "rho0": [c["rho_x"], c["rho_y"]],
                "abs_rho0": c["abs_rho0"],
                "s0": c["s0"],
                "gamma0_deg": c["gamma0_deg"],
                "psi0_deg": c["psi0_deg"],
                "abs_E0": c["abs_E0"],
                "abs_s_err0": c["abs_s_err0"],
                "abs_n0": c["abs_n0"],
                "abs_h0": c["abs_h0"],
                "fence_clearance_m": c["fence_clearance_m"],
                "feasible": not reasons,
                "reasons": reasons,
            }
        )
    if gains_ok:  # outside GAIN_RANGE the linearisation overflows (its violation says so)
        v_max = None if robot is None else robot.v_max
        warnings += gains_scaling(problem, v_max=v_max)["warnings"]
    if robot is not None and robot.radius_m > 0:
        v_body, w_body = orbit_body_messages(geom, robot)
        violations += v_body
        warnings += w_body
        for a in agents:
            if a["fence_clearance_m"] < robot.radius_m:
                warnings.append(
                    f"agents[{a['agent']}]: its centre starts {a['fence_clearance_m']:.4g} m "
                    f"from the geofence, less than the {robot.name} body radius "
                    f"{robot.radius_m:g} m (the body starts over the line)"
                )
    if geom.concentric and geom.concentric_offset > 0.0:
        warnings.append(
            "geometry.concentric_tol: the centres are "
            f"{geom.concentric_offset * geom.orbit_radius:.3g} m apart "
            f"(<= {geom.concentric_tol:g} r_d), treated as concentric: the identity map "
            f"with the boundary radius {'shrunk' if geom.nesting == 'geofence' else 'grown'} by "
            "that offset, so the barrier still holds for the true boundary"
        )
    if problem.dynamic and gains_ok:
        violations += schedule_violations(problem)
    V0 = None
    bounds = None
    if gains_ok and all(a["feasible"] for a in agents):
        violations += start_domain_violations(problem)
        with np.errstate(all="ignore"):
            V0 = float(lyapunov_V(problem.law, rho, s, gamma))
        if math.isfinite(V0):
            bounds = post_design_bounds(problem.law, V0)
        else:
            violations.append(
                f"control: V(0) = {V0} is not finite at the initial state (gains or state at the "
                "limit of double precision)"
            )
            V0 = None
    return FeasibilityReport(not violations, violations, warnings, agents, V0, bounds)


def schedule_violations(problem: Problem) -> list[str]:
    """Start states of robots joining by an ``add_agents`` event that are outside the
    feasible set ``W_delta`` (or the permitted region, or with ``v <= 0``), each named
    ``events[i].add_agents[k]``: the same per-agent rules as the initial state.

    A joining robot starts a new segment; Theorem 1 covers that segment only if every robot,
    the newcomers included, starts it inside ``W_delta``.
    """
    from mobius_formation.model.graphs import from_edges
    from mobius_formation.model.problem import InitialState, segment_gains

    out: list[str] = []
    if problem.schedule is None:
        return out
    for i, ev in enumerate(problem.schedule.events):
        if ev.kind != "add_agents":
            continue
        init = InitialState(ev.x, ev.y, ev.v, ev.theta)
        sub = problem.replace(
            graph=from_edges(init.n, []),
            gains=segment_gains(problem.gains, problem.pattern, init.n),
            initial=init,
            schedule=None,
            allow_noncirculant_balancing=True,
            phase_offsets=None,
        )
        rep = check_feasibility(sub)
        for a in rep.agents:
            out += [f"events[{i}].add_agents[{a['agent']}]: {r}" for r in a["reasons"]]
    return out

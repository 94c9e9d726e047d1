"""An independent, deliberately literal implementation of the paper's printed equations.

Per agent, scalar Python and ``math``/``cmath`` only, in the normalised frame, written from
the paper text (not from the package): ``speed_error_original_plane`` (h_k), m_k,
``error_original_plane`` (n_k), tau_k, ``nu_original_plane``, ``Omega_original_plane``,
``u_k_original_plane``, ``omega_k_original_plane``; chi from the appendix's closed form
(eq. ``chi``) evaluated with atan2 and the constant phase arg(alpha(1-alpha^2)).
Used as an oracle in the tests.
"""

from __future__ import annotations

import cmath
import math


def chi_closed_form(alpha, r):
    m, ph = abs(r), cmath.phase(r)
    num = 2 * alpha * m * math.sin(ph) + alpha**2 * m**2 * math.sin(2 * ph)
    den = 1 + 2 * alpha * m * math.cos(ph) + alpha**2 * m**2 * math.cos(2 * ph)
    const = 0.0 if alpha * (1 - alpha**2) > 0 else math.pi
    return const - math.atan2(num, den)


def paper_controls(alpha, sigma, delta_T, s_d, delta_S, kappa1, kappa2, K, edges, r, v, theta):
    """Return lists (u, omega, nu, Omega) for agents with positions r (complex), speeds v,
    headings theta; ``edges`` undirected pairs (0-based)."""
    n = len(r)
    nbrs = [[] for _ in range(n)]
    for j, k in edges:
        nbrs[j].append(k)
        nbrs[k].append(j)
    chi = [chi_closed_form(alpha, r[k]) for k in range(n)]
    out_u, out_w, out_nu, out_Om = [], [], [], []
    for k in range(n):
        rk, vk, thk = r[k], v[k], theta[k]
        h = abs(alpha * (1 - alpha**2) / (1 + alpha * rk) ** 2) * vk - s_d
        rho = alpha * (rk + alpha) / (1 + alpha * rk)
        ph = cmath.exp(1j * (thk + chi[k]))
        m = (rho.conjugate() * ph).real
        nk = rho + 1j * sigma * ph
        tau = -sum(math.sin((theta[j] - thk) + (chi[j] - chi[k])) for j in nbrs[k])
        D = delta_T**2 - abs(nk) ** 2
        nu = -(delta_S**2 - h**2) * (kappa1 * m / D + kappa2 * h)
        Om = (1 / sigma) * (s_d + kappa1 * m / D + (K / sigma) * tau)
        rdot = vk * cmath.exp(1j * thk)
        w1 = 1 + alpha * rk
        u = (
            abs(w1**2 / (alpha * (1 - alpha**2))) * nu
            + 2 * alpha * vk * (w1.conjugate() * rdot).real / abs(w1) ** 2
        )
        phik = cmath.phase(rk)
        om = Om + 2 * alpha * vk * (
            (math.sin(thk) + alpha * abs(rk) * math.sin(thk - phik)) / abs(w1) ** 2
        )
        out_u.append(u)
        out_w.append(om)
        out_nu.append(nu)
        out_Om.append(Om)
    return out_u, out_w, out_nu, out_Om


def paper_rhs(params, y):
    """Original-plane closed loop, state [x, y, v, theta] per agent (list of floats)."""
    n = len(y) // 4
    r = [complex(y[4 * k], y[4 * k + 1]) for k in range(n)]
    v = [y[4 * k + 2] for k in range(n)]
    th = [y[4 * k + 3] for k in range(n)]
    u, w, _, _ = paper_controls(*params, r, v, th)
    out = []
    for k in range(n):
        out += [v[k] * math.cos(th[k]), v[k] * math.sin(th[k]), u[k], w[k]]
    return out

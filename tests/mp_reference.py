"""Extended-precision reference: the transformed-plane closed loop (Theorem 1 and
``model_transformed_plane``) in mpmath, integrated by a 3-stage Radau IIA method (order 5,
L-stable) with simplified Newton iterations.  Independent of the package's numerics; slow,
for short windows only."""

from __future__ import annotations

import mpmath as mp

DEBUG = False
MAXIT = 25


def rhs(par, y):
    """y: list of mpf, [Re rho, Im rho, s, gamma] per agent."""
    sig, dT, s_d, dS, k1, k2, K, nbrs = par
    n = len(y) // 4
    c = [mp.expj(y[4 * k + 3]) for k in range(n)]
    out = []
    for k in range(n):
        rho = mp.mpc(y[4 * k], y[4 * k + 1])
        s, gam = y[4 * k + 2], y[4 * k + 3]
        E = rho + 1j * sig * c[k]
        D = dT**2 - abs(E) ** 2
        m = mp.re(mp.conj(rho) * c[k])
        tau = -mp.fsum(mp.sin(y[4 * j + 3] - gam) for j in nbrs[k])
        se = s - s_d
        nu = -(dS**2 - se**2) * (k1 * m / D + k2 * se)
        Om = (s_d + k1 * m / D + (K / sig) * tau) / sig
        out += [s * mp.cos(gam), s * mp.sin(gam), nu, Om]
    return out


def _jac(par, y, h):
    f0 = None
    n = len(y)
    J = mp.matrix(n, n)
    for i in range(n):
        yp = list(y)
        ym = list(y)
        yp[i] += h
        ym[i] -= h
        fp, fm = rhs(par, yp), rhs(par, ym)
        for r in range(n):
            J[r, i] = (fp[r] - fm[r]) / (2 * h)
    return J, f0


C_NODES = (0.4 - 0.1 * 6**0.5, 0.4 + 0.1 * 6**0.5, 1.0)


def radau5(par, y0, t0, t1, steps, dps=50, guess=None):
    """Integrate from t0 to t1 with ``steps`` equal steps at ``dps`` digits (full Newton:
    the Jacobian is re-evaluated at the stage values every iteration).

    ``guess(t)`` (list of mpf) may supply Newton's starting stage values; the converged
    collocation solution does not depend on it, but near a barrier Newton converges only
    from close enough (the barrier term varies on the scale of the margin)."""
    with mp.workdps(dps):
        s6 = mp.sqrt(6)
        A = [
            [(88 - 7 * s6) / 360, (296 - 169 * s6) / 1800, (-2 + 3 * s6) / 225],
            [(296 + 169 * s6) / 1800, (88 + 7 * s6) / 360, (-2 - 3 * s6) / 225],
            [(16 - s6) / 36, (16 + s6) / 36, mp.mpf(1) / 9],
        ]
        y = [mp.mpf(v) for v in y0]
        n = len(y)
        h = (mp.mpf(t1) - t0) / steps
        fd = mp.mpf(10) ** (-dps // 2)
        for st in range(steps):
            tc = mp.mpf(t0) + st * h
            if guess is None:
                Z = [[mp.mpf(0)] * n for _ in range(3)]
            else:
                Z = [
                    [gv - yv for gv, yv in zip(guess(tc + C_NODES[a] * h), y, strict=True)]
                    for a in range(3)
                ]
            for _it in range(MAXIT):
                Ys = [[y[i] + Z[a][i] for i in range(n)] for a in range(3)]
                F = [rhs(par, Ys[a]) for a in range(3)]
                Js = [_jac(par, Ys[b], fd)[0] for b in range(3)]
                M = mp.matrix(3 * n, 3 * n)
                for a in range(3):
                    for b in range(3):
                        for i in range(n):
                            if a == b:
                                M[a * n + i, b * n + i] += 1
                            for j in range(n):
                                M[a * n + i, b * n + j] -= h * A[a][b] * Js[b][i, j]
                res = mp.matrix(3 * n, 1)
                for a in range(3):
                    for i in range(n):
                        res[a * n + i] = -(
                            Z[a][i] - h * mp.fsum(A[a][b] * F[b][i] for b in range(3))
                        )
                dz = mp.lu_solve(M, res)
                for a in range(3):
                    for i in range(n):
                        Z[a][i] += dz[a * n + i]
                if DEBUG:
                    print(_it, mp.nstr(mp.norm(dz), 5))
                if mp.norm(dz) < mp.mpf(10) ** (-(dps - 10)):
                    break
            else:
                raise RuntimeError("Newton did not converge")
            y = [y[i] + Z[2][i] for i in range(n)]
        return y

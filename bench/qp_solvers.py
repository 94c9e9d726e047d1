"""``python -m bench qp-solvers [--quick] [--eps E] [--clarabel-tol T] [--osqp-max-iter K]``:
the safety filter's own QPs solved by DAQP, OSQP and Clarabel (issue 23: "the constraints above
solved as one QP with an existing solver ... measure").

1. Record.  The sampled loop runs as in :func:`bench.filter.timing` (its 'spaced' starts,
   :func:`bench.filter.spaced_start`, a ring of ``N`` = 4, 10, 50 Kheperas, paper-experiment
   geometry and gains, 50 Hz, the default
   :class:`~mobius_formation.sim.safety_filter.SafetyFilter`), with ``safety_filter._daqp``
   replaced, for that run only, by a recorder that keeps every call's arguments, DAQP's answer
   and the tick it belongs to.  Each tick's filter time (``thread_time`` of
   ``filter_commands``, the recorder's copying excluded) and the part of it spent in DAQP are
   kept too: the QPs' share of a tick.
2. Replay.  Every recorded QP, in the recorded order, is solved by each of

   - ``daqp``: the filter's own call (``safety_filter._daqp``: soft rows by DAQP's ``sense``
     and ``rho_soft``); ``daqp-tight``: the same with ``primal_tol = DAQP_TIGHT``;
   - ``qps-daqp``, ``qps-osqp``, ``qps-osqp-warm``, ``qps-clarabel``: ``qpsolvers.solve_qp``
     with that solver on :func:`slack_qp`'s problem (``-warm``: ``initvals`` = this solver's
     answer to the previous recorded QP when it has as many variables);
   - ``osqp``, ``osqp-warm``, ``clarabel``: the same problem through OSQP's and Clarabel's own
     Python interfaces (``osqp-warm``: the previous QP's solver object updated in place when
     the matrices have the same sparsity pattern, else a new one warm-started with the previous
     primal and dual answer when the sizes match).

   Thread CPU time (``time.thread_time``) of each solve, the minimum of ``REPEATS``, the
   formulation and the sparse matrices built inside the timed call (the direct DAQP calls need
   none); per tick, the sum over the tick's QPs.
3. Print, per ``N`` and solver: median and p99 per QP and per QP tick, their ratios to ``daqp``
   in the same run, the largest ``|z - z_daqp|`` (and against ``daqp-tight``), failures (no
   answer where DAQP found one; an answer where DAQP found none), and the recording run's
   filter time per tick with its DAQP time replaced by the solver's.

Soft rows.  DAQP's soft row ``a_k' z <= b_k`` (``sense`` 8) is the problem
``min 0.5 z' H z + f' z + sum_k s_k^2 / (2 rho_soft w_k)`` over ``a_k' z <= b_k + s_k`` with
``w_k = a_k' H^-1 a_k`` (DAQP normalises its rows in the metric ``H^-1``): :func:`slack_qp`,
checked against a hand derivation in ``tests/test_bench_qp_solvers.py``.  The other solvers get
it with one free slack variable per soft row (``s_k >= 0`` holds at the optimum by itself: a
negative slack only tightens the row and costs ``s_k^2``).

The section is written into bench/RESULTS.md (numbers live there only), not with ``--quick``.
"""

from __future__ import annotations

import sys
import time
import warnings

import numpy as np

from bench._common import Report, header, machine
from bench._common import load_average as _load

SECTION = (
    "## QP solvers on the filter's own QPs: DAQP vs OSQP vs Clarabel "
    "(`python -m bench qp-solvers`, session 13)"
)

#: DAQP's infinite bound (``safety_filter._INF``): a bound at or beyond it is absent.
INF = 1e30

#: Repeats per QP and solver (the minimum is kept).
REPEATS = 3

#: OSQP's ``eps_abs`` = ``eps_rel`` (``--eps``), with polishing on: chosen as the loosest power
#: of ten whose solved answers met ``AGREE`` on trial replays (see bench/RESULTS.md).
OSQP_EPS = 1e-7

#: OSQP's ``max_iter`` (``--osqp-max-iter``; OSQP's default).
OSQP_MAX_ITER = 4000

#: Clarabel's ``tol_gap_abs`` = ``tol_gap_rel`` = ``tol_feas`` (``--clarabel-tol``): tighter than
#: its default, which did not meet ``AGREE`` on trial replays (the cost is flat in omega).
CLARABEL_TOL = 1e-10

#: DAQP's ``primal_tol`` for the second reference ``daqp-tight`` (its default is looser: the
#: filter's answers may violate a hard row by up to that default).
DAQP_TIGHT = 1e-9

#: The agreement asked of the other solvers: ``max |z - z_daqp| <= AGREE``.
AGREE = 1e-4

SIZES = (4, 10, 50)


def slack_qp(H_diag, f, A, bupper, blower, sense, rho_soft, daqp_scaled=True):
    """DAQP's problem of ``safety_filter._daqp`` with its soft rows as slack variables.

    ``min 0.5 z' diag(H_diag) z + f' z + sum_k s_k^2 / (2 rho_soft w_k)`` over ``x = [z; s]``
    subject to ``blower[:n] <= z <= bupper[:n]`` (``n = z.size``: DAQP's simple bounds), the
    hard rows ``A_h z <= bupper_h`` and the soft rows ``a_k' z - s_k <= bupper_k``.

    DAQP measures the slack of a soft row in units of the row's norm in the metric ``H^-1``
    (its dual Hessian ``A H^-1 A'`` has unit diagonal, and ``rho_soft`` is added to it):
    ``w_k = a_k' H^-1 a_k`` (``daqp_scaled``).  ``daqp_scaled=False``: ``w_k = 1``, the penalty
    ``s_k^2 / (2 rho_soft)`` that ``_daqp``'s docstring suggests; it is not DAQP's problem.

    Only one-sided rows (``blower`` at ``-INF`` beyond the simple bounds) are supported, as the
    filter builds them; a row without either bound is dropped.

    Returns
    -------
    P_diag : ndarray, shape (n + S,)
    q : ndarray, shape (n + S,)
    G : ndarray, shape (R, n + S)
    h : ndarray, shape (R,)
    lb, ub : ndarray, shape (n + S,)
        Bounds (``-inf`` / ``inf`` for the slacks and absent bounds).
    """
    H_diag, f = np.asarray(H_diag, float), np.asarray(f, float)
    A, bu, bl = np.asarray(A, float), np.asarray(bupper, float), np.asarray(blower, float)
    sense = np.asarray(sense)
    n = H_diag.size
    if sense[:n].any():
        raise ValueError("slack_qp: sense of the simple bounds must be 0 (soft bounds unsupported)")
    bur, blr, sr = bu[n:], bl[n:], sense[n:]
    if (blr > -INF).any():
        raise ValueError("slack_qp: blower of the rows must be <= -1e30 (one-sided rows only)")
    keep = bur < INF
    A, bur, soft = A[keep], bur[keep], (sr[keep] & 8) != 0
    S = int(soft.sum())
    R = A.shape[0]
    G = np.zeros((R, n + S))
    G[:, :n] = A
    G[np.flatnonzero(soft), n + np.arange(S)] = -1.0
    if daqp_scaled:  # DAQP's slack is in units of the row's norm in the metric H^-1
        nrm2 = (A[soft] ** 2 / H_diag).sum(axis=1)
    else:
        nrm2 = np.ones(S)
    P = np.concatenate([H_diag, 1.0 / (rho_soft * nrm2)])
    q = np.concatenate([f, np.zeros(S)])
    lb = np.concatenate([np.where(bl[:n] <= -INF, -np.inf, bl[:n]), np.full(S, -np.inf)])
    ub = np.concatenate([np.where(bu[:n] >= INF, np.inf, bu[:n]), np.full(S, np.inf)])
    return P, q, G, bur.copy(), lb, ub


def violation(qp: dict, z) -> float:
    """The largest violation of ``qp``'s hard rows and simple bounds at ``z`` (0 if none)."""
    n = qp["H"].size
    hard = (qp["sense"][n:] & 8) == 0
    r = qp["A"][hard] @ z - qp["bu"][n:][hard]
    return float(max(0.0, r.max(initial=0.0), (z - qp["bu"][:n]).max(), (qp["bl"][:n] - z).max()))


# ---------------------------------------------------------------------------------------------
# recording


def _warm_up():
    """Load the compiled tick's kernels and daqp outside the recording (as bench.filter)."""
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.model.control import Controller
    from mobius_formation.sim.safety_filter import SafetyFilter, filter_commands

    base = load_scenario("paper-experiment")
    ctrl0 = Controller(base.geometry, base.gains, base.graph)
    for _ in range(3):
        filter_commands(SafetyFilter(), ctrl0, KHEPERA4, [-0.1, 0.1], [-1.0, -1.0],
                        [0.0, np.pi], [0.5, 0.5], [0.0, 0.0], 0.02)  # fmt: skip


def record(n: int, ticks: int) -> dict:
    """Run :func:`bench.filter.timing`'s 'spaced' pre-flight for ``N = n`` over ``ticks`` ticks
    and record every QP the filter hands to DAQP.

    Returns ``{"qps": [dict(tick, H, f, A, bu, bl, sense, rho, z)], "tick_cpu": (T,),
    "tick_qp_cpu": (T,), "ticks": T}``: the filter's thread CPU time per tick (the recorder's
    copying excluded) and the part of it spent in DAQP."""
    import mobius_formation.robot.loop as loop_mod
    import mobius_formation.sim.safety_filter as sf
    from bench.filter import spaced_start
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.model.graphs import ring
    from mobius_formation.robot.preflight import preflight

    base = load_scenario("paper-experiment")
    sep = sf.SafetyFilter().separation(KHEPERA4)
    init = spaced_start(base.geometry, base.gains, n, n, sep, KHEPERA4)
    prob = base.replace(graph=ring(n), initial=init, name=f"ring-{n}")
    qps: list[dict] = []
    tick_cpu: list[float] = []
    tick_qp: list[float] = []
    state = {"tick": -1, "copy": 0.0, "qp": 0.0}
    orig_daqp, orig_fc = sf._daqp, loop_mod.filter_commands

    def recorder(H_diag, f, A, bupper, blower, sense, rho_soft):
        c0 = time.thread_time()
        z = orig_daqp(H_diag, f, A, bupper, blower, sense, rho_soft)
        c1 = time.thread_time()
        qps.append({
            "tick": state["tick"], "H": np.array(H_diag, float), "f": np.array(f, float),
            "A": np.array(A, float), "bu": np.array(bupper, float),
            "bl": np.array(blower, float), "sense": np.array(sense, np.intc),
            "rho": float(rho_soft), "z": None if z is None else np.array(z, float),
        })  # fmt: skip
        state["qp"] += c1 - c0
        state["copy"] += time.thread_time() - c1
        return z

    def counted(*args, **kw):
        state["tick"] += 1
        state["copy"] = state["qp"] = 0.0
        c0 = time.thread_time()
        r = orig_fc(*args, **kw)
        tick_cpu.append(time.thread_time() - c0 - state["copy"])
        tick_qp.append(state["qp"])
        return r

    sf._daqp, loop_mod.filter_commands = recorder, counted
    try:
        preflight(prob, KHEPERA4, 50.0, duration=ticks / 50.0, safety_filter=sf.SafetyFilter())
    finally:
        sf._daqp, loop_mod.filter_commands = orig_daqp, orig_fc
    return {"qps": qps, "tick_cpu": np.array(tick_cpu), "tick_qp_cpu": np.array(tick_qp),
            "ticks": len(tick_cpu)}  # fmt: skip


# ---------------------------------------------------------------------------------------------
# solvers: each ``solve(qp, prev) -> (z or None, state)``; ``prev``: this solver's state after
# the previous recorded QP (for warm starts)


def _daqp_direct(qp, prev):
    import mobius_formation.sim.safety_filter as sf

    return sf._daqp(qp["H"], qp["f"], qp["A"], qp["bu"], qp["bl"], qp["sense"], qp["rho"]), None


def _daqp_tight(qp, prev=None):
    """The filter's DAQP call with ``primal_tol = DAQP_TIGHT``."""
    import daqp

    z, _, flag, _ = daqp.solve(np.diag(qp["H"]), qp["f"], qp["A"], qp["bu"], qp["bl"],
                               qp["sense"], rho_soft=qp["rho"], primal_tol=DAQP_TIGHT)  # fmt: skip
    return (np.asarray(z) if flag > 0 else None), None


def _qpsolvers(name, warm=False, **kw):
    """``qpsolvers.solve_qp(..., solver=name)`` on :func:`slack_qp`'s problem (sparse matrices
    for the sparse solvers, dense for DAQP)."""

    def solve(qp, prev):
        import scipy.sparse as spa
        from qpsolvers import solve_qp

        P, q, G, h, lb, ub = slack_qp(qp["H"], qp["f"], qp["A"], qp["bu"], qp["bl"],
                                      qp["sense"], qp["rho"])  # fmt: skip
        if name == "daqp":
            Pm, Gm = np.diag(P), G
        else:
            Pm, Gm = spa.diags(P, format="csc"), spa.csc_matrix(G)
        init = prev if warm and prev is not None and prev.size == q.size else None
        x = solve_qp(Pm, q, Gm, h, lb=lb, ub=ub, solver=name, initvals=init, **kw)
        n = qp["H"].size
        return (None, None) if x is None else (x[:n], x)

    return solve


def _osqp_data(qp):
    """The slack formulation in OSQP's form: ``P`` (upper triangle, csc), ``q``, ``A`` = rows
    then the bounds' identity (csc), ``l``, ``u``."""
    import scipy.sparse as spa

    P, q, G, h, lb, ub = slack_qp(qp["H"], qp["f"], qp["A"], qp["bu"], qp["bl"], qp["sense"],
                                  qp["rho"])  # fmt: skip
    nx = q.size
    Am = spa.csc_matrix(np.vstack([G, np.eye(nx)]))
    lo = np.concatenate([np.full(h.size, -np.inf), lb])
    up = np.concatenate([h, ub])
    return spa.diags(P, format="csc"), q, Am, lo, up


def _osqp(warm: bool, eps: float, max_iter: int = OSQP_MAX_ITER):
    def solve(qp, prev):
        import osqp

        P, q, A, lo, up = _osqp_data(qp)
        n = qp["H"].size
        solver = None
        if warm and prev is not None:
            s0, x0, y0, pat = prev
            if (
                x0.size == q.size
                and y0.size == lo.size
                and pat[0].size == A.indptr.size
                and np.array_equal(pat[0], A.indptr)
                and np.array_equal(pat[1], A.indices)
            ):
                solver = s0  # same sparsity: update in place
                solver.update(q=q, l=lo, u=up, Px=P.data, Ax=A.data)
                solver.warm_start(x=x0, y=y0)
        if solver is None:
            solver = osqp.OSQP()
            solver.setup(P, q, A, lo, up, verbose=False, eps_abs=eps, eps_rel=eps,
                         polishing=True, warm_starting=warm, max_iter=max_iter)  # fmt: skip
            if warm and prev is not None and prev[1].size == q.size and prev[2].size == lo.size:
                solver.warm_start(x=prev[1], y=prev[2])
        res = solver.solve(raise_error=False)
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            return None, None
        st = (solver, res.x.copy(), res.y.copy(), (A.indptr.copy(), A.indices.copy()))
        return res.x[:n].copy(), st

    return solve


def _clarabel_direct(tol: float):
    def solve(qp, prev):
        return _clarabel(qp, tol), None

    return solve


def _clarabel(qp, tol):
    """Clarabel's own interface on :func:`slack_qp`'s problem (the finite bounds as rows of one
    nonnegative cone)."""
    import clarabel
    import scipy.sparse as spa

    P, q, G, h, lb, ub = slack_qp(qp["H"], qp["f"], qp["A"], qp["bu"], qp["bl"], qp["sense"],
                                  qp["rho"])  # fmt: skip
    nx = q.size
    eye = np.eye(nx)
    fl, fu = np.isfinite(lb), np.isfinite(ub)
    Am = spa.csc_matrix(np.vstack([G, eye[fu], -eye[fl]]))
    b = np.concatenate([h, ub[fu], -lb[fl]])
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
    s = clarabel.DefaultSolver(spa.diags(P, format="csc"), q, Am, b,
                               [clarabel.NonnegativeConeT(b.size)], settings)  # fmt: skip
    r = s.solve()
    if r.status != clarabel.SolverStatus.Solved:
        return None
    return np.array(r.x)[: qp["H"].size]


def solvers(
    eps: float = OSQP_EPS, ctol: float = CLARABEL_TOL, max_iter: int = OSQP_MAX_ITER
) -> dict:
    """The solvers replayed, by name (``daqp`` first: the reference)."""
    ckw = {"tol_gap_abs": ctol, "tol_gap_rel": ctol, "tol_feas": ctol}
    okw = {"eps_abs": eps, "eps_rel": eps, "polishing": True, "max_iter": max_iter}
    return {
        "daqp": _daqp_direct,
        "daqp-tight": _daqp_tight,
        "qps-daqp": _qpsolvers("daqp"),
        "qps-osqp": _qpsolvers("osqp", **okw),
        "qps-osqp-warm": _qpsolvers("osqp", warm=True, **okw),
        "qps-clarabel": _qpsolvers("clarabel", **ckw),
        "osqp": _osqp(False, eps, max_iter),
        "osqp-warm": _osqp(True, eps, max_iter),
        "clarabel": _clarabel_direct(ctol),
    }


def replay(rec: dict, table: dict, repeats: int = REPEATS, cap_s: float = np.inf) -> dict:
    """Solve every recorded QP by every solver of ``table``, the QPs in their recorded order
    (each QP by every solver in turn): per solver, ``cpu`` (Q,) (the minimum of ``repeats``
    thread CPU times), ``dev`` (Q,) (``max |z - z_daqp|``, NaN where either has no solution),
    ``dev_t`` (Q,) (the same against ``daqp-tight``'s answer, computed outside the timing),
    ``fail`` (no solution where DAQP found one), ``extra`` (a solution where DAQP found none).
    Stops after ``cap_s`` seconds of wall time: ``"done"`` is the number of QPs replayed."""
    qps = rec["qps"]
    out = {k: {"cpu": np.full(len(qps), np.nan), "dev": np.full(len(qps), np.nan),
               "dev_t": np.full(len(qps), np.nan), "fail": 0, "extra": 0}
           for k in table}  # fmt: skip
    prev = dict.fromkeys(table)
    t0 = time.perf_counter()
    done = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i, qp in enumerate(qps):
            if time.perf_counter() - t0 > cap_s:
                break
            zt = _daqp_tight(qp)[0]
            for name, solve in table.items():
                best = np.inf
                for _ in range(repeats):
                    c0 = time.thread_time()
                    try:
                        z, st = solve(qp, prev[name])
                    except Exception:  # a solver that raises has failed this QP
                        z, st = None, None
                    best = min(best, time.thread_time() - c0)
                prev[name] = st
                o = out[name]
                o["cpu"][i] = best
                if qp["z"] is None:
                    o["extra"] += z is not None
                elif z is None:
                    o["fail"] += 1
                else:
                    o["dev"][i] = float(np.abs(z - qp["z"]).max())
                    if zt is not None:
                        o["dev_t"][i] = float(np.abs(z - zt).max())
            done = i + 1
    out["done"] = done
    return out


def naive_deviation(qps) -> float:
    """``max |z - z_daqp|`` of :func:`slack_qp` with ``daqp_scaled=False`` (the penalty
    ``s^2 / (2 rho_soft)``), solved by DAQP through qpsolvers: how far that formulation is."""
    from qpsolvers import solve_qp

    worst = 0.0
    for qp in qps:
        if qp["z"] is None:
            continue
        P, q, G, h, lb, ub = slack_qp(qp["H"], qp["f"], qp["A"], qp["bu"], qp["bl"],
                                      qp["sense"], qp["rho"], daqp_scaled=False)  # fmt: skip
        x = solve_qp(np.diag(P), q, G, h, lb=lb, ub=ub, solver="daqp")
        if x is not None:
            worst = max(worst, float(np.abs(x[: qp["H"].size] - qp["z"]).max()))
    return worst


# ---------------------------------------------------------------------------------------------
# report


def _q(a, p):
    a = np.asarray(a)
    a = a[np.isfinite(a)]
    return float(np.percentile(a, p)) * 1e3 if a.size else float("nan")


def _pattern(qp):
    n = qp["H"].size
    return (qp["A"].shape, (qp["A"] != 0).tobytes(), (qp["sense"][n:] & 8).tobytes(),
            (qp["bu"][n:] >= INF).tobytes())  # fmt: skip


def report(n: int, rec: dict, res: dict, out) -> dict:
    """Print the table of ``N = n``; returns ``{solver: (tick p99 ratio, est. tick p99 ms)}``."""
    qps = rec["qps"][: res["done"]]
    tc, tq = rec["tick_cpu"], rec["tick_qp_cpu"]
    T = rec["ticks"]
    if not qps:
        out(
            f"\nN = {n}: {T} ticks, no QP (every tick's nominal command met its rows, or every "
            f"group's did); filter CPU per tick median {_q(tc, 50):.3f} ms, p99 "
            f"{_q(tc, 99):.3f} ms"
        )
        return {}
    Q = len(qps)
    ticks = np.array([qp["tick"] for qp in qps], int)
    qp_ticks = np.unique(ticks)
    last = ticks.max() + 1 if res["done"] < len(rec["qps"]) else T
    sizes = np.array([qp["H"].size for qp in qps])
    rows = np.array([qp["A"].shape[0] for qp in qps])
    nsoft = np.array([int(((qp["sense"][qp["H"].size :] & 8) != 0).sum()) for qp in qps])
    infeas = sum(qp["z"] is None for qp in qps)
    same = np.array([sizes[k] == sizes[k - 1] for k in range(1, Q)])
    pats = [_pattern(qp) for qp in qps]
    same_pat = np.array([pats[k] == pats[k - 1] for k in range(1, Q)])
    dviol = np.array([violation(qp, qp["z"]) if qp["z"] is not None else 0.0 for qp in qps])
    f_same = same.mean() if Q > 1 else 0.0
    f_pat = same_pat.mean() if Q > 1 else 0.0
    all_ticks = np.unique([q["tick"] for q in rec["qps"]]).size
    top = tc >= np.percentile(tc, 99)
    partial = (
        f" (replay capped: the first {Q} of {len(rec['qps'])} QPs, ticks < {last})"
        if res["done"] < len(rec["qps"])
        else ""
    )
    out(
        f"\nN = {n}: {T} ticks, {len(rec['qps'])} QPs in {all_ticks} ticks{partial}; "
        f"{infeas} infeasible for DAQP (then solved again with soft exact rows); "
        f"variables median {np.median(sizes):.0f} (max {sizes.max()}), rows median "
        f"{np.median(rows):.0f} (max {rows.max()}), soft rows median {np.median(nsoft):.0f} "
        f"(max {nsoft.max()}); as many variables as the previous QP: {f_same:.0%}, same "
        f"sparsity: {f_pat:.0%}; DAQP's answer violates a hard row or bound by > 1e-9 in "
        f"{int((dviol > 1e-9).sum())} QPs (max {dviol.max():.1e})"
    )
    out(
        f"  recording run: filter CPU per tick median {_q(tc, 50):.3f} ms, p99 {_q(tc, 99):.3f} "
        f"ms; DAQP's share of all filter CPU {tq.sum() / tc.sum():.0%}, in the ticks at or above "
        f"the p99 {tq[top].sum() / tc[top].sum():.0%}"
    )
    out(
        f"  {'solver':<14} {'QP med':>8} {'QP p99':>8} {'x med':>7} {'x p99':>7} "
        f"{'tick med':>8} {'tick p99':>8} {'x med':>7} {'x p99':>7} "
        f"{'max|dz|':>8} {'>1e-4':>5} {'max|dz_t|':>9} {'>1e-4':>5} {'fail':>4} {'extra':>5} "
        f"{'est. filter p99':>15}"
    )
    ref = res["daqp"]
    ref_tick = np.bincount(ticks, weights=ref["cpu"][:Q], minlength=T)[qp_ticks]
    # the filter's tick without DAQP (recording run) plus this solver's QPs of the tick
    rest = (tc - tq)[:last]
    summary = {}
    for name, r in res.items():
        if name == "done":
            continue
        cpu, dev, dev_t = r["cpu"][:Q], r["dev"][:Q], r["dev_t"][:Q]
        per_tick = np.bincount(ticks, weights=cpu, minlength=T)
        pt = per_tick[qp_ticks]
        est = rest + per_tick[:last]
        ok, ok_t = np.isfinite(dev), np.isfinite(dev_t)
        dmax = f"{dev[ok].max():.1e}" if ok.any() else "-"
        dmax_t = f"{dev_t[ok_t].max():.1e}" if ok_t.any() else "-"
        xt = _q(pt, 99) / _q(ref_tick, 99)
        summary[name] = (xt, _q(est, 99))
        out(
            f"  {name:<14} {_q(cpu, 50):>8.3f} {_q(cpu, 99):>8.3f} "
            f"{_q(cpu, 50) / _q(ref['cpu'][:Q], 50):>7.1f} "
            f"{_q(cpu, 99) / _q(ref['cpu'][:Q], 99):>7.1f} "
            f"{_q(pt, 50):>8.3f} {_q(pt, 99):>8.3f} {_q(pt, 50) / _q(ref_tick, 50):>7.1f} "
            f"{xt:>7.1f} {dmax:>8} {int((dev[ok] > AGREE).sum()):>5} {dmax_t:>9} "
            f"{int((dev_t[ok_t] > AGREE).sum()):>5} "
            f"{r['fail']:>4} {r['extra']:>5} {_q(est, 99):>12.3f} ms"
        )
    out(
        f"  the recording run's filter CPU per tick without its DAQP time (a solver that costs "
        f"nothing): median {_q(rest, 50):.3f} ms, p99 {_q(rest, 99):.3f} ms"
    )
    out(
        f"  formulation check: the slack penalty s^2 / (2 rho_soft) without DAQP's row scaling "
        f"(slack_qp(daqp_scaled=False), by DAQP through qpsolvers): max |z - z_daqp| = "
        f"{naive_deviation(qps):.1e}"
    )
    return summary


def _arg(argv, flag, default):
    if flag in argv:
        k = argv.index(flag)
        if k + 1 >= len(argv):
            raise SystemExit(f"qp-solvers: {flag} needs a value")
        try:
            return float(argv[k + 1])
        except ValueError:
            raise SystemExit(f"qp-solvers: {flag} must be a number, got {argv[k + 1]!r}") from None
    return default


def main(argv: list[str]) -> None:
    """``python -m bench qp-solvers [--quick] [--eps E] [--clarabel-tol T] [--osqp-max-iter K]``;
    writes its section into bench/RESULTS.md unless ``--quick``."""
    quick = "--quick" in argv
    eps = _arg(argv, "--eps", OSQP_EPS)
    ctol = _arg(argv, "--clarabel-tol", CLARABEL_TOL)
    max_iter = int(_arg(argv, "--osqp-max-iter", OSQP_MAX_ITER))
    ticks = 60 if quick else 500
    cap = 30.0 if quick else 500.0
    rep = Report()
    out = rep.out

    import clarabel
    import daqp  # noqa: F401
    import osqp
    import qpsolvers

    t_start = time.perf_counter()
    p_start = time.process_time()
    opts = (("--eps", eps), ("--clarabel-tol", ctol), ("--osqp-max-iter", max_iter))
    extra = "".join(f" {f} {a:g}" for f, a in opts if f in argv)
    out(
        header(
            f"qp-solvers{' --quick' if quick else ''}{extra}",
            f"machine: {machine()}",
            f"qpsolvers {qpsolvers.__version__}, osqp {osqp.__version__}, clarabel "
            f"{clarabel.__version__}, daqp (the filter's)",
        )
    )
    out(
        f"QPs recorded from bench.filter.timing's 'spaced' pre-flight ({ticks} ticks at 50 Hz, "
        f"ring, paper-experiment, default SafetyFilter), replayed (each QP by every solver in "
        f"turn, replay capped at {cap:.0f} s of wall per N); thread CPU time per QP (min of "
        f"{REPEATS} solves), per QP tick (the sum of the tick's QPs), in ms; 'x': ratio to "
        f"'daqp' (the filter's own call) in this run; soft rows as slack variables "
        f"(bench.qp_solvers.slack_qp) for every solver but 'daqp'; OSQP eps_abs = eps_rel = "
        f"{eps:g}, polishing on, max_iter {max_iter}; Clarabel tol_gap_abs = "
        f"tol_gap_rel = tol_feas = {ctol:g}; max|dz| = max |z - z_daqp| over the QPs both "
        f"solved, '>1e-4' how many exceed 1e-4; max|dz_t|: the same against 'daqp-tight' (the "
        f"filter's call with DAQP's primal_tol = {DAQP_TIGHT:g}, untimed reference); 'fail': no "
        f"solution where DAQP found one, 'extra': a solution where DAQP found none; 'est. "
        f"filter p99': the recording run's filter CPU per tick with its DAQP time replaced by "
        f"this solver's replayed QPs, p99 over the ticks"
    )
    _warm_up()
    table = solvers(eps, ctol, max_iter)
    for n in SIZES:
        rec = record(n, ticks)
        res = replay(rec, table, cap_s=cap)
        report(n, rec, res, out)
    out(
        f"\nwall {time.perf_counter() - t_start:.0f} s, process CPU "
        f"{time.process_time() - p_start:.0f} s; load average at end: {_load()}"
    )
    if quick:
        return
    rep.write(SECTION)


if __name__ == "__main__":
    main(sys.argv[1:])

"""
# Tables I and II: the initial conditions and their feasibility

Table I (`table_initial_condition`): the five initial states in both planes; Table II
(`table_parameter_comparision`): |E_k(0)| and |s̃_k(0)| in the transformed plane and the same
quantities from the original-plane formulas |n_k| and |h_k| (Remark after Theorem 4).

`tests/test_feasibility.py::test_table_II_to_printed_precision` asserts these values against the
printed table (both printed columns are one quantity and differ only by the paper's rounding,
up to ~3e-3; agent 2's printed Table I state is off in the third digit, NOTES.md).
"""

from mobius_formation import check_feasibility, load_scenario

PRINTED_II = [
    (0.0385, 0.004, 0.0383, 0.0032),
    (0.0639, 0.028, 0.0641, 0.0272),
    (0.0688, 0.003, 0.0686, 0.0030),
    (0.0645, 0.026, 0.0643, 0.0258),
    (0.0426, 0.018, 0.0428, 0.0184),
]

rep = check_feasibility(load_scenario("paper-balancing"))
print("Table I (computed from the printed positions, speeds and headings)")
print(" k |   x      y    |r|   v    theta | |rho|   s      gamma   psi")
for a in rep.agents:
    x, y = a["r0"]
    print(
        f" {a['agent'] + 1} | {x:5.2f} {y:6.2f} {a['abs_r0']:5.3f} {a['v0']:4.2f}"
        f" {a['theta0_deg']:6.1f}"
        f" | {a['abs_rho0']:5.3f} {a['s0']:6.4f} {a['gamma0_deg']:7.2f} {a['psi0_deg']:7.2f}"
    )
print()
print("Table II: computed (printed)")
print(" k |  |E_k(0)|        |s~_k(0)|       |n_k|           |h_k|")
for a, (E, s, n, h) in zip(rep.agents, PRINTED_II, strict=True):
    print(
        f" {a['agent'] + 1} | {a['abs_E0']:.4f} ({E:.4f})  {a['abs_s_err0']:.4f} ({s:.3f})"
        f"  {a['abs_n0']:.4f} ({n:.4f})  {a['abs_h0']:.4f} ({h:.4f})"
    )
print(f"\nall feasible (|E| < delta_T = 0.1325, |s~| < delta_S = 0.06): {rep.ok}")

"""
# Figs. 3 and 5: Möbius phase-shift-coupled synchronization

The paper's synchronization run (K = −0.04, Table I states, ring graph, 300 s — the paper does
not state its horizon): trajectories in the original plane with |e_k|, u_k, ω_k (Fig. 3), and
in the transformed plane with |E_k|, ν_k, Ω_k (Fig. 5).

`tests/test_simulate.py::test_paper_sync_converges_without_touching_the_barrier` asserts the
numbers printed below: closest approach D/δ_T² between 2e-7 and 8e-7 at t = 40–60 s (NOTES.md:
4e-7, several independent solvers), |q(300)| = 0.9996 ± 5e-4, every |r_k| within 0.05 of 1,
Ω_k → s_d/σ = 0.12.
"""

import matplotlib.pyplot as plt
import numpy as np

from mobius_formation import load_scenario, simulate
from mobius_formation.plotting import fig_original_plane, fig_transformed_plane

res = simulate(load_scenario("paper-sync"), progress=False)
d = res.diagnostics
print(res.status, "-", res.message.splitlines()[0])
print(f"closest approach D/delta_T^2 = {d.min_D_ratio:.2e} at t = {d.min_D_time:.1f} s")
print(f"closest to the geofence: {d.min_fence_clearance_m:.2e} m")
print(f"|q(300 s)| = {abs(res.q[-1]):.5f}")
print(f"max | |r_k| - 1 | at 300 s = {np.abs(np.abs(res.x[-1] + 1j * res.y[-1]) - 1).max():.4f} m")
print(f"Omega_k(300 s) = {np.round(res.Omega[-1], 4)} (s_d / sigma = 0.12)")
_ = plt.figure(fig_original_plane(res))
# %%
_ = plt.figure(fig_transformed_plane(res))

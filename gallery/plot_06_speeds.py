"""
# Fig. 6: the agents' speeds in both planes

v_k(t) (original plane) and s_k(t) (transformed plane, with s_d and the speed barrier
s_d ± δ_S) for synchronization and balancing. Corollary 1 (s_d ≥ δ_S) keeps both positive.

`tests/test_simulate.py::test_paper_sync_converges_without_touching_the_barrier` asserts
v_k > 0 and s_k > 0 at every sample, and max |s̃_k|/δ_S < 1 (the speed barrier is never
reached).
"""

import matplotlib.pyplot as plt

from mobius_formation import load_scenario, simulate
from mobius_formation.plotting import fig_speeds

for name in ("paper-sync", "paper-balancing"):
    res = simulate(load_scenario(name), progress=False)
    print(
        f"{name}: min v = {res.v.min():.4f} m/s, max v = {res.v.max():.4f} m/s; "
        f"min s = {res.s.min():.4f}, max |s - s_d|/delta_S = "
        f"{res.diagnostics.max_speed_error_ratio:.3f}"
    )
    _ = plt.figure(fig_speeds(res))

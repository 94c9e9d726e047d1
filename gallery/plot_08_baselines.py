"""
# Baselines on the paper's synchronization scenario

The paper's controller against the unconstrained SPL phase-coordination law, a concentric
barrier design on the largest concentric circle inside the fence, and an SPL + CBF-QP safety
filter (docs: *Baselines*). A short horizon (60 s) keeps the build fast; the full table is in
the Baselines page.

`tests/test_baselines.py::test_spl_leaves_and_cbf_keeps_the_paper_geofence` asserts, on the
same 60 s: SPL leaves the geofence by more than 0.5 m, the CBF filter keeps every agent inside
with no infeasible QP, and the concentric design's start does not fit (every Table I position
is farther than R − |c_b − c_d| = 1.081 m from the orbit centre,
`test_concentric_start_does_not_fit_on_the_paper_scenario`).
"""

import matplotlib.pyplot as plt

from mobius_formation import load_scenario
from mobius_formation.design.baselines import compare

comp = compare(load_scenario("paper-sync").replace(t_final=60.0, samples=601))
print(comp.to_markdown())
for run in comp.runs:
    print(f"{run.method}: {run.message.splitlines()[0]}")
_ = plt.figure(comp.plot())

"""
# Section VII-B: the experiment, on the simulated fleet

Four Khepera IV robots, the first four Table I states, balancing with the paper's gains, a
sampled-data loop at 50 Hz (MoCap poses in, velocity commands out). Here the robots are the
package's simulated fleet (`mobius_formation.robot.fleet`: exact unicycle arcs under the
robot's limits) driven by the same loop code as the real run, through the pre-flight check.

The finding, asserted in
`tests/test_robot_loop.py::test_preflight_paper_experiment_finds_the_barrier_crossing`: the
continuous-time guarantee is not inherited by the sampled loop — it crosses the barrier between
10 and 30 s (about 19 s), with no actuator limit reached, and the loop's safety layer stops the
robots before that, still inside the geofence. We plot the first 18 s, before the stop.
"""

import matplotlib.pyplot as plt

from mobius_formation import load_scenario
from mobius_formation.config.robots import KHEPERA4
from mobius_formation.plotting import fig_original_plane
from mobius_formation.robot.preflight import format_report, preflight
from mobius_formation.robot.record import run_to_result

problem = load_scenario("paper-experiment")
rep = preflight(problem, KHEPERA4, 50.0, duration=30.0, names=["k1", "k2", "k3", "k4"])
print(format_report(problem, rep))
print(
    f"crossed the barrier at t = {rep.crossed_at:.2f} s; safety stop at {rep.safety_stop_at:.2f} s"
)

short = preflight(problem, KHEPERA4, 50.0, duration=18.0, names=["k1", "k2", "k3", "k4"])
res = run_to_result(problem.replace(t_final=18.0), short.recorder)
_ = plt.figure(fig_original_plane(res))

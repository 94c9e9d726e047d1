"""Robot loop without middleware: profiles, saturation, safety rules, pre-flight, recording."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math

import numpy as np
import pytest

from mobius_formation.config.robots import KHEPERA4, ProfileError, get_profile, saturate
from mobius_formation.config.scenario import load_scenario
from mobius_formation.robot.fleet import FleetModel, arc_step, quaternion_to_yaw, yaw_to_quaternion
from mobius_formation.robot.loop import ControlLoop, InfeasibleStartError, SafetyConfig
from mobius_formation.robot.preflight import format_report, preflight
from mobius_formation.robot.record import RunRecorder, read_bag, run_to_result

NAMES = ["k1", "k2", "k3", "k4"]


@pytest.fixture(scope="module")
def problem():
    return load_scenario("paper-experiment")


def test_khepera_profile_and_user_profile(tmp_path):
    p = get_profile("khepera4")
    assert p.wheel_base_m == 0.1054 and p.v_max == 0.814
    assert p.omega_max == pytest.approx(2 * 0.814 / 0.1054)
    f = tmp_path / "bot.toml"
    f.write_text("wheel_base_m = 0.2\nv_max = 0.5\nomega_max = 3.0\nwheel_speed_max = 0.6\n")
    u = get_profile(str(f))
    assert u.name == "bot" and u.v_max == 0.5
    f.write_text("wheel_base_m = 0.2\nv_max = -1\nomega_max = 3.0\nwheel_speed_max = 0.6\n")
    with pytest.raises(ProfileError, match="v_max"):
        get_profile(str(f))
    with pytest.raises(ProfileError, match="unknown robot profile"):
        get_profile("nonexistent-bot")


def test_saturate_limits_and_keeps_curvature():
    s = saturate(KHEPERA4, [2.0, 0.5, 0.7, np.nan, -0.1], [0.0, 40.0, 3.0, 1.0, 0.0])
    assert s.v[0] == KHEPERA4.v_max and s.speed[0]
    assert abs(s.omega[1]) <= KHEPERA4.omega_max
    wheel = np.abs(s.v) + np.abs(s.omega) * KHEPERA4.wheel_base_m / 2
    assert np.all(wheel <= KHEPERA4.wheel_speed_max + 1e-12)
    assert s.wheel[2] and s.omega[2] / s.v[2] == pytest.approx(3.0 / 0.7)  # curvature kept
    assert s.v[3] == 0.0 and s.omega[3] == 0.0  # NaN -> 0
    assert s.v[4] == 0.0  # no reversing
    assert np.all(np.isfinite(s.v)) and np.all(np.isfinite(s.omega))


def test_arc_step_exact_circle_and_quaternions():
    x, y, th = arc_step(1.0, 0.0, math.pi / 2, 1.0, 1.0, math.pi)  # half a unit circle
    assert (float(x), float(y)) == pytest.approx((-1.0, 0.0), abs=1e-12)
    x, y, th = arc_step(0.0, 0.0, 0.0, 2.0, 0.0, 1.5)
    assert (float(x), float(y), float(th)) == pytest.approx((3.0, 0.0, 0.0))
    for yaw in (-3.0, -1.0, 0.0, 2.5):
        assert quaternion_to_yaw(*yaw_to_quaternion(yaw)) == pytest.approx(yaw)
    assert math.isnan(quaternion_to_yaw(0, 0, 0, 0))


def _state(problem):
    i = problem.initial
    return i.x.copy(), i.y.copy(), i.theta.copy()


def test_loop_integrates_u_into_speed_state(problem):
    loop = ControlLoop(problem, NAMES, KHEPERA4, 50.0)
    x, y, th = _state(problem)
    u, w = loop.ctrl(x, y, problem.initial.v, th)
    out = loop.step(0.0, x, y, th, np.zeros(4))
    # sent: the speed state at the tick with the turn rate computed for it (the zero-order
    # hold of the continuous loop's v(t_i), omega(t_i)); the state advances by u dt
    assert np.array_equal(out.v, problem.initial.v)
    assert np.allclose(out.omega, w)
    assert np.allclose(loop.v_state, problem.initial.v + u * 0.02)
    assert np.allclose(out.v_request, loop.v_state)
    assert not out.stopped.any() and not out.events
    # the next tick sends the advanced state
    out2 = loop.step(0.02, x, y, th, np.full(4, 0.02))
    assert np.array_equal(out2.v, problem.initial.v + u * 0.02)


def test_watchdog_stops_stale_robot_and_resumes(problem):
    loop = ControlLoop(problem, NAMES, KHEPERA4, 50.0)
    x, y, th = _state(problem)
    t_rx = np.zeros(4)
    loop.step(0.0, x, y, th, t_rx)
    t_rx = np.array([0.25, 0.0, 0.25, 0.25])  # k2's pose is 0.25 s old
    out = loop.step(0.25, x, y, th, t_rx)
    assert out.stopped.tolist() == [False, True, False, False]
    assert out.v[1] == 0.0 and out.omega[1] == 0.0 and out.v[0] > 0
    ev = [e for e in out.events if e.kind == "pose_stale"]
    assert ev and ev[0].robot == "k2" and "0.25" in ev[0].message
    v_held = loop.v_state[1]
    out = loop.step(0.3, x, y, th, np.full(4, 0.3))
    assert not out.stopped.any() and out.v[1] > 0
    assert [e.robot for e in out.events if e.kind == "pose_resumed"] == ["k2"]
    assert v_held == pytest.approx(
        problem.initial.v[1]
        + 0.02 * loop.ctrl(*_state(problem)[:2], problem.initial.v, _state(problem)[2])[0][1]
    )


def test_stop_all_on_barrier_margin_is_latched(problem):
    loop = ControlLoop(problem, NAMES, KHEPERA4, 50.0, SafetyConfig(min_barrier_margin=0.8))
    x, y, th = _state(problem)  # D ratios 0.92, 0.78, 0.73, 0.76
    out = loop.step(0.0, x, y, th, np.zeros(4))
    assert out.stopped.all() and np.all(out.v == 0) and np.all(out.omega == 0)
    assert loop.stop_all is not None and loop.stop_all.robot == "k2"
    assert "barrier margin" in loop.stop_all.message
    out = loop.step(0.02, x, y, th, np.full(4, 0.02))  # latched
    assert out.stopped.all()


def test_stop_all_on_geofence_clearance(problem):
    loop = ControlLoop(problem, NAMES, KHEPERA4, 50.0, SafetyConfig(min_fence_clearance_m=0.2))
    x, y, th = _state(problem)  # k3 has 0.12 m clearance
    loop.step(0.0, x, y, th, np.zeros(4))
    assert loop.stop_all is not None and loop.stop_all.robot == "k3"
    assert "geofence clearance" in loop.stop_all.message


def test_never_publishes_nan(problem):
    loop = ControlLoop(problem, NAMES, KHEPERA4, 50.0)
    x, y, th = _state(problem)
    x[2] = np.inf  # a garbage pose
    out = loop.step(0.0, x, y, th, np.zeros(4))
    assert np.all(np.isfinite(out.v)) and np.all(np.isfinite(out.omega))
    assert np.all(out.v == 0)
    loop = ControlLoop(problem, NAMES, KHEPERA4, 50.0)
    x, y, th = _state(problem)
    x[0] = 0.5 + 1.6  # outside the geofence: barrier term crossed
    out = loop.step(0.0, x, y, th, np.zeros(4))
    assert np.all(np.isfinite(out.v)) and loop.stop_all is not None


def test_refuses_infeasible_start_naming_robot(problem):
    loop = ControlLoop(problem, NAMES, KHEPERA4, 50.0)
    x, y, th = _state(problem)
    loop.check_start(x, y, th)  # the paper's states are feasible
    th[2] += math.pi  # k3 facing the wrong way
    with pytest.raises(InfeasibleStartError) as ei:
        loop.check_start(x, y, th)
    assert [r for r, _ in ei.value.reasons] == ["k3"]
    assert "W_delta" in str(ei.value) and "robot k3" in str(ei.value)
    x2, y2, th2 = _state(problem)
    x2[3] = 3.0
    with pytest.raises(InfeasibleStartError, match="robot k4: starts outside"):
        loop.check_start(x2, y2, th2)
    x3, y3, th3 = _state(problem)
    y3[0] = np.nan
    with pytest.raises(InfeasibleStartError, match="robot k1: no valid pose"):
        loop.check_start(x3, y3, th3)


def test_preflight_paper_experiment_finds_the_barrier_crossing(problem):
    """The paper's gains at 50 Hz: the sampled loop crosses the barrier (measured, not assumed);
    the run's safety layer would stop the robots before that, while still inside C'."""
    rep = preflight(problem, KHEPERA4, 50.0, names=NAMES)
    text = format_report(problem, rep)
    assert not rep.ok and "NO-GO" in text
    assert rep.crossed_at is not None and 10 < rep.crossed_at < 30
    assert rep.safety_stop_at is not None and rep.safety_stop_at < rep.crossed_at
    assert rep.summary["max_requested_v"] < KHEPERA4.v_max  # limits are not the cause
    items = {it.name: it for it in rep.items}
    assert items["forward speed within the limit"].ok
    assert not items["barrier |E_k| < delta_T kept (sampled loop)"].ok
    assert items["inside the geofence (robot centre)"].margin > 0
    assert "[FAIL] barrier" in text and "CROSSED" in text


def _gentle(problem):
    """Robots near the orbit, kappa1 = 0.2: a case the sampled loop handles."""
    g = problem.geometry
    ang = np.radians([0, 90, 180, 270]) + 0.3
    r = 1 - 0.15 * np.array([1, 0.5, 0.3, 1])
    z = g.to_normalised(r * np.exp(1j * ang))
    v = 0.06 / np.abs(g.f_prime(z)) * g.orbit_radius
    init = dataclasses.replace(
        problem.initial, x=r * np.cos(ang), y=r * np.sin(ang), v=v, theta=ang + np.pi / 2
    )
    gains = dataclasses.replace(problem.gains, kappa1=0.2)
    return problem.replace(initial=init, gains=gains)


def test_preflight_go_case_and_margins(problem):
    p = _gentle(problem)
    rep = preflight(p, KHEPERA4, 50.0, duration=20, names=NAMES)
    assert rep.ok, format_report(p, rep)
    assert rep.summary["min_D_ratio"] > 0.5 and rep.summary["min_fence_clearance_m"] > 0.05
    assert all(it.margin > 0 for it in rep.items if not math.isnan(it.margin))


def test_preflight_refuses_infeasible(problem):
    i = problem.initial
    flip = np.array([0, 0, np.pi, 0])
    bad = problem.replace(initial=dataclasses.replace(i, theta=i.theta + flip))
    rep = preflight(bad, KHEPERA4, 50.0, names=NAMES)
    assert not rep.ok and "robot k3" in rep.items[0].detail


def test_recording_bag_and_results_roundtrip(problem, tmp_path):
    rep = preflight(problem, KHEPERA4, 50.0, duration=4, names=NAMES)
    rec: RunRecorder = rep.recorder
    a = rec.tick_arrays()
    for i, t in enumerate(a["t"]):
        for k in range(4):
            rec.pose(t, k, 1.7e9 + t, a["x"][i, k], a["y"][i, k], a["yaw"][i, k])
    bag = rec.write_bag(tmp_path / "bag")
    msgs = read_bag(bag)
    assert len(msgs["/vrpn_client_node/k1/pose"]) == a["t"].size
    assert len(msgs["/k3/cmd_vel"]) == a["t"].size
    _, twist = msgs["/k3/cmd_vel"][5]
    assert twist.linear.x == pytest.approx(a["v_cmd"][5, 2])
    _, pose = msgs["/vrpn_client_node/k2/pose"][7]
    assert pose.pose.position.x == pytest.approx(a["x"][7, 1])
    assert pose.header.frame_id == "world"
    res = run_to_result(problem, rec)
    assert res.x.shape[1] == 4 and np.all(np.isfinite(res.V))
    assert res.V[-1] < res.V[0]
    from mobius_formation.results import write_results

    write_results(res, tmp_path / "results")
    s = json.loads((tmp_path / "results" / "summary.json").read_text())
    assert s["n_agents"] == 4
    _reload_and_plot(tmp_path / "results", tmp_path / "fig")


def _reload_and_plot(results_dir, fig_dir):
    """Reload with results.load_results and draw the figures, where those exist."""
    import mobius_formation.results as results

    if hasattr(results, "load_results"):
        res = results.load_results(results_dir)
        assert res.x.shape[1] >= 1
        if importlib.util.find_spec("mobius_formation.plotting.figures") is not None:
            import matplotlib

            matplotlib.use("Agg")
            from mobius_formation.plotting.figures import plot_result

            plot_result(res, fig_dir)
            assert any(fig_dir.iterdir())


def test_ros2_wire_format_matches_rosbags_cdr():
    """Our Cyclone types serialise byte for byte like rosbags' ROS 2 CDR (what ROS 2 uses)."""
    from rosbags.typesys import Stores, get_typestore

    from mobius_formation.robot.transports.ros2_types import (
        Header_,
        Point_,
        Pose_,
        PoseStamped_,
        Quaternion_,
        Time_,
        Twist_,
        Vector3_,
    )

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    tw = T["geometry_msgs/msg/Twist"](
        linear=T["geometry_msgs/msg/Vector3"](x=0.3, y=0.0, z=0.0),
        angular=T["geometry_msgs/msg/Vector3"](x=0, y=0, z=-1.5),
    )
    ours = Twist_(linear=Vector3_(0.3, 0.0, 0.0), angular=Vector3_(0.0, 0.0, -1.5))
    assert bytes(ours.serialize()) == bytes(ts.serialize_cdr(tw, tw.__msgtype__))
    ps = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=12, nanosec=34), frame_id="world"
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=1.0, y=-2.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.5, w=0.75),
        ),
    )
    ours = PoseStamped_(
        header=Header_(Time_(12, 34), "world"),
        pose=Pose_(Point_(1.0, -2.0, 0.0), Quaternion_(0.0, 0.0, 0.5, 0.75)),
    )
    assert bytes(ours.serialize()) == bytes(ts.serialize_cdr(ps, ps.__msgtype__))
    assert Twist_.__idl_typename__ == "geometry_msgs::msg::dds_::Twist_"


def test_fleet_model_limits_latency_timeout():
    from mobius_formation.robot.fleet import FleetOptions

    f = FleetModel(
        [0.0], [0.0], [0.0], KHEPERA4, FleetOptions(cmd_latency_s=0.1, cmd_timeout_s=0.5)
    )
    f.command(0, 5.0, 0.0, 0.0)
    f.advance(0.05)
    assert f.x[0] == 0.0  # latency: not yet applied
    for _ in range(5):
        f.advance(0.05)
    assert f.v[0] == KHEPERA4.v_max  # robot's own limit
    x1 = f.x[0]
    for _ in range(20):
        f.advance(0.05)  # no new command for > 0.5 s: stopped
    x2 = f.x[0]
    f.advance(0.05)
    assert f.x[0] == x2 and x2 > x1


def test_nan_pose_stops_that_robot_at_once_and_resumes(problem):
    """A non-finite pose (a lost body) is a lost measurement: zero twist to that robot at the
    very tick (not after the 0.2 s watchdog), event pose_invalid, the others keep running on
    its last valid pose, and it resumes at the next valid pose; never a NaN command."""
    loop = ControlLoop(problem, NAMES, KHEPERA4, 50.0)
    ref = ControlLoop(problem, NAMES, KHEPERA4, 50.0)
    x, y, th = _state(problem)
    loop.step(0.0, x, y, th, np.zeros(4))
    ref.step(0.0, x, y, th, np.zeros(4))
    xb, yb, thb = x.copy(), y.copy(), th.copy()
    xb[1], yb[1], thb[1] = np.nan, np.nan, np.nan  # k2's body lost; its message is fresh
    out = loop.step(0.02, xb, yb, thb, np.full(4, 0.02))
    ro = ref.step(0.02, x, y, th, np.full(4, 0.02))  # same poses, k2 valid
    assert out.stopped.tolist() == [False, True, False, False]
    assert out.v[1] == 0.0 and out.omega[1] == 0.0
    assert np.all(np.isfinite(out.v)) and np.all(np.isfinite(out.omega))
    # the others got exactly the command computed with k2's last valid pose
    assert np.array_equal(out.v[[0, 2, 3]], ro.v[[0, 2, 3]])
    assert np.array_equal(out.omega[[0, 2, 3]], ro.omega[[0, 2, 3]])
    ev = [e for e in out.events if e.kind == "pose_invalid"]
    assert [e.robot for e in ev] == ["k2"] and "non-finite pose" in ev[0].message
    assert not [e for e in out.events if e.kind == "pose_stale"]
    out = loop.step(0.04, xb, yb, thb, np.full(4, 0.04))  # still NaN: no new event
    assert out.stopped[1] and not out.events
    out = loop.step(0.06, x, y, th, np.full(4, 0.06))  # valid again
    assert not out.stopped.any() and out.v[1] > 0
    res = [e for e in out.events if e.kind == "pose_resumed"]
    assert [e.robot for e in res] == ["k2"]
    assert "after 0.040 s stopped" in res[0].message and "-0.000" not in res[0].message


def test_resume_message_has_no_negative_age(problem):
    """A pose received just after the tick's clock reading must not print 'pose age -0.000'."""
    loop = ControlLoop(problem, NAMES, KHEPERA4, 50.0)
    x, y, th = _state(problem)
    loop.step(0.0, x, y, th, np.zeros(4))
    loop.step(0.3, x, y, th, np.array([0.3, 0.0, 0.3, 0.3]))  # k2 stale
    out = loop.step(0.32, x, y, th, np.array([0.32, 0.3200001, 0.32, 0.32]))
    (ev,) = [e for e in out.events if e.kind == "pose_resumed"]
    assert "-0" not in ev.message and "after 0.020 s stopped" in ev.message


def test_recorder_keeps_full_pose_and_integer_stamps_bit_identical(problem, tmp_path):
    """The bag holds the pose messages as received: z, a non-planar quaternion, integer
    stamps (nanoseconds beyond float-seconds precision), the frame, and NaN bodies."""
    from mobius_formation.robot.transports import PoseSample

    rec = RunRecorder(
        NAMES, {n: f"/mocap/{n}/pose" for n in NAMES}, {n: f"/{n}/cmd" for n in NAMES}
    )
    rng = np.random.default_rng(0)
    sent = []
    for i in range(30):
        q = rng.normal(size=4)
        s = PoseSample(
            1_765_000_000 + i, int(rng.integers(0, 10**9)), f"frame{i % 3}",
            *rng.normal(size=3), *q,
        )  # fmt: skip
        if i == 7:
            s = s._replace(px=math.nan, qw=math.inf)
        sent.append(s)
        rec.pose_sample(0.01 * i, i % 4, s)
    msgs = read_bag(rec.write_bag(tmp_path / "bag"))
    got = [m for k in range(4) for _, m in msgs[f"/mocap/{NAMES[k]}/pose"]]
    exp = [s for k in range(4) for s in sent[k::4]]
    assert len(got) == len(exp) == 30

    def bits(v):
        return np.float64(v).tobytes()

    for m, s in zip(got, exp, strict=True):
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (s.sec, s.nanosec)
        assert m.header.frame_id == s.frame_id
        p, o = m.pose.position, m.pose.orientation
        assert [bits(a) for a in (p.x, p.y, p.z, o.x, o.y, o.z, o.w)] == [
            bits(a) for a in (s.px, s.py, s.pz, s.qx, s.qy, s.qz, s.qw)
        ]


def test_fleet_applies_a_command_at_its_time_after_many_substeps():
    """A command sent at ``t = i dt + j h`` (as the pre-flight computes it) acts from the very
    substep that starts at ``t``, also after thousands of substeps: a running sum of ``h = 5
    ms`` drifts above 1e-12 s after ~5,300 of them (measured), and a clock compared to that
    tolerance applied such commands one substep late.  The moved distance in the step that
    follows is ``v h`` exactly (straight line)."""
    fleet = FleetModel([0.0], [0.0], [0.0], KHEPERA4)
    h, dt = 0.005, 0.02
    for _ in range(6000):
        fleet.advance(h)
    t = (6000 // 4) * dt + (6000 % 4) * h
    fleet.command(0, 0.1, 0.0, t=t)
    fleet.advance(h)
    assert fleet.x[0] == pytest.approx(0.1 * h, rel=1e-12)

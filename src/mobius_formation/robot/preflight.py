"""Pre-flight check: simulate the *sampled-data* loop under the robot's limits, before a run.

The barrier guarantee of the paper (``|E_k| < delta_T``, hence inside the geofence) holds for
the continuous-time closed loop.  On robots the controller runs at a fixed rate with
zero-order-hold commands, integrated speed and saturated speed / turn rate / wheel speeds, so
the guarantee can break; this module finds out.  :func:`preflight` runs exactly the
:class:`~mobius_formation.robot.loop.ControlLoop` of a real run against
:class:`~mobius_formation.robot.fleet.FleetModel` in virtual time, with the safety stops
disabled (so it can see what would happen without them), and measures, between samples too
(``substeps`` per tick), every quantity of the checklist.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from mobius_formation.analysis.feasibility import check_feasibility
from mobius_formation.analysis.separation import contact_distance, min_pair_distance
from mobius_formation.config.faults import late_substeps
from mobius_formation.config.robots import RobotProfile, saturate
from mobius_formation.model.problem import Problem
from mobius_formation.robot.fleet import FleetModel, FleetOptions, KillSchedule
from mobius_formation.robot.loop import (
    MEMBERSHIP_EVENTS,
    ControlLoop,
    MembershipRule,
    SafetyConfig,
    stop_reasons,
)
from mobius_formation.robot.record import RunRecorder
from mobius_formation.sim.safety_filter import SafetyFilter

__all__ = ["CheckItem", "PreflightReport", "preflight", "format_report"]


@dataclass
class CheckItem:
    """One line of the checklist: ``ok``, what was checked and by what margin."""

    name: str
    ok: bool
    detail: str
    margin: float = math.nan
    advisory: bool = False  #: reported as INFO, not part of the verdict

    def line(self) -> str:
        tag = "INFO" if self.advisory else ("PASS" if self.ok else "FAIL")
        return f"[{tag}] {self.name}: {self.detail}"


@dataclass
class PreflightReport:
    """Outcome of :func:`preflight`.

    Attributes
    ----------
    ok : bool
        Every item passed.
    items : list of CheckItem
    t_end : float
        Simulated time reached [s] (earlier than the horizon if the barrier was crossed).
    crossed_at : float or None
        When the sampled loop first left the barrier's domain (``D_k <= 0``) [s].
    safety_stop_at : float or None
        When the loop's safety layer (thresholds of ``safety``) would first stop all robots.
    safety_stop_reason : str
    recorder : RunRecorder
        The simulated run (ticks, commands), e.g. for :func:`~.record.run_to_result`.
    summary : dict
        The numbers behind the items (plain data).
    """

    ok: bool
    items: list[CheckItem]
    t_end: float
    crossed_at: float | None
    safety_stop_at: float | None
    safety_stop_reason: str
    recorder: RunRecorder
    summary: dict = field(default_factory=dict)


def preflight(
    problem: Problem,
    profile: RobotProfile,
    rate_hz: float = 50.0,
    duration: float | None = None,
    safety: SafetyConfig | None = None,
    names: list[str] | None = None,
    substeps: int = 10,
    fleet_options: FleetOptions | None = None,
    v0=None,
    safety_filter: SafetyFilter | None = None,
    cancel=None,
    membership: MembershipRule | None = None,
    kills: KillSchedule | None = None,
) -> PreflightReport:
    """Simulate the sampled-data loop and check limits, barrier and geofence.

    Parameters
    ----------
    problem : Problem
    profile : RobotProfile
    rate_hz : float
        Loop rate [Hz].
    duration : float or None
        Horizon [s] (default ``problem.t_final``).
    safety : SafetyConfig or None
        The thresholds the real run will use (reported: when they would trigger).
    names : list of str or None
        Robot names (default ``r0, r1, ...``).
    substeps : int
        Plant substeps per tick at which margins are also measured (the robot moves between
        samples).
    fleet_options : FleetOptions or None
        Latency / noise / drops of the simulated plant (default: ideal).
    v0 : array_like or None
        Initial speed state [m/s] (default: the scenario's ``v``).
    safety_filter : SafetyFilter or None
        Run the loop with the sampled-data safety filter (:mod:`.safety_filter`), as
        ``robots --safety-filter`` does; its ``latency_s`` should match the plant's
        ``fleet_options.cmd_latency_s``.
    cancel : callable or None
        Checked every tick; when it returns true the simulation stops early and the report
        has ``summary["cancelled"] = True`` (and ``ok = False``).
    membership, kills : MembershipRule, KillSchedule or None
        Simulate a schedule of robots dying and coming back (``fleet-sim --kill/--revive``:
        no poses, frozen) under the live leave/rejoin rule (``robots --leave-after/--rejoin``);
        with ``kills`` the pose watchdog is ``safety.pose_timeout_s`` as on the robots.  The
        loop's events (``robot_left`` ...) are in ``summary["membership_events"]``.

    Returns
    -------
    PreflightReport
    """
    n = problem.n
    names = names or [f"r{k}" for k in range(n)]
    safety = safety or SafetyConfig()
    duration = problem.t_final if duration is None else float(duration)
    # measure-only safety: stop only when the controller is undefined (barrier crossed)
    measure = SafetyConfig(
        pose_timeout_s=safety.pose_timeout_s if kills else 1e9,
        min_barrier_margin=0.0,
        max_speed_error_ratio=1.0,
        min_fence_clearance_m=-1e9,
    )
    opts = fleet_options or FleetOptions(cmd_timeout_s=1e9)
    if opts.faults is not None:
        opts.faults.check_rate(rate_hz)
        opts = dataclasses.replace(opts, fault_rate_hz=rate_hz)
        if safety_filter is not None:  # the floors take the faults' bounds
            safety_filter = fault_tightened_filter(safety_filter, opts.faults, profile)
    loop = ControlLoop(
        problem, names, profile, rate_hz, measure, v0=v0, safety_filter=safety_filter,
        membership=membership,
    )  # fmt: skip
    kills = kills or KillSchedule()
    init = problem.initial
    fleet = FleetModel(init.x, init.y, init.theta, profile, opts)
    rec = RunRecorder(
        names,
        {k: f"/vrpn_client_node/{k}/pose" for k in names},
        {k: f"/{k}/cmd_vel" for k in names},
    )
    items: list[CheckItem] = []

    report = check_feasibility(
        problem.replace(initial=init)
        if v0 is None
        else problem.replace(
            initial=type(init)(
                init.x, init.y, np.broadcast_to(np.asarray(v0, float), (n,)), init.theta
            )
        )
    )
    bad = [
        v.replace(f"agents[{k}]", f"robot {names[k]}")
        for k in range(n)
        for v in report.violations
        if v.startswith(f"agents[{k}]")
    ]
    other = [v for v in report.violations if not v.startswith("agents[")]
    items.append(
        CheckItem(
            "initial states in W_delta (Remark after Theorem 4)",
            report.ok,
            "all robots feasible" if report.ok else "; ".join(bad + other),
        )
    )
    if not report.ok:
        return PreflightReport(
            False,
            items,
            0.0,
            None,
            None,
            "",
            rec,
            {
                "violations": report.violations,
                "rate_hz": rate_hz,
                "duration_s": duration,
                "profile": profile.summary(),
            },
        )

    dt = 1.0 / rate_hz
    h = dt / substeps
    n_ticks = int(math.floor(duration * rate_hz + 1e-9))
    max_req = {"v": 0.0, "omega": 0.0, "wheel": 0.0}
    sat_ticks = {"speed": 0, "turn": 0, "wheel": 0}
    minD, minD_t, minD_k = np.inf, 0.0, 0
    minC, minC_t, minC_k = np.inf, 0.0, 0
    maxS = 0.0
    contact = contact_distance(profile.radius_m)
    sep = _Separation(contact)  # at each tick and substep, as the fence clearance
    crossed_at = None
    stop_at, stop_reason = None, ""
    t = 0.0
    ctrl = loop.ctrl
    cancelled = False
    fs = fleet.faults  # the lab's faults, or None
    held = np.full((3, n), np.nan)  # the poses the loop holds (a dropped one is not replaced)
    t_rx = np.full(n, np.nan)
    for i in range(n_ticks):
        if cancel is not None and i % 50 == 0 and cancel():
            cancelled = True
            break
        t = i * dt
        late = 0
        if fs is not None:
            ch, row = fs.tick(i)
            late = int(late_substeps(fs.fm, ch.u_late[row], ch.u_late_amount[row], dt, substeps))
        fleet.frozen = kills.killed(names, t)  # killed robots: no poses, no motion
        for j in range(substeps):
            tj = t + j * h
            # the true state at every point (tick or substep): the speed barrier on the
            # controller's speed state (what the controller acts on; a stopped or filtered robot
            # does not change it), D_k and the fence on the pose
            sep.update(fleet.x, fleet.y, tj)
            mm = ctrl.margins(fleet.x, fleet.y, loop.v_state, fleet.yaw)
            k = int(np.argmin(mm["D_ratio"]))
            if mm["D_ratio"][k] < minD:
                minD, minD_t, minD_k = float(mm["D_ratio"][k]), tj, k
            k = int(np.argmin(mm["fence_clearance_m"]))
            if mm["fence_clearance_m"][k] < minC:
                minC, minC_t, minC_k = float(mm["fence_clearance_m"][k]), tj, k
            maxS = max(maxS, float(np.max(mm["speed_error_ratio"])))
            if not mm["D_ratio"].min() > 0:
                crossed_at = tj
                break
            if j == late:  # the loop's tick (late by `late` substeps)
                mx, my, myaw, got = fleet.measured()
                got = got & ~fleet.frozen
                held = np.where(got, np.stack([mx, my, myaw]), held)
                t_rx = np.where(got, tj, t_rx)
                out = loop.step(tj, held[0], held[1], held[2], t_rx)
                rec.tick(out, fleet.x, fleet.y, fleet.yaw)
                if loop.stop_all is not None:
                    if (loop.stop_all.data or {}).get("left"):  # a removal the graph can't take
                        stop_at, stop_reason = tj, loop.stop_all.message
                    else:
                        crossed_at = tj
                    break
                # what the controller asked for, before the limits
                vreq = np.where(np.isfinite(out.v_request), out.v_request, 0.0)
                sat = saturate(profile, vreq, out.omega_raw)
                max_req["v"] = max(max_req["v"], float(np.max(np.abs(vreq))))
                max_req["omega"] = max(max_req["omega"], float(np.max(np.abs(out.omega_raw))))
                max_req["wheel"] = max(max_req["wheel"], float(np.max(sat.wheel_speed)))
                sat_ticks["speed"] += int(sat.speed.any())
                sat_ticks["turn"] += int(sat.turn.any())
                sat_ticks["wheel"] += int(sat.wheel.any())
                m = out.margins
                if stop_at is None:
                    why = _safety_reason(m, safety, names, held[0], held[1])
                    if why:
                        stop_at, stop_reason = tj, why
                for k in range(n):
                    rec.command(tj, k, float(out.v[k]), float(out.omega[k]))
                    fleet.command(k, float(out.v[k]), float(out.omega[k]), tj)
            fleet.advance(h)
        if crossed_at is not None or loop.stop_all is not None:
            break
    t_end = t
    if not rec.ticks:  # cancelled before the first tick
        return PreflightReport(
            False, items, 0.0, None, None, "", rec, {"cancelled": True, "rate_hz": rate_hz}
        )

    P = profile
    # with the safety filter the commands sent are within the limits and the filter's
    # prediction (not the continuous-time theory) keeps the margins: a saturated request is
    # then information, the measured margins below are the verdict
    filtered = safety_filter is not None
    n_ticks = len(rec.ticks)
    for name, key, sat_key, limit, unit in (
        ("forward speed", "v", "speed", P.v_max, "m/s"),
        ("turn rate", "omega", "turn", P.omega_max, "rad/s"),
        ("wheel speeds", "wheel", "wheel", P.wheel_speed_max, "m/s"),
    ):
        req = max_req[key]
        items.append(
            CheckItem(
                f"{name} within the limit",
                req <= limit,
                f"largest requested {name} = {req:.4g} {unit} vs limit {limit:.4g} {unit} "
                f"(margin {limit - req:+.4g} {unit}; saturated at {sat_ticks[sat_key]} of "
                f"{n_ticks} ticks)",
                limit - req,
                advisory=filtered and req > limit,
            )
        )
    if crossed_at is None:
        bdet = (
            f"min D/delta_T^2 = {minD:.3g} (robot {names[minD_k]}, t = {minD_t:.2f} s); "
            f"never crossed in {t_end + dt:.4g} s at {rate_hz:g} Hz"
        )
    elif loop.stop_all is not None and minD > 0:
        bdet = (
            f"the loop STOPPED at t = {crossed_at:.3f} s: a measured pose was outside the "
            f"barrier's domain ({loop.stop_all.message}); the true state kept min D/delta_T^2 "
            f"= {minD:.3g} (robot {names[minD_k]}, t = {minD_t:.2f} s) -- pose noise this close "
            "to the barrier stops a real run"
        )
    else:
        bdet = (
            f"CROSSED by the sampled loop at t = {crossed_at:.3f} s (robot "
            f"{names[minD_k]}): the continuous-time guarantee does not hold at "
            f"{rate_hz:g} Hz with these gains and limits"
        )
    if crossed_at is not None and minD > 0:
        minD = min(minD, 0.0)
    items.append(
        CheckItem("barrier |E_k| < delta_T kept (sampled loop)", crossed_at is None, bdet, minD)
    )
    items.append(
        CheckItem(
            "speed barrier |s~_k| < delta_S kept",
            maxS < 1.0,
            f"max |s~|/delta_S = {maxS:.4g} (margin {1 - maxS:+.4g})",
            1 - maxS,
        )
    )
    items.append(
        CheckItem(
            "inside the geofence (robot centre)",
            minC > 0,
            f"min clearance {minC:.4g} m (robot {names[minC_k]}, t = {minC_t:.2f} s)",
            minC,
        )
    )
    items.append(
        CheckItem(
            f"inside the geofence (robot body, radius {P.radius_m:g} m; matters if C' is a wall)",
            minC - P.radius_m > 0,
            f"min body clearance {minC - P.radius_m:.4g} m",
            minC - P.radius_m,
        )
    )
    items.append(sep.item(names, P))
    if stop_at is None:
        sdet = (
            f"safety thresholds (barrier margin >= {safety.min_barrier_margin:g}, geofence "
            f"clearance >= {safety.min_fence_clearance_m:g} m) never reached"
        )
    else:
        sdet = f"the run's safety layer would stop all robots at t = {stop_at:.2f} s: {stop_reason}"
    items.append(CheckItem("no safety stop expected", stop_at is None, sdet))
    filt_summary = None
    if safety_filter is not None:
        ev = [e for e in loop.events if e.kind.startswith("safety_filter")]
        n_inf = sum(e.kind == "safety_filter_infeasible" for e in ev)
        f_ticks = sorted({round(e.t / dt) for e in ev})
        n_esc = sum(e.kind == "standstill_escape" for e in loop.events)
        filt_summary = {
            **safety_filter.summary(),
            "interventions": len(ev),
            "infeasible": n_inf,
            "ticks_with_intervention": len(f_ticks),
            "first_intervention_t": ev[0].t if ev else None,
            "last_intervention_t": ev[-1].t if ev else None,
            "standstill_escapes": n_esc,
            "speed_state_clamps": loop.n_speed_clamps,
        }
        items.append(
            CheckItem(
                "safety filter interventions",
                n_inf == 0,
                f"{len(ev)} interventions at {len(f_ticks)} of {len(rec.ticks)} ticks"
                + (f" (t = {ev[0].t:.2f} .. {ev[-1].t:.2f} s)" if ev else "")
                + f", {n_inf} without an admissible command, {n_esc} standstill escapes"
                + (
                    f", speed state clamped at {loop.n_speed_clamps} ticks"
                    if safety_filter.speed_state_fraction is not None
                    else ""
                )
                + "; "
                "predicted floors "
                f"D/delta_T^2 >= {safety_filter.min_barrier_margin:g}, body clearance >= "
                f"{safety_filter.min_body_clearance_m:g} m, latency {safety_filter.latency_s:g} s "
                "(the measured margins above are the verdict)",
                advisory=True,
            )
        )
    if membership is not None or kills.windows:
        mev = [e for e in loop.events if e.kind in MEMBERSHIP_EVENTS]
        items.append(
            CheckItem(
                "robots leaving and rejoining (the simulated schedule)",
                True,
                "; ".join(f"t = {e.t:.2f} s {e.kind} {e.robot}" for e in mev) or "no change",
                advisory=True,
            )
        )
    a = rec.tick_arrays()
    geom = problem.geometry
    p = a["x"][-1] + 1j * a["y"][-1]
    orbit_err = np.abs(np.abs(p - geom.orbit_center) - geom.orbit_radius)
    summary = {
        "rate_hz": rate_hz,
        "duration_s": duration,
        "t_end_s": t_end,
        "profile": P.summary(),
        "max_requested_v": max_req["v"],
        "max_requested_omega": max_req["omega"],
        "max_requested_wheel_speed": max_req["wheel"],
        "saturated_ticks": sat_ticks,
        "min_D_ratio": minD,
        "min_D_time": minD_t,
        "min_D_robot": names[minD_k],
        "max_speed_error_ratio": maxS,
        "min_fence_clearance_m": minC,
        "min_fence_clearance_time": minC_t,
        "min_fence_clearance_robot": names[minC_k],
        **sep.summary(names),
        "crossed_at": crossed_at,
        "safety_stop_at": stop_at,
        "safety_stop_reason": stop_reason,
        "final_orbit_error_m": orbit_err.tolist(),
        "final_order_parameter": float(
            np.abs(np.mean(np.exp(1j * (np.angle(p - geom.orbit_center)))))
        ),
        "safety_filter": filt_summary,
        "membership_events": [e.as_dict() for e in loop.events if e.kind in MEMBERSHIP_EVENTS],
        "cancelled": cancelled,
    }
    ok = all(it.ok for it in items if not it.advisory) and not cancelled
    return PreflightReport(ok, items, t_end, crossed_at, stop_at, stop_reason, rec, summary)


class _Separation:
    """Closest approach of two robot centres over the simulated loop, and the first contact
    (centres closer than ``contact`` = twice the body radius) [m, s]."""

    def __init__(self, contact: float):
        self.contact = contact
        self.d, self.t, self.pair = math.inf, None, None
        self.first_t, self.first_pair = None, None

    def update(self, x: np.ndarray, y: np.ndarray, t: float) -> None:
        pr = min_pair_distance(np.asarray(x, float), np.asarray(y, float))
        d = float(pr.distance_m)
        if d < self.d:
            self.d, self.t, self.pair = d, t, (int(pr.i), int(pr.j))
        if self.first_t is None and d < self.contact:
            self.first_t, self.first_pair = t, (int(pr.i), int(pr.j))

    def item(self, names: list[str], profile: RobotProfile) -> CheckItem:
        title = f"robot separation (bodies, radius {profile.radius_m:g} m)"
        if self.pair is None:
            return CheckItem(title, True, "one robot: no pair")
        a, b = names[self.pair[0]], names[self.pair[1]]
        closest = (
            f"robots {a} and {b}: centres {self.d:.4g} m apart at t = {self.t:.2f} s "
            f"(body gap {self.d - self.contact:+.4g} m)"
        )
        if profile.radius_m <= 0:
            return CheckItem(
                "robot separation",
                True,
                f"robot profile {profile.name!r} has no radius_m (body radius [m]): contact "
                f"not judged; closest {closest}",
                advisory=True,
            )
        if self.first_t is None:
            return CheckItem(
                title,
                True,
                f"no contact (centres >= 2*radius = {self.contact:.4g} m); closest {closest}",
                self.d - self.contact,
            )
        fa, fb = names[self.first_pair[0]], names[self.first_pair[1]]
        return CheckItem(
            title,
            False,
            f"the robots COLLIDE: {fa} and {fb} first touch at t = {self.first_t:.2f} s "
            f"(centres closer than 2*radius = {self.contact:.4g} m); closest "
            f"{closest}; the paper's theorems keep only the geofence, not the robots apart",
            self.d - self.contact,
        )

    def summary(self, names: list[str]) -> dict:
        def nm(pair):
            return None if pair is None else [names[pair[0]], names[pair[1]]]

        return {
            "min_pair_distance_m": self.d,
            "min_pair_distance_time": self.t,
            "min_pair_distance_robots": nm(self.pair),
            "first_contact_time": self.first_t,
            "first_contact_robots": nm(self.first_pair),
        }


def _safety_reason(m: dict, s: SafetyConfig, names: list[str], x=None, y=None) -> str:
    """Why the live safety layer would stop all robots at this tick ("" if it would not): the
    first of :func:`~mobius_formation.robot.loop.stop_reasons` (the loop's own rules) on the
    tick's margins and, with ``min_separation_m``, the measured centres ``x, y`` [m]."""
    reasons = stop_reasons(m, s, names, x, y)
    if not reasons:
        return ""
    name, why, _ = reasons[0]
    return why if why.startswith("robots ") else f"robot {name}: {why}"


def format_report(problem: Problem, rep: PreflightReport) -> str:
    """The checklist as text."""
    s = rep.summary
    head = (
        f"pre-flight: scenario {problem.name}, {problem.n} robots, profile "
        f"{s.get('profile', {}).get('name', '?')}, {s.get('rate_hz', '?')} Hz sampled-data "
        f"loop, horizon {s.get('duration_s', '?')} s"
    )
    lines = [head] + [it.line() for it in rep.items]
    lines.append("verdict: " + ("GO" if rep.ok else "NO-GO (see FAIL lines)"))
    return "\n".join(lines)


def clopper_pearson_upper(failures: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper bound on a failure probability.

    The largest ``p`` with ``P(X <= failures) >= 1 - confidence`` for ``X ~ Binomial(trials,
    p)``: the ``confidence`` quantile of ``Beta(failures + 1, trials - failures)`` (1 when
    every trial failed).  With no failure it is ``1 - (1 - confidence) ** (1 / trials)``.
    """
    from scipy.stats import beta

    if trials <= 0:
        return 1.0
    if failures >= trials:
        return 1.0
    return float(beta.ppf(confidence, failures + 1, trials - failures))


def fault_tightened_filter(filt: SafetyFilter, faults, profile: RobotProfile) -> SafetyFilter:
    """The safety filter's floors widened by the fault model's bounds.

    * body clearance floor ``+ 3 pose_sigma_m`` (a measured centre is off by more than that
      along the wall's normal with probability 0.13 %);
    * separation floor ``+ 3 sqrt(2) pose_sigma_m`` (the difference of two robots' errors
      along the line between them has standard deviation ``sqrt(2) pose_sigma_m``);
    * latency bound ``cmd_latency_s + cmd_jitter_s + pose_delay_s + late_tick_max_s`` (the
      oldest a pose can be when its command acts), if larger than the filter's own.

    The filter itself is not changed (its public :class:`SafetyFilter` fields only).
    """
    if faults is None or not faults.any:
        return filt
    three = 3.0 * faults.pose_sigma_m
    sep = filt.min_separation_m
    if sep is None:
        sep = 2 * profile.radius_m + 0.02
    lat = faults.cmd_latency_s + faults.cmd_jitter_s + faults.pose_delay_s
    lat += faults.late_tick_max_s if faults.late_tick_probability > 0 else 0.0
    return dataclasses.replace(
        filt,
        min_body_clearance_m=filt.min_body_clearance_m + three,
        min_separation_m=sep + math.sqrt(2.0) * three,
        latency_s=max(filt.latency_s, lat),
    )


#: The checklist items of the Monte-Carlo pre-flight (the scalar pre-flight's, per episode).
MC_ITEMS = (
    "forward speed within the limit",
    "turn rate within the limit",
    "wheel speeds within the limit",
    "barrier |E_k| < delta_T kept (sampled loop)",
    "speed barrier |s~_k| < delta_S kept",
    "inside the geofence (robot centre)",
    "inside the geofence (robot body)",
    "robot separation (bodies)",
    "no safety stop expected",
)


def episode_failures(out, profile: RobotProfile, safety: SafetyConfig) -> dict[str, np.ndarray]:
    """Per checklist item, which episodes of a :class:`~mobius_formation.sim.sampled.
    SampledOutcome` fail it (bool arrays ``(B,)``), by the scalar pre-flight's rules."""
    P = profile
    fail = {
        MC_ITEMS[0]: ~(out.max_v <= P.v_max),
        MC_ITEMS[1]: ~(out.max_omega <= P.omega_max),
        MC_ITEMS[2]: ~(out.max_wheel <= P.wheel_speed_max),
        MC_ITEMS[3]: ~np.isnan(out.crossed_at),
        MC_ITEMS[4]: ~(out.max_speed_error_ratio < 1.0),
        MC_ITEMS[5]: ~(out.min_fence_clearance_m > 0),
        MC_ITEMS[6]: ~(out.min_fence_clearance_m - P.radius_m > 0),
        MC_ITEMS[7]: (
            out.min_pair_distance_m < contact_distance(P.radius_m)
            if P.radius_m > 0
            else np.zeros(out.crossed_at.shape, dtype=bool)
        ),
        MC_ITEMS[8]: ~(
            (out.min_D_ratio_measured >= safety.min_barrier_margin)
            & (out.min_fence_clearance_measured_m >= safety.min_fence_clearance_m)
            & (out.max_speed_error_ratio_measured < safety.max_speed_error_ratio)
        ),
    }
    return fail


@dataclass
class MonteCarloReport:
    """Outcome of :func:`monte_carlo_preflight`.

    Attributes
    ----------
    ok : bool
        GO: the start is feasible and every item's upper bound is below ``max_risk``.
    trials, seed : int
        Episodes ``seed, seed + 1, ..., seed + trials - 1`` (each one's fault seed).
    max_risk : float
    items : list of dict
        Per checklist item: ``name``, ``failures``, ``upper_95`` (one-sided Clopper-Pearson),
        ``ok`` and the seed of its first failing episode (or None).
    worst : dict
        The episode with the smallest barrier margin (earliest crossing first): ``seed``,
        ``time_s``, ``robot``, ``min_D_ratio``, ``crossed_at``, the items it fails.
    episodes : dict of ndarray
        Per-episode numbers (``seed`` and the :class:`SampledOutcome` columns).
    feasible : CheckItem
    faults : dict
    """

    ok: bool
    trials: int
    seed: int
    max_risk: float
    items: list[dict]
    worst: dict
    episodes: dict
    feasible: CheckItem
    faults: dict
    summary: dict = field(default_factory=dict)


def monte_carlo_preflight(
    problem: Problem,
    profile: RobotProfile,
    rate_hz: float,
    faults,
    trials: int,
    seed: int = 0,
    *,
    duration: float | None = None,
    max_risk: float = 0.01,
    safety: SafetyConfig | None = None,
    substeps: int = 10,
    names: list[str] | None = None,
    batch: int = 250,
    on_progress=None,
    safety_filter: SafetyFilter | None = None,
) -> MonteCarloReport:
    """``trials`` Monte-Carlo episodes of the pre-flight under a lab's faults, vectorised.

    Episode ``e`` starts from the scenario's initial state with the fault seed ``seed + e``
    and runs through :func:`~mobius_formation.sim.sampled.sampled_batch` (the same loop as
    :func:`preflight`, which ``tests/test_faults.py`` ties to it number for number):
    ``preflight(..., fleet_options=FleetOptions(faults=faults, seed=seed + e,
    cmd_timeout_s=1e9))`` re-runs one episode.  Per checklist item the report counts the
    failing episodes and bounds the item's failure probability from above (one-sided 95 %
    Clopper-Pearson, :func:`clopper_pearson_upper`); GO when every bound is below
    ``max_risk``.

    Parameters
    ----------
    problem : Problem
    profile : RobotProfile
    rate_hz : float
    faults : FaultModel
    trials : int
        Number of episodes (>= 1).
    seed : int
        Fault seed of the first episode.
    duration : float or None
        Horizon [s] (default ``problem.t_final``).
    max_risk : float
        Threshold on every item's upper bound, in ``(0, 1)``.
    safety : SafetyConfig or None
        The run's stop thresholds (for "no safety stop expected").
    substeps : int
    names : list of str or None
    batch : int
        Episodes per vectorised batch (memory).
    on_progress : callable or None
        Called with a message after each batch.
    safety_filter : SafetyFilter or None
        Run every episode through the QP safety filter, its floors widened by the faults'
        bounds (:func:`fault_tightened_filter`, as :func:`preflight` does); the report's
        ``summary["safety_filter"]`` then counts its interventions over the episodes.

    Returns
    -------
    MonteCarloReport
    """
    from mobius_formation.sim.sampled import sampled_batch

    if not (isinstance(trials, int) and trials >= 1):
        raise ValueError(f"trials: must be an integer >= 1, got {trials!r}")
    if not (isinstance(max_risk, int | float) and 0 < max_risk < 1):
        raise ValueError(f"max_risk: must be in (0, 1), got {max_risk!r}")
    faults.check_rate(rate_hz)
    n = problem.n
    names = names or [f"r{k}" for k in range(n)]
    safety = safety or SafetyConfig()
    init = problem.initial
    rep0 = check_feasibility(problem)
    feasible = CheckItem(
        "initial states in W_delta (Remark after Theorem 4)",
        rep0.ok,
        "all robots feasible" if rep0.ok else "; ".join(rep0.violations),
    )
    seeds = seed + np.arange(trials, dtype=np.int64)
    filt = None
    if safety_filter is not None:
        filt = fault_tightened_filter(safety_filter, faults, profile)
    cols: dict[str, list] = {}
    fails: dict[str, list] = {k: [] for k in MC_ITEMS}
    if rep0.ok:
        for b0 in range(0, trials, batch):
            sb = seeds[b0 : b0 + batch]
            B = sb.size
            out = sampled_batch(
                problem,
                np.tile(init.x, (B, 1)),
                np.tile(init.y, (B, 1)),
                np.tile(init.theta, (B, 1)),
                profile,
                rate_hz,
                duration,
                v0=np.tile(init.v, (B, 1)),
                substeps=substeps,
                faults=faults,
                seeds=sb,
                safety_filter=filt,
            )
            for k, v in out.as_columns().items():
                cols.setdefault(k, []).append(np.asarray(v))
            for k, v in episode_failures(out, profile, safety).items():
                fails[k].append(v)
            if on_progress is not None:
                on_progress(f"pre-flight Monte Carlo: {b0 + B} of {trials} episodes")
    episodes = {"seed": seeds, **{k: np.concatenate(v) for k, v in cols.items()}}
    items = []
    for name in MC_ITEMS:
        f = np.concatenate(fails[name]) if fails[name] else np.ones(trials, dtype=bool)
        k = int(f.sum())
        ub = clopper_pearson_upper(k, trials)
        items.append(
            {
                "name": name,
                "failures": k,
                "trials": trials,
                "upper_95": ub,
                "ok": ub < max_risk,
                "first_failing_seed": int(seeds[np.argmax(f)]) if k else None,
            }
        )
        episodes["fail: " + name] = f
    worst: dict = {}
    if rep0.ok:
        crossed = episodes["crossed_at"]
        key = np.where(np.isnan(crossed), np.inf, crossed)
        order = np.lexsort((key, episodes["min_D_ratio"]))  # lowest margin, earliest crossing
        if np.isfinite(key).any():
            e = int(np.argmin(key))  # a crossing is worse than any margin
        else:
            e = int(order[0])
        worst = {
            "seed": int(seeds[e]),
            "time_s": float(crossed[e] if np.isfinite(key[e]) else episodes["min_D_time"][e]),
            "robot": names[int(episodes["min_D_robot"][e])],
            "min_D_ratio": float(episodes["min_D_ratio"][e]),
            "crossed_at": None if not np.isfinite(key[e]) else float(crossed[e]),
            "fails": [it["name"] for it in items if episodes["fail: " + it["name"]][e]],
        }
    ok = rep0.ok and all(it["ok"] for it in items)
    return MonteCarloReport(
        ok,
        trials,
        int(seed),
        float(max_risk),
        items,
        worst,
        episodes,
        feasible,
        faults.summary(),
        {
            "rate_hz": rate_hz,
            "duration_s": problem.t_final if duration is None else duration,
            **({} if filt is None else {"safety_filter": _mc_filter_summary(filt, episodes)}),
        },
    )


def _mc_filter_summary(filt: SafetyFilter, ep: dict) -> dict:
    """The filter's settings (fault-widened) and its counts over the episodes."""
    if "filter_ticks" not in ep:  # infeasible start: nothing ran
        return filt.summary()
    return {
        **filt.summary(),
        "episodes_with_intervention": int((ep["filter_ticks"] > 0).sum()),
        "ticks_with_intervention": int(ep["filter_ticks"].sum()),
        "infeasible_ticks": int(ep["filter_infeasible_ticks"].sum()),
        "longest_infeasible_run": int(ep["filter_infeasible_run"].max(initial=0)),
        "fallback_ticks": int(ep["filter_fallback_ticks"].sum()),
        "standstill_escapes": int(ep["filter_escapes"].sum()),
        "speed_state_clamps": int(ep["filter_clamps"].sum()),
    }


def format_monte_carlo(problem: Problem, rep: MonteCarloReport) -> str:
    """The Monte-Carlo checklist as text."""
    f = rep.faults
    lines = [
        f"pre-flight Monte Carlo: scenario {problem.name}, {problem.n} robots, "
        f"{rep.summary.get('rate_hz')} Hz, horizon {rep.summary.get('duration_s')} s, "
        f"{rep.trials} episodes (seeds {rep.seed} .. {rep.seed + rep.trials - 1}), faults "
        f"{f.get('name')!r}: "
        + ", ".join(f"{k} = {v:g}" for k, v in f.items() if k != "name" and v),
        rep.feasible.line(),
    ]
    sf = rep.summary.get("safety_filter")
    if sf is not None:
        lines.append(
            f"safety filter (floors widened by the faults: body {sf['min_body_clearance_m']:.4g}"
            f" m, separation {sf['min_separation_m']:.4g} m, latency {sf['latency_s']:.4g} s): "
            + (
                f"intervened in {sf['episodes_with_intervention']} of {rep.trials} episodes, "
                f"{sf['ticks_with_intervention']} ticks, {sf['infeasible_ticks']} infeasible "
                f"(longest run {sf['longest_infeasible_run']}), {sf['fallback_ticks']} stops, "
                f"{sf['standstill_escapes']} standstill escapes"
                if "ticks_with_intervention" in sf
                else "not run"
            )
        )
    for it in rep.items:
        tag = "PASS" if it["ok"] else "FAIL"
        first = (
            "" if it["first_failing_seed"] is None else f"; first seed {it['first_failing_seed']}"
        )
        lines.append(
            f"[{tag}] {it['name']}: {it['failures']} of {it['trials']} episodes failed; "
            f"P(failure) <= {it['upper_95']:.3g} (one-sided 95 % Clopper-Pearson) vs "
            f"max risk {rep.max_risk:g}{first}"
        )
    w = rep.worst
    if w:
        what = (
            f"crossed at t = {w['crossed_at']:.3f} s"
            if w["crossed_at"] is not None
            else (f"min D/delta_T^2 = {w['min_D_ratio']:.3g} at t = {w['time_s']:.2f} s")
        )
        lines.append(
            f"worst episode: seed {w['seed']}, robot {w['robot']}, {what}"
            + (f"; fails: {', '.join(w['fails'])}" if w["fails"] else "")
        )
    lines.append("verdict: " + ("GO" if rep.ok else "NO-GO (see FAIL lines)"))
    return "\n".join(lines)

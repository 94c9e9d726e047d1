"""The Monte-Carlo pre-flight under a lab's faults: ``python -m bench faults [part] [options]``.

Parts (each writes its own section of bench/RESULTS.md; numbers live there only):

* ``mc SCENARIO`` -- ``--trials`` episodes (default 500) of the pre-flight with the
  ``khepera-mocap-lab`` faults through the vectorised loop: the report's counts and bounds;
  then the worst episodes (lowest barrier margin) and each failing item's first episode re-run
  one at a time through the scalar :func:`~mobius_formation.robot.preflight.preflight`
  (``ControlLoop`` + ``FleetModel``), every item's verdict and the margins compared; the time
  per episode of both (ratio measured in the same run).
* ``filter-mc SCENARIO`` -- what the safety filter costs in convergence under the faults:
  ``--trials`` episodes (the same fault seeds) through the vectorised loop without and with
  the filter (floors widened by the fault bounds, as ``preflight --trials --safety-filter``):
  converged share, median and worst time to converge, contacts, crossings, interventions.
* ``sweep SCENARIO --vary noise|slip`` -- the same at noise levels ``sigma`` (position, with
  the yaw noise scaled as in the lab profile: 0.5 deg per mm; the slip set by ``--slip``) or at
  slip levels, ``--sweep-trials`` episodes (default 300, the fewest for which no failure
  bounds the risk below 1 %) over ``--horizon`` seconds: where GO turns NO-GO.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import time

import numpy as np

from bench._common import Report, commit, utc_date
from bench._common import load_average as _load


def _head(out, what: str) -> None:
    out(f"date: {utc_date()}; commit {commit()}; {what}")
    out(f"load average at start: {_load()} ({os.cpu_count()} cores)")


def _scalar(problem, profile, fm, seed: int, duration):
    from mobius_formation.robot.fleet import FleetOptions
    from mobius_formation.robot.preflight import preflight

    return preflight(
        problem,
        profile,
        50.0,
        duration,
        fleet_options=FleetOptions(faults=fm, seed=seed, cmd_timeout_s=1e9),
    )


def _item_flags(rep) -> dict[str, bool]:
    """The scalar report's verdict per Monte-Carlo item name (True = failed)."""
    from mobius_formation.robot.preflight import MC_ITEMS

    out = {}
    for name in MC_ITEMS:
        key = name.replace(" (robot body)", "").replace(" (bodies)", "")
        hit = [it for it in rep.items[1:] if it.name.split(" (radius")[0].startswith(key)]
        if name.endswith("(robot body)"):
            hit = [it for it in rep.items if it.name.startswith("inside the geofence (robot body")]
        elif name.startswith("inside the geofence (robot centre)"):
            hit = [it for it in rep.items if it.name == name]
        out[name] = not hit[0].ok
    return out


def mc(scenario: str, trials: int, seed: int, reruns: int, duration, lines) -> None:
    from mobius_formation.config.faults import KHEPERA_MOCAP_LAB
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.robot.preflight import format_monte_carlo, monte_carlo_preflight

    out = Report(lines).out

    p = load_scenario(scenario)
    _head(
        out,
        f"command: python -m bench faults mc {scenario} --trials {trials} --seed {seed}"
        + (f" --horizon {duration:g}" if duration else ""),
    )
    t0 = time.perf_counter()
    rep = monte_carlo_preflight(
        p, KHEPERA4, 50.0, KHEPERA_MOCAP_LAB, trials, seed, duration=duration
    )
    t_mc = time.perf_counter() - t0
    for s in format_monte_carlo(p, rep).splitlines():
        out(s)
    ep = rep.episodes
    crossed = ep["crossed_at"]
    out(
        f"episodes crossed (loop left the barrier's domain): {int(np.isfinite(crossed).sum())}"
        + (
            f", at t = {np.nanmin(crossed):.2f} .. {np.nanmax(crossed):.2f} s"
            if np.isfinite(crossed).any()
            else ""
        )
        + f"; min D/delta_T^2 over episodes {ep['min_D_ratio'].min():.4g} .. "
        f"{ep['min_D_ratio'].max():.4g}; min body clearance {ep['min_body_clearance_m'].min():.4g}"
        f" m; min centre distance {ep['min_pair_distance_m'].min():.4g} m"
    )
    # the worst episodes and each failing item's first, one at a time through the scalar loop
    key = np.where(np.isfinite(crossed), -1e9 + crossed, ep["min_D_ratio"])
    pick = [int(i) for i in np.argsort(key)[:reruns]]
    for it in rep.items:
        if it["first_failing_seed"] is not None:
            e = int(it["first_failing_seed"] - seed)
            if e not in pick:
                pick.append(e)
    out(f"re-run through the scalar preflight (ControlLoop + FleetModel), {len(pick)} episodes:")
    agree, t_sc = 0, 0.0
    for e in pick:
        s = int(ep["seed"][e])
        t1 = time.perf_counter()
        one = _scalar(p, KHEPERA4, KHEPERA_MOCAP_LAB, s, duration)
        t_sc += time.perf_counter() - t1
        flags = _item_flags(one)
        same = all(flags[n] == bool(ep["fail: " + n][e]) for n in flags)
        agree += same
        sc = one.summary
        ca = "none" if sc.get("crossed_at") is None else f"{sc['crossed_at']:.3f}"
        cb = "none" if not np.isfinite(crossed[e]) else f"{crossed[e]:.3f}"
        out(
            f"  seed {s}: items {'agree' if same else 'DIFFER'}; crossed at {ca} vs {cb} s; "
            f"min D/dT^2 {sc['min_D_ratio']:.6g} vs {ep['min_D_ratio'][e]:.6g}; min centre "
            f"clearance {sc['min_fence_clearance_m']:.6g} vs {ep['min_fence_clearance_m'][e]:.6g}"
            f" m; min distance {sc['min_pair_distance_m']:.6g} vs "
            f"{ep['min_pair_distance_m'][e]:.6g} m"
        )
    out(f"verdicts agree on {agree} of {len(pick)} re-run episodes")
    per_mc = t_mc / trials
    per_sc = t_sc / max(len(pick), 1)
    out(
        f"time: vectorised {t_mc:.1f} s for {trials} episodes = {per_mc:.3f} s/episode; scalar "
        f"{per_sc:.2f} s/episode (the re-runs; crossing episodes stop early in both); ratio "
        f"{per_sc / per_mc:.1f}x; load average at end: {_load()}"
    )


def sweep(scenario: str, trials: int, seed: int, duration, vary: str, values, slip, lines):
    from mobius_formation.config.faults import KHEPERA_MOCAP_LAB
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.robot.preflight import monte_carlo_preflight

    out = Report(lines).out

    p = load_scenario(scenario)
    _head(
        out,
        f"command: python -m bench faults sweep {scenario} --vary {vary} --sweep-trials {trials}"
        f" --seed {seed} --horizon {duration:g} --values {','.join(f'{s:g}' for s in values)}"
        + (f" --slip {slip:g}" if vary == "noise" else ""),
    )
    base = KHEPERA_MOCAP_LAB.replace(slip=slip) if vary == "noise" else KHEPERA_MOCAP_LAB
    out(
        "base: khepera-mocap-lab (20 +/- 10 ms latency) with "
        + (
            f"slip {slip:g} and the pose noise swept: sigma mm position, 0.5 deg yaw per mm"
            if vary == "noise"
            else "1 mm / 0.5 deg noise and the wheel slip swept [%]"
        )
        + "; GO = every item's 95 % upper bound < 0.01"
    )
    for val in values:
        if vary == "noise":
            fm = base.replace(
                pose_sigma_m=val * 1e-3, yaw_sigma_rad=math.radians(0.5 * val), name=f"s{val:g}"
            )
            label = f"sigma {val:g} mm"
        else:
            fm = base.replace(slip=val / 100.0, name=f"slip{val:g}")
            label = f"slip {val:g} %"
        t0 = time.perf_counter()
        rep = monte_carlo_preflight(p, KHEPERA4, 50.0, fm, trials, seed, duration=duration)
        el = time.perf_counter() - t0
        fails = ", ".join(f"{it['name']}: {it['failures']}" for it in rep.items if it["failures"])
        worst_ub = max(it["upper_95"] for it in rep.items)
        ep = rep.episodes
        out(
            f"{label}: {'GO' if rep.ok else 'NO-GO'}; largest bound {worst_ub:.4f}; "
            f"failures: {fails or 'none'}; min D/dT^2 {ep['min_D_ratio'].min():.4g}, min body "
            f"clearance {ep['min_body_clearance_m'].min():.4g} m, min centre distance "
            f"{ep['min_pair_distance_m'].min():.4g} m ({el:.0f} s)"
        )


_FLEET = """
import sys
from mobius_formation.cli.robots import _setup, _topics
from mobius_formation.config.faults import get_faults
from mobius_formation.robot.fleet import FleetOptions
from mobius_formation.robot.runner import run_fleet
scenario, faults, seed, duration, log = sys.argv[1:6]
problem, profile, names = _setup(scenario, "khepera4", None)
topics = _topics(names, "vrpn_client_ros", None, "/{name}/cmd_vel", None)
opts = FleetOptions(faults=get_faults(faults), seed=int(seed), fault_rate_hz=50.0)
run_fleet(problem, "ros2", names, topics, profile, physics_rate_hz=500.0, options=opts,
          duration=float(duration), log_path=log, lockstep_rate_hz=50.0)
"""


def dds(scenario: str, seed: int, duration: float, lines) -> None:
    """One episode through ``fleet-sim`` (the faulty :class:`FleetModel`, 500 Hz physics: the
    pre-flight's 10 substeps per 50-Hz tick) and ``robots`` lock-stepped over Cyclone DDS,
    against the scalar pre-flight of the same seed (the fleet's true poses at 10 Hz)."""
    import json
    import sys
    import tempfile
    from pathlib import Path

    from mobius_formation.config.faults import KHEPERA_MOCAP_LAB
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario

    out = Report(lines).out

    _head(
        out,
        f"command: python -m bench faults dds {scenario} --seed {seed} --horizon {duration:g}",
    )
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ)
    env["CYCLONEDDS_URI"] = (root / "config" / "cyclonedds-loopback.xml").as_uri()
    env["ROS_DOMAIN_ID"] = str(150 + os.getpid() % 50)
    env["PYTHONPATH"] = str(root / "src")
    tmp = Path(tempfile.mkdtemp(prefix="bench-faults-dds-"))
    log = tmp / "fleet.json"
    t0 = time.perf_counter()
    fleet = subprocess.Popen(
        [sys.executable, "-c", _FLEET, scenario, "khepera-mocap-lab", str(seed),
         str(duration + 1.0), str(log)],
        env=env, stdout=subprocess.DEVNULL, stderr=open(tmp / "fleet.err", "w"),
    )  # fmt: skip
    ctl = subprocess.run(
        [sys.executable, "-c", "from mobius_formation.cli import _entry; _entry()", "robots",
         scenario, "--lockstep", "--force", "--duration", str(duration), "--wait", "120",
         "--record", str(tmp / "rec")], env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    fleet.terminate()  # the controller has finished: stop the fleet (it writes its log)
    fleet.wait(timeout=600)
    t_dds = time.perf_counter() - t0
    out(f"robots exit {ctl.returncode}: {ctl.stdout.strip().splitlines()[0][:160]}")
    traj = json.loads(log.read_text())["trajectory"]
    p = load_scenario(scenario)
    t1 = time.perf_counter()
    one = _scalar(p, KHEPERA4, KHEPERA_MOCAP_LAB, seed, duration)
    t_sc = time.perf_counter() - t1
    a = one.recorder.tick_arrays()
    tk = np.asarray(a["t"])
    worst, dmin_f, dmin_p, n_cmp = 0.0, np.inf, np.inf, 0
    for row in traj:
        t = row[0]
        i = int(round(t * 50.0))
        if abs(i / 50.0 - t) > 1e-9 or i >= tk.size:
            continue
        xf, yf = np.asarray(row[2]), np.asarray(row[3])
        xp, yp = a["x"][i], a["y"][i]
        worst = max(worst, float(np.max(np.hypot(xf - xp, yf - yp))))
        zf, zp = xf + 1j * yf, xp + 1j * yp
        iu = np.triu_indices(zf.size, 1)
        dmin_f = min(dmin_f, float(np.abs(zf[:, None] - zf[None])[iu].min()))
        dmin_p = min(dmin_p, float(np.abs(zp[:, None] - zp[None])[iu].min()))
        n_cmp += 1
    out(
        f"seed {seed}: {n_cmp} poses compared (10 Hz, true poses of fleet-sim vs the scalar "
        f"pre-flight's): largest position difference {worst:.3g} m; closest centres at those "
        f"samples {dmin_f:.6g} m (DDS) vs {dmin_p:.6g} m (pre-flight); pre-flight closest over "
        f"every substep {one.summary['min_pair_distance_m']:.6g} m, verdict "
        f"{'GO' if one.ok else 'NO-GO'}; time {t_dds:.0f} s over DDS vs {t_sc:.0f} s scalar"
    )


def filter_cost(scenario: str, seed: int, duration: float, lines) -> None:
    """One episode without and with the safety filter (floors widened by the fault bounds,
    :func:`~mobius_formation.robot.preflight.fault_tightened_filter`): the verdicts, the
    closest approach and the time to converge (the package's rule on the ticks)."""
    from mobius_formation.analysis.convergence import orbit_period
    from mobius_formation.config.faults import KHEPERA_MOCAP_LAB
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.robot.fleet import FleetOptions
    from mobius_formation.robot.preflight import preflight
    from mobius_formation.sim.safety_filter import SafetyFilter
    from mobius_formation.sim.sampled import convergence_criteria, convergence_time

    out = Report(lines).out

    _head(out, f"command: python -m bench faults filter {scenario} --seed {seed} "
               f"--horizon {duration:g}")  # fmt: skip
    p = load_scenario(scenario)
    g = p.geometry
    target = 1.0 if p.gains.K < 0 else 0.0
    for label, f in (("no filter", None), ("safety filter (fault-widened floors)", SafetyFilter())):
        t0 = time.perf_counter()
        rep = preflight(
            p, KHEPERA4, 50.0, duration,
            fleet_options=FleetOptions(faults=KHEPERA_MOCAP_LAB, seed=seed, cmd_timeout_s=1e9),
            safety_filter=f,
        )  # fmt: skip
        el = time.perf_counter() - t0
        a = rep.recorder.tick_arrays()
        good, _, _ = convergence_criteria(
            g, a["x"], a["y"], a["v_state"], a["yaw"], target, 0.05, 0.01, p.phase_offsets
        )
        ttc = convergence_time(a["t"], good[:, None], orbit_period(g.sigma, p.gains.s_d))[0]
        sm = rep.summary
        fl = sm.get("safety_filter") or {}
        floors = (
            f"; floors body {fl.get('min_body_clearance_m', 0):.4g} m, separation "
            f"{fl.get('min_separation_m', 0):.4g} m, latency {fl.get('latency_s', 0):.3g} s, "
            f"{fl.get('interventions', 0)} interventions ({fl.get('infeasible', 0)} infeasible)"
            if f is not None
            else ""
        )
        out(
            f"seed {seed}, {label}: {'GO' if rep.ok else 'NO-GO'}; closest centres "
            f"{sm['min_pair_distance_m']:.4g} m, min body clearance "
            f"{sm['min_fence_clearance_m'] - KHEPERA4.radius_m:.4g} m, min D/dT^2 "
            f"{sm['min_D_ratio']:.4g}; converged at "
            f"{'never' if not np.isfinite(ttc) else f'{ttc:.1f} s'}{floors} ({el:.0f} s)"
        )


def filter_mc(scenario: str, trials: int, seed: int, duration, lines) -> None:
    """``trials`` faulted episodes without and with the filter, side by side."""
    from mobius_formation.analysis.separation import contact_distance
    from mobius_formation.config.faults import KHEPERA_MOCAP_LAB
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario
    from mobius_formation.robot.preflight import fault_tightened_filter
    from mobius_formation.sim.safety_filter import SafetyFilter
    from mobius_formation.sim.sampled import sampled_batch

    out = Report(lines).out

    p = load_scenario(scenario)
    T = p.t_final if duration is None else duration
    _head(out, f"command: python -m bench faults filter-mc {scenario} --trials {trials} "
               f"--seed {seed} --horizon {T:g}")  # fmt: skip
    fm = KHEPERA_MOCAP_LAB
    filt = fault_tightened_filter(SafetyFilter(), fm, KHEPERA4)
    out(f"faults {fm.name!r}, 50 Hz, Khepera IV, 10 substeps, horizon {T:g} s, seeds "
        f"{seed}..{seed + trials - 1}; filter floors body {filt.min_body_clearance_m:.4g} m, "
        f"separation {filt.min_separation_m:.4g} m, latency {filt.latency_s:.3g} s")  # fmt: skip
    i = p.initial
    B = trials
    seeds = seed + np.arange(B)
    tile = lambda a: np.tile(a, (B, 1))  # noqa: E731
    contact = contact_distance(KHEPERA4.radius_m)
    for label, f in (("no filter", None), ("safety filter", filt)):
        t0, c0 = time.perf_counter(), time.process_time()
        o = sampled_batch(
            p, tile(i.x), tile(i.y), tile(i.theta), KHEPERA4, 50.0, T, v0=tile(i.v),
            substeps=10, faults=fm, seeds=seeds, safety_filter=f,
        )  # fmt: skip
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        ttc = o.time_to_converge
        conv = np.isfinite(ttc)
        inter = "" if f is None else (
            f"; interventions in {int((o.filter_ticks > 0).sum())} episodes "
            f"({int(o.filter_ticks.sum())} ticks), infeasible ticks "
            f"{int(o.filter_infeasible_ticks.sum())} (longest run "
            f"{int(o.filter_infeasible_run.max())})"
        )  # fmt: skip
        out(
            f"{label:<14}: converged {int(conv.sum())}/{B}, time to converge median "
            f"{np.median(ttc[conv]) if conv.any() else np.nan:.1f} s, worst "
            f"{ttc[conv].max() if conv.any() else np.nan:.1f} s; contact (< {contact:.2f} m) in "
            f"{int((o.min_pair_distance_m < contact).sum())}, closest centres "
            f"{o.min_pair_distance_m.min():.4f} m; crossed/stopped "
            f"{int(np.isfinite(o.crossed_at).sum())}; min body clearance "
            f"{(o.min_fence_clearance_m - KHEPERA4.radius_m).min():.4f} m{inter} "
            f"(wall {wall:.0f} s, cpu {cpu:.0f} s)"
        )


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench faults")
    ap.add_argument("part", choices=["mc", "sweep", "dds", "filter", "filter-mc"])
    ap.add_argument("scenario")
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--sweep-trials", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reruns", type=int, default=5)
    ap.add_argument("--horizon", type=float, default=None)
    ap.add_argument("--vary", choices=["noise", "slip"], default="noise")
    ap.add_argument("--values", default="1,4,16,32,64", help="sigma [mm] or slip [%%]")
    ap.add_argument("--slip", type=float, default=0.0, help="base slip of a noise sweep")
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    lines: list[str] = []
    if a.part == "mc":
        mc(a.scenario, a.trials, a.seed, a.reruns, a.horizon, lines)
    elif a.part == "dds":
        dds(a.scenario, a.seed, a.horizon or 30.0, lines)
    elif a.part == "filter":
        filter_cost(a.scenario, a.seed, a.horizon or 120.0, lines)
    elif a.part == "filter-mc":
        filter_mc(a.scenario, a.trials, a.seed, a.horizon, lines)
    else:
        vals = [float(s) for s in a.values.split(",")]
        sweep(a.scenario, a.sweep_trials, a.seed, a.horizon or 30.0, a.vary, vals, a.slip, lines)
    if not a.no_write:
        what = f"sweep {a.vary}" if a.part == "sweep" else a.part
        Report(lines).write(f"## Fault-model pre-flight: {what} {os.path.basename(a.scenario)}")

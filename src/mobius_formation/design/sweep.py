"""Parameter sweeps: many runs from a sweep file, locally or on a Dask cluster, resumable.

A sweep file (TOML) names a base scenario and what to vary::

    name = "rect-gains"
    scenario = "arena-rectangle.toml"   # path (relative to this file) or built-in name
    replicates = 20                     # start sets per parameter combination
    seed = 2026                         # run i draws from SeedSequence(seed, spawn_key=(i,))
    robot = "khepera4"                  # body radius, wheel base (body clearance, wheel speeds)
    engine = "batch"                    # "batch": compiled continuous-time engine;
                                        # "sampled": the pre-flight's sampled loop
    chunk_size = 50                     # runs per task (one Parquet part file per chunk)

    [grid]                              # Cartesian product; each value a list or a range
    "control.kappa1" = [0.004, 0.01, 0.02]
    "control.kappa2" = { start = 2.0, stop = 10.0, num = 5 }          # linspace
    "control.K" = { start = 0.01, stop = 0.1, num = 3, log = true }  # geomspace
    "agents.count" = [4, 5]
    "graph.kind" = ["ring", "complete"]
    "loop.rate_hz" = [50, 100]          # engine "sampled" only (also loop.latency_s)

    [loop]                              # engine "sampled": the loop's settings
    latency_s = 0.02
    safety_filter = true                # the QP safety filter (or a table of its settings,
                                        # e.g. { min_separation_m = 0.18 }); filter_* columns

    [starts]                            # initial states of every run
    kind = "random"                     # random feasible states inside W_delta ...
    error_fraction = 0.6                # ... |E| <= error_fraction delta_T
    speed_fraction = 0.6
    # kind = "measured"; noise_m = 0.01; noise_deg = 2.0  -> the scenario's own poses + noise

Grid keys are dotted paths of scenario fields (``geometry.*``, ``graph.*``, ``control.*``,
``simulation.*``, ``agents.count``) or ``loop.rate_hz`` / ``loop.latency_s``.  Run ``i`` is
combination ``i // replicates``, replicate ``i % replicates``; its random numbers come from
its own ``SeedSequence`` child, so results do not depend on chunking or on where a chunk runs.

Output folder (:func:`run_sweep`): ``manifest.json`` (the sweep, its hash, chunks), one
``parts/part-NNNNNN.parquet`` per finished chunk (written atomically: temporary file, then
rename), and at the end ``results.parquet`` + ``results.csv``: one row per run with the
parameters and the outcomes (:data:`OUTCOME_COLUMNS`).  Run it again after an interruption and
only the missing chunks are computed.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictBool, ValidationError

__all__ = [
    "SweepError",
    "SweepSpec",
    "load_sweep",
    "run_sweep",
    "run_chunk",
    "OUTCOME_COLUMNS",
    "parse_dask",
]

#: Per-run outcome columns (besides ``run``, ``combo``, ``replicate`` and the grid keys).
OUTCOME_COLUMNS = (
    "n",
    "status",
    "t_reached",
    "min_D_ratio",
    "min_fence_clearance_m",
    "min_body_clearance_m",
    "min_pair_distance_m",
    "min_pair_distance_time",
    "min_pair_distance_pair",
    "min_pair_gap_m",
    "max_speed_error_ratio",
    "peak_u",
    "peak_omega",
    "peak_v",
    "peak_wheel_speed",
    "time_to_converge",
    "final_q",
    "final_orbit_error_m",
    "filter_ticks",
    "filter_infeasible_ticks",
    "filter_infeasible_run",
    "filter_last_t",
    "filter_escapes",
)

_SCENARIO_TABLES = ("geometry", "graph", "control", "simulation")
_LOOP_KEYS = ("rate_hz", "latency_s")


class SweepError(ValueError):
    """Invalid sweep input; ``errors`` lists ``(field, message)`` pairs."""

    def __init__(self, errors: list[tuple[str, str]], source: str = "sweep"):
        self.errors = errors
        lines = "\n".join(f"  {f}: {m}" for f, m in errors)
        super().__init__(f"invalid sweep {source}:\n{lines}")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Range(_Strict):
    start: Annotated[float, Field(allow_inf_nan=False)]
    stop: Annotated[float, Field(allow_inf_nan=False)]
    num: Annotated[int, Field(ge=1, le=100_000)]
    log: bool = False

    def values(self) -> list[float]:
        if self.log:
            if not (self.start > 0 and self.stop > 0) and not (self.start < 0 and self.stop < 0):
                raise ValueError("a log range needs start and stop of the same sign, not 0")
            return np.geomspace(self.start, self.stop, self.num).tolist()
        return np.linspace(self.start, self.stop, self.num).tolist()


class Starts(_Strict):
    kind: Literal["random", "measured"] = "random"
    error_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.6
    speed_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.6
    noise_m: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    noise_deg: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0


class Loop(_Strict):
    rate_hz: Annotated[float, Field(gt=0, le=10_000)] = 50.0
    latency_s: Annotated[float, Field(ge=0, le=10)] = 0.0
    substeps: Annotated[int, Field(ge=1, le=100)] = 4
    # the QP safety filter in the loop: true (default settings, latency = latency_s) or a
    # table of SafetyFilter fields
    safety_filter: StrictBool | dict[str, Any] = False


def loop_filter(loop: dict):
    """The :class:`~mobius_formation.sim.safety_filter.SafetyFilter` of a sweep's ``[loop]``
    settings (``None`` without one); its latency defaults to ``loop.latency_s``."""
    from mobius_formation.sim.safety_filter import SafetyFilter

    sf = loop.get("safety_filter", False)
    if sf is False:
        return None
    kw = {} if sf is True else dict(sf)
    kw.setdefault("latency_s", float(loop["latency_s"]))
    return SafetyFilter(**kw)


class SweepSpec(_Strict):
    """A validated sweep file (see the module docstring)."""

    name: str = "sweep"
    scenario: str
    replicates: Annotated[int, Field(ge=1, le=10_000_000)] = 1
    seed: Annotated[int, Field(ge=0)] = 0
    robot: str = "khepera4"
    engine: Literal["batch", "sampled"] = "batch"
    chunk_size: Annotated[int, Field(ge=1, le=100_000)] = 50
    rtol: Annotated[float, Field(gt=0, lt=1e-2)] = 1e-8
    grid: dict[str, list[Any] | Range] = Field(default_factory=dict)
    starts: Starts = Starts()
    loop: Loop = Loop()


def _err_loc(loc: tuple) -> str:
    parts: list[str] = []
    for x in loc:
        if isinstance(x, int):
            parts[-1] = f"{parts[-1]}[{x}]" if parts else f"[{x}]"
        elif parts and parts[-1] == "grid":
            parts[-1] = f'grid."{x}"'
        else:
            parts.append(str(x))
    return ".".join(parts) or "sweep"


def sweep_from_dict(data: dict, source: str = "sweep", base_dir: Path | None = None) -> dict:
    """Validate a sweep mapping and expand it: the plain-data *plan* every worker rebuilds its
    runs from (``spec``, ``base`` scenario data, ``keys``, ``combos``, ``n_runs``).

    Raises
    ------
    SweepError
        Every problem found, each naming its field (``grid."control.kappa1"``, ...).
    """
    from mobius_formation.config.scenario import Scenario, ScenarioError, read_scenario_table

    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as exc:
        errs = []
        for e in exc.errors():
            loc = _err_loc(tuple(x for x in e["loc"] if x not in ("function-after",)))
            msg = e["msg"]
            if e["type"] == "extra_forbidden":
                msg = "unknown key (see the sweep file format in mobius_formation.design.sweep)"
            elif msg.startswith("Value error, "):
                msg = msg[len("Value error, ") :]
            # pydantic tries list then Range for grid values; keep the useful message
            loc = loc.replace(".list[any]", "").replace(".Range", "")
            errs.append((loc, msg))
        raise SweepError(errs, source) from None
    errs: list[tuple[str, str]] = []
    # base scenario
    sc_path = spec.scenario
    if base_dir is not None and not Path(sc_path).is_absolute():
        cand = base_dir / sc_path
        if cand.exists():
            sc_path = str(cand)
    try:
        base, _ = read_scenario_table(sc_path)
    except ScenarioError as exc:
        msgs = [m if f != "toml" else f"{sc_path}: {m}" for f, m in exc.errors]
        raise SweepError([("scenario", m) for m in msgs], source) from None
    keys = list(spec.grid)
    values = []
    for key in keys:
        field = f'grid."{key}"'
        table, _, name = key.partition(".")
        if table == "loop":
            if name not in _LOOP_KEYS:
                errs.append((field, f"unknown loop key {name!r} (known: {list(_LOOP_KEYS)})"))
            elif spec.engine != "sampled":
                errs.append((field, 'loop keys need engine = "sampled"'))
        elif table == "agents":
            if name != "count":
                errs.append((field, "of [agents] only 'count' can be swept"))
        elif table in _SCENARIO_TABLES:
            model = Scenario.model_fields[table].annotation
            if name not in getattr(model, "model_fields", {}):
                errs.append(
                    (field, f"unknown key {name!r} of [{table}] (see README 'Scenario files')")
                )
        else:
            errs.append(
                (field, f"unknown table {table!r}: use {list(_SCENARIO_TABLES)}, agents or loop")
            )
        val = spec.grid[key]
        if isinstance(val, list) and not val:
            errs.append((field, "empty list of values (give at least one)"))
        try:
            vals = val.values() if isinstance(val, Range) else list(val)
        except ValueError as exc:
            errs.append((field, str(exc)))
            vals = [None]
        values.append(vals)
    if spec.loop.safety_filter is not False:
        if spec.engine != "sampled":
            errs.append(("loop.safety_filter", 'the safety filter needs engine = "sampled"'))
        else:
            from dataclasses import fields

            from mobius_formation.sim.safety_filter import SafetyFilter

            known = {f.name for f in fields(SafetyFilter)}
            sf = spec.loop.safety_filter
            bad = sorted(set(sf) - known) if isinstance(sf, dict) else []
            try:
                if bad:
                    raise TypeError
                loop_filter(spec.loop.model_dump())
            except TypeError:
                errs.append(
                    ("loop.safety_filter", f"unknown setting(s) {bad} (known: {sorted(known)})")
                )
            except ValueError as exc:
                msg = str(exc)
                errs.append(("loop." + msg.split(":")[0], msg.partition(": ")[2] or msg))
    if spec.starts.kind == "measured" and "agents.count" in keys:
        errs.append(('grid."agents.count"', 'starts.kind = "measured" keeps the scenario\'s N'))
    if spec.starts.kind == "measured" and "x" not in base.get("agents", {}):
        errs.append(("starts.kind", "measured starts need x, y, theta_deg lists in [agents]"))
    from mobius_formation.config.robots import ProfileError, get_profile

    try:
        get_profile(spec.robot)
    except ProfileError as exc:
        errs.append(("robot", str(exc)))
    if errs:
        raise SweepError(errs, source)
    combos = [list(c) for c in itertools.product(*values)] if keys else [[]]
    plan = {
        "spec": spec.model_dump(mode="json"),
        "base": base,
        "keys": keys,
        "combos": combos,
        "n_runs": len(combos) * spec.replicates,
        "source": source,
    }
    # validate every combination's scenario once (first replicate), so errors come up front
    bad = []
    for c in range(len(combos)):
        try:
            _problem(plan, c * spec.replicates)
        except SweepError as exc:
            bad += [(f"combination {c} ({_combo_str(plan, c)}): {f}", m) for f, m in exc.errors]
        if len(bad) >= 5:
            break
    if bad:
        raise SweepError(bad, source)
    return plan


def _combo_str(plan: dict, c: int) -> str:
    return ", ".join(f"{k} = {v}" for k, v in zip(plan["keys"], plan["combos"][c], strict=True))


def load_sweep(path: str | Path) -> dict:
    """Read and validate a sweep file; returns the plan (see :func:`sweep_from_dict`)."""
    p = Path(path)
    if not p.is_file():
        raise SweepError([("path", f"no such file: {p}")], str(p))
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SweepError([("toml", str(exc))], str(p)) from None
    return sweep_from_dict(data, str(p), p.parent)


def plan_hash(plan: dict) -> str:
    """A hash of everything that determines the results."""
    key = {k: plan[k] for k in ("spec", "base", "keys", "combos")}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


def run_seed(seed: int, run: int) -> int:
    """The seed of run ``run``: the first word of ``SeedSequence(seed, spawn_key=(run,))``
    (the ``run``-th child of ``SeedSequence(seed).spawn``)."""
    ss = np.random.SeedSequence(seed, spawn_key=(run,))
    return int(ss.generate_state(1, np.uint64)[0])


def _problem(plan: dict, run: int):
    """The :class:`Problem` of run ``run`` and its loop settings."""
    from mobius_formation.config.scenario import ScenarioError, scenario_from_dict, to_problem

    spec = plan["spec"]
    reps = spec["replicates"]
    c = run // reps
    data = copy.deepcopy(plan["base"])
    loop = dict(spec["loop"])
    count = None
    for key, val in zip(plan["keys"], plan["combos"][c], strict=True):
        table, _, name = key.partition(".")
        if table == "loop":
            loop[name] = val
        elif table == "agents":
            count = val
        else:
            data.setdefault(table, {})[name] = val
    seed = run_seed(spec["seed"], run)
    st = spec["starts"]
    agents = data.get("agents", {})
    if st["kind"] == "random":
        if count is None:
            count = agents["random"]["count"] if "random" in agents else len(agents["x"])
        data["agents"] = {
            "random": {
                "count": count,
                "seed": seed,
                "error_fraction": st["error_fraction"],
                "speed_fraction": st["speed_fraction"],
            }
        }
    else:
        rng = np.random.default_rng(seed)
        n = len(agents["x"])
        data["agents"] = {
            "x": (np.asarray(agents["x"]) + rng.normal(0, st["noise_m"], n)).tolist(),
            "y": (np.asarray(agents["y"]) + rng.normal(0, st["noise_m"], n)).tolist(),
            "v": list(agents["v"]),
            "theta_deg": (
                np.asarray(agents["theta_deg"]) + rng.normal(0, st["noise_deg"], n)
            ).tolist(),
        }
    data["name"] = f"{spec['name']}-run{run}"
    try:
        prob = to_problem(scenario_from_dict(data, f"run {run}"), source=data)
    except ScenarioError as exc:
        raise SweepError(exc.errors, f"run {run}") from None
    return prob, data, loop


def _peaks(problem, traj: np.ndarray, profile) -> tuple[float, float, float, float]:
    """Peak |u| [m/s^2], |omega| [rad/s], |v| [m/s] and wheel speed [m/s] over the samples."""
    from mobius_formation.model.control import Controller

    ctrl = Controller(problem.geometry, problem.gains, problem.graph, problem.phase_offsets)
    x, y, v, th = (traj[..., k] for k in range(4))
    with np.errstate(all="ignore"):
        u, w = ctrl(x, y, v, th)
    fin = np.isfinite(u) & np.isfinite(w)
    if not fin.any():
        return (math.nan,) * 4
    u, w, v = np.abs(u[fin]), np.abs(w[fin]), np.abs(v[fin])
    wheel = v + w * 0.5 * profile.wheel_base_m
    return float(u.max()), float(w.max()), float(v.max()), float(wheel.max())


def run_chunk(plan: dict, runs: list[int], threads: int | None = None) -> list[dict]:
    """Compute the runs ``runs`` of a sweep plan; one row (dict) per run.

    Pure function of ``(plan, runs)``: the same rows wherever and with whatever chunking it
    runs (a Dask task calls exactly this).
    """
    from mobius_formation.config.arena import arena_of
    from mobius_formation.config.robots import get_profile
    from mobius_formation.config.scenario import scenario_from_dict

    spec = plan["spec"]
    profile = get_profile(spec["robot"])
    built = [_problem(plan, r) for r in runs]
    rows: list[dict] = []
    reps = spec["replicates"]
    for r, (prob, _, _) in zip(runs, built, strict=True):
        row = {"run": r, "combo": r // reps, "replicate": r % reps}
        for k, v in zip(plan["keys"], plan["combos"][r // reps], strict=True):
            row[k] = v
        row["n"] = prob.n
        rows.append(row)
    sims = [scenario_from_dict(d).simulation for _, d, _ in built]
    if spec["engine"] == "batch":
        from mobius_formation.analysis.convergence import orbit_period
        from mobius_formation.sim.batch import simulate_batch
        from mobius_formation.sim.sampled import convergence_criteria, convergence_time

        res = simulate_batch(
            [p for p, _, _ in built], rtol=spec["rtol"], trajectories=True, threads=threads
        )
        for j, (prob, _, _) in enumerate(built):
            s = res.summaries[j]
            traj = res.trajectories[j]
            t = res.t[j]
            valid = t <= s["t_reached"] + 1e-12
            traj = traj[valid]
            arena = arena_of(prob)
            body = s["min_fence_clearance_m"] - profile.radius_m
            if arena is not None:
                body = float(arena.body_clearance(traj[..., 0], traj[..., 1]).min())
            target = 1.0 if prob.gains.K < 0 else 0.0
            good, _, _ = convergence_criteria(
                prob.geometry,
                *(traj[..., k] for k in range(4)),
                target,
                sims[j].converge_orbit_tol,
                sims[j].converge_q_tol,
                prob.phase_offsets,
                prob.gains.harmonics,
            )
            ttc = math.nan
            if s["status"] == "success" and valid.all():
                period = orbit_period(prob.geometry.sigma, prob.gains.s_d)
                ttc = float(convergence_time(t, good[:, None], period)[0])
            pu, pw, pv, pwh = _peaks(prob, traj, profile)
            rows[j].update(
                status=s["status"],
                t_reached=float(s["t_reached"]),
                min_D_ratio=float(s["min_D_ratio"]),
                min_fence_clearance_m=float(s["min_fence_clearance_m"]),
                min_body_clearance_m=float(body),
                **_pair_columns(
                    s["min_pair_distance_m"],
                    s["min_pair_distance_time"],
                    s["min_pair_distance_pair"],
                    profile.radius_m,
                ),
                max_speed_error_ratio=float(s["max_speed_error_ratio"]),
                peak_u=pu,
                peak_omega=pw,
                peak_v=pv,
                peak_wheel_speed=pwh,
                time_to_converge=ttc,
                final_q=float(s["final_order_parameter"]),
                final_orbit_error_m=float(s["final_max_orbit_error_m"]),
            )
    else:
        from mobius_formation.sim.sampled import sampled_batch

        # one vectorised call per parameter combination in the chunk (rows are independent)
        by_combo: dict[int, list[int]] = {}
        for j, r in enumerate(runs):
            by_combo.setdefault(r // reps, []).append(j)
        for js in by_combo.values():
            prob, _, loop = built[js[0]]
            inits = [built[j][0].initial for j in js]
            o = sampled_batch(
                prob,
                np.stack([i.x for i in inits]),
                np.stack([i.y for i in inits]),
                np.stack([i.theta for i in inits]),
                profile,
                float(loop["rate_hz"]),
                v0=np.stack([i.v for i in inits]),
                latency_s=float(loop["latency_s"]),
                substeps=int(loop["substeps"]),
                arena=arena_of(prob),
                orbit_tol=sims[js[0]].converge_orbit_tol,
                q_tol=sims[js[0]].converge_q_tol,
                safety_filter=loop_filter(loop),
            )
            for b, j in enumerate(js):
                crossed = not np.isnan(o.crossed_at[b])
                rows[j].update(
                    status="barrier_crossed" if crossed else "success",
                    t_reached=float(o.crossed_at[b]) if crossed else float(prob.t_final),
                    min_D_ratio=float(o.min_D_ratio[b]),
                    min_fence_clearance_m=float(o.min_fence_clearance_m[b]),
                    min_body_clearance_m=float(o.min_body_clearance_m[b]),
                    **_pair_columns(
                        o.min_pair_distance_m[b],
                        o.min_pair_distance_time[b],
                        o.min_pair_distance_pair[b],
                        profile.radius_m,
                    ),
                    max_speed_error_ratio=float(o.max_speed_error_ratio[b]),
                    peak_u=float(o.max_u[b]),
                    peak_omega=float(o.max_omega[b]),
                    peak_v=float(o.max_v[b]),
                    peak_wheel_speed=float(o.max_wheel[b]),
                    time_to_converge=float(o.time_to_converge[b]),
                    final_q=float(o.final_q[b]),
                    final_orbit_error_m=float(o.final_orbit_error_m[b]),
                )
                if o.filter_ticks is not None:
                    rows[j].update(
                        filter_ticks=int(o.filter_ticks[b]),
                        filter_infeasible_ticks=int(o.filter_infeasible_ticks[b]),
                        filter_infeasible_run=int(o.filter_infeasible_run[b]),
                        filter_last_t=float(o.filter_last_t[b]),
                        filter_escapes=int(o.filter_escapes[b]),
                    )
    return rows


def _pair_columns(dist, t, pair, radius_m: float) -> dict[str, Any]:
    """The robot-robot separation columns of a row: closest centre distance [m], when [s],
    which pair (``[i, j]`` or ``None``) and the body gap ``distance - 2 radius`` [m]
    (``inf`` / ``None`` with one robot)."""
    dist = math.inf if dist is None or not np.isfinite(dist) else float(dist)
    ok = math.isfinite(dist) and pair is not None and min(int(k) for k in pair) >= 0
    return {
        "min_pair_distance_m": dist,
        "min_pair_distance_time": float(t) if ok and t is not None else None,
        "min_pair_distance_pair": [int(k) for k in pair] if ok else None,
        "min_pair_gap_m": dist - 2.0 * radius_m,
    }


# ---------------------------------------------------------------------------------- output
def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    write(tmp)
    os.replace(tmp, path)


def _frame(rows: list[dict], keys: list[str]):
    import pandas as pd

    cols = ["run", "combo", "replicate", *keys, *OUTCOME_COLUMNS]
    df = pd.DataFrame(rows)
    return df.reindex(columns=cols)


def _write_part(out: Path, k: int, rows: list[dict], keys: list[str]) -> None:
    df = _frame(rows, keys)
    _atomic_write(out / "parts" / f"part-{k:06d}.parquet", lambda p: df.to_parquet(p, index=False))


def parse_dask(address: str):
    """``local:W`` -> a :class:`distributed.LocalCluster` of ``W`` worker processes (one
    thread each) and its client; ``tcp://host:port`` -> a client of that scheduler.

    Raises
    ------
    SweepError
        Field ``--dask``: bad syntax, dask not installed, or the scheduler is unreachable.
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise SweepError(
            [("--dask", "needs dask[distributed]: pip install 'mobius-formation[sweep]'")]
        ) from None
    if address.startswith("local:"):
        try:
            w = int(address[len("local:") :])
            if w < 1:
                raise ValueError
        except ValueError:
            raise SweepError(
                [("--dask", f"expected local:W with W >= 1 workers, got {address!r}")]
            ) from None
        import logging

        cluster = LocalCluster(
            n_workers=w,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        return Client(cluster), cluster
    if "://" not in address:
        raise SweepError(
            [("--dask", f"expected local:W or a scheduler tcp://host:port, got {address!r}")]
        )
    try:
        return Client(address, timeout="5s"), None
    except (OSError, TimeoutError) as exc:
        raise SweepError(
            [("--dask", f"cannot reach the Dask scheduler at {address}: {exc}")]
        ) from None


def run_sweep(
    plan: dict,
    out_dir: str | Path,
    *,
    dask: str | None = None,
    client=None,
    progress: bool | None = None,
    threads: int | None = None,
    max_chunks: int | None = None,
) -> dict:
    """Run (or resume) a sweep plan into ``out_dir``.

    Parameters
    ----------
    plan : dict
        From :func:`load_sweep` / :func:`sweep_from_dict`.
    out_dir : path
    dask : str or None
        ``"local:W"`` or ``"tcp://host:port"``; ``None`` runs here with the compiled batch
        engine on all cores.
    client : distributed.Client or None
        An existing client (overrides ``dask``).
    progress : bool or None
        tqdm progress bar (default: when stderr is a terminal).
    threads : int or None
        Threads of the local batch engine (default: all cores).
    max_chunks : int or None
        Stop after this many new chunks (for tests of resuming).

    Returns
    -------
    dict
        ``{"table": DataFrame or None, "done": chunks done, "chunks": total, "computed":
        chunks computed now, "paths": {...}}``; ``table`` is ``None`` until every chunk is done.
    """
    import sys

    import pandas as pd
    from tqdm.auto import tqdm

    out = Path(out_dir)
    (out / "parts").mkdir(parents=True, exist_ok=True)
    h = plan_hash(plan)
    cs = plan["spec"]["chunk_size"]
    n = plan["n_runs"]
    chunks = [list(range(a, min(a + cs, n))) for a in range(0, n, cs)]
    man_path = out / "manifest.json"
    if man_path.exists():
        man = json.loads(man_path.read_text())
        if man.get("hash") != h:
            raise SweepError(
                [
                    (
                        "--out",
                        f"{out} holds results of a different sweep (hash {man.get('hash')} != "
                        f"{h}); use a new folder or delete it",
                    )
                ]
            )
    else:
        man = {
            "hash": h,
            "name": plan["spec"]["name"],
            "n_runs": n,
            "chunk_size": cs,
            "chunks": len(chunks),
            "plan": plan,
        }
        _atomic_write(man_path, lambda p: p.write_text(json.dumps(man, indent=1, default=str)))
    done = {k for k in range(len(chunks)) if (out / "parts" / f"part-{k:06d}.parquet").exists()}
    todo = [k for k in range(len(chunks)) if k not in done]
    if max_chunks is not None:
        todo = todo[:max_chunks]
    if progress is None:
        progress = sys.stderr.isatty()
    bar = tqdm(
        total=n,
        initial=sum(len(chunks[k]) for k in done),
        disable=not progress,
        unit="run",
        desc=plan["spec"]["name"],
    )
    keys = plan["keys"]
    own = None
    try:
        if todo and (client is not None or dask is not None):
            if client is None:
                client, own = parse_dask(dask)
            from distributed import as_completed

            futs = {
                client.submit(run_chunk, plan, chunks[k], 1, key=f"sweep-{h}-chunk-{k}"): k
                for k in todo
            }
            for fut in as_completed(futs):
                k = futs[fut]
                rows = fut.result()
                _write_part(out, k, rows, keys)
                done.add(k)
                bar.update(len(chunks[k]))
        else:
            for k in todo:
                rows = run_chunk(plan, chunks[k], threads)
                _write_part(out, k, rows, keys)
                done.add(k)
                bar.update(len(chunks[k]))
    finally:
        bar.close()
        if own is not None:
            client.close()
            own.close()
    paths = {"manifest": man_path, "parts": out / "parts"}
    table = None
    if len(done) == len(chunks):
        parts = [
            pd.read_parquet(out / "parts" / f"part-{k:06d}.parquet") for k in range(len(chunks))
        ]
        table = pd.concat(parts, ignore_index=True).sort_values("run", kind="stable")
        table = table.reset_index(drop=True)
        pq, csv = out / "results.parquet", out / "results.csv"
        _atomic_write(pq, lambda p: table.to_parquet(p, index=False))
        _atomic_write(csv, lambda p: table.to_csv(p, index=False))
        paths.update(parquet=pq, csv=csv)
    return {
        "table": table,
        "done": len(done),
        "chunks": len(chunks),
        "computed": len(todo),
        "paths": paths,
    }

"""Scenario files (TOML), validated with pydantic; unknown keys are errors.

Schema (physical frame, SI units; see README "Scenario files")::

    name = "paper-balancing"
    description = "..."            # optional
    [geometry]   orbit_center, orbit_radius, fence_center, fence_radius, root, direction
                 -- or, for a polygonal arena (C' derived, see mobius_formation.config.arena) --
                 fence_polygon, keepout_polygons, robot_radius, safety_distance
    [graph]      kind = ring|complete|path|star|circulant|edges; offsets (circulant); edges
    [control]    pattern (synchronization|balancing|splay), s_d, delta_S, kappa1, kappa2, K;
                 allow_noncirculant_balancing;
                 phase_offsets_deg (list, one per agent) or spacing = "even" (offset
                 synchronization: the robots keep these phase gaps on the orbit);
                 offset_order = "index" (default) | "start" (slots in the start order)
    [agents]     x, y, v, theta_deg  (lists)  -- or --  random = {count, seed, ...}
    [simulation] t_final, samples, plane; optional rtol, atol, resolution_floor,
                 converge_orbit_tol (fraction of r_d), converge_q_tol
    [topology]   on_disconnect = refuse|components; relabel = min_jump|orbit|index (optional)
    [[events]]   t and exactly one of remove_agents (indices), add_agents = {x, y, v,
                 theta_deg, indices?}, drop_edges, add_edges (pairs), graph (a [graph] table)
                 -- dynamic topologies, docs/dynamic-topologies.md

A built-in name (``mobius-formation scenarios``) or a path is accepted wherever a scenario is.
"""

from __future__ import annotations

import math
import os
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    StrictBool,
    ValidationError,
    field_validator,
    model_validator,
)

from mobius_formation.config.arena import ArenaError
from mobius_formation.config.settings import DEFAULT_SOLVER
from mobius_formation.model import graphs
from mobius_formation.model.control import Gains, GainsError
from mobius_formation.model.geometry import CONCENTRIC_TOL, Geometry, GeometryError
from mobius_formation.model.graphs import GraphError
from mobius_formation.model.problem import (
    InitialState,
    Problem,
    ProblemError,
    offsets_in_start_order,
    random_feasible_state,
    splay_harmonics,
)
from mobius_formation.model.topology import ScheduleError, TopologyEvent, TopologySchedule

__all__ = [
    "ScenarioError",
    "Scenario",
    "load_scenario",
    "write_scenario",
    "scenario_from_dict",
    "builtin_scenarios",
    "builtin_path",
    "to_problem",
    "SimulationSettings",
    "read_scenario_text",
    "read_scenario_table",
]


class ScenarioError(ValueError):
    """A scenario is invalid.  ``errors`` lists ``(field, message)`` pairs, every one found;
    ``source`` is the file (or built-in name) it came from.

    ``hypothesis`` is set (e.g. ``"Assumption 1"``) when the only error is a broken hypothesis
    of the theorems rather than invalid input (the circles intersect): ``check`` reports it
    with exit code 1, like the hypotheses :func:`~mobius_formation.check_feasibility` checks.
    """

    def __init__(
        self,
        errors: list[tuple[str, str]],
        source: str = "scenario",
        hypothesis: str | None = None,
    ):
        self.errors = errors
        self.source = source
        self.hypothesis = hypothesis
        lines = "\n".join(f"  {f}: {m}" for f, m in errors)
        head = "scenario breaks a hypothesis" if hypothesis else "invalid scenario"
        super().__init__(f"{head} {source}:\n{lines}")


def _array_as_tuple(v: Any) -> Any:
    """TOML arrays arrive as lists; strict mode takes only tuples for fixed-length pairs."""
    return tuple(v) if isinstance(v, list) else v


Finite = Annotated[float, Field(allow_inf_nan=False)]
Point = Annotated[tuple[Finite, Finite], BeforeValidator(_array_as_tuple)]
IndexPair = Annotated[tuple[int, int], BeforeValidator(_array_as_tuple)]


class _FieldValueError(ValueError):
    """A model-level rule broken by one field: the error is reported at ``<model>.<field>``."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


class _Strict(BaseModel):
    # strict: no coercion of booleans, strings or numbers (``true`` is not 1.0, ``"11"`` is
    # not 11, ``1.0`` is not an integer); an integer is still accepted where a number is.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class GeometrySpec(_Strict):
    orbit_center: Point | None = None  # default (0, 0); with fence_polygon: the arena's centre
    orbit_radius: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    fence_center: Point | None = None
    fence_radius: Annotated[float, Field(gt=0, allow_inf_nan=False)] | None = None
    root: Literal["small", "large"] = "small"
    direction: Literal["ccw", "cw"] = "ccw"
    # centre offsets up to concentric_tol * orbit_radius are treated as concentric (see
    # Geometry.concentric_tol); default geometry.CONCENTRIC_TOL
    concentric_tol: Annotated[float, Field(ge=0, le=0.1, allow_inf_nan=False)] | None = None
    # polygonal arena (metres; see mobius_formation.config.arena): C' is derived from these
    fence_polygon: list[Point] | None = None
    keepout_polygons: list[list[Point]] | None = None
    robot_radius: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None
    safety_distance: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = None

    @model_validator(mode="after")
    def _circle_or_polygon(self):
        circle = [k for k in ("fence_center", "fence_radius") if getattr(self, k) is not None]
        arena = ("keepout_polygons", "robot_radius", "safety_distance")
        if self.fence_polygon is None:
            if len(circle) < 2:
                raise ValueError("give fence_center and fence_radius, or fence_polygon")
            extra = [k for k in arena if getattr(self, k) is not None]
            if extra:
                raise ValueError(f"{extra} only apply with fence_polygon")
        elif circle:
            raise ValueError(
                f"give either fence_polygon or {circle}, not both (C' is derived from the polygon)"
            )
        return self


class GraphSpec(_Strict):
    kind: Literal["ring", "complete", "path", "star", "circulant", "edges"]
    offsets: list[int] | None = None
    edges: list[IndexPair] | None = None

    @model_validator(mode="after")
    def _fields_for_kind(self):
        if self.kind == "circulant" and not self.offsets:
            raise _FieldValueError(
                "offsets", "kind 'circulant' needs 'offsets', e.g. offsets = [1, 2]"
            )
        if self.kind == "edges" and not self.edges:
            raise _FieldValueError(
                "edges", "kind 'edges' needs 'edges', e.g. edges = [[0, 1], [1, 2]]"
            )
        if self.offsets is not None and self.kind != "circulant":
            raise _FieldValueError(
                "offsets", f"'offsets' is only for kind 'circulant', not {self.kind!r}"
            )
        if self.edges is not None and self.kind != "edges":
            raise _FieldValueError("edges", f"'edges' is only for kind 'edges', not {self.kind!r}")
        return self


class ControlSpec(_Strict):
    #: ``"splay"``: splay balancing (docs/spaced-targets.md), the harmonics ``m = 1 ..
    #: floor(N/2)`` of the phases cancelled, so the steady state is evenly spaced
    pattern: Literal["balancing", "synchronization", "splay"]
    s_d: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    delta_S: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    kappa1: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    kappa2: Annotated[float, Field(gt=0, allow_inf_nan=False)]
    K: Finite
    allow_noncirculant_balancing: StrictBool = False
    #: offset synchronization (docs/spaced-targets.md): the transformed-plane phases
    #: ``gamma_k - phi_k`` synchronise, so the robots keep the gaps ``phi_k - phi_j`` on the orbit
    phase_offsets_deg: list[Finite] | None = None
    #: ``"even"``: offsets ``360 k / N`` degrees (a rigid splay platoon)
    spacing: Literal["even"] | None = None
    #: which robot gets which offset: ``"index"`` (default: offset ``k`` to robot ``k``) or
    #: ``"start"`` (the same offsets handed out in the robots' order along the orbit at the
    #: scenario's start, so that no robot has to overtake another to reach its slot;
    #: :func:`~mobius_formation.model.problem.offsets_in_start_order`)
    offset_order: Literal["index", "start"] = "index"

    @model_validator(mode="after")
    def _one_offset_form(self):
        if self.phase_offsets_deg is not None and self.spacing is not None:
            raise _FieldValueError(
                "spacing", "give either 'phase_offsets_deg' or 'spacing', not both"
            )
        if self.offset_order != "index" and self.phase_offsets_deg is None and self.spacing is None:
            raise _FieldValueError(
                "offset_order",
                "orders phase offsets: give 'phase_offsets_deg' or 'spacing' with it",
            )
        if (self.phase_offsets_deg is not None or self.spacing is not None) and (
            self.pattern != "synchronization"
        ):
            name = "spacing" if self.spacing is not None else "phase_offsets_deg"
            raise _FieldValueError(
                name, f"phase offsets act with pattern 'synchronization', not {self.pattern!r}"
            )
        return self

    # The sign of K against the pattern (Theorem 1) is a hypothesis, checked with the others
    # by check_feasibility (control.K), not a schema rule.


class RandomAgents(_Strict):
    count: Annotated[int, Field(ge=1, le=1_000_000)]
    seed: Annotated[int, Field(ge=0)] | None = None
    error_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.6
    speed_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.6


class AgentsSpec(_Strict):
    x: list[Finite] | None = None
    y: list[Finite] | None = None
    v: list[Finite] | None = None
    theta_deg: list[Finite] | None = None
    random: RandomAgents | None = None

    @model_validator(mode="after")
    def _one_form(self):
        lists = {k: getattr(self, k) for k in ("x", "y", "v", "theta_deg")}
        given = [k for k, v in lists.items() if v is not None]
        if self.random is not None:
            if given:
                raise ValueError(
                    f"give either 'random' or the lists x, y, v, theta_deg, not "
                    f"both (found {given})"
                )
            return self
        missing = [k for k, v in lists.items() if v is None]
        if missing:
            raise ValueError(
                f"missing {missing}: give x, y, v, theta_deg (lists of equal "
                "length) or random = {{ count = N, seed = S }}"
            )
        lens = {k: len(v) for k, v in lists.items()}
        if len(set(lens.values())) != 1:
            raise ValueError(f"x, y, v, theta_deg must have equal lengths, got {lens}")
        if lens["x"] == 0:
            raise ValueError("at least one agent is needed")
        return self

    @property
    def count(self) -> int:
        return self.random.count if self.random is not None else len(self.x)


class SimulationSettings(_Strict):
    t_final: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 300.0
    samples: Annotated[int, Field(ge=2, le=10_000_000)] = 3001
    plane: Literal["original", "transformed"] = "original"
    rtol: Annotated[float, Field(gt=0, lt=1e-2)] = DEFAULT_SOLVER.rtol
    atol: Annotated[float, Field(gt=0, lt=1e-2)] = DEFAULT_SOLVER.atol
    resolution_floor: Annotated[float, Field(gt=0, lt=1)] = DEFAULT_SOLVER.resolution_floor
    converge_orbit_tol: Annotated[float, Field(gt=0, lt=1)] = 0.05
    converge_q_tol: Annotated[float, Field(gt=0, lt=1)] = 0.01


class AddAgentsSpec(_Strict):
    x: list[Finite]
    y: list[Finite]
    v: list[Finite]
    theta_deg: list[Finite]
    indices: list[Annotated[int, Field(ge=0)]] | None = None

    @model_validator(mode="after")
    def _lengths(self):
        lens = {k: len(getattr(self, k)) for k in ("x", "y", "v", "theta_deg")}
        if len(set(lens.values())) != 1:
            raise ValueError(f"x, y, v, theta_deg must have equal lengths, got {lens}")
        if lens["x"] == 0:
            raise ValueError("at least one agent is needed")
        if self.indices is not None and len(self.indices) != lens["x"]:
            raise _FieldValueError(
                "indices", f"gives {len(self.indices)} indices for {lens['x']} start states"
            )
        return self


_EVENT_FIELDS = ("remove_agents", "add_agents", "drop_edges", "add_edges", "graph")


class EventSpec(_Strict):
    """One ``[[events]]`` table: ``t`` [s] and exactly one change."""

    t: Annotated[float, Field(allow_inf_nan=False)]
    remove_agents: list[Annotated[int, Field(ge=0)]] | None = None
    add_agents: AddAgentsSpec | None = None
    drop_edges: list[IndexPair] | None = None
    add_edges: list[IndexPair] | None = None
    graph: GraphSpec | None = None

    @model_validator(mode="after")
    def _exactly_one(self):
        given = [k for k in _EVENT_FIELDS if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                f"give exactly one of {', '.join(_EVENT_FIELDS)} (found {given or 'none'})"
            )
        return self

    @property
    def kind(self) -> str:
        return next(k for k in _EVENT_FIELDS if getattr(self, k) is not None)


class TopologySpec(_Strict):
    on_disconnect: Literal["refuse", "components"] = Field(
        "refuse",
        description="A switch that disconnects the graph: `refuse` (an error naming the event "
        "and the components) or `components` (each component forms its pattern on its own).",
    )
    relabel: Literal["min_jump", "orbit", "index"] = Field(
        "min_jump",
        description="Labelling of a ring/circulant graph re-formed when robots leave or join: "
        "`orbit` (sorted by angle on the orbit), `min_jump` (of the orbit order and the "
        "previous order, the one with the smallest V after the switch), `index`.",
    )


class Scenario(_Strict):
    name: str = "unnamed"
    description: str = ""
    geometry: GeometrySpec
    graph: GraphSpec
    control: ControlSpec
    agents: AgentsSpec
    simulation: SimulationSettings = SimulationSettings()
    topology: TopologySpec | None = Field(
        None, description="Options of a dynamic topology (docs/dynamic-topologies.md)."
    )
    events: list[EventSpec] | None = Field(
        None,
        description="`[[events]]` tables: `t` [s] (a sample time, increasing, before t_final) "
        "and exactly one of `remove_agents` (indices), `add_agents` (`x`, `y`, `v`, "
        "`theta_deg` lists, optional `indices`), `drop_edges`, `add_edges` (pairs of global "
        "indices), `graph` (a `[graph]` table); docs/dynamic-topologies.md.",
    )

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("must not be empty")
        return v


def builtin_scenarios() -> dict[str, str]:
    """Built-in scenario names and their one-line descriptions."""
    out = {}
    for p in sorted(
        resources.files("mobius_formation.config").joinpath("scenarios").iterdir(),
        key=lambda p: p.name,
    ):
        if p.name.endswith(".toml"):
            data = tomllib.loads(p.read_text())
            out[p.name[:-5]] = data.get("description", "")
    return out


def builtin_path(name: str) -> Path | None:
    """Path of a built-in scenario, or ``None``."""
    p = resources.files("mobius_formation.config").joinpath("scenarios", f"{name}.toml")
    return Path(str(p)) if p.is_file() else None


def _loc(loc: tuple) -> str:
    parts = []
    for x in loc:
        if isinstance(x, int):
            parts[-1] = f"{parts[-1]}[{x}]" if parts else f"[{x}]"
        else:
            parts.append(str(x))
    return ".".join(parts) or "scenario"


#: Why a value of the wrong type is refused rather than converted (strict validation).
_TYPE_WORDS = {
    "float_type": "numbers are written without quotes; true and false are not numbers",
    "int_type": "whole numbers are written without quotes or a decimal point",
    "bool_type": "write true or false, without quotes",
    "string_type": "text is written in quotes",
    "tuple_type": "write a list of two numbers, e.g. [0.0, 0.0]",
    "list_type": "write a list, e.g. [1, 2]",
}


def _shown(v: Any) -> str:
    text = f"{v!r}" if not isinstance(v, bool) else ("true" if v else "false")
    return text if len(text) <= 40 else text[:37] + "..."


def scenario_from_dict(data: dict[str, Any], source: str = "scenario") -> Scenario:
    """Validate a scenario mapping; raises :class:`ScenarioError` listing every problem."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        errs = []
        for e in exc.errors():
            loc = _loc(tuple(x for x in e["loc"] if x not in ("function-after",)))
            msg = e["msg"]
            cause = (e.get("ctx") or {}).get("error")
            if isinstance(cause, _FieldValueError):
                loc = f"{loc}.{cause.field}" if loc != "scenario" else cause.field
            if e["type"] in _TYPE_WORDS:
                msg = f"{msg} (got {_shown(e.get('input'))}; {_TYPE_WORDS[e['type']]})"
            if e["type"] == "extra_forbidden":
                msg = "unknown key (check the spelling; see README 'Scenario files')"
            elif msg.startswith("Value error, "):
                msg = msg[len("Value error, ") :]
            errs.append((loc, msg))
        raise ScenarioError(errs, source) from None


def to_problem(sc: Scenario, source: dict | None = None, origin: str | None = None) -> Problem:
    """Build a :class:`Problem` from a validated scenario (raises :class:`ScenarioError`).

    ``origin`` (the file, or built-in name) is what errors name; default the scenario name.
    """
    try:
        g = sc.geometry
        fence_center, fence_radius, orbit_center = g.fence_center, g.fence_radius, g.orbit_center
        if g.fence_polygon is not None:
            from mobius_formation.config.arena import arena_fence_circle

            orbit_center, fence_center, fence_radius = arena_fence_circle(g)
        geom = Geometry.from_circles(
            orbit_center or (0.0, 0.0),
            g.orbit_radius,
            fence_center,
            fence_radius,
            g.root,
            g.direction,
            CONCENTRIC_TOL if g.concentric_tol is None else g.concentric_tol,
        )
        c = sc.control
        n = sc.agents.count
        harmonics = splay_harmonics(n) if c.pattern == "splay" else 1
        gains = Gains(c.s_d, c.delta_S, c.kappa1, c.kappa2, c.K, harmonics)
        kind = sc.graph.kind
        if kind == "ring":
            graph = graphs.ring(n)
        elif kind == "complete":
            graph = graphs.complete(n)
        elif kind == "path":
            graph = graphs.path(n)
        elif kind == "star":
            graph = graphs.star(n)
        elif kind == "circulant":
            graph = graphs.circulant(n, sc.graph.offsets)
        else:
            graph = graphs.from_edges(n, sc.graph.edges)
        a = sc.agents
        if a.random is not None:
            init = random_feasible_state(
                geom,
                gains,
                a.random.count,
                a.random.seed,
                a.random.error_fraction,
                a.random.speed_fraction,
            )
        else:
            init = InitialState(
                np.array(a.x), np.array(a.y), np.array(a.v), np.radians(np.array(a.theta_deg))
            )
        s = sc.simulation
        offsets = None
        if c.phase_offsets_deg is not None:
            offsets = np.radians(np.array(c.phase_offsets_deg, dtype=float))
        elif c.spacing == "even":
            offsets = 2.0 * np.pi * np.arange(n) / n
        if offsets is not None and c.offset_order == "start" and offsets.size == init.x.size:
            offsets = offsets_in_start_order(geom, init.x, init.y, offsets)
        schedule = _schedule(sc) if (sc.events or sc.topology is not None) else None
        return Problem(
            geom,
            graph,
            gains,
            init,
            schedule=schedule,
            pattern=c.pattern,
            t_final=s.t_final,
            samples=s.samples,
            plane=s.plane,
            allow_noncirculant_balancing=c.allow_noncirculant_balancing,
            phase_offsets=offsets,
            name=sc.name,
            source=source if source is not None else sc.model_dump(),
        )
    except (GeometryError, GainsError, GraphError, ProblemError, ArenaError, ScheduleError) as exc:
        raise ScenarioError(
            [(exc.field, str(exc).split(": ", 1)[-1])],
            origin or sc.name,
            getattr(exc, "hypothesis", None),
        ) from None


def _schedule(sc: Scenario) -> TopologySchedule:
    """The :class:`TopologySchedule` of a scenario's ``[topology]`` and ``[[events]]``."""
    events = []
    for e in sc.events or []:
        kind = e.kind
        kw: dict[str, Any] = {}
        if kind == "remove_agents":
            kw["agents"] = tuple(e.remove_agents)
        elif kind == "add_agents":
            a = e.add_agents
            kw.update(
                agents=tuple(a.indices or ()),
                x=np.array(a.x, float),
                y=np.array(a.y, float),
                v=np.array(a.v, float),
                theta=np.radians(np.array(a.theta_deg, float)),
            )
        elif kind in ("drop_edges", "add_edges"):
            kw["edges"] = tuple(tuple(p) for p in getattr(e, kind))
        else:
            kw.update(
                graph_kind=e.graph.kind,
                graph_offsets=tuple(e.graph.offsets or ()),
                graph_edges=tuple(tuple(p) for p in (e.graph.edges or ())),
            )
        events.append(TopologyEvent(float(e.t), kind, **kw))
    top = sc.topology or TopologySpec()
    return TopologySchedule(tuple(events), top.on_disconnect, top.relabel)


def load_scenario(name_or_path: str | Path) -> Problem:
    """Load a built-in scenario by name, or a TOML file by path, into a :class:`Problem`.

    Raises
    ------
    ScenarioError
        Unknown name / missing file, TOML syntax errors, schema violations (every one, each
        naming its field) and invalid geometry, gains or graph.
    """
    data, source = read_scenario_table(name_or_path)
    sc = scenario_from_dict(data, source)
    return to_problem(sc, source=data, origin=source)


def simulation_settings(name_or_path: str | Path) -> SimulationSettings:
    """The ``[simulation]`` table (tolerances included) of a scenario."""
    data, source = read_scenario_table(name_or_path)
    return scenario_from_dict(data, source).simulation


def read_scenario_table(name_or_path: str | Path) -> tuple[dict, str]:
    """The parsed TOML of a built-in scenario or a file, unvalidated: ``(table, source)``.

    For tools that edit a scenario before validating it (sweeps, the tuner).  Raises
    :class:`ScenarioError` (field ``toml``) on a syntax error, and as
    :func:`read_scenario_text` otherwise.
    """
    text, source = read_scenario_text(name_or_path)
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([("toml", str(exc))], source) from None


def read_scenario_text(name_or_path: str | Path) -> tuple[str, str]:
    """The TOML text of a built-in scenario (by name) or a file (by path): ``(text, source)``,
    ``source`` being the path or the built-in's name.

    Raises
    ------
    ScenarioError
        Missing file (field ``path``), unreadable or non-UTF-8 file (``path``/``file``), a name
        that is neither a file nor a built-in scenario (``name``).
    """
    p = Path(name_or_path)
    if p.suffix == ".toml" or os.path.exists(p):
        if not p.is_file():
            raise ScenarioError([("path", f"no such file: {p}")], str(p))
        try:
            data = p.read_bytes()
        except OSError as exc:
            raise ScenarioError([("path", f"cannot read: {exc.strerror or exc}")], str(p)) from None
        try:
            return data.decode("utf-8"), str(p)
        except UnicodeDecodeError as exc:
            line = data[: exc.start].count(b"\n") + 1
            raise ScenarioError(
                [
                    (
                        "file",
                        f"not UTF-8 text (byte {data[exc.start]:#04x} at offset {exc.start}, "
                        f"line {line}); TOML files must be UTF-8",
                    )
                ],
                str(p),
            ) from None
    bp = builtin_path(str(name_or_path))
    if bp is None:
        names = ", ".join(builtin_scenarios())
        raise ScenarioError(
            [
                (
                    "name",
                    f"{name_or_path!r} is neither a file nor a built-in scenario "
                    f"(built-ins: {names})",
                )
            ],
            str(name_or_path),
        )
    return bp.read_text(), str(name_or_path)


# ---------------------------------------------------------------------------- writing
_TOML_ESCAPE = {"\\": "\\\\", '"': '\\"'} | {chr(i): f"\\u{i:04x}" for i in (*range(0x20), 0x7F)}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):  # a TOML basic string: \\, \" and control characters escaped
        return '"' + "".join(_TOML_ESCAPE.get(ch, ch) for ch in v) + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _same_toml(a, b) -> bool:
    """``a`` (as given) and ``b`` (read back from TOML) are the same value: tuples read back
    as lists, NaN as NaN."""
    if isinstance(a, dict):
        return (
            isinstance(b, dict) and a.keys() == b.keys() and all(_same_toml(a[k], b[k]) for k in a)
        )
    if isinstance(a, list | tuple):
        return isinstance(b, list) and len(a) == len(b) and all(map(_same_toml, a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        return math.isnan(b)
    same_type = type(a) is type(b) or (isinstance(a, float) and isinstance(b, float))
    return same_type and a == b


def write_scenario(data: dict, path: str | Path) -> Path:
    """Write a scenario mapping as TOML (atomically) and check it loads back."""
    import os
    import tomllib

    lines = []
    for k, v in data.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items() if vv is not None]
    text = "\n".join(lines) + "\n"
    back = tomllib.loads(text)
    for k, v in data.items():  # never write a file that reads back as something else
        if isinstance(v, dict):
            v = {kk: vv for kk, vv in v.items() if vv is not None}
        if not _same_toml(v, back.get(k)):
            raise ValueError(f"scenario key {k!r} does not survive the TOML round trip")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path

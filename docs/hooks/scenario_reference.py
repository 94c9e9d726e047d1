"""MkDocs hook: generate ``reference/scenario.md`` from the pydantic models of the scenario
files at build time.

Every table and field of :class:`Scenario` is walked: its TOML type, default and constraints
come from the models, so they cannot drift from the code.  The one-line description of a field
is the model's own (``Field(description=...)``) where it has one, otherwise the hand-written
text of :data:`DESCRIPTIONS` below; a field with neither is logged as a warning, which fails
``mkdocs build --strict`` (and ``tests/test_docs.py``), so a new field cannot go undocumented.
The limits quoted are read from the constants that enforce them.
"""

from __future__ import annotations

import importlib
import logging
import tomllib
import types
import typing
from typing import Annotated, Any, Literal, get_args, get_origin

from mkdocs.structure.files import File

#: The module holding the scenario models (the one line to change if it moves).
SCENARIO_MODULE = "mobius_formation.config.scenario"

log = logging.getLogger("mkdocs.hooks.scenario_reference")

#: Hand-written description of each field, by dotted path, for fields whose model has none.
DESCRIPTIONS = {
    "name": "Scenario name, carried into the results (`summary.json`, figure titles).",
    "description": "One line, shown by `mobius-formation scenarios`.",
    "geometry": "The two circles (or a polygonal arena), physical frame, metres.",
    "graph": "The interaction graph.",
    "control": "The pattern and the gains.",
    "agents": "The initial states.",
    "simulation": "Horizon, output samples and solver settings.",
    # [geometry]
    "geometry.orbit_center": "Centre c_d of the desired orbit C [m]. Omitted: (0, 0); with "
    "`fence_polygon`, omitted means the centre of the derived C′ (the most clearance).",
    "geometry.orbit_radius": "Radius r_d of the orbit [m].",
    "geometry.fence_center": "Centre c_b of the boundary circle C′ [m]: a geofence around the "
    "orbit or a keep-out disc. Give it with `fence_radius`, or `fence_polygon` instead.",
    "geometry.fence_radius": "Radius R of C′ [m]. With λ = \\|c_b − c_d\\|/r_d and μ = R/r_d: a "
    "geofence around the orbit (μ > 1 + λ), a keep-out disc inside the orbit (μ < 1 − λ) or "
    "beside it (μ < λ − 1); circles that intersect or touch break Assumption 1 (exit 1).",
    "geometry.root": '`"small"`: the root P1 (trajectory constraining); `"large"`: P2.',
    "geometry.direction": 'Direction of motion on the orbit: `"ccw"` or `"cw"`.',
    "geometry.concentric_tol": "Centre offsets up to this many r_d are treated as concentric, "
    "conservatively: the identity map with the boundary radius shrunk (geofence) or grown "
    "(keep-out disc) by the offset, so the barrier still holds for the true boundary; `check` "
    "warns when it applies. Omitted: `geometry.CONCENTRIC_TOL` (below).",
    "geometry.fence_polygon": "The arena's floor plan instead of a circle, vertices [m]: C′ is "
    "the largest circle inside it (minus the keep-out polygons) shrunk by `robot_radius` and "
    '`safety_distance` (needs the `arena` extra: `pip install -e ".[arena]"`).',
    "geometry.keepout_polygons": "Polygons inside the arena to keep out of [m] "
    "(with `fence_polygon` only).",
    "geometry.robot_radius": "Robot body radius [m] taken off the inscribed circle "
    "(with `fence_polygon` only).",
    "geometry.safety_distance": "Distance [m] every body keeps from every wall, on top of "
    "`robot_radius` (with `fence_polygon` only).",
    # [graph]
    "graph.kind": "The interaction graph over the agents in their given order "
    "(0-based; balancing needs a circulant graph in this labelling).",
    "graph.offsets": 'Offsets of a circulant graph (`kind = "circulant"` only), e.g. `[1, 2]`.',
    "graph.edges": 'Undirected edges as pairs of 0-based agent indices (`kind = "edges"` only).',
    # [control]
    "control.pattern": '`"synchronization"` (needs K < 0), `"balancing"` (K > 0, and a '
    'circulant graph: Theorem 1(b)) or `"splay"` (splay balancing: K > 0, a circulant graph; '
    "the harmonics m = 1 .. ⌊N/2⌋ cancelled, so the robots end evenly spaced; not with phase "
    "offsets, events or the multirate engine; [spaced targets](../spaced-targets.md)).",
    "control.s_d": "Desired speed in the transformed plane of the normalised frame; `check` "
    "prints the speed range it means on the orbit [m/s] and the orbit period.",
    "control.delta_S": "Half-width of the speed barrier, \\|s_k − s_d\\| < δ_S; Corollary 1: "
    "δ_S ≤ s_d keeps every speed positive.",
    "control.kappa1": "Weight of the position barrier: the pull onto the orbit, and the margin "
    "kept from the barrier ([choosing gains](../how-to/choose-gains.md)).",
    "control.kappa2": "Speed regulation; 1/(κ2 δ_S²) is the speed-error time constant.",
    "control.K": "Phase coupling; its sign must match `pattern` (a hypothesis `check` "
    "reports with exit 1, not a schema rule).",
    "control.phase_offsets_deg": "Offset synchronization: one phase offset φ_k per agent "
    "[degrees]. The phases γ_k − φ_k synchronise instead of γ_k, so the robots keep the gaps "
    "φ_k − φ_j on the orbit instead of meeting at one point ([spaced targets](../spaced-targets.md)"
    '). Only with `pattern = "synchronization"`; not with `spacing`.',
    "control.spacing": '`"even"`: offsets φ_k = 360° k/N (a rigid, evenly spaced platoon). '
    'Only with `pattern = "synchronization"`; not with `phase_offsets_deg`.',
    "control.offset_order": '`"index"` (default): offset k goes to agent k; `"start"`: the same '
    "offsets handed out in the agents' order along the orbit at the start, so that no agent "
    "has to overtake another to reach its slot ([spaced targets](../spaced-targets.md)).",
    "control.allow_noncirculant_balancing": "Run balancing on a graph that is not circulant "
    "anyway (Theorem 1(b) then guarantees nothing about the pattern; `check` warns instead "
    "of refusing).",
    # [agents]
    "agents.x": "Initial x positions [m], physical frame, one per agent.",
    "agents.y": "Initial y positions [m].",
    "agents.v": "Initial speeds [m/s].",
    "agents.theta_deg": "Initial headings [degrees], anticlockwise from +x.",
    "agents.random": "Instead of the four lists: `count` agents drawn at random inside the "
    "feasible set W_δ of Theorem 1 (an inline table, `random = { count = 8, seed = 3 }`).",
    "agents.random.count": "Number of agents.",
    "agents.random.seed": "Seed of the draw (omitted: a different draw every time).",
    "agents.random.error_fraction": "E_k is drawn uniformly in \\|E\\| ≤ error_fraction · δ_T.",
    "agents.random.speed_fraction": "s_k − s_d is drawn uniformly in ± speed_fraction · "
    "min(δ_S, s_d), so every speed is positive.",
    # [simulation]
    "simulation.t_final": "Horizon [s].",
    "simulation.samples": "Number of evenly spaced output times, both ends included.",
    "simulation.plane": 'The model integrated by the original-plane engines: `"original"` '
    '(the paper\'s, under u, ω) or `"transformed"` (under ν, Ω); the chart engines always '
    "integrate the transformed plane and report samples in this one.",
    "simulation.rtol": "Relative tolerance of the integrator (`SolverSettings.rtol`).",
    "simulation.atol": "Absolute tolerance of the integrator (`SolverSettings.atol`).",
    "simulation.resolution_floor": "Margin D_k/δ_T² below which a run without barrier charts "
    "stops with `barrier_resolution_lost` (the trajectory up to there is a true solution).",
    "simulation.converge_orbit_tol": "Convergence: orbit error at most this fraction of r_d "
    "([when a run is converged](results.md#when-is-a-run-converged)).",
    "simulation.converge_q_tol": "Convergence: \\|\\|q\\| − target\\| at most this "
    "(target 1 for synchronisation, 0 for balancing).",
}

#: Cross-field rules of each table (the models' validators), hand-written.
TABLE_RULES = {
    "geometry": "Give `fence_center` and `fence_radius`, or `fence_polygon` (with optional "
    "`keepout_polygons`, `robot_radius`, `safety_distance`), not both. With a polygon, an "
    "orbit that does not fit inside C′ is refused with the metres it sticks out "
    "(`geometry.orbit_radius: ... reaches 0.02 m beyond C'`); `mobius-formation orbit` places "
    "one ([arenas](../how-to/arenas-sweeps-tuning.md)).",
    "graph": '`kind = "circulant"` needs `offsets`, `kind = "edges"` needs `edges`; neither '
    "is allowed with another kind.",
    "agents": "Either the four lists `x`, `y`, `v`, `theta_deg` (equal lengths, at least one "
    "agent) or `random`, not both.",
}

#: The tables of a scenario file, in the order of the page, with their model attribute path.
TABLES = ["geometry", "graph", "control", "agents", "agents.random", "simulation", "topology"]


def _scenario_module():
    return importlib.import_module(SCENARIO_MODULE)


def _num(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        text = f"{v:g}"
        if "e" in text:
            mant, exp = text.split("e")
            text = f"{mant}e{int(exp)}"
        return text
    if isinstance(v, int):
        return f"{v:,}" if abs(v) >= 100_000 else str(v)
    return repr(v)


def _constraints(meta) -> list[str]:
    """Bounds of the ``annotated_types`` markers (``Gt``, ``Ge``, ``Lt``, ``Le``) in ``meta``,
    also inside a nested ``FieldInfo``."""
    out = []
    for m in meta:
        if type(m).__name__ == "FieldInfo":
            out += _constraints(m.metadata)
            continue
        for attr, sym in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
            if type(m).__name__.lower() == attr:
                out.append(f"{sym} {_num(getattr(m, attr))}")
    return out


def _type(tp) -> tuple[str, list[str], bool]:
    """``(toml type, constraints, optional)`` of an annotation."""
    origin = get_origin(tp)
    if origin is Annotated:
        base, *meta = get_args(tp)
        text, cons, opt = _type(base)
        return text, _constraints(meta) + cons, opt
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        opt = len(args) < len(get_args(tp))
        if len(args) == 1:
            text, cons, _ = _type(args[0])
            return text, cons, opt
        parts = [_type(a) for a in args]
        return " or ".join(p[0] for p in parts), [c for p in parts for c in p[1]], opt
    if origin is Literal:
        return " \\| ".join(f'`"{a}"`' for a in get_args(tp)), [], False
    if origin is list:
        (item,) = get_args(tp)
        text, cons, _ = _type(item)
        plural = {"number": "numbers", "integer": "integers", "text": "texts"}.get(text, text)
        return f"list of {plural}", [f"each {c}" for c in cons], False
    if origin is tuple:
        return "[" + ", ".join(_type(a)[0] for a in get_args(tp)) + "]", [], False
    if isinstance(tp, type):
        if issubclass(tp, bool):
            return "true / false", [], False
        if issubclass(tp, int):
            return "integer", [], False
        if issubclass(tp, float):
            return "number", [], False
        if issubclass(tp, str):
            return "text", [], False
        if hasattr(tp, "model_fields"):
            return "table", [], False
    return str(tp), [], False


def _model_at(path: str):
    mod = _scenario_module()
    model = mod.Scenario
    for part in path.split("."):
        field = model.model_fields[part]
        model = _submodel(field.annotation)
    return model


def _submodel(tp):
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType, Annotated):
        for a in get_args(tp):
            m = _submodel(a)
            if m is not None:
                return m
        return None
    return tp if isinstance(tp, type) and hasattr(tp, "model_fields") else None


def field_paths() -> list[str]:
    """The dotted path of every field of a scenario file (tables included)."""
    out = []

    def walk(model, prefix):
        for name, field in model.model_fields.items():
            path = f"{prefix}{name}"
            out.append(path)
            sub = _submodel(field.annotation)
            if sub is not None:
                walk(sub, path + ".")

    walk(_scenario_module().Scenario, "")
    return out


def description(path: str, field) -> str | None:
    return field.description or DESCRIPTIONS.get(path)


def _default(field) -> str:
    if field.is_required():
        return "**required**"
    value = field.get_default(call_default_factory=True)
    if value is None:
        return "–"
    if hasattr(type(value), "model_fields"):
        return "the defaults below"
    if isinstance(value, str):
        return f'`"{value}"`' if value else '`""`'
    return f"`{_num(value)}`"


def _table(path: str | None) -> list[str]:
    model = _scenario_module().Scenario if path is None else _model_at(path)
    prefix = "" if path is None else path + "."
    rows = ["| key | type | default | constraints | meaning |", "|---|---|---|---|---|"]
    for name, field in model.model_fields.items():
        full = prefix + name
        text, cons, _ = _type(field.annotation)
        cons = _constraints(field.metadata) + cons
        desc = description(full, field)
        if desc is None:
            log.warning("scenario reference: no description for field %r", full)
            desc = "(undocumented)"
        rows.append(
            f"| `{name}` | {text} | {_default(field)} | {', '.join(cons) or '–'} | {desc} |"
        )
    return rows


def _builtins() -> list[str]:
    mod = _scenario_module()
    rows = ["| name | agents | horizon | pattern | description |", "|---|---|---|---|---|"]
    for name, desc in mod.builtin_scenarios().items():
        data = tomllib.loads(mod.builtin_path(name).read_text())
        sc = mod.scenario_from_dict(data, name)
        desc = desc.replace("|", "\\|")
        rows.append(
            f"| `{name}` | {sc.agents.count} | {_num(sc.simulation.t_final)} s | "
            f"{sc.control.pattern} | {desc} |"
        )
    return rows


def scenario_markdown() -> str:
    from mobius_formation.analysis import feasibility
    from mobius_formation.model import geometry, graphs

    mod = _scenario_module()
    lo, hi = feasibility.GAIN_RANGE
    example = mod.builtin_path("paper-balancing").read_text().rstrip()
    lines = [
        "# Scenario file reference",
        "",
        f"Generated from the pydantic models of `{SCENARIO_MODULE}` on every docs build: every "
        "table and key of a scenario file, with its type, default and constraints. A built-in "
        "name (`mobius-formation scenarios`) or a path to a TOML file is accepted wherever a "
        "scenario is. How to write one: [your own scenario](../how-to/own-scenario.md).",
        "",
        "## Validation",
        "",
        "TOML, UTF-8, validated **strictly**: unknown keys are errors, and values are never "
        'converted (`kappa1 = true`, `samples = "11"`, `samples = 11.0`, `s_d = "6e-2"`, '
        "`seed = true` are all refused; an integer is accepted where a number is expected); "
        "every number must be finite. Every error names the file, the dotted field and the rule "
        "it broke (`control.kappa1: Input should be greater than 0`, `graph.edges[1][1]: Input "
        "should be a valid integer`, `geometry.fence_radius: orbit ... and boundary ... "
        "intersect or touch`), and every error of a file is reported at once (exit code 2; a "
        "broken hypothesis of the theorems is exit 1, see the "
        "[command line](cli.md#exit-codes)).",
        "",
        "Limits beyond the schema, checked by `check` and `run` (the values are read from the "
        "constants named):",
        "",
        f"- every gain (`s_d`, `delta_S`, `kappa1`, `kappa2`, \\|`K`\\|) in "
        f"[{_num(lo)}, {_num(hi)}] (`feasibility.GAIN_RANGE`), where double precision still "
        "carries the law's terms; gains whose right-hand side overflows at the initial state "
        "are refused, naming the gain;",
        f"- an angular rate on the orbit implied by the gains of at most "
        f"{_num(feasibility.ORBIT_RATE_MAX)} rad/s (`feasibility.ORBIT_RATE_MAX`), naming "
        "`control.s_d` (see [nearly concentric circles](../how-to/own-scenario.md"
        "#nearly-concentric-circles));",
        f"- the fence radius and the centre distance within {_num(1 / geometry.RATIO_MAX)} to "
        f"{_num(geometry.RATIO_MAX)} orbit radii (`geometry.RATIO_MAX`);",
        f"- centres closer than {_num(geometry.CONCENTRIC_TOL)} r_d "
        "(`geometry.CONCENTRIC_TOL`, or `concentric_tol`) use the identity map;",
        f"- at most {_num(graphs.MAX_EDGES)} graph edges (`graphs.MAX_EDGES`; graphs are "
        "sparse throughout);",
        "- a start so far out that its transformed state overflows is reported per agent.",
        "",
        "## Example: the built-in `paper-balancing`",
        "",
        "```toml",
        example,
        "```",
        "",
        "## Top level",
        "",
        *_table(None),
        "",
    ]
    for path in TABLES:
        title = f"[{path}]" if path != "agents.random" else "agents.random (inline table)"
        lines += [f"## `{title}`", ""]
        if path in TABLE_RULES:
            lines += [TABLE_RULES[path], ""]
        lines += [*_table(path), ""]
    lines += [
        "## Built-in scenarios",
        "",
        "Read from the package's scenario files (`mobius-formation scenarios` lists them). "
        "More files, of other geometries, graphs and sizes, are in `examples/` "
        "([your own scenario](../how-to/own-scenario.md#examples)).",
        "",
        *_builtins(),
        "",
    ]
    return "\n".join(lines)


def on_files(files, config):
    files.append(File.generated(config, "reference/scenario.md", content=scenario_markdown()))
    return files

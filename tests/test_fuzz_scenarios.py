"""Property test: random mutations of the built-in scenarios never crash.

Every mutated scenario file must give either a clean :class:`ScenarioError` (each error naming
a field) or a problem whose feasibility report is all finite numbers; the CLI ``check`` must
exit 0, 1 or 2 without a traceback.  (Issue 13.8: 6,000 mutated files gave 170 crashes --
UnicodeDecodeError, numpy's seed error, OverflowError in the roots, MemoryError for a million
agents, NaN in the report.)
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
from importlib import resources

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mobius_formation import ScenarioError, check_feasibility, load_scenario
from mobius_formation.cli.core import app

_DIR = resources.files("mobius_formation.config").joinpath("scenarios")
BUILTINS = {
    p.name: p.read_text()
    for p in sorted(_DIR.iterdir(), key=lambda p: p.name)
    if p.name.endswith(".toml")
}
#: Above this many agents the feasibility table alone takes seconds; such (valid) mutations
#: are covered by the targeted tests below, not here.
FUZZ_MAX_AGENTS = 2000

_SPECIAL_FLOATS = [
    0.0,
    -0.0,
    1e308,
    -1e308,
    5e-324,
    1e-300,
    1e-12,
    1e12,
    1e200,
    math.inf,
    -math.inf,
    math.nan,
]
_SPECIAL_INTS = [0, -1, 1, 2, 3, 7, 10**6, 10**9, 2**63, -(2**63), 10**30]
VALUES = st.one_of(
    st.sampled_from(_SPECIAL_FLOATS),
    st.sampled_from(_SPECIAL_INTS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.booleans(),
    st.text(max_size=6),
    st.sampled_from(
        ["ring", "complete", "circulant", "edges", "small", "large", "cw", "balancing"]
    ),
    st.lists(st.floats(-3, 3), max_size=7),
    st.lists(st.integers(-3, 9), max_size=4),
    st.lists(st.lists(st.integers(-2, 7), max_size=3), max_size=5),
    st.dictionaries(
        st.sampled_from(["count", "seed", "x", "kind"]), st.integers(-5, 10**6), max_size=2
    ),
)


def _paths(obj, prefix=()):
    """Every key/index path into ``obj`` (tables, arrays and their leaves)."""
    out = []
    items = (
        obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else []
    )
    for k, v in items:
        out.append((*prefix, k))
        out += _paths(v, (*prefix, k))
    return out


def _get_parent(d, path):
    for k in path[:-1]:
        d = d[k]
    return d


@st.composite
def mutated_scenarios(draw):
    name = draw(st.sampled_from(sorted(BUILTINS)))
    data = copy.deepcopy(tomllib.loads(BUILTINS[name]))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(data)
        op = draw(st.sampled_from(["set", "set", "set", "scale", "delete", "add"]))
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = _get_parent(data, path)
        key = path[-1]
        try:
            if op == "set":
                parent[key] = draw(VALUES)
            elif op == "scale":
                v = parent[key]
                if isinstance(v, int | float) and not isinstance(v, bool):
                    parent[key] = v * draw(
                        st.sampled_from([-1, 0, 1e-300, 1e-9, 1e9, 1e300, 10**6])
                    )
            elif op == "delete":
                del parent[key]
            elif op == "add" and isinstance(parent, dict):
                parent[draw(st.sampled_from(["count", "seed", "offsets", "edges", "bogus"]))] = (
                    draw(VALUES)
                )
        except (IndexError, KeyError, TypeError):
            pass
    return data


def _toml(data) -> str:
    """Minimal TOML writer for the mutated mappings (tables of scalars, arrays and inline
    tables); floats in repr form (``inf``/``nan`` spelled the TOML way)."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            if math.isnan(v):
                return "nan"
            if math.isinf(v):
                return "inf" if v > 0 else "-inf"
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)  # JSON's escapes are TOML's (\uXXXX, \", \\)
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f'"{k}" = {val(x)}' for k, x in v.items()) + "}"
        raise TypeError(type(v))

    lines = [f'"{k}" = {val(v)}' for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f'["{k}"]')
            lines += [f'"{kk}" = {val(vv)}' for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def _all_finite(obj) -> bool:
    if isinstance(obj, dict):
        return all(_all_finite(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return all(_all_finite(v) for v in obj)
    if isinstance(obj, float):
        return math.isfinite(obj)
    return True


def _load_and_check(path):
    """None for a clean ScenarioError, else the feasibility report (asserting it is sane)."""
    try:
        problem = load_scenario(path)
    except ScenarioError as exc:
        assert exc.errors and all(isinstance(f, str) and f for f, _ in exc.errors), exc.errors
        return None
    assume(problem.n <= FUZZ_MAX_AGENTS)
    rep = check_feasibility(problem)
    assert rep.ok == (not rep.violations)
    for a in rep.agents:  # a non-finite entry is never silent: the agent is flagged
        assert _all_finite(a) or any("double precision" in m for m in a["reasons"]), a
    assert rep.V0 is None or math.isfinite(rep.V0)
    assert rep.bounds is None or _all_finite(rep.bounds), rep.bounds
    for v in rep.violations:
        field = v.split(":", 1)[0]
        assert field and " " not in field, v  # every violation starts with its field
    return rep


_SETTINGS = dict(
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    deadline=None,
)


@given(mutated_scenarios())
@settings(max_examples=250, **_SETTINGS)
def test_mutated_scenarios_load_and_check_cleanly(tmp_path, data):
    f = tmp_path / "mutant.toml"
    f.write_text(_toml(data))
    _load_and_check(f)


@given(st.sampled_from(sorted(BUILTINS)), st.integers(0, 10**6), st.binary(min_size=1, max_size=4))
@settings(max_examples=120, **_SETTINGS)
def test_byte_mutations_are_clean_errors_or_valid(tmp_path, name, where, junk):
    """Raw bytes spliced into the file: non-UTF-8 text and broken TOML are ScenarioErrors."""
    raw = BUILTINS[name].encode()
    i = where % len(raw)
    f = tmp_path / "bytes.toml"
    f.write_bytes(raw[:i] + junk + raw[i + len(junk) :])
    _load_and_check(f)


@given(mutated_scenarios())
@settings(max_examples=40, **_SETTINGS)
def test_cli_check_on_mutants_exits_cleanly(tmp_path, data):
    f = tmp_path / "mutant.toml"
    f.write_text(_toml(data))
    try:
        p = load_scenario(f)
        assume(p.n <= FUZZ_MAX_AGENTS)
    except ScenarioError:
        pass
    r = CliRunner().invoke(app, ["check", str(f)])
    assert r.exit_code in (0, 1, 2), r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output


# ---------------------------------------------------------------------------- the crash classes
@pytest.mark.parametrize(
    "edit, field",
    [
        ({"agents": {"random": {"count": 5, "seed": -3}}}, "agents.random.seed"),
        (
            {"agents": {"random": {"count": 1_000_000, "seed": 1}}, "graph": {"kind": "complete"}},
            "graph.kind",
        ),
        ({"geometry": {"orbit_radius": 1e-300}}, "geometry.fence_radius"),
        ({"geometry": {"fence_center": [1e200, 0.0]}}, "geometry.fence_center"),
        ({"control": {"K": -1e308}}, "control.K"),
        ({"control": {"kappa1": 5e-324}}, "control.kappa1"),
    ],
)
def test_each_reported_crash_class_is_a_clean_error(tmp_path, edit, field):
    data = tomllib.loads(BUILTINS["paper-sync.toml"])
    for section, values in edit.items():
        if section == "agents":
            data["agents"] = values
        else:
            data[section].update(values)
    f = tmp_path / "crash.toml"
    f.write_text(_toml(data))
    try:
        rep = check_feasibility(load_scenario(f))
    except ScenarioError as exc:
        assert field in dict(exc.errors), exc.errors
    else:
        assert not rep.ok and any(v.startswith(field) for v in rep.violations), rep.violations
    r = CliRunner().invoke(app, ["check", str(f)])
    assert r.exit_code in (1, 2) and field in r.output and "Traceback" not in r.output


def test_non_utf8_file_is_a_clean_error(tmp_path):
    f = tmp_path / "latin1.toml"
    f.write_bytes(BUILTINS["paper-sync.toml"].replace("paper-sync", "caf\u00e9").encode("latin-1"))
    with pytest.raises(ScenarioError, match="not UTF-8"):
        load_scenario(f)


def test_a_start_beyond_double_precision_is_flagged_not_silent(tmp_path):
    data = tomllib.loads(BUILTINS["paper-sync.toml"])
    data["agents"]["x"][1] = 1e308
    data["agents"]["y"][1] = 1e308
    f = tmp_path / "far.toml"
    f.write_text(_toml(data))
    rep = check_feasibility(load_scenario(f))
    assert not rep.ok and rep.agents[1]["feasible"] is False
    assert any(v.startswith("agents[1]:") and "double precision" in v for v in rep.violations)
    r = CliRunner().invoke(app, ["check", str(f)])
    assert r.exit_code == 1 and "Traceback" not in r.output
    r = CliRunner().invoke(app, ["check", str(f), "--json"])
    assert r.exit_code == 1 and json.loads(r.output)["ok"] is False

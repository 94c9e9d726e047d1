"""``summary.json`` follows its schema; the documented schema is the generated one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mobius_formation.results.schema import SUMMARY_SCHEMA, main, validate_summary

DOC = Path(__file__).resolve().parents[1] / "docs" / "reference" / "summary.schema.json"


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    from mobius_formation import load_scenario, simulate
    from mobius_formation.results import write_results

    res = simulate(load_scenario("paper-sync").replace(t_final=10.0, samples=11), progress=False)
    out = tmp_path_factory.mktemp("s") / "run"
    write_results(res, out)
    return json.loads((out / "summary.json").read_text())


def test_a_written_summary_follows_the_schema(summary):
    validate_summary(summary)
    # the schema names every field (``tolerance_check`` only after --tolerance-check)
    optional = {"tolerance_check", "events", "segments"}  # events, segments: dynamic topologies
    assert set(summary) | optional == set(SUMMARY_SCHEMA["properties"])


def test_a_broken_summary_is_refused_naming_the_fields(summary):
    bad = dict(summary, status="finished", n_steps="many")
    bad.pop("lambda")
    bad["surprise"] = 1
    with pytest.raises(ValueError) as err:
        validate_summary(bad)
    text = str(err.value)
    for field in ("status", "n_steps", "lambda", "surprise"):
        assert f"  {field}:" in text, text


def test_the_documented_schema_is_the_generated_one(tmp_path):
    out = tmp_path / "schema.json"
    assert main([str(out)]) == 0
    assert json.loads(out.read_text()) == SUMMARY_SCHEMA
    assert DOC.is_file(), "run: python -m mobius_formation.results.schema " + str(DOC)
    assert json.loads(DOC.read_text()) == SUMMARY_SCHEMA, (
        "docs/reference/summary.schema.json is stale: python -m mobius_formation.results.schema "
        "docs/reference/summary.schema.json"
    )

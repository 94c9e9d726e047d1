"""The schema of ``summary.json`` (:func:`mobius_formation.results.data.write_results`).

One pydantic model, :class:`SummaryFile`, states every top-level field of the file with its
type; :data:`SUMMARY_SCHEMA` is its JSON Schema (``docs/reference/summary.schema.json`` is
this, written by ``python -m mobius_formation.results.schema``, and a test keeps the two
equal).  Floats are ``null`` where the run produced no finite value (``json_safe``).  Nested
free-form tables (``engine``, ``diagnostics``, ``geometry``, ``graph``) are objects of plain
data; the hand-over record and the safety headline are typed.

>>> from mobius_formation.results.schema import validate_summary
>>> validate_summary(summary_dict)  # doctest: +SKIP
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

__all__ = ["SummaryFile", "HandOffRecord", "SafetyHeadline", "SUMMARY_SCHEMA", "validate_summary"]

Num = float | None
Status = Literal[
    "success", "barrier_resolution_lost", "step_failed", "wall_time_exceeded", "interrupted"
]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class HandOffRecord(_Strict):
    """``summary["handoff"]``: a run continued by a second engine
    (:class:`mobius_formation.sim.engines.base.HandOff`)."""

    engine: str
    reason: str
    continued_with: str
    t: Num
    min_D_ratio_at_handoff: Num
    V_jump: Num
    V_seam_rounding: Num
    second_leg_wall_s: Num


class SafetyHeadline(_Strict):
    """``summary["safety"]`` (:func:`mobius_formation.results.data.safety_headline`)."""

    barrier_gap: Num
    log10_barrier_gap: Num
    log10_D_ratio: Num
    agent: int
    time: Num
    max_speed_error_ratio: Num
    min_fence_clearance_m: Num


class ChartSwitch(_Strict):
    """One entry of ``summary["chart_switches"]``."""

    t: Num
    agent: int
    to: Literal["chart", "ordinary"]
    D_ratio: Num


class SummaryFile(_Strict):
    """Every top-level field of ``summary.json``."""

    status: Status
    success: bool
    message: str
    safety: SafetyHeadline
    scenario: str
    n_agents: int
    pattern: str
    plane: Literal["original", "transformed"]
    alpha: Num
    sigma: Num
    lambda_: Num = Field(alias="lambda")  # a Python keyword: the field has its alias
    mu: Num
    delta_T: Num
    t_final: Num
    t_reached: Num
    stop_time: Num
    stop_agent: int | None
    stop_kind: Literal["chart_floor", "resolution_floor", "speed_floor"] | None = None
    max_E_ratio: Num
    min_D_ratio: Num
    min_D_time: Num
    min_D_agent: int
    min_log10_D_ratio: Num
    min_barrier_gap: Num
    chart_switches: list[ChartSwitch]
    handoff: HandOffRecord | None
    max_speed_error_ratio: Num
    min_fence_clearance_m: Num
    min_fence_clearance_time: Num
    min_fence_clearance_agent: int
    # null with one agent (no pair); absent in summaries written before the field existed
    min_pair_distance_m: Num = None
    min_pair_distance_time: Num = None
    min_pair_distance_pair: list[int] | None = None
    lyapunov_nonincreasing: bool
    max_lyapunov_increase: Num
    lyapunov_tolerance: Num
    V_initial: Num
    V_final: Num
    final_order_parameter: Num
    final_max_orbit_error_m: Num
    final_max_error_e_m: Num
    time_to_converge: Num
    convergence_note: str
    convergence_criteria: dict[str, Num]
    n_steps: int
    n_rejected_barrier: int
    rhs_evaluations: int
    jacobian_evaluations: int
    lu_decompositions: int
    wall_time_s: Num
    engine: dict[str, Any]
    tolerance_check: dict[str, Any] | None = None
    events: list[dict[str, Any]] | None = None  # dynamic topologies only
    segments: list[dict[str, Any]] | None = None
    diagnostics: dict[str, Any]
    samples: int
    allow_noncirculant_balancing: bool
    geometry: dict[str, Any]
    graph: dict[str, Any]
    gains: dict[str, Num]
    initial_state: dict[str, list[Num]]
    units: dict[str, str]


def _schema() -> dict[str, Any]:
    schema = SummaryFile.model_json_schema(by_alias=True)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "mobius-formation summary.json"
    return schema


#: The JSON Schema of ``summary.json`` (draft 2020-12).
SUMMARY_SCHEMA: dict[str, Any] = _schema()


def validate_summary(summary: dict[str, Any]) -> SummaryFile:
    """Check a ``summary.json`` content against the schema.

    Raises
    ------
    ValueError
        Naming every offending field (dotted) and the rule it broke.
    """
    try:
        return SummaryFile.model_validate(summary)
    except ValidationError as exc:
        lines = [
            f"  {'.'.join(str(p) for p in e['loc']) or '(top)'}: {e['msg']}" for e in exc.errors()
        ]
        raise ValueError("summary.json does not follow its schema:\n" + "\n".join(lines)) from None


def main(argv: list[str] | None = None) -> int:
    """Write the schema: ``python -m mobius_formation.results.schema [PATH]`` (default
    stdout)."""
    argv = sys.argv[1:] if argv is None else argv
    text = json.dumps(SUMMARY_SCHEMA, indent=2) + "\n"
    if argv:
        Path(argv[0]).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

"""The comparison table of docs/baselines.md: the paper's controller against the baselines.

Runs :func:`mobius_formation.design.baselines.compare` on both paper scenarios (their own horizons:
300 s and 1200 s) and on RANDOM random feasible scenarios (random geofence geometry,
3-6 agents on a ring, random pattern, the paper's gains, initial states drawn inside the
feasible set W_delta with ``random_feasible_state``; horizon ``--t-final``, default 120 s),
and writes

- ``docs/baselines-table.csv``: one row per scenario and method (every metric);
- ``docs/baselines-table.md``: the paper scenarios' tables and the random set's summary;
- ``docs/img/compare-paper-sync.png``, ``docs/img/compare-paper-balancing.png``.

Usage::

    .venv/bin/python scripts/compare_baselines.py            # 100 random scenarios
    .venv/bin/python scripts/compare_baselines.py --random 10 --t-final 60   # quicker
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from mobius_formation import load_scenario
from mobius_formation.design.baselines import METHODS, compare
from mobius_formation.model.problem import random_ring_problem

ROOT = Path(__file__).resolve().parents[1]


def summarise(df: pd.DataFrame) -> pd.DataFrame:
    """Per method over the random set: how often it left the fence, fitted, converged..."""
    out = []
    for m in METHODS:
        d = df[df.method == m]
        ran = d[d.status != "start_does_not_fit"]
        row = {
            "method": m,
            "scenarios": len(d),
            "ran": len(ran),
            "left geofence": int(ran.left_geofence.sum()),
            "median closest to fence [m]": ran.min_fence_clearance_m.median(),
            "min closest to fence [m]": ran.min_fence_clearance_m.min(),
            "converged": int(ran.time_to_converge.notna().sum()),
            "median converged at [s]": ran.time_to_converge.median(),
            "median final orbit error [m]": ran.final_max_orbit_error_m.median(),
            "median final ||q| − target|": ran.final_pattern_error.median(),
            "median peak |u| [m/s²]": ran.peak_abs_u.median(),
            "median peak |ω| [rad/s]": ran.peak_abs_omega.median(),
            "median effort": ran.control_effort.median(),
        }
        if m == "cbf":
            row["QP infeasible (agent-samples)"] = int(d.qp_infeasible_samples.sum())
        if m == "concentric":
            row["start fits"] = len(ran)
            row["median permitted area lost"] = d.permitted_fraction_lost.median()
        out.append(row)
    return pd.DataFrame(out)


def _md(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        cells = []
        for c in cols:
            v = r[c]
            if isinstance(v, float):
                cells.append("—" if math.isnan(v) else f"{v:.3g}")
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--random", type=int, default=100, help="number of random scenarios")
    ap.add_argument("--t-final", type=float, default=120.0, help="random scenarios' horizon [s]")
    ap.add_argument("--samples", type=int, default=601, help="random scenarios' samples")
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--skip-paper", action="store_true", help="only the random set")
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)
    rows: list[dict] = []
    paper_md = []
    t0 = time.time()
    if not args.skip_paper:
        for name in ("paper-sync", "paper-balancing"):
            prob = load_scenario(name)
            comp = compare(prob)
            rows += comp.rows()
            fig = comp.plot()
            (args.out / "img").mkdir(parents=True, exist_ok=True)
            fig.savefig(args.out / "img" / f"compare-{name}.png", dpi=110, bbox_inches="tight")
            notes = "\n".join(f"- `{r.method}`: {r.message.splitlines()[0]}" for r in comp.runs)
            paper_md.append(
                f"### `{name}` (horizon {prob.t_final:g} s)\n\n{comp.to_markdown()}\n\n{notes}\n\n"
                f"![trajectories of every method on {name}](img/compare-{name}.png)\n"
            )
            print(f"{name}: done at {time.time() - t0:.0f} s", file=sys.stderr)
    for i in range(args.random):
        prob = random_ring_problem(args.seed0 + i, args.t_final, args.samples)
        rows += compare(prob).rows()
        if (i + 1) % 10 == 0:
            print(f"random {i + 1}/{args.random} at {time.time() - t0:.0f} s", file=sys.stderr)
    df = pd.DataFrame(rows)
    _atomic_write(args.out / "baselines-table.csv", df.to_csv(index=False))
    rnd = df[df.scenario.str.startswith("random-")]
    text = [
        "# Baselines: the comparison table",
        "",
        "Generated by `scripts/compare_baselines.py` (do not edit by hand); every row, with all "
        "metrics, is in [baselines-table.csv](baselines-table.csv). What the methods are and how "
        "to read this: [Baselines](baselines.md).",
        "",
        "## The paper's scenarios",
        "",
        *paper_md,
        f"## {args.random} random feasible scenarios",
        "",
        f"Random geofence geometry (r_d in [0.5, 3] m, λ in [0.05, 0.8], μ − 1 − λ in "
        f"[0.15, 1.5]), 3–6 agents on a ring, synchronisation or balancing at random, the "
        f"paper's gains, initial states drawn inside W_δ (|E_k| ≤ 0.6 δ_T); horizon "
        f"{args.t_final:g} s, {args.samples} samples. Seeds {args.seed0}–"
        f"{args.seed0 + args.random - 1}.",
        "",
        _md(summarise(rnd)) if len(rnd) else "(none run)",
        "",
        f"Wall time of this run: {time.time() - t0:.0f} s.",
        "",
    ]
    _atomic_write(args.out / "baselines-table.md", "\n".join(text))
    print(f"wrote {args.out / 'baselines-table.md'} and .csv", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

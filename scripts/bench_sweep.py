"""Sweep throughput: R runs (N = 5, T = 300 s, paper gains, random feasible starts), locally with
the compiled batch engine on all cores and on a Dask LocalCluster, tables compared.

    python scripts/bench_sweep.py --runs 10000 --dask local:2 --out out/bench-sweep

Prints runs per second and per core for each; the two tables must be identical (exit 1 if
not).  A second invocation with the same --out resumes (nothing is recomputed).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import pandas as pd


def main() -> int:
    from mobius_formation.design.sweep import run_sweep, sweep_from_dict

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--dask", default="local:2", help="local:W or tcp://host:port; '' to skip")
    ap.add_argument("--chunk", type=int, default=100)
    ap.add_argument("--out", type=Path, default=Path("out/bench-sweep"))
    ap.add_argument("--t-final", type=float, default=300.0)
    ap.add_argument("--skip-local", action="store_true", help="only the Dask run")
    ap.add_argument(
        "--max-chunks", type=int, default=None, help="Dask: stop after this many new chunks"
    )
    a = ap.parse_args()
    plan = sweep_from_dict(
        {
            "name": "bench",
            "scenario": "paper-balancing",
            "replicates": a.runs,
            "seed": 1,
            "chunk_size": a.chunk,
            "grid": {"simulation.t_final": [a.t_final], "simulation.samples": [301]},
        }
    )
    cores = os.cpu_count() or 1
    print(f"{a.runs} runs, N = 5, T = {a.t_final:g} s, {cores} cores", flush=True)
    # warm the JIT cache outside the timing
    run_sweep(
        sweep_from_dict({**plan["spec"], "replicates": 2, "grid": plan["spec"]["grid"]}),
        a.out / "warm",
    )
    if not a.skip_local:
        t0 = time.perf_counter()
        local = run_sweep(plan, a.out / "local", progress=True)
        tl = time.perf_counter() - t0
        nl = local["computed"] * a.chunk
        print(
            f"local: {local['computed']} chunks computed in {tl:.1f} s: {nl / tl:.2f} runs/s, "
            f"{nl / tl / cores:.2f} runs/s/core",
            flush=True,
        )
        print(local["table"]["status"].value_counts().to_dict())
    if not a.dask:
        return 0
    t0 = time.perf_counter()
    dask = run_sweep(plan, a.out / "dask", dask=a.dask, progress=True, max_chunks=a.max_chunks)
    td = time.perf_counter() - t0
    nd = dask["computed"] * a.chunk
    w = int(a.dask.split(":")[1]) if a.dask.startswith("local:") else cores
    print(
        f"dask {a.dask}: {dask['computed']} chunks in {td:.1f} s (cluster start-up and worker "
        f"JIT included): {nd / td:.2f} runs/s, {nd / td / w:.2f} runs/s/worker",
        flush=True,
    )
    # compare every chunk both have finished (all of them unless --max-chunks stopped early)
    parts = sorted(p.name for p in (a.out / "dask" / "parts").glob("part-*.parquet"))
    differ = []
    for name in parts:
        lp = a.out / "local" / "parts" / name
        if not lp.exists():
            continue
        try:
            pd.testing.assert_frame_equal(
                pd.read_parquet(lp), pd.read_parquet(a.out / "dask" / "parts" / name)
            )
        except AssertionError:
            differ.append(name)
    print(f"compared {len(parts)} chunks: {len(differ)} differ {differ[:5]}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())

"""``python -m bench sampled-filter [--quick]``: the filtered sampled batch, batched pass-check
against the per-start filter path.

:func:`~mobius_formation.sim.sampled.sampled_batch` with a safety filter used to run the whole
filter (pose prediction, standstill breaker, ``filter_commands``) once per start set and tick
in Python; it now decides for all due start sets at once which ones the filter returns
unchanged (:func:`~mobius_formation.sim.safety_filter.nominal_passes`) and runs the per-start
path only for the others.  This times the same call with the old path (the private keyword
``_batched_check=False``) and the new one in the same run, for targets that converge so that
most ticks of a long run pass: ``splay-balancing`` on the complete graph of 4 and
``offset-sync`` on a ring of 5 (built as :mod:`bench.filter_campaign` builds them, from the
spaced starts of :func:`bench.filter.spaced_start`, seeds ``0 .. B - 1``), 50 Hz, Khepera IV,
the filter's defaults, latency 0, 4 substeps per tick, for several start-set counts ``B``.  It
prints the CPU time (``time.process_time``) per start set and tick of each path, their ratio,
the share of start-ticks with a filter intervention, and checks that the two outcomes are equal
field for field.  The section is written into bench/RESULTS.md.

Usage: ``python -m bench sampled-filter [--quick] [--starts 1,8,32] [--duration SECONDS]
[--targets splay-balancing:4,offset-sync:5]`` (``--quick``: ``B`` = 1, 8 and 40 s).
"""

from __future__ import annotations

import sys
import time

import numpy as np

SECTION = (
    "## Filtered sampled batch: batched pass-check vs the per-start filter path "
    "(`python -m bench sampled-filter`)"
)


def _arg(argv, name, default):
    if name in argv:
        return argv[argv.index(name) + 1]
    return default


def _starts(name: str, n: int, B: int):
    from bench.filter import spaced_start
    from bench.filter_campaign import _problem
    from mobius_formation.analysis.separation import SEPARATION_MARGIN_M, contact_distance
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.config.scenario import load_scenario

    base = load_scenario(name)
    floor = contact_distance(KHEPERA4.radius_m) + SEPARATION_MARGIN_M
    inits = [spaced_start(base.geometry, base.gains, n, s, floor, KHEPERA4) for s in range(B)]
    prob = _problem(name, n, inits[0])
    stack = [np.stack([getattr(i, k) for i in inits]) for k in ("x", "y", "theta", "v")]
    return prob, stack


def run(name: str, n: int, B: int, T: float, substeps: int = 4) -> dict:
    """Both paths on the same ``B`` starts; CPU and wall seconds of each, and the outcomes."""
    from mobius_formation.config.robots import KHEPERA4
    from mobius_formation.sim.safety_filter import SafetyFilter
    from mobius_formation.sim.sampled import sampled_batch

    prob, (X, Y, TH, V) = _starts(name, n, B)
    filt = SafetyFilter()
    res = {}
    for batched in (False, True):
        c0, w0 = time.process_time(), time.perf_counter()
        o = sampled_batch(
            prob.replace(t_final=T), X, Y, TH, KHEPERA4, 50.0, T, v0=V, substeps=substeps,
            safety_filter=filt, _batched_check=batched,
        )  # fmt: skip
        res[batched] = (time.process_time() - c0, time.perf_counter() - w0, o)
    old, new = res[False][2].as_columns(), res[True][2].as_columns()
    same = all(np.array_equal(old[k], new[k], equal_nan=True) for k in old) and (
        res[False][2].t_end == res[True][2].t_end
    )
    o = res[True][2]
    ticks = int(round(o.t_end * 50.0)) + 1
    return {
        "name": name, "n": n, "B": B, "T": T, "ticks": ticks,
        "old": res[False][:2], "new": res[True][:2], "same": same,
        "hit_share": float(o.filter_ticks.sum()) / (ticks * B),
        "escapes": int(o.filter_escapes.sum()),
    }  # fmt: skip


def _line(r: dict) -> str:
    st = r["ticks"] * r["B"]
    (co, wo), (cn, wn) = r["old"], r["new"]
    return (
        f"{r['name']:<16} {r['n']:>2} {r['B']:>3} {r['T']:>6.0f} {r['hit_share']:>8.1%} "
        f"{r['escapes']:>5} {co / st * 1e3:>10.3f} {cn / st * 1e3:>10.3f} {co / cn:>6.2f} "
        f"{wo:>8.1f} {wn:>8.1f} {'yes' if r['same'] else 'NO':>9}"
    )


def _parsed(argv: list[str], option: str, default: str, parse, expected: str):
    """``parse`` of the option's value; a clear error naming the option if it does not parse."""
    value = _arg(argv, option, default)
    try:
        return parse(value)
    except (ValueError, IndexError):
        raise SystemExit(f"{option}: expected {expected}, got {value!r}") from None


def main(argv: list[str]) -> None:
    from bench._common import Report, header, load_average

    if "--help" in argv or "-h" in argv:
        print(__doc__)
        return
    quick = "--quick" in argv
    sizes = _parsed(argv, "--starts", "1,8" if quick else "1,8,32",
                    lambda v: [int(x) for x in v.split(",")],
                    "comma-separated start-set counts, e.g. 1,8")  # fmt: skip
    T = _parsed(argv, "--duration", "40" if quick else "200", float,
                "a simulated time in seconds, e.g. 200")  # fmt: skip
    targets = _parsed(argv, "--targets", "splay-balancing:4,offset-sync:5",
                      lambda v: [(t.split(":")[0], int(t.split(":")[1])) for t in v.split(",")],
                      "NAME:N pairs, e.g. offset-sync:5")  # fmt: skip
    rep = Report()
    out = rep.out
    out(header(f"sampled-filter {' '.join(argv)}"))
    out(
        "sampled_batch with SafetyFilter() (defaults, standstill breaker on), 50 Hz, Khepera IV, "
        "latency 0, 4 substeps per tick; spaced starts, seeds 0..B-1; CPU = process_time; "
        "'hit' = start-ticks at which the filter changed a command; 'equal' = every "
        "SampledOutcome field equal (NaN = NaN)"
    )
    # compile / load the kernels outside the timing
    run(targets[0][0], targets[0][1], 1, 0.2)
    out(
        f"{'target':<16} {'N':>2} {'B':>3} {'T s':>6} {'hit':>8} {'esc':>5} "
        f"{'old ms/st':>10} {'new ms/st':>10} {'ratio':>6} {'old wall':>8} {'new wall':>8} "
        f"{'equal':>9}"
    )
    for name, n in targets:
        for B in sizes:
            out(_line(run(name, n, B, T)))
            rep.write(SECTION)
    out(f"load average at end: {load_average()}")
    rep.write(SECTION)


if __name__ == "__main__":
    main(sys.argv[1:])

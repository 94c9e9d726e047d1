"""Time ``mobius-formation plot`` of paper-sync (six figures, PNG + PDF) and ``animate``.

``.venv/bin/python scripts/bench_plot.py [--repeat 3] [--animate]``: simulates paper-sync once,
writes its results folder to a temporary directory, then times the figure set (each figure's
build, PNG and PDF separately) and optionally the animation, through the same functions the CLI
calls.  Prints the best of ``--repeat`` runs, wall and CPU time of this process (CPU time is
less sensitive to other load on the machine).  (Not a unit test: timings depend on the machine.)
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from mobius_formation import load_scenario, simulate
from mobius_formation.plotting import figures as plotting
from mobius_formation.plotting.figures import FIGURES
from mobius_formation.plotting.save import save_figure
from mobius_formation.results import load_results, write_results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenario", default="paper-sync")
    ap.add_argument("--animate", action="store_true")
    args = ap.parse_args()
    res = simulate(load_scenario(args.scenario), progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        write_results(res, Path(tmp) / "run")
        res = load_results(Path(tmp) / "run")
        best: dict[str, list[float]] = {}
        totals = []
        for _ in range(args.repeat):
            w_all, c_all = time.perf_counter(), time.process_time()
            for name in FIGURES:
                w0, c0 = time.perf_counter(), time.process_time()
                fig = getattr(plotting, name)(res)
                w1 = time.perf_counter()
                save_figure(fig, Path(tmp) / "fig", name, ("png", "pdf"))
                w2, c2 = time.perf_counter(), time.process_time()
                row = [w1 - w0, w2 - w1, c2 - c0]
                best[name] = [min(a, b) for a, b in zip(best.get(name, row), row, strict=True)]
            totals.append((time.perf_counter() - w_all, time.process_time() - c_all))
        print(f"{args.scenario}: {res.t.size} samples x {res.problem.n} agents")
        print(f"{'figure':24s} {'build':>7s} {'save':>7s} {'cpu':>7s}   [s]  (save: PNG + PDF)")
        for name, (b, sv, c) in best.items():
            kb = (Path(tmp) / "fig" / f"{name}.pdf").stat().st_size / 1024
            print(f"{name:24s} {b:7.2f} {sv:7.2f} {c:7.2f}   (pdf {kb:.0f} KiB)")
        wall = min(w for w, _ in totals)
        cpu = min(c for _, c in totals)
        print(f"six figures, PNG + PDF: best {wall:.2f} s wall, {cpu:.2f} s CPU of {args.repeat}")
        if args.animate:
            from mobius_formation.plotting.animation import animate_result

            w0, c0 = time.perf_counter(), time.process_time()
            animate_result(res, Path(tmp) / "a.gif", mp4=False)
            print(
                f"animate (120 frames, GIF): {time.perf_counter() - w0:.2f} s wall, "
                f"{time.process_time() - c0:.2f} s CPU"
            )


if __name__ == "__main__":
    main()

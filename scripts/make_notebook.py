"""Write notebooks/paper.ipynb (the paper end to end) from the cells below, unexecuted.

Run ``python scripts/make_notebook.py`` after editing the cells; ``tests/test_docs.py``
executes the notebook.  Horizons: paper-sync 300 s (the scenario's), paper-balancing 120 s
(through its closest approach at t = 97 s; the full 1200 s is in the gallery), the experiment's
sampled loop 30 s, the baselines 60 s.
"""

from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parents[1]

CELLS = [
    (
        "md",
        "# Singh & Jain, end to end\n\n"
        "Phase-coordinated circular formation control of unicycles under a non-concentric "
        "geofence: Example 1, Tables I–II, Figs. 2–6, the experiment of Section VII-B on the "
        "simulated fleet, and the baselines. Each `assert` checks a printed value of the paper "
        "(or of NOTES.md's independent solvers). Short horizons where possible (stated).",
    ),
    (
        "code",
        "%matplotlib inline\nimport math\n\nimport numpy as np\n\n"
        "from mobius_formation import Geometry, check_feasibility, load_scenario, simulate\n"
        "from mobius_formation.plotting import (\n"
        "    fig_mobius_mapping,\n"
        "    fig_original_plane,\n"
        "    fig_speeds,\n"
        "    fig_transformed_plane,\n"
        ")",
    ),
    ("md", "## Example 1: the geometry"),
    (
        "code",
        "g = Geometry.from_circles((0, 0), 1.0, (0.5, 0), math.sqrt(2.5))\n"
        "print(g.alpha_small, g.alpha_large, g.image_orbit_radius, g.image_fence_radius)\n"
        "print('delta_T =', round(g.delta_T, 4))\n"
        "assert abs(g.alpha_small - 0.5) < 1e-14 and abs(g.alpha_large - 2) < 1e-14\n"
        "assert round(g.delta_T, 4) == 0.1325\n"
        "fig_mobius_mapping(g, npix=200)",
    ),
    ("md", "## Tables I and II"),
    (
        "code",
        "rep = check_feasibility(load_scenario('paper-balancing'))\n"
        "printed_E = [0.0385, 0.0639, 0.0688, 0.0645, 0.0426]\n"
        "for a, E in zip(rep.agents, printed_E, strict=True):\n"
        "    print(a['agent'] + 1, round(a['abs_E0'], 4), E, round(a['abs_s_err0'], 4))\n"
        "    assert abs(a['abs_E0'] - E) < 2e-3  # agent 2's printed state is rounded (NOTES)\n"
        "assert rep.ok",
    ),
    ("md", "## Synchronization (Figs. 3, 5, 6): 300 s"),
    (
        "code",
        "sync = simulate(load_scenario('paper-sync'), progress=False)\n"
        "d = sync.diagnostics\n"
        "print(sync.message)\n"
        "assert sync.status == 'success' and 2e-7 < d.min_D_ratio < 8e-7\n"
        "assert abs(abs(sync.q[-1]) - 0.9996) < 5e-4\n"
        "assert np.allclose(sync.Omega[-1], 0.12, atol=5e-3)  # s_d / sigma\n"
        "fig_original_plane(sync)",
    ),
    ("code", "fig_transformed_plane(sync)"),
    ("code", "fig_speeds(sync)"),
    ("md", "## Balancing (Figs. 2, 4): 120 s, through the closest approach"),
    (
        "code",
        "bal = simulate(load_scenario('paper-balancing').replace(t_final=120.0, samples=1201),\n"
        "               progress=False)\n"
        "print(bal.message)\n"
        "i60 = np.searchsorted(bal.t, 60.0)\n"
        "D60 = 1 - (bal.E_abs[i60] / bal.problem.geometry.delta_T).max() ** 2\n"
        "print('min D/delta_T^2 at 60 s:', D60)\n"
        "assert 1e-5 < D60 < 3e-5  # NOTES.md: 1.8e-5\n"
        "assert bal.diagnostics.min_fence_clearance_m > 0\n"
        "fig_original_plane(bal)",
    ),
    ("code", "fig_transformed_plane(bal)"),
    ("md", "## Section VII-B: the experiment on the simulated fleet (50 Hz, 30 s)"),
    (
        "code",
        "from mobius_formation.config.robots import KHEPERA4\n"
        "from mobius_formation.robot.preflight import preflight\n"
        "\n"
        "exp = load_scenario('paper-experiment')\n"
        "rep = preflight(exp, KHEPERA4, 50.0, duration=30.0)\n"
        "print('sampled loop crosses the barrier at t =', rep.crossed_at)\n"
        "assert rep.crossed_at is not None and 10 < rep.crossed_at < 30",
    ),
    ("md", "## Baselines (60 s)"),
    (
        "code",
        "from mobius_formation.design.baselines import compare\n"
        "\n"
        "comp = compare(load_scenario('paper-sync').replace(t_final=60.0, samples=601))\n"
        "print(comp.to_markdown())\n"
        "assert comp['spl'].status == 'left_geofence'\n"
        "assert comp['concentric'].status == 'start_does_not_fit'\n"
        "comp.plot()",
    ),
]


def build() -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    for kind, src in CELLS:
        cell = (
            nbformat.v4.new_markdown_cell(src) if kind == "md" else nbformat.v4.new_code_cell(src)
        )
        nb.cells.append(cell)
    return nb


if __name__ == "__main__":
    out = ROOT / "notebooks" / "paper.ipynb"
    nbformat.write(build(), out)
    print(f"wrote {out}")

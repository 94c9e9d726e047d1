"""Sweep / tuner figures are written (PNG) from tables, including degenerate ones."""

from __future__ import annotations

import numpy as np
import pandas as pd

from mobius_formation.plotting.sweep import (
    distributions,
    margin_heatmap,
    pareto_figure,
    sweep_figures,
)

PNG = b"\x89PNG\r\n\x1a\n"


def _table():
    rng = np.random.default_rng(0)
    k1, k2 = np.meshgrid([0.01, 0.1], [1.0, 5.0, 10.0])
    rows = []
    for a, b in zip(k1.ravel(), k2.ravel(), strict=True):
        for r in range(3):
            rows.append(
                {
                    "control.kappa1": a,
                    "control.kappa2": b,
                    "replicate": r,
                    "min_body_clearance_m": rng.uniform(0, 0.2),
                    "time_to_converge": np.nan if r == 0 else rng.uniform(50, 100),
                }
            )
    return pd.DataFrame(rows)


def test_sweep_figures(tmp_path):
    tab = _table()
    paths = sweep_figures(tab, ["control.kappa1", "control.kappa2"], tmp_path)
    assert [p.name for p in paths] == ["distributions.png", "margin_heatmap.png"]
    for p in paths:
        assert p.read_bytes()[:8] == PNG
    assert margin_heatmap(tab, "control.kappa1", "control.kappa2", tmp_path / "h.png").exists()
    assert distributions(tab, tmp_path / "d.png").exists()


def test_pareto_figure_empty_and_full(tmp_path):
    t = pd.DataFrame(
        {"worst_time_to_converge": [50.0, np.inf, 80.0], "min_body_clearance_m": [0.06, 0.1, 0.2]}
    )
    assert pareto_figure(t, t.iloc[[0, 2]], 0.05, tmp_path / "p.png").read_bytes()[:8] == PNG
    assert pareto_figure(t.iloc[:0], t.iloc[:0], 0.05, tmp_path / "e.png").exists()

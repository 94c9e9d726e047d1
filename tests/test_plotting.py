"""Figures: the plotted data are the result's data (checked through the matplotlib objects)."""

from __future__ import annotations

import dataclasses
import math

import matplotlib.colors as mcolors
import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Circle

from mobius_formation.config.scenario import load_scenario
from mobius_formation.plotting.derived import margin_from_D_ratio
from mobius_formation.plotting.figures import FIGURES, plot_result
from mobius_formation.plotting.mobius import fig_mobius_mapping
from mobius_formation.plotting.style import PALETTE, agent_color
from mobius_formation.results import write_results
from mobius_formation.sim.simulate import simulate


@pytest.fixture(scope="module")
def res():
    return simulate(load_scenario("paper-sync").replace(t_final=20.0, samples=201), progress=False)


@pytest.fixture(scope="module")
def figs(res):
    return plot_result(res)


def _ax(fig: Figure, gid: str):
    found = [a for a in fig.axes if a.get_gid() == gid]
    assert len(found) == 1, f"no single axes with gid {gid!r}: {[a.get_gid() for a in fig.axes]}"
    return found[0]


def _agent_line(ax, k: int):
    lines = [ln for ln in ax.get_lines() if ln.get_label() == f"agent {k}"]
    assert len(lines) == 1, [ln.get_label() for ln in ax.get_lines()]
    return lines[0]


def _check_agent_series(ax, t, Y, **tol):
    for k in range(Y.shape[1]):
        ln = _agent_line(ax, k)
        np.testing.assert_array_equal(ln.get_xdata(), t)
        np.testing.assert_allclose(ln.get_ydata(), Y[:, k], **(tol or {"rtol": 0, "atol": 0}))
        assert mcolors.same_color(ln.get_color(), agent_color(k))


def _by_gid(ax, gid):
    items = [a for a in ax.get_children() if a.get_gid() == gid]
    assert len(items) == 1, gid
    return items[0]


def test_all_figures_are_made(figs):
    assert list(figs) == list(FIGURES)
    assert all(isinstance(f, Figure) for f in figs.values())


def test_original_plane_data(res, figs):
    fig = figs["fig_original_plane"]
    g = res.problem.geometry
    ax = _ax(fig, "trajectory")
    for k in range(res.problem.n):
        ln = _agent_line(ax, k)
        np.testing.assert_array_equal(ln.get_xdata(), res.x[:, k])
        np.testing.assert_array_equal(ln.get_ydata(), res.y[:, k])
        start = _by_gid(ax, f"start {k}")
        end = _by_gid(ax, f"end {k}")
        assert (start.get_xdata()[0], start.get_ydata()[0]) == (res.x[0, k], res.y[0, k])
        assert (end.get_xdata()[0], end.get_ydata()[0]) == (res.x[-1, k], res.y[-1, k])
    orbit, fence = _by_gid(ax, "orbit"), _by_gid(ax, "fence")
    assert isinstance(orbit, Circle) and isinstance(fence, Circle)
    assert orbit.center == (g.orbit_center.real, g.orbit_center.imag)
    assert orbit.radius == g.orbit_radius
    assert fence.center == pytest.approx((0.5, 0.0)) and fence.radius == pytest.approx(
        math.sqrt(2.5)
    )
    # |e_k| computed here independently from error_primary (ccw: "+")
    e = np.abs((res.x + 1j * res.y - g.orbit_center) + 1j * g.orbit_radius * np.exp(1j * res.theta))
    _check_agent_series(_ax(fig, "e_abs"), res.t, e, rtol=1e-14, atol=1e-15)
    _check_agent_series(_ax(fig, "u"), res.t, res.u)
    _check_agent_series(_ax(fig, "omega"), res.t, res.omega)


def test_transformed_plane_data(res, figs):
    fig = figs["fig_transformed_plane"]
    ax = _ax(fig, "trajectory")
    for k in range(res.problem.n):
        ln = _agent_line(ax, k)
        np.testing.assert_array_equal(ln.get_xdata(), res.rho[:, k].real)
        np.testing.assert_array_equal(ln.get_ydata(), res.rho[:, k].imag)
    assert _by_gid(ax, "f(orbit)").radius == pytest.approx(0.5)
    assert _by_gid(ax, "f(fence)").radius == pytest.approx(math.sqrt(2 / 5))
    axE = _ax(fig, "E_abs")
    _check_agent_series(axE, res.t, res.E_abs)
    assert _by_gid(axE, "delta_T").get_ydata()[0] == pytest.approx(0.132456, abs=1e-6)
    _check_agent_series(_ax(fig, "nu"), res.t, res.nu)
    axO = _ax(fig, "Omega")
    _check_agent_series(axO, res.t, res.Omega)
    # the paper's steady turn rate s_d / sigma = 0.06 / 0.5
    assert _by_gid(axO, "Omega_steady").get_ydata()[0] == pytest.approx(0.12)


def test_speeds_data(res, figs):
    fig = figs["fig_speeds"]
    _check_agent_series(_ax(fig, "v"), res.t, res.v)
    ax = _ax(fig, "s")
    _check_agent_series(ax, res.t, res.s)
    assert _by_gid(ax, "s_d").get_ydata()[0] == pytest.approx(0.06)


def test_safety_data(res, figs):
    fig = figs["fig_safety"]
    g = res.problem.geometry
    ax = _ax(fig, "margin")
    assert ax.get_yscale() == "log"
    _check_agent_series(ax, res.t, 1.0 - res.E_abs / g.delta_T, rtol=1e-12, atol=0)
    if getattr(res, "barrier_gap", None) is not None:
        _check_agent_series(ax, res.t, res.barrier_gap)
    env = [ln for ln in ax.get_lines() if ln.get_label() == "min over agents, every step"]
    assert len(env) == 1
    np.testing.assert_array_equal(env[0].get_xdata(), res.step_t)
    d = res.step_min_D_ratio
    np.testing.assert_allclose(env[0].get_ydata(), 1.0 - np.sqrt(1.0 - d), rtol=1e-9)
    # the envelope is the minimum over agents of the same margin (at the samples, within
    # the integrator's accuracy)
    at_samples = np.interp(res.t, res.step_t, env[0].get_ydata())
    assert np.all(at_samples <= (1.0 - res.E_abs / g.delta_T).min(axis=1) * (1 + 1e-3) + 1e-9)
    ax = _ax(fig, "clearance")
    assert ax.get_yscale() == "log"
    clearance = g.fence_radius - np.abs(res.x + 1j * res.y - g.fence_center)
    _check_agent_series(ax, res.t, clearance, rtol=1e-13, atol=1e-15)
    mk = _by_gid(ax, "min_clearance")
    assert mk.get_ydata()[0] == res.diagnostics.min_fence_clearance_m
    ax = _ax(fig, "V")
    assert ax.get_yscale() == "log"
    np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), res.V)
    ax = _ax(fig, "q_abs")
    np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), np.abs(res.q))
    assert _by_gid(ax, "q_target").get_ydata()[0] == 1.0  # synchronisation


def test_margin_from_D_ratio_has_no_cancellation():
    d = np.array([0.3, 0.19, 0.5])
    np.testing.assert_allclose(margin_from_D_ratio(d), 1 - np.sqrt(1 - d), rtol=1e-14)
    # where 1 - sqrt(1 - d) cancels to 0, the margin is still d/2 to full precision
    assert margin_from_D_ratio(1e-300) == pytest.approx(5e-301, rel=1e-15)
    assert margin_from_D_ratio(1e-20) == pytest.approx(5e-21, rel=1e-15)
    assert margin_from_D_ratio(0.19) == pytest.approx(0.1, rel=1e-15)
    assert margin_from_D_ratio(1.0) == 1.0


def test_one_legend_entry_per_agent(res, figs):
    for name in (
        "fig_original_plane",
        "fig_transformed_plane",
        "fig_speeds",
        "fig_safety",
        "fig_overview",
    ):
        texts = [t.get_text() for leg in figs[name].legends for t in leg.get_texts()]
        for k in range(res.problem.n):
            assert texts.count(f"agent {k}") == 1, (name, texts)


def test_mobius_mapping_regions_and_circles(res):
    fig = fig_mobius_mapping(res.problem.geometry, npix=101)
    small, large = _ax(fig, "w_plane_small"), _ax(fig, "w_plane_large")
    radii = sorted(p.radius for p in small.patches if isinstance(p, Circle))
    assert radii == pytest.approx([0.5, math.sqrt(2 / 5)])
    radii = sorted(p.radius for p in large.patches if isinstance(p, Circle))
    assert radii == pytest.approx([math.sqrt(5 / 2), 2.0])

    def colour_at(ax, w):
        im = [c for c in ax.get_children() if isinstance(c, AxesImage)][0]
        arr = im.get_array()
        x0, x1, y0, y1 = im.get_extent()
        j = int(round((w.real - x0) / (x1 - x0) * (arr.shape[1] - 1)))
        i = int(round((w.imag - y0) / (y1 - y0) * (arr.shape[0] - 1)))
        return tuple(np.round(arr[i, j], 6))

    inside_C = colour_at(_ax(fig, "z_plane"), 0j)  # centre of C: inside C
    between = colour_at(_ax(fig, "z_plane"), 1.8 + 0j)  # between C and C'
    outside = colour_at(_ax(fig, "z_plane"), -1.9 + 1.2j)  # outside C'
    assert len({inside_C, between, outside}) == 3
    # alpha_s keeps inside inside: w = 0 (image of z = -alpha_s) is inside f(C)
    assert colour_at(small, 0j) == inside_C
    assert colour_at(small, 0.57 + 0j) == between
    assert colour_at(small, 1.2 + 1.2j) == outside
    # alpha_l reverses: w = 0 is the image of z = -2, outside C'; far away is inside C
    assert colour_at(large, 0j) == outside
    assert colour_at(large, 1.8j) == between
    assert colour_at(large, 2.5 + 2.5j) == inside_C


def test_saved_files_png_and_pdf(res, tmp_path):
    out = plot_result(res, tmp_path, figures=["fig_speeds", "fig_mobius_mapping"])
    assert list(out) == ["fig_speeds", "fig_mobius_mapping"]
    for name in out:
        png, pdf = tmp_path / f"{name}.png", tmp_path / f"{name}.pdf"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert pdf.read_bytes()[:5] == b"%PDF-"
    with pytest.raises(ValueError, match="unknown"):
        plot_result(res, figures=["fig_nope"])


def test_result_plot_method(res, tmp_path):
    figs = plot_result(res, tmp_path, figures=["fig_overview"], formats=("png",))
    assert (tmp_path / "fig_overview.png").is_file()
    ax = _ax(figs["fig_overview"], "q_abs")
    np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), np.abs(res.q))


def test_stopped_run_is_said(res):
    stopped = dataclasses.replace(
        res, status="barrier_resolution_lost", stop_time=20.0, stop_agent=1
    )
    fig = plot_result(stopped, figures=["fig_safety"])["fig_safety"]
    assert "stopped at t = 20" in fig.get_suptitle()
    assert "agent 1" in fig.get_suptitle()  # 0-based, as everywhere


def test_balancing_target_and_many_agents():
    pr = load_scenario("paper-balancing").replace(t_final=5.0, samples=51, plane="transformed")
    r = simulate(pr, progress=False)
    figs = plot_result(r, figures=["fig_safety"])
    assert _by_gid(_ax(figs["fig_safety"], "q_abs"), "q_target").get_ydata()[0] == 0.0
    assert len(PALETTE) >= 7 and len(set(PALETTE)) == len(PALETTE)


def test_cli_plot_replots_saved_result(res, tmp_path):
    from typer.testing import CliRunner

    from mobius_formation.cli.core import app

    write_results(res, tmp_path / "run")
    r = CliRunner().invoke(
        app,
        [
            "plot",
            str(tmp_path / "run"),
            "--figure",
            "fig_safety",
            "--format",
            "png",
            "--source",
            "mat",
        ],
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "run" / "figures" / "fig_safety.png").is_file()
    r = CliRunner().invoke(app, ["plot", str(tmp_path / "missing")])
    assert r.exit_code == 2
    r = CliRunner().invoke(app, ["plot", str(tmp_path / "run"), "--figure", "bogus"])
    assert r.exit_code == 2


def test_swarm_figures_draw_collections_and_a_colour_bar():
    """Above MANY_AGENTS agents every per-agent panel is one collection (not N lines) and the
    agents are on a colour bar (1,000 legend entries collapsed the layout and took minutes)."""
    from matplotlib.collections import LineCollection

    from mobius_formation.model.graphs import ring
    from mobius_formation.model.problem import Problem, random_feasible_state
    from mobius_formation.plotting.figures import fig_original_plane, fig_safety
    from mobius_formation.plotting.style import MANY_AGENTS

    base = load_scenario("paper-sync")
    n = 3 * MANY_AGENTS
    init = random_feasible_state(
        base.geometry, base.gains, n, seed=1, error_fraction=0.05, speed_fraction=0.05
    )
    res = simulate(
        Problem(base.geometry, ring(n), base.gains, init, t_final=5.0, samples=11),
        method="multirate",
        progress=False,
    )
    assert res.engine["method"] == "multirate"
    fig = fig_original_plane(res)
    ax = _ax(fig, "trajectory")
    paths = _by_gid(ax, "paths")
    assert isinstance(paths, LineCollection) and len(paths.get_segments()) == n
    np.testing.assert_allclose(paths.get_segments()[7][:, 0], res.x[:, 7])  # agent 7's path
    assert len(ax.get_lines()) < 5  # no per-agent Line2D
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert "agent 0" not in labels  # agents are on a colour bar instead
    cbar = _ax(fig, "agent_colorbar")
    assert f"{n} agents" in cbar.get_ylabel()
    saf = fig_safety(res)
    assert "window end" in _ax(saf, "V").get_title(loc="left")


def test_decimate_keeps_every_pixel_columns_extremes_and_ends():
    from mobius_formation.plotting.derived import decimate

    rng = np.random.default_rng(3)
    T, bins = 50_001, 500
    t = np.linspace(0.0, 1500.0, T)
    Y = np.cumsum(rng.standard_normal((T, 3)), axis=0)
    Y[12_345, 1] = 1e4  # a one-sample spike
    Y[20_000:20_010, 2] = np.nan  # a gap
    keep = decimate(t, Y, bins)
    col = np.minimum((t / 1500.0 * bins).astype(int), bins - 1)  # pixel column of each sample
    for k, i in enumerate(keep):
        assert i.size <= 4 * bins + 10 and np.all(np.diff(i) > 0)
        assert i[0] == 0 and i[-1] == T - 1
        assert 12_345 in keep[1]
        for c in (0, 7, 123, bins - 1):
            m = col == c
            sub = np.isin(np.flatnonzero(m), i)
            assert np.nanmax(Y[m, k]) == np.nanmax(Y[np.flatnonzero(m)[sub], k])
            assert np.nanmin(Y[m, k]) == np.nanmin(Y[np.flatnonzero(m)[sub], k])
    assert np.isnan(Y[keep[2], 2]).sum() == 10
    short = decimate(t[:1000], Y[:1000], bins)
    assert all(np.array_equal(i, np.arange(1000)) for i in short)


def test_plot_of_one_figure_says_one_file_and_shows_progress(res, tmp_path):
    from typer.testing import CliRunner

    from mobius_formation.cli.core import app

    write_results(res, tmp_path / "run")
    r = CliRunner().invoke(
        app,
        ["plot", str(tmp_path / "run"), "-f", "fig_speeds", "--format", "png", "--progress"],
    )
    assert r.exit_code == 0, r.output
    assert "wrote 1 file: " in r.output and "files" not in r.output
    assert "figures:" in r.output and "/1 " in r.output  # the bar (stderr mixed in here)


def test_robust_limits_clip_a_spike_and_mark_it():
    from mobius_formation.plotting.derived import robust_limits

    t = np.linspace(0.0, 100.0, 1001)
    Y = np.column_stack([0.3 * np.sin(t), 0.2 * np.cos(t)])
    assert robust_limits(t, Y) is None  # nothing to clip
    Y[0, 0] = 13.0  # the t = 0 spike
    lo, hi = robust_limits(t, Y)
    # 1st-99th percentile after the first 5 % (+-0.3 amplitude), padded by 15 % of the span
    assert 0.29 < hi < 0.45 and -0.45 < lo < -0.29
    Y[500, 1] = 0.5  # a later peak within one span: shown, not clipped
    assert robust_limits(t, Y)[1] >= 0.5


def test_omega_panel_is_scaled_by_steady_values_with_spike_marked():
    from mobius_formation.plotting.figures import fig_original_plane

    pr = load_scenario("paper-sync").replace(t_final=60.0, samples=601)
    r = simulate(pr, progress=False)
    om = r.omega.copy()
    om[0, 2] = 13.0  # a t = 0 spike as large as the issue's
    fig = fig_original_plane(dataclasses.replace(r, omega=om))
    ax = _ax(fig, "omega")
    assert ax.get_ylim()[1] < 2.0
    mk = _by_gid(ax, "off_scale")
    assert mk.get_xdata()[0] == 0.0
    assert "+13 (t = 0 s)" in ax.get_title(loc="left")


def test_twelve_agents_get_a_colour_bar_not_a_wrapped_legend():
    from mobius_formation.model.graphs import ring
    from mobius_formation.model.problem import Problem, random_feasible_state
    from mobius_formation.plotting.style import COLORBAR_AGENTS, agent_colors

    base = load_scenario("paper-sync")
    n = 12
    assert n > COLORBAR_AGENTS
    init = random_feasible_state(base.geometry, base.gains, n, seed=2, error_fraction=0.3)
    r = simulate(
        Problem(base.geometry, ring(n), base.gains, init, t_final=5.0, samples=51),
        progress=False,
    )
    figs = plot_result(r, figures=["fig_original_plane", "fig_safety"])
    for fig in figs.values():
        labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
        assert not any(lb.startswith("agent") for lb in labels)
        _ax(fig, "agent_colorbar")
    cols = agent_colors(n)
    ax = _ax(figs["fig_original_plane"], "u")
    for k in (0, 11):
        assert mcolors.same_color(_agent_line(ax, k).get_color(), cols[k])
    assert len({mcolors.to_hex(c) for c in cols}) == n


def test_keep_out_disc_is_called_so_and_its_band_is_in_view():
    from mobius_formation.plotting.figures import fig_original_plane
    from mobius_formation.plotting.layout import _physical_view

    pr = load_scenario("examples/keep-out-disc.toml").replace(t_final=5.0, samples=51)
    r = simulate(pr, progress=False)
    fig = fig_original_plane(r)
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert any("keep-out disc" in lb for lb in labels)
    assert not any("geofence" in lb for lb in labels)
    # the band's outer edge, pulled back to the physical plane, lies inside the view
    g = r.problem.geometry
    w = max(g.rho_bounds()) * np.exp(1j * np.linspace(0, 2 * np.pi, 50))
    edge = g.to_physical(g.f_inv(w))
    x0, x1, y0, y1 = _physical_view(r)
    assert np.all((edge.real > x0) & (edge.real < x1) & (edge.imag > y0) & (edge.imag < y1))


def test_chart_handoff_is_a_legend_entry_not_a_label_over_the_curves():
    bal = load_scenario("paper-balancing").replace(t_final=90.0, samples=91)
    # radau-numba hands over to the chart engine at CHART_HANDOFF (auto starts in charts)
    r = simulate(bal, method="radau-numba", progress=False)
    assert r.diagnostics.handoff is not None
    fig = plot_result(r, figures=["fig_safety"])["fig_safety"]
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert any(lb.startswith("hand-over to barrier charts (t = ") for lb in labels)
    assert not [t for t in _ax(fig, "margin").texts if "barrier charts" in t.get_text()]

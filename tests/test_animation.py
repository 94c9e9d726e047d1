"""Animation: an n-frame GIF is written headless (frames counted with Pillow)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image, ImageSequence

from mobius_formation.config.scenario import load_scenario
from mobius_formation.plotting.animation import animate_result, ffmpeg_available, frame_indices
from mobius_formation.results import write_results
from mobius_formation.sim.simulate import simulate


@pytest.fixture(scope="module")
def res():
    pr = load_scenario("paper-sync").replace(t_final=20.0, samples=201, plane="transformed")
    return simulate(pr, progress=False)


def test_frame_indices_span_the_run():
    t = np.linspace(0, 10, 101)
    idx = frame_indices(t, 11)
    np.testing.assert_array_equal(idx, np.arange(0, 101, 10))
    assert frame_indices(t, 1000).size == 101  # clipped to the samples
    assert len(set(frame_indices(t, 37).tolist())) == 37


@pytest.mark.parametrize("n", [1, 7])
def test_gif_has_n_frames(res, tmp_path, n):
    paths = animate_result(res, tmp_path / "a.gif", frames=n, width_px=360, mp4=False)
    assert paths == [tmp_path / "a.gif"]
    with Image.open(paths[0]) as im:
        assert im.format == "GIF"
        assert im.n_frames == n
        assert im.size[0] == 360
        frames = [f.convert("RGB") for f in ImageSequence.Iterator(im)]
    if n > 1:
        # Frames differ (agents move, the time stamp changes) ...
        assert np.any(np.asarray(frames[0]) != np.asarray(frames[-1]))
        # ... and the agents' colours survive the palette (agent 1: #0072B2).
        last = np.asarray(frames[-1]).reshape(-1, 3).astype(int)
        assert np.any(np.all(np.abs(last - [0, 114, 178]) <= 3, axis=1))


def test_folder_target_and_cli(res, tmp_path):
    from typer.testing import CliRunner

    from mobius_formation.cli.core import app

    write_results(res, tmp_path / "run")
    r = CliRunner().invoke(
        app,
        [
            "animate",
            str(tmp_path / "run"),
            "--frames",
            "4",
            "--width",
            "300",
            "--no-mp4",
            "--source",
            "netcdf",
        ],
    )
    assert r.exit_code == 0, r.output
    with Image.open(tmp_path / "run" / "animation.gif") as im:
        assert im.n_frames == 4
    # a folder as the target
    (tmp_path / "anim").mkdir()
    p = animate_result(res, tmp_path / "anim", frames=3, width_px=300, mp4=False)[0]
    assert p == tmp_path / "anim" / "animation.gif"


@pytest.mark.skipif(not ffmpeg_available(), reason="ffmpeg not installed")
def test_mp4_when_ffmpeg(res, tmp_path):  # pragma: no cover - depends on the system
    paths = animate_result(res, tmp_path / "a.gif", frames=5, width_px=320, mp4=True)
    assert paths[1].suffix == ".mp4" and paths[1].stat().st_size > 0


@pytest.mark.skipif(ffmpeg_available(), reason="ffmpeg installed")
def test_mp4_required_without_ffmpeg(res, tmp_path):
    with pytest.raises(RuntimeError, match="ffmpeg"):
        animate_result(res, tmp_path / "a.gif", frames=2, mp4=True)


def test_swarm_animation_draws_trails_as_collections(tmp_path):
    """Above MANY_AGENTS agents the trails are one collection per panel whose segments follow
    the agents (frame by frame), and the GIF is written."""
    from matplotlib.collections import LineCollection

    from mobius_formation.model.graphs import ring
    from mobius_formation.model.problem import Problem, random_feasible_state
    from mobius_formation.plotting.animation import _Scene
    from mobius_formation.plotting.style import MANY_AGENTS

    base = load_scenario("paper-sync")
    n = 2 * MANY_AGENTS
    init = random_feasible_state(
        base.geometry, base.gains, n, seed=2, error_fraction=0.05, speed_fraction=0.05
    )
    res = simulate(
        Problem(base.geometry, ring(n), base.gains, init, t_final=4.0, samples=9), progress=False
    )
    an = _Scene(res, trail=0.0, width_px=360, dpi=100)
    an.update(8)
    lc = an.trails[0][0]
    assert isinstance(lc, LineCollection) and len(lc.get_segments()) == n
    np.testing.assert_allclose(lc.get_segments()[5][:, 1], res.y[:, 5])  # agent 5's trail
    paths = animate_result(res, tmp_path / "s.gif", frames=3, width_px=360, mp4=False)
    assert paths[0].stat().st_size > 0


def test_blitted_frames_equal_full_redraws(res):
    """The fast path (static background drawn once, moving artists over it) gives the same
    pixels as redrawing the whole figure, frame by frame (the circles stay above the trails)."""
    from mobius_formation.plotting.animation import _Scene
    from mobius_formation.plotting.style import style

    with style():
        fast = _Scene(res, 10.0, 420, 100, blit=True)
        full = _Scene(res, 10.0, 420, 100, blit=False)
        for i in frame_indices(res.t, 5):
            fast.update(int(i))
            full.update(int(i))
            np.testing.assert_array_equal(fast.rgba(), full.rgba())


def test_progress_bar_counts_frames(res, tmp_path, capsys):
    animate_result(res, tmp_path / "p.gif", frames=4, width_px=300, mp4=False, progress=True)
    err = capsys.readouterr().err
    assert "frames:" in err and "/4 " in err  # the bar (refreshes are timed, so not 4/4)

"""bench.filter_campaign: its options are checked before any run, each error naming the
option and the rule it broke."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: bench

import bench.filter_campaign as fc  # noqa: E402


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--targets", "paper-sync"], "--targets: 'paper-sync' is not a spaced target"),
        (["--targets", "nosuch"], "--targets: 'nosuch'"),
        (["--n", "1"], "--n: comma-separated integers >= 2"),
        (["--n", "4,x"], "--n: comma-separated integers >= 2"),
        (["--latency", "-0.01"], "--latency: comma-separated seconds >= 0"),
        (["--starts", "0"], "--starts: one integer >= 1"),
        (["--starts", "2,3"], "--starts: one integer >= 1"),
        (["--cap", "nan"], "--cap: one number of seconds > 0"),
        (["--jobs"], "--jobs: needs a value"),
        (["--offset-order", "random"], "--offset-order"),
    ],
)
def test_bad_options_name_the_option(argv, needle, monkeypatch):
    # nothing may run: a cell reached is a failure of the check
    monkeypatch.setattr(fc, "cell", lambda *a, **k: pytest.fail("a cell ran"))
    with pytest.raises(SystemExit) as info:
        fc.main(argv)
    assert needle in str(info.value)

"""bench._common: the header line and the section every bench writes, against the literal
formats the benches wrote before they shared them."""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: bench

import bench._common as common  # noqa: E402

T0 = time.struct_time((2030, 1, 2, 3, 4, 5, 2, 2, 0))


def _fixed(monkeypatch):
    monkeypatch.setattr(common, "commit", lambda: "abc1234")
    monkeypatch.setattr(common.os, "getloadavg", lambda: (0.5, 0.25, 1.0))
    monkeypatch.setattr(common.time, "gmtime", lambda *a: T0)


def test_header_is_the_benches_header_line(monkeypatch):
    _fixed(monkeypatch)
    assert common.utc_date() == "2030-01-02 03:04 UTC"
    assert common.header("sampled-filter --quick") == (
        "date: 2030-01-02 03:04 UTC; commit abc1234; command: python -m bench sampled-filter "
        "--quick; load average at start: 0.50, 0.25, 1.00"
    )
    m = (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}"
    )
    assert common.header("filter", f"machine: {common.machine()}", "daqp") == (
        "date: 2030-01-02 03:04 UTC; commit abc1234; command: python -m bench filter; "
        f"machine: {m}; daqp; load average at start: 0.50, 0.25, 1.00"
    )


def test_report_prints_keeps_and_writes_the_section(capsys, monkeypatch):
    kept: list[str] = ["first"]
    rep = common.Report(kept)
    rep.out("a")
    rep.out("b c")
    assert kept == ["first", "a", "b c"] and rep.lines is kept
    assert capsys.readouterr().out == "a\nb c\n"
    assert rep.section("## T") == "## T\n\n```\nfirst\na\nb c\n```\n"
    import bench.panel

    got = []
    monkeypatch.setattr(
        bench.panel, "_write_section", lambda text, title: got.append((text, title))
    )
    rep.write("## T")
    assert got == [("## T\n\n```\nfirst\na\nb c\n```\n", "## T")]
    assert common.Report().lines == []

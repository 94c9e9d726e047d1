"""What every bench section's header and body share, written once: the load average, the
commit, the date, the machine, the header line, and the lines a section collects."""

from __future__ import annotations

import os
import platform
import subprocess
import time

__all__ = ["load_average", "commit", "utc_date", "machine", "header", "Report"]


def load_average() -> str:
    """The 1-, 5- and 15-minute load averages (other jobs on a shared machine)."""
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def commit() -> str:
    """The short commit of the working tree, marked if ``src`` or ``bench`` has uncommitted
    changes; ``"unknown"`` outside a git checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "src", "bench"], capture_output=True, text=True
        ).stdout.strip()
        return out.stdout.strip() + (" (+ uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def utc_date() -> str:
    """Now, as the headers write it: ``YYYY-MM-DD HH:MM UTC``."""
    return time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())


def machine() -> str:
    """The processor, the core count and the Python version."""
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, python "
        f"{platform.python_version()}"
    )


def header(command: str, *also: str) -> str:
    """A section's header line: ``date: D; commit C; command: python -m bench COMMAND;``
    then the parts ``also`` (each followed by ``; ``), then ``load average at start: L``."""
    return "; ".join(
        (
            f"date: {utc_date()}",
            f"commit {commit()}",
            f"command: python -m bench {command}",
            *also,
            f"load average at start: {load_average()}",
        )
    )


class Report:
    """The lines of a bench section: each printed (flushed) as it comes and kept in
    :attr:`lines` (a list given, or a new one)."""

    def __init__(self, lines: list[str] | None = None):
        self.lines = [] if lines is None else lines

    def out(self, s: str) -> None:
        """Print ``s`` and keep it."""
        print(s, flush=True)
        self.lines.append(s)

    def section(self, title: str) -> str:
        """The section ``title`` with the lines kept, in a code block."""
        return title + "\n\n```\n" + "\n".join(self.lines) + "\n```\n"

    def write(self, title: str) -> None:
        """Replace (or append) the section ``title`` of bench/RESULTS.md with
        :meth:`section`."""
        from bench.panel import _write_section

        _write_section(self.section(title), title)

"""MkDocs hook: the measured numbers of ``performance.md`` come from ``bench/RESULTS.md``.

``bench/RESULTS.md`` is the one home of measured numbers (``python -m bench``, ``python -m
bench panel`` and the benchmark scripts write or feed it); ``docs/performance.md`` holds only
prose and the marker :data:`MARKER`, which this hook replaces at build time by

1. a summary table of the latest engine panel (parsed from its section of ``RESULTS.md``),
2. the target lines of the latest ``python -m bench`` block, and
3. the whole of ``RESULTS.md``, its headings moved one level down.

``{{ NAME }}`` in the page is replaced by the value of the constant ``NAME`` of
``mobius_formation.sim.engines.handover`` or ``mobius_formation.config.settings`` (the
thresholds the prose names), so the page cannot drift from the code either.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "bench" / "RESULTS.md"
PAGE = "performance.md"
MARKER = "<!-- generated from bench/RESULTS.md by docs/hooks/bench_results.py -->"
PANEL_SECTION = "## Engine panel (`python -m bench panel`)"

_CASE = re.compile(r"^  (?P<case>\S.*?) \((?P<load>idle|loaded)\):$")
_ENGINE = re.compile(
    r"^    (?P<engine>\S+)\s+(?:(?P<time>[\d.]+) s\s+(?P<ratio>[\d.]+x|-)\s+(?P<status>\w+)"
    r"(?: \(t = (?P<t>[\d.]+) s\))?(?: \[(?P<ran>[^\]]+)\])?|-\s+\(skipped\))"
)
_VERDICT = re.compile(r"^  auto on .*-> (?P<verdict>met|MISSED)")
_CONST = re.compile(r"\{\{ *([A-Z][A-Z0-9_]*) *\}\}")


def _fenced_blocks(text: str) -> list[str]:
    return re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.S | re.M)


def _section(text: str, title: str) -> str:
    """The body of the first section headed exactly ``title`` (up to the next ``## ``)."""
    head, sep, rest = text.partition(title + "\n")
    if not sep:
        raise ValueError(f"bench/RESULTS.md has no section {title!r}")
    out, fence = [], False
    for line in rest.splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and line.startswith("## "):
            break
        out.append(line)
    return "\n".join(out)


def panel_summary(text: str) -> list[str]:
    """Markdown table of the latest engine panel: what ``auto`` ran and how it compares."""
    body = _fenced_blocks(_section(text, PANEL_SECTION))[0]
    date = next((ln for ln in body.splitlines() if ln.startswith("date: ")), "date: ?")
    cases: dict[str, dict[str, list[dict]]] = {}
    current = None
    verdicts = []
    for line in body.splitlines():
        if m := _CASE.match(line):
            current = cases.setdefault(m["case"], {}).setdefault(m["load"], [])
        elif (m := _ENGINE.match(line)) and current is not None:
            if m["time"] is not None:
                current.append(m.groupdict())
        elif m := _VERDICT.match(line):
            verdicts.append(m["verdict"])
        elif not line.startswith("    "):
            current = None
    if not cases:
        raise ValueError("bench/RESULTS.md: no case parsed in the engine panel section")

    def auto_cell(rows):
        auto = next((r for r in rows if r["engine"] == "auto"), None)
        if auto is None:
            return "–", "–", "–"
        ratio = auto["ratio"] if auto["ratio"] != "-" else auto["status"]
        return auto["ran"] or "–", f"{auto['time']} s", ratio

    def ok(rows):  # the named engines that succeeded (auto is one of them, run again)
        return [
            r
            for r in rows
            if r["engine"] != "auto" and r["status"] == "success" and r["ratio"] != "-"
        ]

    lines = [
        f"From the latest engine panel in `bench/RESULTS.md` ({date.removeprefix('date: ')}); "
        "time of `auto` and its ratio to the fastest engine that succeeded on the same case "
        "and load; *loaded*: with one busy neighbour process.",
        "",
        "| case | `auto` ran | idle: `auto` | × fastest | loaded: `auto` | × fastest "
        "| fastest (idle) | slowest that succeeded (idle) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case, loads in cases.items():
        idle, loaded = loads.get("idle", []), loads.get("loaded", [])
        ran, t_idle, r_idle = auto_cell(idle)
        _, t_loaded, r_loaded = auto_cell(loaded)
        good = ok(idle)
        fastest = min(good, key=lambda r: float(r["ratio"][:-1]))["engine"] if good else "–"
        slow = max(good, key=lambda r: float(r["ratio"][:-1])) if good else None
        slowest = f"`{slow['engine']}` {slow['ratio']}" if slow else "–"
        lines.append(
            f"| {case} | {ran} | {t_idle} | {r_idle} | {t_loaded} | {r_loaded} | "
            f"`{fastest}` | {slowest} |"
        )
    if verdicts:
        met = verdicts.count("met")
        lines += ["", f"`auto`'s verdicts in that panel: {met} of {len(verdicts)} met."]
    return lines


def bench_targets(text: str) -> list[str]:
    """The lines of the latest ``python -m bench`` block that state a target."""
    block = _fenced_blocks(text)[0]
    keep = [
        ln.rstrip()
        for ln in block.splitlines()
        if ln.startswith(("date:", "machine:")) or "target" in ln and not ln.startswith("  (")
    ]
    return ["```text", *keep, "```"]


def demoted(text: str) -> str:
    """``RESULTS.md`` without its title, every heading outside code blocks one level down."""
    out, fence = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and line.startswith("# "):
            continue
        elif not fence and line.startswith("#"):
            line = "#" + line
        out.append(line)
    return "\n".join(out).strip("\n")


def generated(text: str) -> str:
    return "\n".join(
        [
            "## The latest engine panel",
            "",
            *panel_summary(text),
            "",
            "## The latest `python -m bench` targets",
            "",
            *bench_targets(text),
            "",
            "## Every measurement (`bench/RESULTS.md`)",
            "",
            "The file below is included as it stands in the repository: each section says "
            "when, on which machine and with which command it was measured.",
            "",
            demoted(text),
            "",
        ]
    )


def _shown(v) -> str:
    """``1e-08`` as ``1e-8``, ``10000.0`` as ``10000``."""
    if isinstance(v, float):
        if v.is_integer() and abs(v) < 1e15:
            return str(int(v))
        mant, _, exp = f"{v:g}".partition("e")
        return f"{mant}e{int(exp)}" if exp else mant
    return str(v)


def constants(markdown: str) -> str:
    from mobius_formation.config import settings
    from mobius_formation.sim.engines import handover

    def value(m):
        name = m[1]
        for mod in (handover, settings):
            if hasattr(mod, name):
                return _shown(getattr(mod, name))
        raise ValueError(f"performance.md: no constant {name} in handover or settings")

    return _CONST.sub(value, markdown)


def on_page_markdown(markdown, page, config, files):
    if page.file.src_uri != PAGE:
        return markdown
    if MARKER not in markdown:
        raise ValueError(f"docs/{PAGE} lost its marker {MARKER!r}")
    markdown = constants(markdown)
    return markdown.replace(MARKER, generated(RESULTS.read_text(encoding="utf-8")))


def on_serve(server, config, builder):
    server.watch(str(RESULTS))
    return server

"""Docs: the paper notebook runs end to end (its cells assert the paper's printed values),
the generated CLI and scenario references cover every command, exit code and field, the README
is a landing page whose two commands are the ones CI runs, and measured numbers live only in
bench/RESULTS.md (the performance page includes it at build time)."""

from __future__ import annotations

import importlib
import importlib.util
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_paper_notebook_executes():
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    nb = nbformat.read(ROOT / "notebooks" / "paper.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3")
    client.execute(cwd=str(ROOT))
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    images = [o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) >= 7  # Möbius map, Figs. 3, 5, 6, 2, 4, baselines


def test_cli_reference_lists_every_command():
    pytest.importorskip("mkdocs")
    spec = importlib.util.spec_from_file_location(
        "cli_reference", ROOT / "docs" / "hooks" / "cli_reference.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text = mod.cli_markdown()
    import typer

    from mobius_formation.cli.core import app

    names = typer.main.get_command(app).commands
    for name in names:
        assert f"`mobius-formation {name}`" in text
    assert "--out" in text and "compare" in text


# --- README as a landing page; measured numbers only in bench/RESULTS.md (issue 22) --------

README = ROOT / "README.md"
README_INSTALL = (
    "python3 -m venv .venv && .venv/bin/pip install -e . && "
    ".venv/bin/mobius-formation run paper-sync --out out/paper-sync"
)
README_TEST = "bash scripts/test.sh"

#: A hand-written measured number: a wall time, a speed-up, a throughput, a date.
_MEASURED = re.compile(
    r"\b\d[\d,.]*\s?(?:s|ms|us|µs|min)\b(?!\w)"  # 0.17 s, 13 ms, 8.8 us
    r"|\b\d[\d,.]*\s?[x×](?=[\s,;.)]|$)"  # 326x, 1.6x, 4.6 ×
    r"|\bper minute\b|/min\b|\bscenarios/min\b"
    r"|\b20\d\d-\d\d-\d\d\b"  # 2026-12-18
)


def _load_hook(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "docs" / "hooks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _code_blocks(text: str) -> list[str]:
    return re.findall(r"^```[^\n]*\n(.*?)^```", text, flags=re.S | re.M)


def test_readme_is_a_landing_page():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 150
    assert "docs/img/" in text  # one figure
    # relative links resolve on GitHub: every one names an existing file
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert (ROOT / target).exists(), target


def test_readme_commands_are_the_ones_ci_runs():
    text = README.read_text(encoding="utf-8")
    blocks = [b.strip().splitlines()[-1] for b in _code_blocks(text) if b.strip()]
    assert README_INSTALL in blocks
    assert README_TEST in blocks
    # .ci/run runs the README's test command (with CI=true), and the script is the one it names
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert re.search(r"^CI=true bash scripts/test\.sh$", ci, flags=re.M)
    assert (ROOT / "scripts" / "test.sh").is_file()
    assert "README's test command" in (ROOT / "scripts" / "test.sh").read_text(encoding="utf-8")
    # the install command installs the project and runs the built-in scenario it names
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert project["scripts"]["mobius-formation"]
    from mobius_formation.config.scenario import builtin_scenarios

    assert "paper-sync" in builtin_scenarios()
    # the docs' getting-started page shows the same two commands
    start = (ROOT / "docs" / "getting-started.md").read_text(encoding="utf-8")
    assert README_INSTALL in start and README_TEST in start


def test_no_hand_written_measured_numbers_in_readme_and_performance_page():
    page = (ROOT / "docs" / "performance.md").read_text(encoding="utf-8")
    hook = _load_hook("bench_results")
    assert hook.MARKER in page  # the measured numbers are generated from bench/RESULTS.md
    for path, text in (
        (README, README.read_text(encoding="utf-8")),
        (ROOT / "docs" / "performance.md", page),
    ):
        prose = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
        found = [m.group(0) for m in _MEASURED.finditer(prose)]
        assert not found, f"{path.name}: measured numbers belong in bench/RESULTS.md: {found}"


def test_performance_page_is_generated_from_bench_results():
    hook = _load_hook("bench_results")
    results = hook.RESULTS.read_text(encoding="utf-8")
    text = hook.generated(results)
    assert "| ring-10000 | multirate |" in text  # the panel's summary table, parsed
    assert "`auto`'s verdicts in that panel" in text
    assert "(target" in text  # the latest `python -m bench` targets
    # every heading of RESULTS.md (outside its code blocks) is on the page, one level down
    demoted = hook.demoted(results)
    fence = False
    for line in results.splitlines():
        fence = fence ^ line.startswith("```")
        if not fence and line.startswith("## "):
            assert "\n#" + line + "\n" in "\n" + demoted + "\n", line
    assert hook.constants("{{ AUTO_SHARED_STEP_MAX_AGENTS }}").isdigit()


def test_no_dated_numbers_in_source_comments():
    dated = re.compile(r"20\d\d-\d\d-\d\d")
    hits = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in sorted((ROOT / "src" / "mobius_formation").rglob("*.py"))
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if dated.search(line)
    ]
    assert not hits, f"dated measurements belong in bench/RESULTS.md: {hits}"


def test_pointers_into_bench_results_name_real_sections():
    """Comments and docs that point at a section of bench/RESULTS.md by name point at one."""
    results = (ROOT / "bench" / "RESULTS.md").read_text(encoding="utf-8")
    headings = [
        ln.lstrip("#").strip().replace("`", "") for ln in results.splitlines() if ln.startswith("#")
    ]
    for rel in (
        "src/mobius_formation/sim/engines/handover.py",
        "src/mobius_formation/sim/engines/radau_numba.py",
    ):
        text = (ROOT / rel).read_text(encoding="utf-8")
        for name in re.findall(r'``bench/RESULTS\.md``[^"]*?"([^"]+)"', text.replace("\n#: ", " ")):
            if name == "Cold start":  # written by `python -m bench cold` (not run yet)
                continue
            assert any(h.startswith(name.replace("`", "")) for h in headings), (rel, name)


def test_scenario_reference_documents_every_field():
    pytest.importorskip("mkdocs")
    hook = _load_hook("scenario_reference")
    paths = hook.field_paths()
    assert "control.kappa1" in paths and "agents.random.seed" in paths
    module = importlib.import_module(hook.SCENARIO_MODULE)
    missing = []
    for path in paths:
        *parents, name = path.split(".")
        model = module.Scenario
        for parent in parents:
            model = hook._submodel(model.model_fields[parent].annotation)
        if hook.description(path, model.model_fields[name]) is None:
            missing.append(path)
    assert not missing, f"describe these fields (Field(description=) or DESCRIPTIONS): {missing}"
    assert not set(hook.DESCRIPTIONS) - set(paths), "DESCRIPTIONS names fields that are gone"
    text = hook.scenario_markdown()
    for path in paths:
        assert f"| `{path.split('.')[-1]}` |" in text
    assert "1e-9, 1e9" in text and "**required**" in text and "| `paper-sync` |" in text


def test_cli_reference_has_every_exit_code():
    pytest.importorskip("mkdocs")
    text = _load_hook("cli_reference").cli_markdown()
    from mobius_formation.cli import core as cli
    from mobius_formation.robot.runner import EXIT_CODES

    documented = {int(c) for c in re.findall(r"^\| (\d+) \|", text, flags=re.M)}
    codes = cli.__doc__.split("Exit codes", 1)[1]
    in_docstring = {int(c) for c in re.findall(r"[;:]\s(\d+)\s", codes)}
    assert {0, 1, 2, 3, 4, 70, 130} <= documented
    assert in_docstring <= documented
    assert cli.EXIT_INTERNAL_ERROR in documented
    assert set(EXIT_CODES.values()) <= documented

"""The one-time move of the flat package into layers (issue 22), kept as the record of it.

``python scripts/relayout.py`` (from the repository root, on a clean tree) moves every module
of ``src/mobius_formation`` to its layer (``MOVES``), rewrites every import inside the package
as an absolute import of the new place, and rewrites dotted module names and source paths in
tests, scripts, benchmarks, docs, the gallery, notebooks and configuration files.  It is
idempotent on an already moved tree (nothing left to move).  Afterwards the layers are
enforced by ``lint-imports`` (``[tool.importlinter]`` in ``pyproject.toml``).
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = "mobius_formation"
SRC = ROOT / "src" / PKG

#: old module (dotted, below the package) -> new module.  A package maps with its contents.
MOVES: dict[str, str] = {
    # the paper's model
    "geometry": "model.geometry",
    "graphs": "model.graphs",
    "planes": "model.planes",
    "control": "model.control",
    "dynamics": "model.dynamics",
    "chart": "model.chart",
    "lyapunov": "model.lyapunov",
    "problem": "model.problem",
    "compiled": "model.compiled",
    # configuration
    "scenario": "config.scenario",
    "settings": "config.settings",
    "arena": "config.arena",
    "robot.profiles": "config.robots",
    # analysis
    "feasibility": "analysis.feasibility",
    "convergence": "analysis.convergence",
    # results and their files
    "atomic": "results.atomic",
    "summary_schema": "results.schema",
    # simulation and engines
    "simulate": "sim.simulate",
    "batch": "sim.batch",
    "sampled": "sim.sampled",
    "realtime": "sim.realtime",
    "engines": "sim.engines",
    # design tools
    "sweep": "design.sweep",
    "tune": "design.tune",
    "baselines": "design.baselines",
    "random_scenarios": "design.random_scenarios",
    # results and plotting become packages; their one module moves inside
    "results": "results.data",
    "plotting": "plotting.figures",
    # plotting
    "plotting_sweep": "plotting.sweep",
    "animation": "plotting.animation",
    # the command line
    "cli": "cli.core",
    "cli_arena": "cli.arena",
    "cli_compare": "cli.compare",
    "cli_plots": "cli.plots",
    "robot.cli": "cli.robots",
}
#: packages whose ``__init__`` re-exports a module's public names (``__all__``, or these)
REEXPORT = {
    "results": ("data", None),
    "plotting": ("figures", None),
    "cli": ("core", ["app", "main", "EXIT_INTERNAL_ERROR", "_entry"]),
}
INTO_PACKAGE: dict[str, str] = {}
#: names of the public API (``mobius_formation.__init__``) that are also module names: kept
PUBLIC = {"simulate"}
#: data folders that move with their layer
DATA_MOVES = {"scenarios": "config/scenarios"}


def new_name(old: str) -> str:
    """The new dotted name (below the package) of ``old``, longest prefix first."""
    parts = old.split(".")
    for i in range(len(parts), 0, -1):
        head = ".".join(parts[:i])
        if head in MOVES:
            return ".".join([MOVES[head], *parts[i:]])
    return old


def _is_module(dotted: str) -> bool:
    p = SRC.joinpath(*dotted.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _module_of(path: Path) -> tuple[str, str]:
    """(module, package) of a source file, dotted below the package."""
    rel = path.relative_to(SRC).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
        return ".".join(parts), ".".join(parts)
    return ".".join(parts), ".".join(parts[:-1])


_FROM = re.compile(r"from\s+(\.+)([\w.]*)\s+import\s+")


def rewrite_relative(path: Path, text: str) -> str:
    """Every relative import of ``text`` (the file at its old ``path``) as an absolute import
    of the new place."""
    _mod, pkg = _module_of(path)
    tree = ast.parse(text)
    lines = text.splitlines(keepends=True)
    edits = []  # (line index, col, end line, end col, replacement)
    for node in ast.walk(tree):
        if not (isinstance(node, ast.ImportFrom) and node.level):
            continue
        base = pkg.split(".") if pkg else []
        base = base[: len(base) - node.level + 1] if node.level > 1 else base
        target = ".".join([*base, *([node.module] if node.module else [])])
        indent = " " * node.col_offset
        if node.module is None or (
            all(_is_module(f"{target}.{a.name}" if target else a.name) for a in node.names)
            and node.module is None
        ):
            out = []
            for a in node.names:
                full = f"{target}.{a.name}" if target else a.name
                if _is_module(full):
                    new = new_name(full)
                    parent, leaf = (new.rsplit(".", 1) + [""])[:2] if "." in new else ("", new)
                    src = f"{PKG}.{parent}" if parent else PKG
                    alias = a.asname or a.name
                    out.append(
                        f"from {src} import {leaf}" + (f" as {alias}" if alias != leaf else "")
                    )
                else:
                    newpkg = new_name(target) if target else ""
                    src = f"{PKG}.{newpkg}" if newpkg else PKG
                    out.append(
                        f"from {src} import {a.name}" + (f" as {a.asname}" if a.asname else "")
                    )
            repl = ("\n" + indent).join(out)
            edits.append(
                (node.lineno - 1, node.col_offset, node.end_lineno - 1, node.end_col_offset, repl)
            )
        else:
            new = new_name(target)
            line = lines[node.lineno - 1]
            m = _FROM.match(line, node.col_offset)
            if not m:
                raise SystemExit(f"{path}:{node.lineno}: cannot parse {line!r}")
            repl = f"from {PKG}.{new} import "
            edits.append((node.lineno - 1, m.start(), node.lineno - 1, m.end(), repl))
    for l0, c0, l1, c1, repl in sorted(edits, reverse=True):
        if l0 == l1:
            lines[l0] = lines[l0][:c0] + repl + lines[l0][c1:]
        else:
            lines[l0] = lines[l0][:c0] + repl + lines[l1][c1:]
            del lines[l0 + 1 : l1 + 1]
    return "".join(lines)


_DOTTED = re.compile(rf"\b{PKG}((?:\.\w+)+)")
_IMPORT_FROM_PKG = re.compile(rf"^(\s*)from {PKG} import ([\w, ]+)$", re.M)


def rewrite_names(text: str) -> str:
    """Dotted names ``mobius_formation.old.x`` and paths ``mobius_formation/old/x.py``."""

    def dotted(m: re.Match) -> str:
        rest = m.group(1)[1:]
        parts = rest.split(".")
        module_use = m.string.startswith(" import", m.end()) or m.string[
            max(0, m.start() - 7) : m.start()
        ].endswith("import ")
        if parts[0] in PUBLIC and len(parts) == 1 and not module_use:
            return m.group(0)  # the public function, not the module of that name
        # only the module part is renamed; attributes after it stay
        for i in range(len(parts), 0, -1):
            head = ".".join(parts[:i])
            if _old_is_module(head):
                return f"{PKG}." + ".".join([new_name(head), *parts[i:]])
        return m.group(0)

    text = _DOTTED.sub(dotted, text)

    def from_pkg(m: re.Match) -> str:
        indent, names = m.group(1), [n.strip() for n in m.group(2).split(",")]
        moved = [
            n for n in names if n.split(" as ")[0] in MOVES and n.split(" as ")[0] not in PUBLIC
        ]
        if not moved:
            return m.group(0)
        out = []
        keep = [n for n in names if n not in moved]
        if keep:
            out.append(f"{indent}from {PKG} import {', '.join(keep)}")
        for n in moved:
            name, _, alias = n.partition(" as ")
            new = MOVES[name]
            parent, leaf = new.rsplit(".", 1)
            alias = alias or name
            out.append(
                f"{indent}from {PKG}.{parent} import {leaf}"
                + (f" as {alias}" if alias != leaf else "")
            )
        return "\n".join(out)

    text = _IMPORT_FROM_PKG.sub(from_pkg, text)

    def path(m: re.Match) -> str:
        rest = m.group(1)
        dotted_rest = rest.removesuffix(".py").replace("/", ".")
        parts = dotted_rest.split(".")
        for i in range(len(parts), 0, -1):
            head = ".".join(parts[:i])
            if head in MOVES or head in INTO_PACKAGE:
                new = new_name(head).replace(".", "/")
                if head in INTO_PACKAGE and i == len(parts):
                    new = INTO_PACKAGE[head].removesuffix(".py")
                tail = "/".join(parts[i:])
                suffix = ".py" if rest.endswith(".py") else ""
                return f"{PKG}/" + "/".join(p for p in (new, tail) if p) + suffix
        return m.group(0)

    return re.sub(rf"\b{PKG}/([\w/]+(?:\.py)?)", path, text)


_OLD_MODULES: set[str] = set()


def _old_is_module(dotted: str) -> bool:
    return dotted in _OLD_MODULES


#: One paragraph per layer: what it holds and what it may import (``lint-imports`` holds the
#: code to it).
LAYERS = {
    "model": """The paper's model: geometry and the Mobius map, interaction graphs, the two planes,
the control laws, the closed-loop dynamics, the barrier chart, the Lyapunov functions and the
problem they make; ``compiled/`` is its compiled twin (the same formulas in numba, tied to this
numpy reference by tests).  Pure functions and value types.  May import: numpy, scipy, numba
and nothing else of this package.""",
    "config": """Configuration: scenario files (pydantic, errors naming the field), solver settings,
polygon arenas, robot profiles and the built-in scenarios (``scenarios/*.toml``).  May import:
``model``.""",
    "analysis": """Analysis without simulation: the feasibility of a problem (Tables I-II, the
hypotheses of the theorems, the post-design bounds) and convergence verdicts.  May import:
``model``, ``config``.""",
    "results": """The result of a run and its files: the data model (``SimulationResult``,
``Diagnostics``), atomic results folders, writers and readers (JSON, CSV, NetCDF, MAT), the
``summary.json`` schema and run comparison.  May import: ``model``, ``config``, ``analysis``.""",
    "sim": """Simulation: ``simulate`` (continuous time, barrier-safe engines in ``engines/``, the
choice of engine), batches, the sampled-data loop and the real-time controller.  May import:
``model``, ``config``, ``analysis``, ``results``.""",
    "plotting": """Figures and animations of results (the paper's figures, the Mobius figure,
sweeps).  May import: ``model``, ``config``, ``analysis``, ``results``, ``sim``.""",
    "design": """Design tools on top of simulation: parameter sweeps (Dask), the gain tuner
(Optuna), baselines, random scenarios.  May import every layer below ``cli`` except ``robot``'s
transports.""",
    "cli": """The command line: one typer app (``app``) and a module per command group, a thin
shell over the public Python API.  May import everything; nothing imports it.""",
}


def fixups() -> None:
    """What the generic rewrite cannot know: resource paths, the kernels' source closure, the
    packaging of data, and one ``__init__`` per layer."""
    sub = [
        (
            "src/mobius_formation/cli/core.py",
            "from mobius_formation.robot import cli as robot_cli",
            "from mobius_formation.cli import robots as robot_cli",
        ),
        (
            "src/mobius_formation/config/scenario.py",
            'resources.files("mobius_formation").joinpath("scenarios"',
            'resources.files("mobius_formation.config").joinpath("scenarios"',
        ),
        (
            "tests/test_fuzz_scenarios.py",
            'resources.files("mobius_formation").joinpath("scenarios"',
            'resources.files("mobius_formation.config").joinpath("scenarios"',
        ),
        (
            "src/mobius_formation/sim/engines/cache.py",
            '"../compiled/model", "../compiled/params"',
            '"../../model/compiled/model", "../../model/compiled/params"',
        ),
        (
            "pyproject.toml",
            'mobius_formation = ["scenarios/*.toml"]',
            '"mobius_formation.config" = ["scenarios/*.toml"]',
        ),
        (
            "pyproject.toml",
            '"mobius_formation.cli.core:_entry"',
            '"mobius_formation.cli:_entry"',
        ),
    ]
    for f, a, b in sub:
        p = ROOT / f
        text = p.read_text()
        if a in text:
            p.write_text(text.replace(a, b))
    for layer, doc in LAYERS.items():
        init = SRC / layer / "__init__.py"
        if init.exists():
            continue
        text = '"""' + doc + '\n"""\n'
        if layer in REEXPORT:
            mod, names = REEXPORT[layer]
            if names is None:
                tree = ast.parse((SRC / layer / f"{mod}.py").read_text())
                names = next(
                    [e.value for e in n.value.elts]
                    for n in tree.body
                    if isinstance(n, ast.Assign)
                    and any(getattr(t, "id", None) == "__all__" for t in n.targets)
                )
            text += f"\nfrom {PKG}.{layer}.{mod} import (  # noqa: F401\n"
            text += "".join(f"    {n},\n" for n in names) + ")\n"
            public = [n for n in names if not n.startswith("_")]
            text += "\n__all__ = [\n" + "".join(f'    "{n}",\n' for n in public) + "]\n"
        init.write_text(text)
        subprocess.run(["git", "add", str(init)], cwd=ROOT, check=True)


def main() -> int:
    if not (SRC / "geometry.py").exists():
        print("relayout: already moved; nothing to do")
        return 0
    for p in SRC.rglob("*.py"):
        mod, _ = _module_of(p)
        if mod:
            _OLD_MODULES.add(mod)
            for i in range(1, mod.count(".") + 1):
                _OLD_MODULES.add(".".join(mod.split(".")[:i]))
    # 1. rewrite every source file at its old place (relative imports need it)
    new_text: dict[Path, str] = {}
    for p in sorted(SRC.rglob("*.py")):
        text = p.read_text()
        new_text[p] = rewrite_relative(p, rewrite_names(text))

    # 2. move
    def git_mv(a: Path, b: Path) -> None:
        b.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(["git", "mv", str(a), str(b)], cwd=ROOT, check=True)

    moved: dict[Path, Path] = {}
    for old, new in sorted(MOVES.items()):
        a = SRC.joinpath(*old.split("."))
        b = SRC.joinpath(*new.split("."))
        if a.with_suffix(".py").is_file():
            git_mv(a.with_suffix(".py"), b.with_suffix(".py"))
            moved[a.with_suffix(".py")] = b.with_suffix(".py")
        elif a.is_dir():
            git_mv(a, b)
            for p in list(new_text):
                if a in p.parents:
                    moved[p] = b / p.relative_to(a)
    for old, rel in INTO_PACKAGE.items():
        a = SRC / f"{old}.py"
        git_mv(a, SRC / rel)
        moved[a] = SRC / rel
    for old, rel in DATA_MOVES.items():
        git_mv(SRC / old, SRC / rel)
    for p, text in new_text.items():
        moved.get(p, p).write_text(text)
    # 3. everything else that names modules or paths
    files = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout.split()
    for f in files:
        p = ROOT / f
        if p.suffix not in (".py", ".md", ".toml", ".yml", ".yaml", ".ipynb", ".sh", ".cfg", ""):
            continue
        if not p.is_file() or SRC in p.parents or f == "scripts/relayout.py":
            continue
        try:
            text = p.read_text()
        except UnicodeDecodeError:
            continue
        new = rewrite_names(text)
        if new != text:
            p.write_text(new)
    fixups()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""furrow's imports form a DAG: no cycle between modules or between subpackages, and every
import goes down the layers of DESIGN.md ("Layers"). Imports are read with ``ast`` from every
module, at module level and inside functions alike (a function-level import is a dependency
too, only a later one)."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "furrow"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("cli",),
    ("eval",),
    ("jobs",),
    ("mapping", "classify"),
    ("features", "farrange"),
    ("graph",),
    ("estimation", "sim"),
    ("metrics",),
    ("io",),
    ("streams", "config", "errors", "furrow"),
)
"""DESIGN.md's layers, top first, by top-level module or subpackage of furrow (``furrow`` is the
package's own ``__init__``). An import may go sideways within a layer if it makes no cycle.
The studies (eval) sit above the jobs: ``furrow eval classifier`` featurises its runs through
the jobs' chain (:func:`furrow.jobs.chain.usable_feature_table`), and no job imports eval (what
both use, the Markdown tables and the run usage, is in io)."""

FACADE = {("furrow", "furrow.jobs"), ("furrow", "furrow.jobs.results")}
"""The one import allowed to go up: the package's ``__init__`` resolves the notebook API
(``furrow.run``, ``furrow.load``: DESIGN.md, jobs) on first use, inside ``__getattr__``. Nothing
below the jobs reaches it: they import ``furrow.<module>``, never these names."""

Edge = tuple[str, str, str]  # importer, imported, "file:line"


def _modules() -> dict[str, Path]:
    mods = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = list(p.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def import_edges() -> tuple[dict[str, Path], list[Edge]]:
    """Every import of a furrow module by a furrow module. ``from a.b import c`` imports
    ``a.b.c`` when that is a module, else ``a.b``; importing ``a.b.c`` also runs the
    ``__init__`` of each package above it that the importer is not already inside."""
    mods = _modules()
    edges: list[Edge] = []
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names
                ]
            where = f"{path.relative_to(PACKAGE.parent)}:{node.lineno}" if targets else ""
            for t in targets:
                if t.split(".")[0] != "furrow":
                    continue
                mine = set(_ancestors(name)) | {name}
                for target in [*_ancestors(t), t]:
                    if target in mods and target not in mine and (name, target) not in FACADE:
                        edges.append((name, target, where))
    return mods, edges


def unit(module: str) -> str:
    """The top-level module or subpackage a module belongs to (``furrow`` for the root)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of a directed graph as [a, b, ..., a], or None when it is acyclic."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m) :] + [m]
            if m not in state and (found := visit(m)):
                return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (found := visit(n)):
            return found
    return None


def _describe(cycle: list[str], edges: list[Edge], key) -> str:
    steps = []
    for a, b in zip(cycle, cycle[1:], strict=False):
        where = next(w for x, y, w in edges if key(x) == a and key(y) == b)
        steps.append(f"{a} -> {b} ({where})")
    return "; ".join(steps)


def test_the_facade_is_the_only_import_going_up_and_is_lazy():
    """``furrow/__init__`` imports the jobs only inside its module ``__getattr__``."""
    tree = ast.parse((PACKAGE / "__init__.py").read_text())
    top = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)]
    assert all((n.module or "").split(".")[:2] != ["furrow", "jobs"] for n in top)
    lazy = [
        n
        for f in tree.body
        if isinstance(f, ast.FunctionDef) and f.name == "__getattr__"
        for n in ast.walk(f)
        if isinstance(n, ast.ImportFrom) and n.module == "furrow.jobs"
    ]
    assert len(lazy) == 1


def test_find_cycle_names_the_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_cycle_between_modules():
    _, edges = import_edges()
    graph: dict[str, set[str]] = defaultdict(set)
    for a, b, _ in edges:
        graph[a].add(b)
    cycle = find_cycle(graph)
    assert cycle is None, f"import cycle between modules: {_describe(cycle, edges, str)}"


def test_no_cycle_between_subpackages():
    _, edges = import_edges()
    graph: dict[str, set[str]] = defaultdict(set)
    for a, b, _ in edges:
        if unit(a) != unit(b):
            graph[unit(a)].add(unit(b))
    cycle = find_cycle(graph)
    assert cycle is None, f"import cycle between subpackages: {_describe(cycle, edges, unit)}"


def test_every_import_goes_down_the_layers():
    mods, edges = import_edges()
    layer = {u: i for i, names in enumerate(LAYERS) for u in names}
    unplaced = sorted({unit(m) for m in mods} - set(layer))
    assert not unplaced, f"furrow.{', furrow.'.join(unplaced)}: not in any layer of LAYERS"
    upward = [f"{a} -> {b} ({w})" for a, b, w in edges if layer[unit(b)] < layer[unit(a)]]
    assert not upward, "imports going up DESIGN.md's layers: " + "; ".join(upward)


def test_heavy_layers_do_not_import_the_cli():
    """The library below the CLI imports neither the command line nor plotting at module level
    (STYLE.md habit 1 asks this of estimation, graph, features and classify)."""
    mods, _ = import_edges()
    for name, path in mods.items():
        if unit(name) not in ("estimation", "graph", "features", "classify", "metrics"):
            continue
        tree = ast.parse(path.read_text())
        top = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom)]
        names = [a.name for n in top if isinstance(n, ast.Import) for a in n.names]
        names += [n.module or "" for n in top if isinstance(n, ast.ImportFrom)]
        bad = [n for n in names if n.split(".")[0] in ("typer", "matplotlib", "rich", "tqdm")]
        if bad:
            pytest.fail(f"{path.relative_to(PACKAGE.parent)} imports {', '.join(bad)}")


CLI_MAY_IMPORT = ("jobs", "eval", "config", "errors", "furrow")
"""What furrow/cli.py may import: the jobs, the studies (eval), and config and errors for the
configuration it loads and the errors it maps to exit code 1."""


def test_the_cli_calls_only_the_jobs_and_the_studies():
    """Each command is a thin wrapper over one job or study (STYLE.md habits 2 and 11): the
    CLI imports nothing of furrow below them, at module level or inside a command."""
    _, edges = import_edges()
    below = sorted(
        {f"{b} ({w})" for a, b, w in edges if a == "furrow.cli" and unit(b) not in CLI_MAY_IMPORT}
    )
    assert not below, "furrow/cli.py imports below the jobs and studies: " + "; ".join(below)

"""The package's import graph: arrows point one way (no cycles) and shared types sit below their users.

The graph is read from the source (absolute `ballbot_lab.*` imports anywhere in a module, those inside
functions and `importlib.import_module("ballbot_lab...")` included), so it needs no import.
"""

from __future__ import annotations

import ast
from pathlib import Path

import ballbot_lab

PACKAGE = Path(ballbot_lab.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported_names(tree: ast.AST) -> list[str]:
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # `from a.b import c` imports the module a.b.c when there is one, else a name of a.b.
            names += [f"{node.module}.{a.name}" for a in node.names]
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute | ast.Name)
            and (node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            names.append(node.args[0].value)
    return [n for n in names if n == "ballbot_lab" or n.startswith("ballbot_lab.")]


def import_graph() -> dict[str, set[str]]:
    """Module -> the ballbot_lab modules it imports."""
    paths = {_module_name(p): p for p in PACKAGE.rglob("*.py")}

    def resolve(name: str) -> str:
        while name not in paths:
            name = name.rpartition(".")[0]
        return name

    graph = {}
    for module, path in paths.items():
        targets = {resolve(n) for n in _imported_names(ast.parse(path.read_text(), str(path)))}
        graph[module] = targets - {module}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while (w := stack.pop()) != v:
                component.append(w)
            if component:
                found.append(sorted([v, *component]))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def unit(module: str) -> str:
    """The top-level unit a module belongs to: ballbot_lab.report.ch3 -> ballbot_lab.report."""
    return ".".join(module.split(".")[:2])


def imports_of(graph: dict[str, set[str]], prefix: str) -> dict[str, set[str]]:
    return {m: targets for m, targets in graph.items() if m == prefix or m.startswith(prefix + ".")}


def test_the_graph_sees_imports_inside_functions_and_by_string():
    source = (
        "import numpy\n"
        "from ballbot_lab.core import errors\n"
        "def f():\n"
        "    import ballbot_lab.store.db\n"
        "    return importlib.import_module('ballbot_lab.balance.spec')\n"
    )
    assert _imported_names(ast.parse(source)) == [
        "ballbot_lab.core.errors",
        "ballbot_lab.store.db",
        "ballbot_lab.balance.spec",
    ]
    assert "ballbot_lab.rl.train" in import_graph()["ballbot_lab.poses.job"]  # imported inside run_ch4


def test_no_module_imports_itself_through_others():
    assert cycles(import_graph()) == []


def test_no_top_level_unit_imports_itself_through_others():
    graph = import_graph()
    units: dict[str, set[str]] = {}
    for module, targets in graph.items():
        units.setdefault(unit(module), set()).update(unit(t) for t in targets if unit(t) != unit(module))
    assert cycles(units) == []


def test_core_imports_only_core():
    upward = {(m, t) for m, targets in imports_of(import_graph(), "ballbot_lab.core").items() for t in targets}
    assert {(m, t) for m, t in upward if unit(t) != "ballbot_lab.core"} == set()


def test_the_ray_and_slurm_executors_do_not_import_the_local_one():
    graph = import_graph()
    for executor in ("ballbot_lab.dispatch.ray_exec", "ballbot_lab.dispatch.slurm_exec"):
        assert "ballbot_lab.dispatch.local" not in graph[executor]
        assert "ballbot_lab.dispatch.core" in graph[executor]


# The layers, bottom first: a unit imports only units of lower layers (none of its own layer but
# itself). cli -> bench / report -> studies -> dispatch -> sweep -> experiments -> the chapter
# packages -> rl / humanoid -> store -> core. The report reads the store and the chapters' specs and
# metrics, never an executor; a study (tune) may hand its runs to an executor.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("core",),
    ("store",),
    ("engines",),
    ("humanoid", "rl"),
    ("falls", "balance", "render"),
    ("poses",),
    ("experiments",),
    ("sweep",),
    ("dispatch",),
    ("studies",),
    ("bench", "report"),
    ("cli",),
    ("__main__",),
)


def _layer_of(unit_name: str) -> int:
    short = unit_name.removeprefix("ballbot_lab.")
    for rank, names in enumerate(LAYERS):
        if short in names:
            return rank
    raise AssertionError(f"{unit_name} is in no layer of LAYERS: place it")


def test_every_unit_imports_only_the_layers_below_it():
    graph = import_graph()
    wrong = set()
    for module, targets in graph.items():
        if module == "ballbot_lab":
            continue  # the package facade registers the gym envs by entry-point string only
        for target in targets:
            if target == "ballbot_lab" or unit(target) == unit(module):
                continue
            if _layer_of(unit(target)) >= _layer_of(unit(module)):
                wrong.add((module, target))
    assert wrong == set()


def test_the_chapter_packages_do_not_import_each_other_sideways():
    graph = import_graph()
    balance = {t for m, targets in imports_of(graph, "ballbot_lab.balance").items() for t in targets}
    assert {t for t in balance if unit(t) in ("ballbot_lab.falls", "ballbot_lab.poses")} == set()
    falls = {t for m, targets in imports_of(graph, "ballbot_lab.falls").items() for t in targets}
    assert {t for t in falls if unit(t) in ("ballbot_lab.poses", "ballbot_lab.balance")} == set()


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_store_modules_import_only_the_layers_below_them():
    # runs / results / poses / calibrations are siblings over the shared helpers, the tables and
    # the engine; none reads another or the package facade that re-exports them. files sits above
    # runs and results.
    below = {
        "ballbot_lab.store.models": set(),
        "ballbot_lab.store._common": {"ballbot_lab.store.models"},
        "ballbot_lab.store.db": {"ballbot_lab.store.models"},
    }
    siblings = ("runs", "results", "poses", "calibrations")
    below |= {
        f"ballbot_lab.store.{m}": {"ballbot_lab.store._common", "ballbot_lab.store.models", "ballbot_lab.store.db"}
        for m in siblings
    }
    # Where the runs' files lie and their checks: over the run and artifact records.
    below["ballbot_lab.store.files"] = {"ballbot_lab.store.runs", "ballbot_lab.store.results"}
    graph = import_graph()
    # Every store module but the facade and the Alembic scripts is placed in `below`.
    layered = {m for m in imports_of(graph, "ballbot_lab.store") if m != "ballbot_lab.store"}
    layered -= set(imports_of(graph, "ballbot_lab.store.migrations"))
    assert layered == set(below)
    upward = {(m, t) for m in layered for t in graph[m] if unit(t) == "ballbot_lab.store" and t not in below[m]}
    assert upward == set()

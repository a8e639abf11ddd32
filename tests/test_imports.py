"""The package's import graph has no cycle.

The graph is read from the source with `ast`, without importing anything. Its nodes are the
modules of `pbvi_bench` (a package's `__init__.py` is a module of its own, named like the
package). Every `import pbvi_bench...` and `from pbvi_bench... import ...` (relative imports
too) is an edge, wherever it stands: at the top, in a `try` or `if`, or inside a function or
method. A lazy import inside a function counts: when the function first runs it executes the
imported module just as a top-level import would, so a cycle through it is a cycle.

Imports under `if TYPE_CHECKING:` are not edges: they never execute, so they cannot take part
in an import-time cycle, and a type checker resolves such cycles itself (the `else:` branch of
such an `if` does execute and counts).

`from pbvi_bench import x` is an edge to `pbvi_bench.x` when `x` is a submodule, else to the
package `pbvi_bench` itself. Importing `pbvi_bench.a.b` also runs the `__init__` of the packages
above it; those implicit edges are not drawn (a package's own modules import their siblings
through it, which is not a cycle at run time), only the module named.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Mapping
from pathlib import Path

PACKAGE = "pbvi_bench"
PACKAGE_DIR = Path(__file__).resolve().parent.parent / PACKAGE

# Cycles allowed for now, each as `find_cycles` reports it (e.g. "pbvi_bench.a -> pbvi_bench.b ->
# pbvi_bench.a"), with a comment saying why and what removes it. Empty: the package has none.
KNOWN_CYCLES: list[str] = []


def module_name(path: Path, root: Path = PACKAGE_DIR) -> str:
    """The dotted name of a module file under the package folder `root`."""
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules(root: Path = PACKAGE_DIR) -> dict[str, Path]:
    """Every module of the package under `root`: dotted name -> file."""
    files = (p for p in root.rglob("*.py") if "__pycache__" not in p.parts)
    return {module_name(path, root): path for path in sorted(files)}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _resolve(name: str, modules: Iterable[str]) -> str | None:
    """`name` itself if it is a module, else its longest dotted prefix that is one (None if none)."""
    known = set(modules)
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in known:
            return candidate
    return None


def imports_of(source: str, module: str, modules: Iterable[str], is_package: bool = False) -> set[str]:
    """The modules of `modules` that `source` (the text of `module`) imports anywhere in it.

    Args:
        source: Python source of the module.
        module: its dotted name (resolves relative imports).
        modules: the dotted names of every module of the package.
        is_package: whether `module` is a package's `__init__` (relative imports start there).
    """
    known = set(modules)
    package = module if is_package else module.rpartition(".")[0]
    found: set[str] = set()

    def add(name: str) -> None:
        target = _resolve(name, known)
        if target is not None:
            found.add(target)

    class Visitor(ast.NodeVisitor):
        def visit_If(self, node: ast.If) -> None:
            if _is_type_checking(node.test):
                for child in node.orelse:
                    self.visit(child)
                return
            self.generic_visit(node)

        def visit_Import(self, node: ast.Import) -> None:
            for alias in node.names:
                add(alias.name)

        def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                add(submodule if submodule in known else base)

    Visitor().visit(ast.parse(source))
    return found


def import_graph(root: Path = PACKAGE_DIR) -> dict[str, set[str]]:
    """Module -> the package's modules it imports (see the module docstring for what counts)."""
    modules = package_modules(root)
    return {
        name: imports_of(path.read_text(), name, modules, is_package=path.name == "__init__.py")
        for name, path in modules.items()
    }


def _canonical(cycle: list[str]) -> list[str]:
    """A cycle `a, b, ..., a` rotated to start at its smallest node."""
    ring = cycle[:-1]
    start = ring.index(min(ring))
    ring = ring[start:] + ring[:start]
    return [*ring, ring[0]]


def reachable(graph: Mapping[str, Iterable[str]], start: str) -> set[str]:
    """Every node a path from `start` reaches (not `start` itself unless it is on a cycle)."""
    seen: set[str] = set()
    todo = list(graph.get(start, ()))
    while todo:
        node = todo.pop()
        if node not in seen:
            seen.add(node)
            todo.extend(graph.get(node, ()))
    return seen


def find_cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """The cycles a depth-first search meets, one per back edge, each as its path `a, b, ..., a`.

    Every strongly connected part of the graph that has a cycle yields at least one (the graph
    has no cycle exactly when the list is empty). Nodes and edges are visited in sorted order and
    each cycle is rotated to start at its smallest node, so the result is deterministic.
    """
    on_stack: dict[str, int] = {}  # node -> its index in `path`
    done: set[str] = set()
    path: list[str] = []
    cycles: list[list[str]] = []

    def visit(node: str) -> None:
        on_stack[node] = len(path)
        path.append(node)
        for target in sorted(graph.get(node, ())):
            if target in on_stack:
                cycle = _canonical([*path[on_stack[target] :], target])
                if cycle not in cycles:
                    cycles.append(cycle)
            elif target not in done:
                visit(target)
        path.pop()
        del on_stack[node]
        done.add(node)

    for node in sorted(graph):
        if node not in done:
            visit(node)
    return cycles


def render(cycle: list[str]) -> str:
    """A cycle as `a -> b -> a`."""
    return " -> ".join(cycle)


def test_find_cycles_on_a_hand_made_graph():
    assert find_cycles({}) == []
    # A diamond has two paths to `d` but no cycle.
    assert find_cycles({"a": {"b", "c"}, "b": {"d"}, "c": {"d"}, "d": set()}) == []
    graph = {"e": {"c"}, "a": {"b"}, "b": {"c"}, "c": {"a", "x"}, "d": {"d"}, "x": set()}
    assert [render(c) for c in find_cycles(graph)] == ["a -> b -> c -> a", "d -> d"]
    # The same cycle entered from another node is reported once, from its smallest node.
    assert find_cycles({"c": {"a"}, "a": {"b"}, "b": {"c"}}) == [["a", "b", "c", "a"]]
    # Two cycles sharing a node.
    assert [render(c) for c in find_cycles({"a": {"b", "c"}, "b": {"a"}, "c": {"a"}})] == [
        "a -> b -> a",
        "a -> c -> a",
    ]


def test_every_kind_of_import_is_an_edge_except_type_checking_ones():
    modules = ["p", "p.a", "p.b", "p.c", "p.d", "p.e", "p.sub", "p.sub.f", "p.sub.g", "p.t"]
    source = """
from typing import TYPE_CHECKING
import os
import p.a
from p import b, VERSION
from p.sub import f as ff

if TYPE_CHECKING:
    from p.t import T
else:
    from p.e import E

def lazy():
    from .. import c

class K:
    def method(self):
        import p.sub.g.deeper
"""
    assert imports_of(source, "p.sub.h", modules) == {"p.a", "p.b", "p", "p.sub.f", "p.e", "p.c", "p.sub.g"}
    # Relative imports start at the module's package (a package's `__init__` is its own).
    assert imports_of("from . import f\nfrom .. import d\n", "p.sub", modules, is_package=True) == {
        "p.sub.f",
        "p.d",
    }
    assert imports_of("from .g import x\nfrom ..d import y\n", "p.sub.f", modules) == {"p.sub.g", "p.d"}


def test_the_graph_covers_the_package_and_its_lazy_imports():
    graph = import_graph()
    assert {"pbvi_bench", "pbvi_bench.envs", "pbvi_bench.policies", "pbvi_bench.policies.bvi"} <= set(graph)
    assert "pbvi_bench.tasks" in graph["pbvi_bench"]  # the package's __init__
    assert "pbvi_bench.tasks" in graph["pbvi_bench.envs"]
    assert "pbvi_bench.experts" in graph["pbvi_bench.collect"]  # imported inside functions only


def test_the_package_has_no_import_cycle():
    cycles = [render(cycle) for cycle in find_cycles(import_graph())]
    new = [cycle for cycle in cycles if cycle not in KNOWN_CYCLES]
    assert not new, "import cycles in pbvi_bench:\n" + "\n".join(new)
    stale = [cycle for cycle in KNOWN_CYCLES if cycle not in cycles]
    assert not stale, "KNOWN_CYCLES lists cycles that are gone (remove them):\n" + "\n".join(stale)


def test_the_dmc_code_sits_above_the_task_and_env_layers():
    """The task specs need only the table of DMC bases; the env layer builds DMC bodies through the
    family `dmc` registers (`envs.register_family`), so it imports neither `dmc` nor the suite: the DMC
    code depends on the task and env layers, never the other way round (ARCHITECTURE.md's module table)."""
    graph = import_graph()
    assert reachable(graph, "pbvi_bench.tasks") & {"pbvi_bench.dmc", "pbvi_bench.envs"} == set()
    assert "pbvi_bench.dmc" not in reachable(graph, "pbvi_bench.envs")
    assert "pbvi_bench.envs" in graph["pbvi_bench.dmc"]
    assert reachable(graph, "pbvi_bench.dmc_bases") == set()
    assert reachable(graph, "pbvi_bench.rendering") == {"pbvi_bench.errors"}


def test_the_moved_names_are_importable_where_they_were():
    from pbvi_bench import dmc, dmc_bases, envs, rendering

    for name in ("default_mujoco_gl", "gl_backend_available", "headless_gl_backend"):
        assert getattr(envs, name) is getattr(rendering, name)
    assert envs.HEADLESS_GL_LIBRARIES is rendering.HEADLESS_GL_LIBRARIES
    assert envs.OFFSCREEN_RENDER_MODES is rendering.OFFSCREEN_RENDER_MODES
    for name in ("DmcBase", "DMC_BASES", "OBSERVATION_KEYS", "is_dmc"):
        assert getattr(dmc, name) is getattr(dmc_bases, name)


# The modules of the optional `dmc` extra (dm-control, which brings dm-env, and Shimmy) and the
# package's module that imports them at its top.
DMC_EXTRA_MODULES = {"dm_control", "dm_env", "shimmy"}
DMC_TOP_LEVEL_IMPORTERS = {"pbvi_bench.dmc_wrapper"}


def top_level_imports(source: str, module: str, is_package: bool = False) -> set[str]:
    """The absolute names of the modules `source` imports when it is executed: the module's top,
    its class bodies and its `try`, `if` (not `if TYPE_CHECKING:`), `with` and loop blocks, but not
    function bodies (those run only when called). `from a import b` names both `a` and `a.b`."""
    package = module if is_package else module.rpartition(".")[0]
    found: set[str] = set()

    class Visitor(ast.NodeVisitor):
        def visit_FunctionDef(self, node: ast.FunctionDef) -> None:
            return

        def visit_AsyncFunctionDef(self, node: ast.AsyncFunctionDef) -> None:
            return

        def visit_Lambda(self, node: ast.Lambda) -> None:
            return

        def visit_If(self, node: ast.If) -> None:
            if _is_type_checking(node.test):
                for child in node.orelse:
                    self.visit(child)
                return
            self.generic_visit(node)

        def visit_Import(self, node: ast.Import) -> None:
            found.update(alias.name for alias in node.names)

        def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)

    Visitor().visit(ast.parse(source))
    return found


def test_top_level_imports_skip_function_bodies_and_type_checking_blocks():
    source = """
from typing import TYPE_CHECKING
import os
try:
    import shimmy
except ImportError:
    pass
if TYPE_CHECKING:
    import dm_control
else:
    from dm_env import StepType

class K:
    import lxml

def lazy():
    from dm_control import suite

async def alazy():
    import labmaze

f = lambda: __import__("x")
"""
    assert top_level_imports(source, "p.m") == {
        "typing",
        "typing.TYPE_CHECKING",
        "os",
        "shimmy",
        "dm_env",
        "dm_env.StepType",
        "lxml",
    }
    assert top_level_imports("from . import a\nfrom ..b import c\n", "p.q.m") == {
        "p.q",
        "p.q.a",
        "p.b",
        "p.b.c",
    }


def test_the_dmc_extra_is_imported_only_inside_functions_or_by_the_dmc_wrapper():
    """`import pbvi_bench` (and every module) works without dm-control and Shimmy: only
    `dmc_wrapper` imports them at its top, and no module imports `dmc_wrapper` at its top."""
    offenders = []
    for name, path in package_modules().items():
        imported = top_level_imports(path.read_text(), name, is_package=path.name == "__init__.py")
        extra = sorted(m for m in imported if m.partition(".")[0] in DMC_EXTRA_MODULES)
        if extra and name not in DMC_TOP_LEVEL_IMPORTERS:
            offenders.append(f"{name} imports {', '.join(extra)} at its top")
        wrapper = sorted(imported & DMC_TOP_LEVEL_IMPORTERS)
        if wrapper:
            offenders.append(f"{name} imports {', '.join(wrapper)} at its top")
    assert not offenders, "modules that need the dmc extra to import:\n" + "\n".join(offenders)
    wrapper_source = (PACKAGE_DIR / "dmc_wrapper.py").read_text()
    assert "shimmy.dm_control_compatibility" in top_level_imports(wrapper_source, "pbvi_bench.dmc_wrapper")

"""The shape of the product code: no import cycle among the modules of cosim, ihmpc_fmu and
plant_fmu (imports inside functions included, read with ast by ihmpc_fmu/fmu/bundle.py); the
controller library needs nothing of the co-simulation master; the CLI is a layer over cosim.api."""

from __future__ import annotations

import ast
from pathlib import Path

from ihmpc_fmu.fmu.bundle import PACKAGES, ROOT, imports_of, module_name


def product_modules() -> list[str]:
    return sorted(module_name(p) for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def import_graph() -> dict[str, set[str]]:
    return {m: imports_of(m) - {m} for m in product_modules()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected component of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_graph_sees_function_level_and_relative_imports():
    graph = import_graph()
    assert "ihmpc_fmu.native.fmu" in graph["cosim.fmus"]  # inside controller_variant()
    assert {"cosim.api", "cosim.options", "cosim.stopping"} <= graph["cosim.cli"]
    assert "ihmpc_fmu.ihmpc" in graph["ihmpc_fmu.controller"]  # from .ihmpc import ...
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle_in_the_product_code():
    assert cycles(import_graph()) == []


def test_the_controller_library_does_not_import_the_master():
    """ihmpc_fmu imports of cosim only the FMU kit (cosim.fmukit, to build its native FMU), and the
    kit imports nothing else of the product; cosim/__init__ (run on the way) imports nothing."""
    graph = import_graph()
    for m in graph:
        if m.startswith("ihmpc_fmu"):
            assert {d for d in graph[m] if d.split(".")[0] == "cosim"} <= {"cosim.fmukit", "cosim.fmukit.build",
                                                                          "cosim.fmukit.variables"}, m
        if m.startswith("cosim.fmukit"):
            assert all(d.startswith("cosim.fmukit") for d in graph[m]), m
    assert graph["cosim"] == set()
    adapters = ("ihmpc_fmu.fmu", "ihmpc_fmu.native")
    algorithms = [m for m in graph if m.startswith("ihmpc_fmu") and not m.startswith(adapters)]
    assert algorithms and all(not any(d.startswith("cosim") for d in graph[m]) for m in algorithms)


def test_the_cli_only_parses_and_calls_the_api():
    direct = import_graph()["cosim.cli"]
    allowed = {"cosim", "cosim.api", "cosim.errors", "cosim.options", "cosim.progress", "cosim.stopping",  # cosim:
               "cosim.scenario", "cosim.sweep", "cosim.studies", "cosim.bench",  # __version__; progress: the lines
               "cosim.bridge.cli"}  # of builds; the last 4: register()
    assert direct <= allowed, direct
    users = {m for m, deps in import_graph().items() if "cosim.cli" in deps}
    assert users == {"cosim.entry"}, users  # `cosim` and `python -m cosim`; nothing else imports the CLI


MAX_CODE_LINES = 400  # the style's "short modules": lines of code, docstrings and comments left out


def code_lines(text: str) -> int:
    """Lines of ``text`` (a module's source) that are code: not blank, not a comment, not in a docstring."""
    tree = ast.parse(text)
    doc: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value,
                                                                                                     str):
                doc.update(range(first.lineno, first.end_lineno + 1))
    return sum(1 for i, ln in enumerate(text.splitlines(), 1)
               if i not in doc and ln.strip() and not ln.strip().startswith("#"))


def test_code_lines_leave_out_docstrings_and_comments():
    text = 'def f():\n    """A\n    docstring."""\n\n    # a comment\n    return 1  # code\n'
    assert code_lines(text) == 2


def test_every_product_module_is_short():
    """At most MAX_CODE_LINES lines of code per module (the sizes, largest first, printed with -s)."""
    sizes = {m: code_lines(Path(ROOT, *m.split(".")).with_suffix(".py").read_text())
             for m in product_modules() if Path(ROOT, *m.split(".")).with_suffix(".py").is_file()}
    for m, n in sorted(sizes.items(), key=lambda kv: -kv[1])[:10]:
        print(f"{n:5d}  {m}")
    assert len(sizes) > 50  # the modules were found
    too_long = {m: n for m, n in sizes.items() if n > MAX_CODE_LINES}
    assert not too_long, too_long

"""The shape of the product code: no import cycle among the modules of fmukit, plant_fmu,
ihmpc_fmu and cosim (imports inside functions included, read with ast by ihmpc_fmu/fmu/bundle.py)
nor among the packages, which are layered; the controller library needs nothing of the
co-simulation master; the CLI is a layer over cosim.api."""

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


#: the packages each product package may import: the FMI kit nothing, the FMUs' libraries the kit
#: (the controller also the plant, for its model), the master everything
ALLOWED = {"fmukit": set(), "plant_fmu": {"fmukit"}, "ihmpc_fmu": {"fmukit", "plant_fmu"},
           "cosim": {"fmukit", "plant_fmu", "ihmpc_fmu"}}


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Package -> the other packages its modules import."""
    out: dict[str, set[str]] = {}
    for m, deps in graph.items():
        pkg = m.split(".")[0]
        out.setdefault(pkg, set()).update({d.split(".")[0] for d in deps} - {pkg})
    return out


def test_the_package_graph_is_layered_without_a_cycle():
    packages = package_graph(import_graph())
    assert set(packages) == set(ALLOWED) == set(PACKAGES)
    for pkg, deps in packages.items():
        assert deps <= ALLOWED[pkg], f"{pkg} imports {sorted(deps - ALLOWED[pkg])}"
    assert cycles(packages) == []
    assert "fmukit" in packages["plant_fmu"] and "fmukit" in packages["ihmpc_fmu"]
    assert cycles(package_graph({"a.x": {"b.y"}, "b.y": {"a.z"}, "a.z": set()})) == [["a", "b"]]


def test_the_controller_library_does_not_import_the_master():
    """The controller's algorithms import nothing of the FMI kit or the master: only its FMU
    adapters (ihmpc_fmu.fmu, ihmpc_fmu.native) use fmukit; cosim/__init__ imports nothing."""
    graph = import_graph()
    assert graph["cosim"] == set()
    adapters = ("ihmpc_fmu.fmu", "ihmpc_fmu.native")
    algorithms = [m for m in graph if m.startswith("ihmpc_fmu") and not m.startswith(adapters)]
    assert algorithms and all(not any(d.startswith(("cosim", "fmukit")) for d in graph[m]) for m in algorithms)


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

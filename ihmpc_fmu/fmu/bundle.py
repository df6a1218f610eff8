"""Which of the project's modules a module imports (read with ``ast``, not run): what the Python
controller FMU carries in its resources, what a stale-FMU check watches, and the import graph the
architecture test checks for cycles.

Every ``import`` counts, also one inside a function, and importing ``a.b.c`` runs ``a/__init__.py``
and ``a/b/__init__.py`` as well."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("fmukit", "plant_fmu", "ihmpc_fmu", "cosim")


def module_file(name: str, root: Path = ROOT) -> Path | None:
    """The source file of module ``name`` under ``root`` (a package's ``__init__.py``), or None."""
    base = root.joinpath(*name.split("."))
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.resolve().relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@functools.cache
def imports_of(name: str, root: Path = ROOT, packages=PACKAGES) -> set[str]:
    """The modules of ``packages`` that module ``name`` imports directly (``from p import m``
    names the submodule ``p.m`` when there is one, else ``p``)."""
    path = module_file(name, root)
    if path is None:
        return set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            subs = {f"{target}.{a.name}" for a in node.names if module_file(f"{target}.{a.name}", root)}
            found.update(subs)
            if len(subs) < len(node.names):  # a name defined in the package's __init__
                found.add(target)
    return {m for m in found if m.split(".")[0] in packages and module_file(m, root) is not None}


def closure(start, root: Path = ROOT, packages=PACKAGES) -> set[str]:
    """``start`` (module names) and every project module importing them runs, their packages'
    ``__init__`` included."""
    todo, seen = list(start), set()
    while todo:
        name = todo.pop()
        if name in seen or module_file(name, root) is None:
            continue
        seen.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))]
        todo += sorted(imports_of(name, root, packages))
    return seen

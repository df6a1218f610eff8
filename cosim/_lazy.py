"""PEP 562 lazy names for the packages of ``cosim`` (``cosim --help`` loads none of their modules)."""

from __future__ import annotations

import importlib
import sys


def lazy_names(package: str, home: dict[str, str]):
    """The module ``__getattr__`` of ``package``: a name of ``home`` (name -> its module, relative to
    ``package``) is imported on first use and kept on the package."""

    def __getattr__(name: str):
        if name in home:
            value = getattr(importlib.import_module(home[name], package), name)
            setattr(sys.modules[package], name, value)
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__

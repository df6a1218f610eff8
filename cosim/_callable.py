"""``cosim.ssp``, ``cosim.sweep``, ``cosim.bench`` and ``cosim.bridge`` are both subpackages and the API's
functions: the module, once imported, would hide a function of the same name on ``cosim``.  So each of
these modules is callable, as the function of :mod:`cosim.api` it is named after."""

from __future__ import annotations

import importlib
import sys
import types


class _CallableModule(types.ModuleType):
    def __call__(self, *args, **kwargs):
        api = importlib.import_module("cosim.api")  # at call time: cosim.api imports these modules' packages
        return getattr(api, self.__dict__["_api_function"])(*args, **kwargs)


def make_callable(module_name: str, function: str) -> None:
    """Module ``module_name``, called, is ``cosim.api.<function>``."""
    module = sys.modules[module_name]
    module._api_function = function
    module.__class__ = _CallableModule

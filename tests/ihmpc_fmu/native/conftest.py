import pytest

from ihmpc_fmu.native.build import runtime_library
from ihmpc_fmu.native.runtime import load_library


@pytest.fixture(scope="session")
def native_lib():
    """The native runtime as a shared library (built at install)."""
    return load_library(runtime_library())

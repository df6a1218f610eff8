import pytest

from ihmpc_fmu.native.build import build_shared_library
from ihmpc_fmu.native.runtime import load_library


@pytest.fixture(scope="session")
def native_lib(tmp_path_factory):
    """The native runtime as a shared library (built once: its DAQP takes a while to compile)."""
    return load_library(build_shared_library(tmp_path_factory.mktemp("native_lib")))

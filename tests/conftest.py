"""Fixtures shared by several test modules."""

import pytest
from fmi_host import unzip

from ihmpc_fmu.fmu.build import build_fmu


@pytest.fixture(scope="session")
def controller_fmu(tmp_path_factory):
    """IHMPCControllerPy.fmu, built once per test session (in a child process)."""
    return build_fmu(tmp_path_factory.mktemp("controller_fmu"))


@pytest.fixture(scope="session")
def controller_unzipped(controller_fmu, tmp_path_factory):
    return unzip(controller_fmu, tmp_path_factory.mktemp("controller_unzipped"))

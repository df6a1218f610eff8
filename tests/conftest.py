"""Session fixtures: the project's FMUs, built once per session the users' way (``cosim build``)."""

from pathlib import Path

import pytest
from fmi_host import unzip
from support import build_mock, build_state_fuzz, state_layout

from cosim import fmus as project
from cosim.cli import main


@pytest.fixture(scope="session")
def fmus(tmp_path_factory) -> dict[str, Path]:
    """{"dir": the folder ``cosim build`` wrote, "plant", "controller" (native), "controller_py",
    "mock": the mock controller of support.py}."""
    d = tmp_path_factory.mktemp("fmus")
    assert main(["build", "--out", str(d)]) == 0
    return {"dir": d, "plant": d / project.PLANT_FMU, "controller": d / project.CONTROLLER_FMU,
            "controller_py": d / project.CONTROLLER_PY_FMU, "mock": build_mock(tmp_path_factory.mktemp("mock"))}


@pytest.fixture(scope="session")
def fmu_dir(fmus) -> Path:
    return fmus["dir"]


@pytest.fixture(scope="session")
def plant_fmu(fmus) -> Path:
    """RotaryPendulum.fmu."""
    return fmus["plant"]


@pytest.fixture(scope="session")
def native_fmu(fmus) -> Path:
    """IHMPCController.fmu, native, the shipped design."""
    return fmus["controller"]


@pytest.fixture(scope="session")
def controller_fmu(fmus) -> Path:
    """IHMPCControllerPy.fmu (pythonfmu)."""
    return fmus["controller_py"]


@pytest.fixture(scope="session")
def controller_unzipped(controller_fmu, tmp_path_factory):
    return unzip(controller_fmu, tmp_path_factory.mktemp("controller_unzipped"))


@pytest.fixture(scope="session")
def plant_unzipped(plant_fmu, tmp_path_factory):
    return unzip(plant_fmu, tmp_path_factory.mktemp("plant_unzipped"))


@pytest.fixture(scope="session")
def state_fuzz_host(native_fmu, plant_fmu, tmp_path_factory) -> dict:
    """tests/c_host/state_fuzz.c compiled once against the native FMUs' sources: {"exe", "native" and "plant"
    (the FMUs unzipped), "layout": {"controller.u": offset in a serialized state, ...}}."""
    d = tmp_path_factory.mktemp("state_fuzz")
    native, plant = unzip(native_fmu, d / "native"), unzip(plant_fmu, d / "plant")
    exe = build_state_fuzz(native, plant, d)
    return {"exe": exe, "native": native, "plant": plant, "layout": state_layout(exe)}

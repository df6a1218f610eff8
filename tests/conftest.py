"""Session fixtures: the project's FMUs, built once per session the users' way (``cosim build``); the
markers of the slow families, given by the fixtures a test uses (and by module, in the modules that start
processes or run Wine), so that ``pytest -m "not slow"`` is the fast subset."""

from pathlib import Path

import pytest
from fmi_host import unzip
from support import build_mock, build_state_fuzz, state_layout

from cosim import fmus as project
from cosim.cli import main

# the slow families (registered in pyproject.toml); each of them is also "slow"
FIXTURE_MARKS = {"fmus": "fmu", "fmu_dir": "fmu", "plant_fmu": "fmu", "native_fmu": "fmu", "controller_fmu": "fmu",
                 "controller_unzipped": "fmu", "plant_unzipped": "fmu", "dask_cluster": "dask", "small_disk": "tmpfs",
                 "read_only_dir": "tmpfs"}
SLOW_FAMILIES = ("fmu", "wine", "dask", "processes", "tmpfs", "sim")
FOLDER_MARKS = {"ihmpc_fmu/native": "fmu"}  # they compile the native runtime and its FMUs
# tests that take seconds without any of the fixtures above: module -> {test name prefix: marker}
NAME_MARKS = {
    "cosim/test_cosim_cli.py": {"test_a_compiler_failure": "fmu"},
    "cosim/bridge/test_bridge_safety.py": {"test_the_native_controller_follows_the_rig": "fmu"},
    "cosim/test_domain.py": {"test_a_damaged_task_record": "processes", "test_an_output_that_cannot_be_written":
                             "processes", "test_first_samples_of_the_three_controllers": "sim"},
    "ihmpc_fmu/test_ihmpc.py": {"test_closed_loop": "sim", "test_daqp_serves_a_long_closed_loop": "sim",
                                "test_solve_is_optimal_against_independent_problem": "sim"},
    "ihmpc_fmu/test_rig_grade.py": {"test_": "sim"},
    "ihmpc_fmu/test_controller.py": {"test_swing_up_catch_and_balance": "sim", "test_first_balance_move": "sim"},
    "ihmpc_fmu/test_baseline.py": {"test_lqr_balances_nonlinear_plant": "sim", "test_lqr_follows_arm_reference": "sim"},
    "ihmpc_fmu/test_io_delay.py": {"test_five_samples": "sim", "test_ten_samples": "sim",
                                   "test_swing_up_catches": "sim"},
    "ihmpc_fmu/test_moves.py": {"test_the_qube_does_not_chatter": "sim", "test_large_square_waves": "sim",
                                "test_a_torque_pulse": "sim"},
    "ihmpc_fmu/test_opom.py": {"test_generated_mimo": "sim", "test_terminal_weight_eq12": "sim",
                               "test_a_realization_is_a_change_of_coordinates": "sim"},
    "ihmpc_fmu/test_measurement.py": {"test_after_a_glitch_in_swing_up": "sim"},
    "ihmpc_fmu/test_lqmpc.py": {"test_balances_from_0_05_rad": "sim"},
    "plant_fmu/test_plant_fmu.py": {"test_build_cli": "fmu"},
    "ihmpc_fmu/test_blocks.py": {"test_the_supervisor_swings_up": "sim"},
}
TESTS = Path(__file__).parent


def _own_marks(item) -> set[str]:
    marks = {FIXTURE_MARKS[n] for n in set(getattr(item, "fixturenames", ())) & FIXTURE_MARKS.keys()}
    try:
        rel = Path(item.fspath).relative_to(TESTS).as_posix()
    except ValueError:
        return marks
    marks |= {m for folder, m in FOLDER_MARKS.items() if rel.startswith(folder + "/")}
    name = getattr(item, "originalname", item.name)
    marks |= {m for prefix, m in NAME_MARKS.get(rel, {}).items() if name.startswith(prefix)}
    return marks


def pytest_collection_modifyitems(config, items):
    for item in items:
        for mark in _own_marks(item):
            item.add_marker(mark)
        if any(item.get_closest_marker(m) for m in SLOW_FAMILIES):
            item.add_marker("slow")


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

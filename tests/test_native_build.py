"""The one native build (CMakeLists.txt, run at install): its flags are the ones the FMUs'
buildDescription.xml states, its generated tables are current, and a missing or stale compiled
part is an install error naming the fix, never a silent fall back."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from cosim.generate import generated_files
from fmukit import build as kit
from fmukit import installed
from ihmpc_fmu.native import build as runtime_build

ROOT = Path(__file__).resolve().parents[1]


def cmake_list(name: str) -> list[str]:
    m = re.search(rf"^set\({name} (.*?)\)$", (ROOT / "CMakeLists.txt").read_text(), flags=re.M)
    return m.group(1).split()


def test_the_cmake_flags_are_the_ones_the_fmus_state():
    assert cmake_list("GLUE_FLAGS") == ["-std=c99", *kit.CFLAGS]
    assert cmake_list("RUNTIME_FLAGS") == [f for f in runtime_build.RUNTIME_FLAGS if f not in ("-Wall", "-Wextra")]
    assert cmake_list("DAQP_FLAGS") == list(runtime_build.DAQP_FLAGS)
    assert cmake_list("IHMPC_MODEL_SOURCES") == list(runtime_build.MODEL_SOURCES)


def test_the_generated_tables_are_current():
    stale = [str(p.relative_to(ROOT)) for p, text in generated_files().items()
             if not p.is_file() or p.read_text() != text]
    assert not stale, f"run `python -m cosim.generate` (then reinstall): {stale}"


def test_the_install_built_every_part_from_these_sources():
    installed.check_current()
    assert "linux64" in installed.platforms()
    for name in ("master_loop.so", "libihmpc_runtime.so", "libihmpc_runtime_timed.so",
                 "linux64/IHMPCController.so", "linux64/RotaryPendulum.so"):
        assert installed.path(name).stat().st_size > 0


@pytest.fixture
def fresh(monkeypatch):
    """installed's per-process answers forgotten before and after the test."""
    installed._manifest.cache_clear()
    installed.check_current.cache_clear()
    yield monkeypatch
    monkeypatch.undo()
    installed._manifest.cache_clear()
    installed.check_current.cache_clear()


def test_a_missing_part_is_an_install_error(fresh, tmp_path):
    fresh.setattr(installed, "folder", lambda: tmp_path)
    with pytest.raises(kit.BuildError, match=r"manifest.txt is missing: an incomplete install .*pip install -e \."):
        installed.path("master_loop.so")
    current = installed.source_hash(ROOT, installed.native_sources(ROOT))
    (tmp_path / "manifest.txt").write_text(f"hash={current}\nplatforms=linux64\n")
    with pytest.raises(kit.BuildError, match="master_loop.so is not among the installed compiled parts"):
        installed.path("master_loop.so")
    with pytest.raises(kit.BuildError, match="no win64 binary of RotaryPendulum was built at install .built: "
                                             "linux64.; install Debian's gcc-mingw-w64"):
        installed.binaries("RotaryPendulum", ["win64"])


def test_an_edited_source_after_the_install_is_an_error(fresh):
    real = installed._manifest()
    fresh.setattr(installed, "_manifest", lambda: {**real, "hash": "0" * 64})
    with pytest.raises(kit.BuildError, match="were built from other C sources than the ones in .*: reinstall"):
        installed.path("master_loop.so")


def test_the_step_loop_does_not_fall_back_to_python_silently(fresh, tmp_path):
    from cosim import fastloop

    fastloop.library.cache_clear()
    fresh.setattr(installed, "folder", lambda: tmp_path)
    try:
        with pytest.raises(kit.BuildError, match="manifest.txt is missing"):
            fastloop.unavailable([], None, [])
    finally:
        fastloop.library.cache_clear()

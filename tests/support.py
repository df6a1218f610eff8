"""Helpers shared by the test modules (not a test module): the mock controller FMU and its
scenario.  The project's FMUs are built once per session by the ``fmus`` fixture of conftest.py."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

TESTS = Path(__file__).resolve().parent  #: the tests folder (conftest.py, support.py, c_host/)
WAIT = 600.0  # s: the bound of a wait for a process's event (a line, a file); a loaded machine may take minutes


def default_signals() -> None:
    """``preexec_fn`` of a process the tests send signals to: SIGINT, SIGTERM and SIGHUP at their
    default, whatever the test run inherited (``nohup`` ignores SIGHUP, a shell's ``&`` SIGINT)."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_DFL)
ROOT = TESTS.parent  #: the repository
C_HOST = TESTS / "c_host"  #: the C FMI hosts the tests compile

# A trivial controller FMU for plumbing and error tests: Vm = kp (theta_ref - theta), mode 1;
# outputs NaN from t >= nan_time; raises in doStep from t >= fail_time; sends its own process
# the signal signal_number once, inside doStep, at t >= signal_time.  The script gets a unique
# file name and is built in a subprocess: it is never imported by the test process.
MOCK_SCRIPT = textwrap.dedent('''
    import math
    import os
    from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real


    class CosimTestMock(Fmi2Slave):
        author = "cosim tests"
        description = "test controller: P on theta, NaN / failure injection"

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.theta = 0.0
            self.alpha = 0.0
            self.theta_ref = 0.0
            self.Vm = 0.0
            self.mode = 1
            self.kp = 2.0
            self.nan_time = 1e9
            self.fail_time = 1e9
            self.signal_time = 1e9
            self.signal_number = 2
            self.samples = 0
            for name in ("theta", "alpha", "theta_ref"):
                self.register_variable(Real(name, causality=Fmi2Causality.input))
            self.register_variable(Real("Vm", causality=Fmi2Causality.output))
            self.register_variable(Integer("mode", causality=Fmi2Causality.output,
                                           variability=Fmi2Variability.discrete))
            self.register_variable(Integer("samples", causality=Fmi2Causality.output,
                                           variability=Fmi2Variability.discrete))
            for name in ("kp", "nan_time", "fail_time", "signal_time"):
                self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                            variability=Fmi2Variability.tunable))
            self.register_variable(Integer("signal_number", causality=Fmi2Causality.parameter,
                                           variability=Fmi2Variability.tunable))

        def do_step(self, current_time, step_size):
            if current_time >= self.fail_time - 1e-9:
                raise RuntimeError(f"injected failure at t = {current_time}")
            self.samples += 1
            if current_time >= self.signal_time - 1e-9:
                self.signal_time = 1e9
                os.kill(os.getpid(), self.signal_number)
                sum(range(100000))  # Python code runs after the signal arrived, inside this doStep
            if current_time >= self.nan_time - 1e-9:
                self.Vm = math.nan
            else:
                self.Vm = max(-12.0, min(12.0, self.kp * (self.theta_ref - self.theta)))
            return True
''')


def build_mock(out: Path) -> Path:
    """CosimTestMock.fmu (MOCK_SCRIPT) built into ``out`` by pythonfmu in a subprocess."""
    src = out / "src"
    src.mkdir(parents=True, exist_ok=True)
    script = src / "cosim_test_mock_slave_v3.py"
    script.write_text(MOCK_SCRIPT)
    r = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(out)],
                       capture_output=True, text=True, timeout=300)
    if r.returncode != 0:
        raise RuntimeError(f"building the mock FMU failed: {r.stderr[-2000:]}")
    return out / "CosimTestMock.fmu"


MOCK_SCENARIO = textwrap.dedent('''
    [scenario]
    description = "mock controller P-loop on the plant"
    duration = {duration}
    step = 0.002
    order = "{order}"
    sequence = ["controller", "plant"]

    [instances.controller]
    fmu = "{mock}"
    [instances.controller.parameters]
    kp = 2.0
    nan_time = {nan_time}
    fail_time = {fail_time}

    [instances.plant]
    fmu = "{plant}"
    [instances.plant.parameters]
    alpha0 = 3.141592653589793

    [[connection]]
    from = "controller.Vm"
    to = "plant.Vm"
    [[connection]]
    from = "plant.theta"
    to = "controller.theta"
    [[connection]]
    from = "plant.alpha"
    to = "controller.alpha"

    [signals.theta_ref]
    target = "controller.theta_ref"
    type = "steps"
    times = [0.1]
    values = [0.2]

    [record]
    theta = "plant.theta"
    alpha = "plant.alpha"
    theta_ref = "controller.theta_ref"
    Vm = "controller.Vm"
    plant_Vm = "plant.Vm"
    mode = "controller.mode"
    samples = "controller.samples"
    theta_true = "plant.theta_true"
''')


def mock_scenario(tmp_path: Path, f: dict, *, duration=1.0, order="gauss-seidel", nan_time=1e9, fail_time=1e9,
                  extra: str = "", name: str = "mock.toml") -> Path:
    text = MOCK_SCENARIO.format(duration=duration, order=order, mock=f["mock"], plant=f["plant"],
                                nan_time=nan_time, fail_time=fail_time) + extra
    p = tmp_path / name
    p.write_text(text)
    return p


def build_state_fuzz(native_dir: Path, plant_dir: Path, out: Path, flags: tuple = ()) -> Path:
    """Compile tests/c_host/state_fuzz.c against the unzipped native FMUs' sources (their headers give
    the state's field offsets) into ``out``."""
    from fmukit.build import find_compiler

    exe = Path(out) / "state_fuzz"
    r = subprocess.run([find_compiler(), "-std=c99", "-O1", "-g", "-D_POSIX_C_SOURCE=200809L", *flags,
                        "-I", str(C_HOST), "-I", str(Path(native_dir) / "sources"), "-I",
                        str(Path(plant_dir) / "sources"), "-o", str(exe), str(C_HOST / "state_fuzz.c"), "-ldl",
                        "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return exe


def state_layout(exe: Path) -> dict[str, int]:
    """{"controller.u": offset in the serialized state, ...} from ``state_fuzz layout``."""
    out = subprocess.run([str(exe), "layout"], capture_output=True, text=True, check=True).stdout
    return {name: int(at) for name, at in (line.split() for line in out.splitlines())}


def state_fuzz_args(exe: Path, native_dir: Path, plant_dir: Path, seed: int, cases: int) -> list[str]:
    from fmpy import read_model_description

    args = [str(exe)]
    for d, name in ((native_dir, "IHMPCController"), (plant_dir, "RotaryPendulum")):
        args += [str(Path(d) / "binaries" / "linux64" / f"{name}.so"), read_model_description(str(d)).guid,
                 (Path(d) / "resources").as_uri()]
    return args + [str(seed), str(cases)]


class EmulatorSocket:
    """In place of an emulator's socket (tests that drive ``Emulator.handle`` with explicit arrival
    times): keeps each datagram it sends, decoded, in ``sent``; with ``addresses``, as (message, address)."""

    def __init__(self, sock, addresses: bool = True):
        self.sock, self.sent, self.addresses = sock, [], addresses

    def sendto(self, data, addr):
        from cosim.bridge import protocol

        m = protocol.decode(data)
        self.sent.append((m, addr) if self.addresses else m)

    def close(self):
        self.sock.close()

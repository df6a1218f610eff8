"""Helpers shared by the test modules (no test module imports another): the mock controller FMU and
its scenario, the CLI's one-line error check, the bridge's peers (a scripted rig, a raw UDP peer,
``cosim emulate`` and ``cosim bridge`` as processes).  The project's FMUs are built once per session by
the ``fmus`` fixture of conftest.py."""

from __future__ import annotations

import csv
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

from cosim.bridge import protocol as P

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


# ---------------------------------------------------------------- the CLI's one-line errors
def run_cli(capsys, *argv):
    """``cosim ARGV`` in this process: (exit code, stdout, stderr)."""
    from cosim.cli import main

    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


PROGRESS_LINE = re.compile(r"^cosim[^:]*: (?!error:).* \(\d+ of \d+ \w+ done[;)]")  # cosim.progress.LinePrinter's


def assert_one_line_error(rc, err, *needles, code=2):
    """Exit ``code`` and one line on stderr (besides progress lines: builds, variants) with each needle."""
    assert rc == code, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip() and not PROGRESS_LINE.match(ln)]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("cosim ")
    for n in needles:
        assert n in lines[0], (n, lines[0])


# ---------------------------------------------------------------- the bridge's peers
class FakeRig:
    """Answers each READ with a scripted list of datagrams (garbage, stale, duplicate, then good)."""

    def __init__(self):
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s.bind(("127.0.0.1", 0))
        self.port = self.s.getsockname()[1]
        self.script = None  # callable(msg, addr) -> list of bytes
        self.received = []
        self.out_seq = 100
        self._stop = False
        self.th = threading.Thread(target=self.loop, daemon=True)
        self.th.start()

    def state(self, m, ack=None, seq=None, session=None, c0=10, c1=20):
        if seq is None:
            self.out_seq += 1
            seq = self.out_seq
        return P.pack(P.Msg.STATE, m.session if session is None else session, seq,
                      m.seq if ack is None else ack, c0, c1, 0.0, int(P.Flag.ENABLED))

    def loop(self):
        self.s.settimeout(0.05)
        while not self._stop:
            try:
                data, addr = self.s.recvfrom(100)
            except TimeoutError:
                continue
            m = P.decode(data)
            self.received.append(m)
            replies = self.script(m) if self.script else [self.state(m)]
            for r in replies:
                self.s.sendto(r, addr)

    def close(self):
        self._stop = True
        self.th.join(1)
        self.s.close()


def wait_until(condition, what: str, timeout: float = WAIT) -> None:
    t_end = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < t_end, f"timed out waiting for {what}"
        time.sleep(1e-3)


class Peer:
    """A raw UDP socket talking to the rig at ``port`` from ``host`` (any 127/8 address on loopback)."""

    def __init__(self, port: int, host: str = "127.0.0.1", session: int | None = None):
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s.bind((host, 0))
        self.s.connect(("127.0.0.1", port))
        self.session = int.from_bytes(os.urandom(4), "big") if session is None else session
        self.seq = 0

    @property
    def source(self) -> tuple:
        return P.source(self.s.getsockname())

    def send(self, type_, seq: int | None = None, session: int | None = None, **kw) -> int:
        if seq is None:
            self.seq += 1
            seq = self.seq
        self.s.send(P.pack(type_, self.session if session is None else session, seq, **kw))
        return seq

    def recv(self, timeout: float = WAIT) -> P.Message | None:
        """The next datagram; ``timeout`` 0: only one already queued, else None."""
        if timeout == 0:
            self.s.setblocking(False)
        else:
            self.s.settimeout(timeout)
        try:
            return P.decode(self.s.recv(100))
        except (TimeoutError, BlockingIOError):
            return None

    def close(self):
        self.s.close()


class EmulatorProcess:
    """`cosim emulate` in a process of its own, on a free loopback port (``uri``)."""

    def __init__(self, fmu_dir: Path, sets: list[str], status: Path | None = None, extra: list[str] | None = None):
        cmd = [sys.executable, "-m", "cosim", "emulate", "--listen", "udp://127.0.0.1:0",
               "--fmu", str(fmu_dir / "RotaryPendulum.fmu")]
        for s in sets:
            cmd += ["--set", s]
        if status is not None:
            cmd += ["--status", str(status)]
        cmd += extra if extra is not None else ["--priority", "60"]  # the "rig" answers before the bridge runs
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     preexec_fn=default_signals)
        line = self.proc.stdout.readline()  # "cosim emulate: listening on udp://127.0.0.1:PORT"
        assert "listening on udp://" in line, (line, self.proc.stderr.read() if self.proc.poll() is not None else "")
        self.uri = line.strip().rsplit(" ", 1)[-1]
        self.port = int(self.uri.rsplit(":", 1)[1])

    def stop(self, sig=signal.SIGTERM, timeout: float = WAIT) -> tuple[int, str, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        out, err = self.proc.communicate(timeout=timeout)
        return self.proc.returncode, out, err


def start_bridge(fmu_dir: Path, uri: str, out: Path, duration: float, sets: list[str],
                 extra: list[str] | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "cosim", "bridge", "--hardware", uri, "--fmu", str(fmu_dir / "IHMPCController.fmu"),
           "--duration", str(duration), "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    cmd += extra or []
    env = dict(os.environ)
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=default_signals)


def read_log(path: Path) -> tuple[list[str], list[list[float]]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    return header, [[float(x) for x in r] for r in body]


def wait_rows(path: Path, n: int, timeout: float) -> int:
    """Wait until the bridge's log holds at least ``n`` data rows; returns the count seen."""
    t_end = time.monotonic() + timeout
    seen = 0
    while time.monotonic() < t_end:
        if path.is_file():
            with open(path) as f:
                seen = max(0, sum(1 for _ in f) - 1)
            if seen >= n:
                return seen
        time.sleep(0.05)
    return seen

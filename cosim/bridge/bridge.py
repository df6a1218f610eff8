"""``run_bridge``: the controller FMU drives a rig in real time through the co-simulation master.

Same master, same controller FMU as ``cosim run``: the plant FMU is replaced by a
:class:`~cosim.bridge.hardware.HardwareUnit` and the loop is paced by a
:class:`~cosim.bridge.realtime.RealtimeClock` whose deadline hook reads the encoders.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SimulationError, UserError
from ..master import build_master
from ..runner import check_physics
from ..scenario import from_dict
from ..stopping import STOP_SIGNALS
from . import bounds
from .backends import BackendError, EncoderMap, open_backend, rig_preset_for
from .hardware import (
    CSV_COLUMNS,
    LOG_INPUTS,
    HardwareFault,
    HardwareUnit,
    LogWriteError,
    SafetyTrip,
    StopRequested,
)
from .realtime import (
    RealtimeClock,
    apply_priority,
    deadline_stats,
    format_stats,
    limit_blas_threads,
    restore_priority,
)
from .safety import SafetyLimits

EXIT_OK, EXIT_CONTROLLER, EXIT_FAULT, EXIT_HARDWARE, EXIT_INTERRUPTED = 0, 1, 3, 4, 130


@dataclass
class BridgeOutcome:
    code: int
    reason: str  # one line
    stats: dict = field(default_factory=dict)
    rows: int = 0
    log_path: Path | None = None
    notes: list[str] = field(default_factory=list)
    backend_stats: dict = field(default_factory=dict)


def bridge_scenario(fmu_path: Path, duration: float, step: float, overrides: list[str], preset: str,
                    theta_ref: float = 0.0):
    raw = {
        "scenario": {"name": "bridge", "description": "controller FMU on a rig", "duration": duration,
                     "step": step, "order": "gauss-seidel", "sequence": ["controller", "plant"]},
        "instances": {"controller": {"fmu": str(fmu_path), "parameters": {"preset": preset}},
                      "plant": {"fmu": "hardware"}},
        "connection": [{"from": "controller.Vm", "to": "plant.Vm"},
                       {"from": "plant.theta", "to": "controller.theta"},
                       {"from": "plant.alpha", "to": "controller.alpha"}]
                      + [{"from": f"controller.{v}", "to": f"plant.{v}"} for v in LOG_INPUTS],
        "signals": {"theta_ref": {"target": "controller.theta_ref", "type": "constant", "value": theta_ref}},
        "record": {"theta": "plant.theta", "alpha": "plant.alpha", "Vm": "controller.Vm",
                   "mode": "controller.mode"},
    }
    for ov in overrides:
        head = ov.split("=", 1)[0].split(".", 1)[0].strip()
        if head != "controller":
            raise UserError(f"--set {ov}: bridge mode sets controller parameters only (controller.NAME=VALUE); "
                            "plant parameters belong to the rig or the emulator")
    return from_dict(raw, None, overrides)


class ReservedJSON:
    """A JSON file whose disk space is taken before the run (a placeholder of ``size`` bytes), so the
    final summary can still be written in place when the run filled the disk."""

    def __init__(self, path: Path, size: int = 16384):
        self.path, self.size = Path(path), size
        placeholder = json.dumps({"status": "running"})
        self.path.write_text(placeholder + " " * (size - len(placeholder) - 1) + "\n")

    def write(self, data: dict) -> None:
        text = json.dumps(data, indent=1)
        if len(text) < self.size:
            with open(self.path, "r+") as f:  # within the reserved blocks: needs no new space
                f.write(text + " " * (self.size - len(text) - 1) + "\n")
            return
        tmp = self.path.with_suffix(".json.part")
        try:
            tmp.write_text(text)
            os.replace(tmp, self.path)
        finally:
            tmp.unlink(missing_ok=True)


def claim_output(out: Path, log_path: Path):
    """Take ``out`` for this run: an exclusive lock (a second bridge on the same folder is refused
    before it truncates a running bridge's log), then the log and the summary's reserved space.
    Returns (the lock's open file, the :class:`ReservedJSON`)."""
    import fcntl

    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = open(out / ".bridge.lock", "a+")  # noqa: SIM115 - held for the run, closed by the caller
    except OSError as e:
        raise UserError(f"cannot write in the output folder {out}: {e.strerror}") from None
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock.close()
        raise UserError(f"--out {out}: another bridge is writing there; choose another folder") from None
    try:
        log_path.open("w").close()
        summary = ReservedJSON(out / "bridge_summary.json")
    except OSError as e:
        lock.close()
        raise UserError(f"cannot write in the output folder {out}: {e.strerror}") from None
    return lock, summary


def check_options(*, duration: float, step: float, timeout: float, watchdog: float, spin: float,
                  theta_limit_deg: float, alpha_limit_deg: float, theta_ref: float, priority: int | None) -> int:
    """Check the loop's settings against :mod:`.bounds` (UserError naming the option); returns the
    number of samples."""
    bounds.check("--duration", duration)
    n = int(round(duration / step))
    if n < 1:
        raise UserError(f"--duration {duration!r} s is shorter than one sample ({step * 1e3:g} ms)")
    bounds.check("--timeout", timeout)
    bounds.check("--watchdog", watchdog)
    bounds.check("--spin", round(spin * 1e6, 6) if isinstance(spin, float) else spin)
    bounds.check("--theta-limit", theta_limit_deg)
    bounds.check("--alpha-limit", alpha_limit_deg)
    bounds.check("--theta-ref", theta_ref)
    if theta_limit_deg and abs(theta_ref) >= math.radians(theta_limit_deg):
        raise UserError(f"--theta-ref {theta_ref:g} rad is beyond the arm limit --theta-limit {theta_limit_deg:g} deg")
    if priority is not None:
        bounds.check("--priority", priority, integer=True)
    return n


def run_bridge(hardware: str, fmu_path: str | Path, *, duration: float = 60.0, out_dir: str | Path = "results/bridge",
               overrides: list[str] | None = None, rig: str | None = None, v_max: float | None = None,
               theta_limit_deg: float = 90.0, alpha_limit_deg: float = 40.0, timeout: float = 0.02,
               watchdog: float = 0.05, step: float = 0.002, spin: float = 6e-4, priority: int | None = None,
               cpus: list[int] | None = None, theta_ref: float = 0.0, flush_rows: int = 50,
               stop=None) -> BridgeOutcome:
    """Run the controller FMU at ``fmu_path`` against ``hardware`` for ``duration`` s; write
    ``out_dir/bridge.csv`` (as it goes) and ``bridge_summary.json``.  Never leaves the rig powered:
    0 V and amplifier off on every path.  Bad input raises :class:`UserError`; everything else is
    the returned outcome's exit code and one-line reason.  ``stop``: the CLI's stop request (a
    signal that arrived before the bridge's own handlers)."""
    from plant_fmu.parameters import PendulumParameters

    fmu_path = Path(fmu_path)
    if not fmu_path.is_file():
        raise UserError(f"controller FMU not found: {fmu_path}")
    n = check_options(duration=duration, step=step, timeout=timeout, watchdog=watchdog, spin=spin,
                      theta_limit_deg=theta_limit_deg, alpha_limit_deg=alpha_limit_deg, theta_ref=theta_ref,
                      priority=priority)
    duration = n * step
    implied = rig_preset_for(hardware)
    if rig and hardware.startswith("quanser:") and rig != implied:
        raise UserError(f"--rig {rig} contradicts the hardware {hardware}, a {implied} rig (its encoders, pendulum "
                        "sign and amplifier limit)")
    preset = rig or implied
    try:
        rigp = PendulumParameters.preset(preset)
    except ValueError as e:
        raise UserError(str(e)) from None
    if v_max is None:
        v_max = rigp.v_max
    bounds.check("--v-max", v_max)
    if v_max > rigp.v_max:
        raise UserError(f"--v-max {v_max:g} V is above the {preset} rig's amplifier limit of {rigp.v_max:g} V")
    try:
        limits = SafetyLimits(v_max=float(v_max), theta_limit=math.radians(theta_limit_deg),
                              alpha_limit=math.radians(alpha_limit_deg))
    except ValueError as e:
        raise UserError(str(e)) from None
    out = Path(out_dir)
    log_path = out / "bridge.csv"
    scn = bridge_scenario(fmu_path, duration, step, overrides or [], preset, theta_ref)
    backend = open_backend(hardware, EncoderMap.from_rig(rigp), timeout=timeout, watchdog=watchdog)
    hw = HardwareUnit(backend, limits, n=n, step=step, log_path=log_path, flush_rows=flush_rows)

    def stop_check() -> None:
        if hw.stop_signal is not None:
            hw._zero()
            raise StopRequested(hw.stop_signal)

    notes: list[str] = []

    def on_start() -> None:
        blas = limit_blas_threads(1)
        if blas:
            notes.append(blas)
        notes.extend(apply_priority(priority, cpus))

    clock = RealtimeClock(step, n, spin=spin, stop_check=stop_check, on_start=on_start)
    hw.clock = clock

    def on_signal(signum, _frame):
        hw.stop_signal = signal.Signals(signum).name
        # no I/O here: the loop writes 0 V at its next safe point (within one sample); during
        # loading, the loop stops at its first deadline, before the rig is driven

    old = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS}
    if stop is not None and stop():  # a stop requested before the handlers were ours
        hw.stop_signal = stop.signal
    res = None
    err: BaseException | None = None
    lock = summary_file = None
    try:
        master = build_master(scn, {"controller": fmu_path}, clock=clock, plant=hw)
        try:  # the controller's parameters by the FMU's own rules, before anything touches the rig
            check_physics(scn, {"controller": master.parameters.get("controller", {})})
            lock, summary_file = claim_output(out, log_path)
        except BaseException:
            for u in master.units.values():
                if u is not hw:
                    u.close()
            raise
        res = master.run(duration, stop=lambda: hw.stop_signal is not None)
    except BaseException as e:  # noqa: BLE001 - reported below; 0 V is guaranteed by the unit's close()
        err = e
    finally:
        clock.restore()
        restore_priority()
        for s, h in old.items():
            signal.signal(s, h)
        if hw.opened:  # master.run closes its units; this covers a failure before that
            hw.close()
    if isinstance(err, UserError):
        if lock is not None:
            lock.close()
        raise err
    cycles = hw.cycles
    stats = deadline_stats(step, clock.woke, clock.deadline, hw.read_start[:cycles], hw.read_lat[:cycles],
                           hw.ctrl[:cycles], hw.done[:cycles], clock.skipped, clock.skip_events)
    report = hw.stop_report
    zero = report.describe() if report is not None else "the rig was never enabled"
    # classify the outcome (a stop request wins: SIGINT may surface inside the controller's doStep)
    e = err if err is not None else (res.error if res is not None else None)
    if e is None and hw.log_error is not None:
        e = hw.log_error
    t_end = cycles * step
    if hw.stop_signal is not None or isinstance(e, StopRequested | KeyboardInterrupt) or (res and res.interrupted):
        code, reason = EXIT_INTERRUPTED, f"stopped by {hw.stop_signal or 'SIGINT'} at t = {t_end:.3f} s; {zero}"
    elif isinstance(e, SafetyTrip):
        code, reason = EXIT_FAULT, f"safety trip at t = {e.time:.3f} s: {e.reason}; {zero}"
    elif isinstance(e, LogWriteError):
        code, reason = EXIT_CONTROLLER, f"log failure at t = {t_end:.3f} s: {e.reason}; {zero}"
    elif isinstance(e, HardwareFault | BackendError):
        r = getattr(e, "reason", str(e))
        code, reason = EXIT_HARDWARE, f"hardware fault at t = {t_end:.3f} s: {r}; {zero}"
    elif isinstance(e, SimulationError):
        code, reason = EXIT_CONTROLLER, f"controller failed: {e}; {zero}"
    elif isinstance(e, UserError):
        raise e
    elif e is not None:
        code, reason = EXIT_CONTROLLER, f"unexpected error {type(e).__name__}: {e}; {zero}"
    else:
        code, reason = EXIT_OK, f"completed {duration:g} s; {zero}"
    if code == EXIT_OK and report is not None and not report.safe:
        code, reason = EXIT_HARDWARE, f"completed {duration:g} s, but stopping the rig failed: {zero}"
    if report is not None and report.problems and backend.uri.startswith("quanser:"):
        notes.append("while stopping: " + "; ".join(report.problems))
    outcome = BridgeOutcome(code, reason, stats, hw.rows_written, log_path, notes, backend.stats())
    summary = {"hardware": hardware, "fmu": str(fmu_path), "duration": duration, "step": step, "exit_code": code,
               "reason": reason, "zero_volts_confirmed": bool(report and report.zero_confirmed),
               "amplifier_disabled": bool(report and report.disabled), "rows": hw.rows_written,
               "columns": list(CSV_COLUMNS), "deadline": stats, "backend": outcome.backend_stats,
               "realtime_notes": notes,
               "limits": {"v_max": limits.v_max, "theta_limit_deg": theta_limit_deg,
                          "alpha_limit_deg": alpha_limit_deg}}
    if summary_file is not None:
        try:
            summary_file.write(summary)
        except OSError as e:
            notes.append(f"cannot write {summary_file.path}: {e.strerror}")
    if lock is not None:
        lock.close()
    return outcome


def default_controller(controller: str, overrides: list[str], fmu_dir, auto_build: bool = True,
                       preset: str = "srv02-rotpen") -> Path:
    """The controller FMU of ``--controller`` (native or python); on the native one, the rig's
    ``preset`` and structural ``--set controller.NAME=VALUE`` values select the variant built for them."""
    from .. import fmus
    from ..runner import native_controller
    from ..scenario import parse_value

    if controller == "python":
        return fmus.resolve(fmus.CONTROLLER_PY_FMU, fmu_dir, auto_build)
    values, origins = {"preset": preset}, {"preset": "--rig"}  # the bridge sets the rig's preset on the controller
    for ov in overrides:
        name, sep, text = ov.partition("=")
        if sep:
            var = name.strip().split(".", 1)[-1]
            values[var], origins[var] = parse_value(text), f"--set {ov}"
    path = native_controller(values, fmu_dir, lambda k: origins[k])
    return path or fmus.resolve(fmus.CONTROLLER_FMU, fmu_dir, auto_build)


def parse_cpus(text: str) -> list[int]:
    """``--cpu`` "1" or "0,1" -> [CPU numbers], each one this process may run on."""
    try:
        cpus = [int(c) for c in text.split(",")]
    except ValueError:
        raise UserError(f"--cpu {text!r}: expected CPU numbers separated by commas (e.g. 1 or 0,1)") from None
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))
    bad = [c for c in cpus if c not in allowed]
    if bad:
        raise UserError(f"--cpu {text!r}: no CPU {bad[0]} here (available: {','.join(map(str, allowed))})")
    return cpus


def main_bridge(args, fast_exit: bool = True) -> int:
    t0 = time.perf_counter()
    cpus = parse_cpus(args.cpu) if args.cpu else None
    spin = args.spin * 1e-6
    check_options(duration=args.duration, step=0.002, timeout=args.timeout, watchdog=args.watchdog, spin=spin,
                  theta_limit_deg=args.theta_limit, alpha_limit_deg=args.alpha_limit, theta_ref=args.theta_ref,
                  priority=args.priority)
    fmu = args.fmu
    if fmu is None:
        fmu = default_controller(args.controller, args.set, args.fmu_dir, auto_build=not args.no_build,
                                 preset=args.rig or rig_preset_for(args.hardware))
    o = run_bridge(args.hardware, fmu, duration=args.duration, out_dir=args.out, overrides=args.set, rig=args.rig,
                   v_max=args.v_max, theta_limit_deg=args.theta_limit, alpha_limit_deg=args.alpha_limit,
                   timeout=args.timeout, watchdog=args.watchdog, spin=spin, priority=args.priority,
                   cpus=cpus, theta_ref=args.theta_ref, stop=getattr(args, "stop", None))
    for note in o.notes:
        print(f"cosim bridge: note: {note}", file=sys.stderr)
    print(format_stats(o.stats), flush=True)
    rej = {k: v for k, v in o.backend_stats.items() if v}
    if rej:
        print("cosim bridge: rejected datagrams: " + ", ".join(f"{k} {v}" for k, v in rej.items()), flush=True)
    print(f"cosim bridge: wrote {o.log_path} ({o.rows} rows) in {time.perf_counter() - t0:.1f} s", flush=True)
    line = f"cosim bridge: {'done' if o.code == 0 else 'fault' if o.code in (EXIT_FAULT, EXIT_HARDWARE) else 'stopped' if o.code == EXIT_INTERRUPTED else 'error'}: {o.reason}"  # noqa: E501
    print(line, file=sys.stderr, flush=True)
    if fast_exit:
        # Everything is written and closed.  Skip the interpreter's teardown of numpy, scipy, piqp and the
        # controller FMU's Python (about 0.7 s here): a bridge that has stopped should be gone at once.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(o.code)
    return o.code

"""``run_bridge``: the controller FMU drives a rig in real time through the co-simulation master.

Same master, same controller FMU as ``cosim run``, on the scenario ``cosim/scenarios/bridge.toml``:
the plant instance is a :class:`~cosim.bridge.hardware.HardwareUnit`, the loop is paced by the
:class:`~cosim.clock.RealtimeClock` and the log is a :class:`~cosim.bridge.log.BridgeLog` observer.
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import scenario as scenario_mod
from ..clock import RealtimeClock
from ..errors import SimulationError, UserError
from ..master import build_master
from ..results import run_limits, summarize
from ..runner import check_physics
from ..stopping import StopRequest
from . import bounds
from .backends import BackendError, EncoderMap, open_backend, rig_preset_for
from .hardware import HardwareFault, HardwareUnit, SafetyTrip, StopRequested
from .log import CSV_COLUMNS, BridgeLog, LogWriteError
from .safety import SafetyLimits
from .stats import format_stats

EXIT_OK, EXIT_CONTROLLER, EXIT_FAULT, EXIT_HARDWARE, EXIT_INTERRUPTED = 0, 1, 3, 4, 130
SCENARIO = scenario_mod.SCENARIO_DIR / "bridge.toml"


@dataclass
class BridgeOutcome:
    code: int
    reason: str  # one line
    stats: dict = field(default_factory=dict)
    rows: int = 0
    log_path: Path | None = None
    notes: list[str] = field(default_factory=list)
    backend_stats: dict = field(default_factory=dict)


def bridge_scenario(duration: float, step: float, overrides: list[str], preset: str, theta_ref: float = 0.0):
    """``cosim/scenarios/bridge.toml`` for this run: the loop's settings, then the user's
    ``--set controller.NAME=VALUE``."""
    for ov in overrides:
        head = ov.split("=", 1)[0].split(".", 1)[0].strip()
        if head != "controller":
            raise UserError(f"--set {ov}: bridge mode sets controller parameters only (controller.NAME=VALUE); "
                            "plant parameters belong to the rig or the emulator")
    own = [f"scenario.duration={duration!r}", f"scenario.step={step!r}", f"controller.preset={preset}",
           f"signal.theta_ref.value={float(theta_ref)!r}"]
    return scenario_mod.load(str(SCENARIO), own + overrides)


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


def rig_limits(hardware: str, rig: str | None, v_max: float | None, theta_limit_deg: float,
               alpha_limit_deg: float):
    """The rig's data (``--rig``, else the one the hardware implies) and the supervisor's limits;
    UserError naming the option that does not fit."""
    from plant_fmu.parameters import PendulumParameters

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
        return rigp, SafetyLimits(v_max=float(v_max), theta_limit=math.radians(theta_limit_deg),
                                  alpha_limit=math.radians(alpha_limit_deg))
    except ValueError as e:
        raise UserError(str(e)) from None


def run_bridge(hardware: str, fmu_path: str | Path, *, duration: float = 60.0, out_dir: str | Path = "results/bridge",
               overrides: list[str] | None = None, rig: str | None = None, v_max: float | None = None,
               theta_limit_deg: float = 90.0, alpha_limit_deg: float = 40.0, timeout: float = 0.02,
               watchdog: float = 0.05, step: float = 0.002, spin: float = 6e-4, priority: int | None = None,
               cpus: list[int] | None = None, theta_ref: float = 0.0, flush_rows: int = 50,
               stop=None) -> BridgeOutcome:
    """Run the controller FMU at ``fmu_path`` against ``hardware`` for ``duration`` s; write
    ``out_dir/bridge.csv`` (as it goes) and ``bridge_summary.json``.  Never leaves the rig powered:
    0 V and amplifier off on every path.  Bad input raises :class:`UserError`; everything else is
    the returned outcome's exit code and one-line reason.  ``stop``: the CLI's
    :class:`~cosim.stopping.StopRequest` (else the bridge installs its own)."""
    fmu_path = Path(fmu_path)
    if not fmu_path.is_file():
        raise UserError(f"controller FMU not found: {fmu_path}")
    n = check_options(duration=duration, step=step, timeout=timeout, watchdog=watchdog, spin=spin,
                      theta_limit_deg=theta_limit_deg, alpha_limit_deg=alpha_limit_deg, theta_ref=theta_ref,
                      priority=priority)
    duration = n * step
    rigp, limits = rig_limits(hardware, rig, v_max, theta_limit_deg, alpha_limit_deg)
    preset = rigp.name
    out = Path(out_dir)
    scn = bridge_scenario(duration, step, overrides or [], preset, theta_ref)
    backend = open_backend(hardware, EncoderMap.from_rig(rigp), timeout=timeout, watchdog=watchdog)
    own_stop = stop is None
    if own_stop:
        stop = StopRequest().install()
    hw = HardwareUnit(backend, limits, stop=stop)
    log = BridgeLog(out / "bridge.csv", hw, n, flush_rows=flush_rows, step=step,
                    warn=functools.partial(warn_deadlines, priority=priority, cpus=cpus, spin=spin))
    clock = RealtimeClock(step=step, spin=spin, idle=log.idle, strict=True, priority=priority, cpus=cpus)
    res = err = lock = summary_file = input_limits = None
    try:
        master = build_master(scn, {"controller": fmu_path}, clock=clock, plant=hw)
        input_limits = run_limits(scn, master)
        try:  # the controller's parameters by the FMU's own rules, before anything touches the rig
            check_physics(scn, {"controller": master.parameters.get("controller", {})})
            lock, summary_file = claim_output(out, log.path)
            log.open()
        except BaseException:
            for u in master.units.values():
                if u is not hw:
                    u.close()
            raise
        res = master.run(duration, stop=stop, observers=[log])
    except BaseException as e:  # noqa: BLE001 - reported below; 0 V is guaranteed by the unit's close()
        err = e
    finally:
        clock.restore()
        if own_stop:
            stop.restore()
        if hw.opened:  # master.run closes its units; this covers a failure before that
            hw.close()
    try:
        if isinstance(err, UserError):
            raise err
        stats = log.stats(step)
        code, reason = classify(err, res, log, stop, hw.stop_report, duration, step)
        notes = list(clock.notes)
        report = hw.stop_report
        if report is not None and report.problems and backend.uri.startswith("quanser:"):
            notes.append("while stopping: " + "; ".join(report.problems))
        outcome = BridgeOutcome(code, reason, stats, log.rows, log.path, notes, backend.stats())
        if summary_file is not None:
            summary = {"hardware": hardware, "fmu": str(fmu_path), "duration": duration, "step": step,
                       "exit_code": code, "reason": reason,
                       "zero_volts_confirmed": bool(report and report.zero_confirmed),
                       "amplifier_disabled": bool(report and report.disabled), "rows": log.rows,
                       "columns": list(CSV_COLUMNS), "deadline": stats, "backend": outcome.backend_stats,
                       "realtime_notes": notes,
                       "limits": {"v_max": limits.v_max, "theta_limit_deg": theta_limit_deg,
                                  "alpha_limit_deg": alpha_limit_deg},
                       "run": summarize(res, scn, limits=input_limits) if res is not None else None}
            try:
                summary_file.write(summary)
            except OSError as e:
                notes.append(f"cannot write {summary_file.path}: {e.strerror}")
        return outcome
    finally:
        if lock is not None:
            lock.close()


def warn_deadlines(missed: int, deadlines: int, seconds: float, *, priority: int | None, cpus, spin: float,
                   stream=None) -> None:
    """The bridge's warning, early in a run, that this machine misses the loop's deadlines, with what
    to try (a run that keeps missing them may end in a trip: the controller acts on late samples)."""
    tries = []
    if not priority:
        tries.append("--priority 80 (SCHED_FIFO; needs root or CAP_SYS_NICE)")
    else:
        tries.append(f"a priority that applies (--priority {priority} was asked for: see the note on it)")
    if not cpus:
        tries.append("--cpu N (a CPU of its own)")
    if spin < 1.5e-3:
        tries.append("--spin 1500")
    tries.append("fewer other processes, and the same --priority for `cosim emulate`")
    print(f"cosim bridge: warning: {missed} of the first {deadlines} deadlines ({seconds:.1f} s) were missed or "
          f"skipped ({100 * missed / max(deadlines, 1):.0f} %): this machine is too busy for a 2 ms loop; try "
          + ", ".join(tries), file=stream if stream is not None else sys.stderr, flush=True)


def classify(err: BaseException | None, res, log: BridgeLog, stop, report, duration: float,
             step: float) -> tuple[int, str]:
    """The exit code and one-line reason of a bridge run: ``err`` raised around the master's run,
    ``res`` its Result (None if it never ran), ``report`` how the rig was stopped."""
    zero = report.describe() if report is not None else "the rig was never enabled"
    e = err if err is not None else (res.error or res.stopped if res is not None else None)
    if e is None and log.error is not None:
        e = log.error
    t_end = log.cycles * step
    # a stop request wins: a signal may surface as another failure (e.g. while connecting)
    if stop() or isinstance(e, StopRequested | KeyboardInterrupt) or (res is not None and res.interrupted):
        code, reason = EXIT_INTERRUPTED, f"stopped by {getattr(stop, 'signal', None) or 'SIGINT'} at t = " \
                                         f"{t_end:.3f} s; {zero}"
    elif isinstance(e, SafetyTrip):
        code, reason = EXIT_FAULT, f"safety trip at t = {e.time:.3f} s: {e.reason}; {zero}"
    elif isinstance(e, LogWriteError):
        code, reason = EXIT_CONTROLLER, f"log failure at t = {t_end:.3f} s: {e.reason}; {zero}"
    elif isinstance(e, HardwareFault | BackendError):
        r = getattr(e, "reason", str(e))
        code, reason = EXIT_HARDWARE, f"hardware fault at t = {t_end:.3f} s: {r}; {zero}"
    elif isinstance(e, SimulationError):
        code, reason = EXIT_CONTROLLER, f"controller failed: {e}; {zero}"
    elif e is not None:
        code, reason = EXIT_CONTROLLER, f"unexpected error {type(e).__name__}: {e}; {zero}"
    else:
        code, reason = EXIT_OK, f"completed {duration:g} s; {zero}"
    if code == EXIT_OK and report is not None and not report.safe:
        code, reason = EXIT_HARDWARE, f"completed {duration:g} s, but stopping the rig failed: {zero}"
    return code, reason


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

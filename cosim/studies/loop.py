"""The studies' closed loop on the native FMUs: the plant FMU and the controller FMU stepped by the
master's C loop (:mod:`cosim.fastloop`), the same numbers as :func:`cosim.closed_loop.simulate` (the
Python reference) at a fraction of its cost.

A :class:`StudyLoop` keeps one instance of each FMU for all the runs of a worker: the first run
instantiates them, every later one calls ``fmi2Reset`` (FMI 2.0: back to the state after
``fmi2Instantiate``, every start value at its default) and sets the run's start values (the plant's
initial state, the controller's limits and start mode), so a run pays no extraction, no loading
and no instantiation.  A structural value (the IHMPC's hard terminal) is another FMU, another loop.

Which balance laws run natively is said in one place, :data:`NATIVE_LAWS`; a law the native
controller FMU does not have yet runs as a Python controller block against the native plant FMU
(:class:`PlantLoop`), still far cheaper than the Python plant.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np

from ..master import Master
from ..units import FMUUnit

#: balance law (as the studies name it) -> the native controller FMU's structural values for it;
#: a law not listed runs as a Python block against the native plant (:class:`PlantLoop`): the
#: hard-terminal IHMPC (the native runtime solves the slacked problem only)
NATIVE_LAWS: dict[str, dict] = {"ihmpc": {}, "lqmpc": {"balance": "lqmpc"}, "lqr": {"balance": "lqr"}}
#: the recorded columns (those of ``closed_loop.simulate`` the FMUs give)
RECORD = {"theta": "plant.theta", "alpha": "plant.alpha", "theta_true": "plant.theta_true",
          "alpha_true": "plant.alpha_true", "Vm": "controller.Vm", "mode": "controller.mode",
          "qp_status": "controller.qp_status", "cost": "controller.cost"}
_WIRES = (("controller.Vm", "plant.Vm"), ("plant.theta", "controller.theta"), ("plant.alpha", "controller.alpha"))


def fmu_paths(fmu_dir: str | Path, law: str, auto_build: bool = True) -> dict[str, Path]:
    """{"plant", "controller"}: the FMU files a study's ``law`` runs on (the controller None when
    the law has no native build); built into ``fmu_dir`` when missing (call it in the parent process,
    before the workers start)."""
    from .. import fmus

    plant = fmus.resolve(fmus.PLANT_FMU, fmu_dir, auto_build)
    if law not in NATIVE_LAWS:
        return {"plant": plant, "controller": None}
    variant = fmus.controller_variant(fmu_dir, NATIVE_LAWS[law])
    return {"plant": plant, "controller": variant or fmus.resolve(fmus.CONTROLLER_FMU, fmu_dir, auto_build)}


def _truncate(rec: dict[str, np.ndarray], stop_angle: float | None) -> dict[str, np.ndarray]:
    """The rows ``closed_loop.simulate`` keeps with ``stop_angle``: up to the sample whose step took
    |alpha| (true, wrapped) past it, that sample included."""
    if stop_angle is None:
        return rec
    a = rec["alpha_true"]
    over = np.flatnonzero(np.abs(a - 2 * math.pi * np.round(a / (2 * math.pi)))[1:] > stop_angle)
    done = int(over[0]) + 1 if over.size else a.size
    return {k: v[:done] for k, v in rec.items()}


class StudyLoop:
    """The plant FMU and a native controller FMU in the C loop, Gauss-Seidel (controller, then
    plant: ``closed_loop.simulate``'s order), kept across runs."""

    def __init__(self, plant: str | Path, controller: str | Path, dt: float = 0.002):
        self.dt = dt
        self.units = {"controller": FMUUnit("controller", Path(controller), keep=True),
                      "plant": FMUUnit("plant", Path(plant), keep=True)}
        self.master = Master(self.units, connections=_WIRES, record=RECORD, step=dt, order="gauss-seidel",
                             sequence=["controller", "plant"])

    def run(self, duration: float, plant: dict, controller: dict, stop_angle: float | None = None) -> dict:
        """One run of ``duration`` s from the start values ``plant`` and ``controller`` (name ->
        value; the rest at the FMUs' defaults).  Returns ``RECORD``'s columns and ``time`` as
        ``closed_loop.simulate`` does, ``stop_angle`` included: the C loop stops at most one chunk of
        steps after the fall, and the rows after it are cut."""
        m = self.master
        m.parameters = {"plant": dict(plant), "controller": dict(controller)}
        alpha_col = list(RECORD).index("alpha_true")
        state = {"started": False}

        slot: list[int] = []

        def progress(k: int, _n: int) -> None:
            if not slot:
                slot.append(int(m._rec_idx[alpha_col]))  # the bus slot of plant.alpha_true, laid out by now
            state["started"] = k > 0

        def fell() -> bool:
            if stop_angle is None or not state["started"]:
                return False
            return abs(math.remainder(float(m.bus[slot[0]]), 2 * math.pi)) > stop_angle

        res = m.run(duration, progress=progress, stop=fell, loop="c")
        if res.error is not None:
            raise res.error
        n = res.n_rows
        rec = {"time": res.time[:n]}
        for j, col in enumerate(res.columns):
            rec[col] = res.data[:n, j]
        rec["mode"], rec["qp_status"] = rec["mode"].astype(int), rec["qp_status"].astype(int)
        return _truncate(rec, stop_angle)

    def release(self) -> None:
        for u in self.units.values():
            u.release()


class PlantLoop:
    """A Python controller block (``closed_loop``'s protocol) against the plant FMU, kept across runs:
    a Python loop over the FMU's own ``fmi2SetReal`` / ``fmi2DoStep`` / ``fmi2GetReal``."""

    _OUT = ("theta", "alpha", "theta_true", "alpha_true")

    def __init__(self, plant: str | Path):
        self.unit = FMUUnit("plant", Path(plant), keep=True)
        self.unit.bind(["Vm"], list(self._OUT))

    def run(self, block, duration: float, plant: dict, stop_angle: float | None = None) -> dict:
        u, dt = self.unit, float(block.dt)
        n = int(round(duration / dt))
        u.setup(0.0, n * dt, dict(plant))
        c = u.comp
        c.enter_initialization_mode()
        c.exit_initialization_mode()
        fmu, comp = c.fmu, c.component
        vr_in = (ctypes.c_uint * 1)(c.variable("Vm").valueReference)
        vr_out = (ctypes.c_uint * 4)(*(c.variable(v).valueReference for v in self._OUT))
        vin, vout = (ctypes.c_double * 1)(), (ctypes.c_double * 4)()
        set_real, get_real, do_step = fmu.fmi2SetReal, fmu.fmi2GetReal, fmu.fmi2DoStep
        get_real(comp, vr_out, 4, vout)
        time = np.arange(n) * dt
        cols = {k: np.zeros(n) for k in (*self._OUT, "Vm", "cost")}
        mode, status = np.zeros(n, dtype=int), np.zeros(n, dtype=int)
        block.reset()
        done = n
        t = 0.0  # the plant steps by dt, as the Python reference does (not by the grid's differences)
        try:
            for k in range(n):
                theta, alpha, theta_true, alpha_true = vout
                out = block.step(theta, alpha, 0.0)
                cols["theta"][k], cols["alpha"][k] = theta, alpha
                cols["theta_true"][k], cols["alpha_true"][k] = theta_true, alpha_true
                cols["Vm"][k], cols["cost"][k], mode[k], status[k] = out.Vm, out.cost, out.mode, out.qp_status
                vin[0] = out.Vm
                set_real(comp, vr_in, 1, vin)
                do_step(comp, t, dt, 1)
                t += dt
                get_real(comp, vr_out, 4, vout)
                if stop_angle is not None and abs(math.remainder(vout[3], 2 * math.pi)) > stop_angle:
                    done = k + 1
                    break
        except Exception as e:  # noqa: BLE001 - fmpy raises on a failing status
            raise c.error("fmi2DoStep", e) from None
        finally:
            u.close()
        rec = {"time": time, **cols, "mode": mode, "qp_status": status}
        return {k: v[:done] for k, v in rec.items()}

    def release(self) -> None:
        self.unit.release()

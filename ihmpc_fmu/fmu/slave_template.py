"""pythonfmu slave of IHMPCController.fmu: a thin adapter over ihmpc_fmu.fmu.interface.

The build copies this file into the FMU under a name unique to its content, because pythonfmu
imports the slave by module name and a process may load two different builds.  The project
code lives in the FMU's resources and is imported from there, isolated from any installed copy.
"""

import importlib
import math
import sys
from pathlib import Path

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

_PACKAGES = ("ihmpc_fmu", "plant_fmu")
_BUNDLES = {}
_STEP_TOLERANCE = 1e-9  # relative tolerance on step size and communication point


def _owns(name):
    return name.split(".")[0] in _PACKAGES


def load_interface(resources):
    """Import ihmpc_fmu.fmu.interface from ``resources`` without touching the host's modules."""
    key = str(Path(resources).resolve())
    if key in _BUNDLES:
        return _BUNDLES[key]
    saved = {n: m for n, m in sys.modules.items() if _owns(n)}
    for n in saved:
        del sys.modules[n]
    sys.path.insert(0, key)
    try:
        interface = importlib.import_module("ihmpc_fmu.fmu.interface")
    finally:
        sys.path.remove(key)
        for n in [n for n in sys.modules if _owns(n)]:
            del sys.modules[n]
        sys.modules.update(saved)
    _BUNDLES[key] = interface
    return interface


def _jsonable(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


class IHMPCController(Fmi2Slave):
    author = "ihmpc-pendulum"
    description = "Stabilizing infinite-horizon MPC (IHMPC) with swing-up for a rotary inverted pendulum"
    default_experiment = DefaultExperiment(start_time=0.0, step_size=0.002)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        resources = self.resources or str(Path(__file__).parent)
        self._iface = iface = load_interface(resources)
        self.bundle_path = str(Path(iface.__file__).resolve().parents[2])
        self._overridden = set()
        self._ctrl = None
        self._t = 0.0
        self._failed = ""
        for name, _unit, desc in iface.INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input,
                                        variability=Fmi2Variability.continuous, description=desc))
        for name, kind, _unit, desc in iface.OUTPUTS:
            setattr(self, name, 0 if kind == "Integer" else 0.0)
            cls = Integer if kind == "Integer" else Real
            variability = Fmi2Variability.discrete
            self.register_variable(cls(name, causality=Fmi2Causality.output, variability=variability,
                                       initial=Fmi2Initial.exact, description=desc))
        for name, kind, start, _unit, desc in iface.parameter_table():
            setattr(self, name, start)
            cls = {"Real": Real, "Integer": Integer, "String": String}[kind]
            self.register_variable(cls(name, causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed,
                                       description=desc, setter=self._parameter_setter(name)))
        self.register_variable(String("bundle_path", causality=Fmi2Causality.local,
                                      variability=Fmi2Variability.constant,
                                      description="folder the controller's Python code is loaded from"))

    def _parameter_setter(self, name):
        def setter(value):
            setattr(self, name, value)
            self._overridden.add(name)
        return setter

    def _error(self, message):
        self._failed = message
        self.log(message, Fmi2Status.error)
        raise RuntimeError(message)

    def _values(self):
        return {name: getattr(self, name) for name, *_ in self._iface.parameter_table()}

    def exit_initialization_mode(self):
        try:
            self._ctrl = self._iface.make_controller(self._values(), self._overridden)
        except ValueError as e:
            self._error(f"IHMPCController: bad parameter: {e}")
        self.log(f"IHMPCController: controller code loaded from {self.bundle_path}", Fmi2Status.ok)
        self._publish(self._ctrl.last)

    def setup_experiment(self, start_time, stop_time, tolerance):
        self._t = float(start_time)

    def do_step(self, current_time, step_size):
        if self._ctrl is None:
            self._error(f"IHMPCController: doStep at t = {current_time:g} s before initialization succeeded"
                        + (f" ({self._failed})" if self._failed else ""))
        Ts = self._ctrl.tuning.dt
        if abs(step_size - Ts) > _STEP_TOLERANCE * Ts:
            self._error(f"IHMPCController: doStep of {step_size:g} s at t = {current_time:g} s; "
                        f"the controller samples every Ts = {Ts:g} s and needs that step")
        if abs(current_time - self._t) > _STEP_TOLERANCE * max(1.0, abs(self._t)) + 1e-12:
            self._error(f"IHMPCController: doStep at t = {current_time!r} s, expected t = {self._t!r} s")
        try:
            out = self._ctrl.step(float(self.theta), float(self.alpha), float(self.theta_ref))
        except Exception as e:  # a bug must reach the host as fmi2Error with its message
            self._error(f"IHMPCController: controller failed at t = {current_time:g} s: {type(e).__name__}: {e}")
        if not math.isfinite(out.Vm):
            self._error(f"IHMPCController: non-finite voltage at t = {current_time:g} s")
        self._publish(out)
        if out.fault and out.mode == 2:
            self.log(f"IHMPCController: fault at t = {current_time:g} s: {out.fault}", Fmi2Status.warning)
        self._t = current_time + step_size
        return True

    def _publish(self, out):
        for name, value in self._iface.output_values(out).items():
            setattr(self, name, value)

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state["_t"] = self._t
        state["_overridden"] = sorted(self._overridden)
        state["_ctrl"] = _jsonable(self._ctrl.snapshot()) if self._ctrl is not None else None
        return state

    def _set_fmu_state(self, state):
        state = dict(state)
        snap = state.pop("_ctrl", None)
        self._t = state.pop("_t")
        overridden = set(state.pop("_overridden"))
        state.pop("bundle_path", None)
        super()._set_fmu_state(state)
        self._overridden = overridden
        if snap is not None and self._ctrl is not None:
            self._ctrl.restore(snap)

"""pythonfmu slave of IHMPCControllerPy.fmu: a thin adapter over ihmpc_fmu.fmu.interface.

The build copies this file into the FMU under a name unique to its content, because pythonfmu
imports the slave by module name and a process may load two different builds.  The project
code lives in the FMU's resources and is imported from there, isolated from any installed copy.
"""

import importlib
import json
import math
import sys
import zlib
from pathlib import Path
from xml.etree import ElementTree

from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

_PACKAGES = ("ihmpc_fmu", "plant_fmu")
_BUNDLES = {}
# GUIDs of the FMUs this module's instances came from, and their interface: what a deserialization
# (called on the class by pythonfmu) checks against; the instance checks its own GUID when the state is set
_MADE = {"guids": set(), "iface": None}
# Tolerance on currentCommunicationPoint, as the plant FMU: masters that advance time by repeated
# addition (fmpy.ssp) drift by round-off, so |t_host - t_fmu| <= max(1e-9 max(1, |t|), 1e-6 h).
_TIME_REL_TOL, _TIME_STEP_TOL = 1e-9, 1e-6
# A step that a master computes as the difference of two communication points carries their
# round-off, a few ulp of t: |h - Ts| <= max(1e-9 Ts, 64 ulp(t)).
_STEP_REL_TOL, _STEP_ULPS = 1e-9, 64
# A step of at most this fraction of Ts reaches no sample (OMSimulator's leftover of ~1e-13 s before its
# stop time): the outputs are held, as the native FMU does.
_SLIVER = 1e-6
_STATE_MAGIC = "IHMPCControllerPy-state-1"  # first word of a serialized state; the CRC-32 of the rest follows
# A refused deserialization returns this marker (a Python exception would end the instance in pythonfmu):
# its bytes are _REFUSED_MAGIC and the reason, which the shim logs as fmi2Error before it frees it
_REFUSED_KEY, _REFUSED_MAGIC = "_refused", b"IHMPCControllerPy-refused\n"
_PHASE_NAMES = {"instantiated": "instantiated", "init": "initialization mode", "step": "step mode",
                "terminated": "terminated"}


def _owns(name):
    return name.split(".")[0] in _PACKAGES


class _ResourcesFinder:
    """Finds the project's packages in the FMU's resources folder only."""

    def __init__(self, folder):
        self.folder = folder

    def find_spec(self, fullname, path=None, target=None):
        if not _owns(fullname):
            return None
        from importlib.machinery import PathFinder

        return PathFinder.find_spec(fullname, [self.folder] if path is None else path)


def load_interface(resources):
    """Import ihmpc_fmu.fmu.interface from ``resources`` without touching the host's modules."""
    key = str(Path(resources).resolve())
    if key in _BUNDLES:
        return _BUNDLES[key]
    saved = {n: m for n, m in sys.modules.items() if _owns(n)}
    for n in saved:
        del sys.modules[n]
    sys.path.insert(0, key)
    own = _ResourcesFinder(key)  # ahead of any finder the host has (an editable install's redirects imports)
    sys.meta_path.insert(0, own)
    try:
        interface = importlib.import_module("ihmpc_fmu.fmu.interface")
    finally:
        sys.meta_path.remove(own)
        sys.path.remove(key)
        for n in [n for n in sys.modules if _owns(n)]:
            del sys.modules[n]
        sys.modules.update(saved)
    _BUNDLES[key] = interface
    return interface


def _guid_of(resources):
    """The GUID of the FMU unzipped around ``resources`` (its modelDescription.xml), "" if none."""
    try:
        return ElementTree.parse(Path(resources).parent / "modelDescription.xml").getroot().get("guid", "")
    except (OSError, ElementTree.ParseError):
        return ""


def _jsonable(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def _check_state(state, guid, iface, names=None):
    """(variable values, t, phase, overridden names, controller snapshot) of a saved ``state`` after checking
    its GUID, its fields (``names``: the variables, when known) and its outputs; ValueError naming the field."""
    values = dict(state)
    saved_by = values.pop("_guid", None)
    if saved_by != guid:
        raise ValueError(f"'guid': saved by the FMU with GUID {saved_by!r}, this instance's is {guid!r}")
    snap, t, phase = values.pop("_ctrl"), values.pop("_t"), values.pop("_phase")
    overridden = set(values.pop("_overridden"))
    if phase not in _PHASE_NAMES or (names is not None and set(values) != names) or not overridden <= set(values):
        raise ValueError("'fields': unknown fields or phase")
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
        raise ValueError(f"'_t' = {t!r} s is not finite")
    if snap is not None and not isinstance(snap, dict):
        raise ValueError("'_ctrl' is not a controller snapshot")
    iface.check_outputs(values, snap)
    if phase in ("step", "terminated"):  # past fmi2ExitInitializationMode, as the native FMU's check
        iface.check_parameters(values)  # the declared ranges fmi2ExitInitializationMode holds a set to
    return values, float(t), phase, overridden, snap


class IHMPCControllerPy(Fmi2Slave):
    author = "ihmpc-pendulum"
    description = "Stabilizing infinite-horizon MPC (IHMPC) with swing-up for a rotary inverted pendulum"
    default_experiment = DefaultExperiment(start_time=0.0, step_size=0.002)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        resources = self.resources or str(Path(__file__).parent)
        self._iface = iface = load_interface(resources)
        self.bundle_path = str(Path(iface.__file__).resolve().parents[2])
        self._guid = _guid_of(resources)
        _MADE["guids"].add(self._guid)
        _MADE["iface"] = iface
        self._overridden = set()
        self._ctrl = None
        self._built_from = None  # the parameter values self._ctrl was made from
        self._t = 0.0
        self._clamped = False  # the set point is being clamped to theta_max (warned once an episode)
        self._phase = "instantiated"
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
                                       initial=Fmi2Initial.exact, description=desc,
                                       setter=self._refused_setter(name, "an output")))
        for name, kind, start, _unit, desc in iface.parameter_table():
            setattr(self, name, start)
            cls = {"Real": Real, "Integer": Integer, "String": String}[kind]
            self.register_variable(cls(name, causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed,
                                       description=desc, setter=self._parameter_setter(name)))
        # fixed, calculated at instantiation: no start value (no build path) in modelDescription.xml
        self.register_variable(String("bundle_path", causality=Fmi2Causality.local,
                                      variability=Fmi2Variability.fixed, initial=Fmi2Initial.calculated,
                                      description="folder the controller's Python code is loaded from",
                                      setter=self._refused_setter("bundle_path", "a local variable")))

    def _parameter_setter(self, name):
        def setter(value):
            if self._phase not in ("instantiated", "init"):
                self._error(f"IHMPCControllerPy: parameter {name!r} is fixed; it can be set only before "
                            f"fmi2ExitInitializationMode (now {_PHASE_NAMES[self._phase]})")
            setattr(self, name, value)
            self._overridden.add(name)
        return setter

    def _refused_setter(self, name, what):
        def setter(value):
            self._error(f"IHMPCControllerPy: {name!r} is {what} and cannot be set")
        return setter

    def _error(self, message):
        self._failed = message
        self.log(message, Fmi2Status.error)
        raise RuntimeError(message)

    def _values(self):
        return {name: getattr(self, name) for name, *_ in self._iface.parameter_table()}

    def _make_controller(self):
        values = self._values()
        try:
            self._ctrl = self._iface.make_controller(values, self._overridden)
        except ValueError as e:
            self._error(f"IHMPCControllerPy: bad parameter: {e}")
        self._built_from = values

    def enter_initialization_mode(self):
        self._phase = "init"

    def exit_initialization_mode(self):
        self._make_controller()
        self._phase = "step"
        self.log(f"IHMPCControllerPy: controller code loaded from {self.bundle_path}", Fmi2Status.ok)
        self._publish(self._ctrl.last)

    def terminate(self):
        self._phase = "terminated"

    def setup_experiment(self, start_time, stop_time, tolerance):
        if not math.isfinite(start_time):
            self._error(f"IHMPCControllerPy: fmi2SetupExperiment: startTime = {start_time!r} s is not finite")
        self._t = float(start_time)

    def do_step(self, current_time, step_size):
        if not (math.isfinite(current_time) and math.isfinite(step_size) and step_size > 0):
            self._error(f"IHMPCControllerPy: doStep at t = {current_time!r} s of {step_size!r} s: both must be "
                        "finite, the step > 0")
        if self._ctrl is None:
            self._error(f"IHMPCControllerPy: doStep at t = {current_time:g} s before initialization succeeded"
                        + (f" ({self._failed})" if self._failed else ""))
        Ts, t = self._ctrl.tuning.dt, self._t
        if step_size <= _SLIVER * Ts and abs(current_time - t) <= _TIME_REL_TOL * max(1.0, abs(t)):
            self._t = current_time + step_size  # a master's leftover before its stop time: no sample, held
            return True
        step_tol = max(_STEP_REL_TOL * Ts, _STEP_ULPS * math.ulp(max(1.0, abs(t))))
        if not abs(step_size - Ts) <= step_tol:
            self._error(f"IHMPCControllerPy: doStep of {step_size!r} s at t = {current_time!r} s; the controller "
                        f"samples every Ts = {Ts!r} s and needs that step (tolerance {step_tol:.3g} s)")
        time_tol = max(_TIME_REL_TOL * max(1.0, abs(t)), _TIME_STEP_TOL * step_size)
        if not abs(current_time - t) <= time_tol:
            self._error(f"IHMPCControllerPy: doStep at t = {current_time!r} s, expected t = {t!r} s (the FMU's "
                        f"time; tolerance {time_tol:.3g} s): steps must be consecutive")
        try:
            out = self._ctrl.step(float(self.theta), float(self.alpha), float(self.theta_ref))
        except Exception as e:  # a bug must reach the host as fmi2Error with its message
            self._error(f"IHMPCControllerPy: controller failed at t = {current_time:g} s: {type(e).__name__}: {e}")
        if not math.isfinite(out.Vm):
            self._error(f"IHMPCControllerPy: non-finite voltage at t = {current_time:g} s")
        self._publish(out)
        if out.fault and out.mode == 2:
            self.log(f"IHMPCControllerPy: fault at t = {current_time:g} s: {out.fault}", Fmi2Status.warning)
        clamped = out.fault.startswith("set point beyond theta_max")
        if clamped and not self._clamped:  # once a clamp episode
            self.log(f"IHMPCControllerPy: at t = {current_time:g} s theta_ref = {float(self.theta_ref):g} rad: "
                     f"{out.fault}", Fmi2Status.warning)
        self._clamped = clamped
        self._t = current_time + step_size
        return True

    def _publish(self, out):
        for name, value in self._iface.output_values(out).items():
            setattr(self, name, value)

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state.pop("bundle_path", None)
        state["_guid"] = self._guid
        state["_t"] = self._t
        state["_phase"] = self._phase
        state["_overridden"] = sorted(self._overridden)
        state["_ctrl"] = _jsonable(self._ctrl.snapshot()) if self._ctrl is not None else None
        return state

    def _refuse(self, function, reason):
        """Log the refusal as an error and go on from the state the instance had: no exception, which in
        pythonfmu would end the instance (the shim returns fmi2Error for a call that logged an error)."""
        self.log(f"IHMPCControllerPy: {function}: state refused: {reason}", Fmi2Status.error)

    # pythonfmu calls these two on the class: the GUID and the interface are those of this file's FMU
    @staticmethod
    def _fmu_state_to_bytes(state):
        if isinstance(state, dict) and _REFUSED_KEY in state:
            return _REFUSED_MAGIC + str(state[_REFUSED_KEY]).encode()
        payload = json.dumps(state).encode()
        return f"{_STATE_MAGIC} {zlib.crc32(payload):08x}\n".encode() + payload

    @staticmethod
    def _fmu_state_from_bytes(blob):
        """A serialized state, checked: its checksum, then its GUID and outputs (the controller's fields
        when it is set).  A refused one is the marker {_REFUSED_KEY: reason}: the shim logs the reason,
        frees it and returns fmi2Error (an exception would end the instance in pythonfmu)."""
        try:
            return IHMPCControllerPy._checked_bytes(blob)
        except ValueError as e:
            return {_REFUSED_KEY: str(e)}

    @staticmethod
    def _checked_bytes(blob):
        head, newline, payload = bytes(blob).partition(b"\n")
        words = head.decode("ascii", "replace").split(" ")
        refused = "IHMPCControllerPy: fmi2DeSerializeFMUstate: state refused: "
        if not newline or len(words) != 2 or words[0] != _STATE_MAGIC:
            raise ValueError(refused + "'format': not a serialized state of this FMU")
        if words[1] != f"{zlib.crc32(payload):08x}":
            raise ValueError(refused + f"'checksum' {words[1]} does not match the bytes ({zlib.crc32(payload):08x}): "
                             "the state is truncated or altered")
        try:
            state = json.loads(payload)
        except (ValueError, RecursionError) as e:  # RecursionError: nesting deeper than the parser goes
            raise ValueError(refused + f"'payload': not a JSON document ({type(e).__name__}: {e})") from None
        try:
            saved_by = state.get("_guid") if isinstance(state, dict) else None
            known = saved_by if saved_by in _MADE["guids"] else " or ".join(sorted(_MADE["guids"]))
            _check_state(state, known, _MADE["iface"])
        except (TypeError, KeyError, ValueError, AttributeError, RecursionError) as e:
            raise ValueError(refused + str(e)) from None
        return state

    def _checked(self, state, function):
        """_check_state of ``state``, or None when it is refused (logged)."""
        if isinstance(state, dict) and _REFUSED_KEY in state:  # a refused deserialization, set all the same
            self._refuse(function, "it is a refused fmi2DeSerializeFMUstate's")
            return None
        try:
            return _check_state(state, self._guid, self._iface, {v.name for v in self.vars.values()} - {"bundle_path"})
        except (TypeError, KeyError, ValueError, AttributeError, RecursionError) as e:
            self._refuse(function, e)
            return None

    def _set_fmu_state(self, state):
        """Restore a state of any instance of this FMU (made by fmi2GetFMUstate or deserialized), also
        on a fresh instance: the controller is made again when its parameters differ.  Every field is
        checked first; a refused state changes nothing (fmi2Error, and the instance goes on from its own)."""
        checked = self._checked(state, "fmi2SetFMUstate")
        if checked is None:
            return
        values, t, phase, overridden, snap = checked
        params = {name: values[name] for name, *_ in self._iface.parameter_table()}
        # a parameter the state changed without marking it set is still what the state says: the controller
        # is made from it (and checked), never left reporting one value while it runs another
        overridden |= {name for name, value in params.items() if value != getattr(self, name)}
        ctrl = self._ctrl
        if snap is not None:
            try:
                if ctrl is None or self._built_from != params:
                    ctrl = self._iface.make_controller(params, overridden)
                ctrl.restore(snap)  # checks every field before it takes any
            except (TypeError, KeyError, ValueError, AttributeError, RecursionError) as e:
                self._refuse("fmi2SetFMUstate", e)
                return
        for name, value in values.items():
            setattr(self, name, value)
        self._t, self._phase, self._overridden = t, phase, overridden
        if snap is None:
            self._ctrl = self._built_from = None
        else:
            self._ctrl, self._built_from = ctrl, params

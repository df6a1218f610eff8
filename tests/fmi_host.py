"""A small FMI 2.0 co-simulation host on fmpy's low-level API for tests: variables by name,
the FMU's log captured through the master's logger (cosim/fmu.py: one long-lived callback
routed by instance name, because fmpy's logger proxy calls the last logger registered)."""

from __future__ import annotations

import ctypes
import itertools
import zipfile
from pathlib import Path

from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave

from cosim.fmu import _ROUTES, _shared_callbacks

_NUMBERS = itertools.count()


def unzip(fmu: Path, into: Path) -> Path:
    with zipfile.ZipFile(fmu) as z:
        z.extractall(into)
    return into


class Instance:
    """One FMU instance: ``init(**params)``, ``set(**inputs)``, ``get(*names)``, ``step(h)``."""

    def __init__(self, unzipped: Path, name: str | None = None, logging_on: bool = True, **instantiate):
        """``name``: the instance name (default unique: the log is routed by it).  ``instantiate``:
        ``guid``, ``fmu_type`` or ``resource_location`` (bytes) to pass instead of the right ones;
        then a NULL instance raises RuntimeError with the log (the library stays loaded)."""
        self.md = read_model_description(str(unzipped))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.log: list[str] = []
        name = name or f"instance{next(_NUMBERS)}"
        _ROUTES[name] = self
        self._cb = cb = _shared_callbacks()
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=str(unzipped),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        if instantiate:
            self._instantiate_with(unzipped, logging_on, **instantiate)
        else:
            self.fmu.instantiate(callbacks=cb, loggingOn=logging_on)
        self.t = 0.0

    def _instantiate_with(self, unzipped, logging_on, guid=None, fmu_type=1, resource_location=None):
        location = (Path(unzipped) / "resources").as_uri().encode() if resource_location is None else resource_location
        self.fmu.callbacks = self._cb
        self.fmu.component = self.fmu.fmi2Instantiate(
            self.fmu.instanceName.encode(), fmu_type, (guid if guid is not None else self.md.guid).encode(),
            location, ctypes.byref(self._cb), 0, logging_on)
        if self.fmu.component is None:
            raise RuntimeError(f"fmi2Instantiate returned NULL; log: {self.log}")

    def _log(self, status: int, category: str, text: str) -> None:
        self.log.append(f"{category}: {text}")

    def init(self, start_time: float = 0.0, **params):
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        self.set(**params)
        self.fmu.exitInitializationMode()
        self.t = start_time
        return self

    def set(self, **values):
        for name, value in values.items():
            v = self.vars[name]
            if v.type == "Real":
                self.fmu.setReal([v.valueReference], [float(value)])
            elif v.type == "Integer":
                self.fmu.setInteger([v.valueReference], [int(value)])
            elif v.type == "String":
                self.fmu.setString([v.valueReference], [str(value)])
            else:
                self.fmu.setBoolean([v.valueReference], [bool(value)])

    def get(self, *names):
        out = []
        for name in names:
            v = self.vars[name]
            getter = {"Real": self.fmu.getReal, "Integer": self.fmu.getInteger,
                      "String": self.fmu.getString, "Boolean": self.fmu.getBoolean}[v.type]
            value = getter([v.valueReference])[0]
            out.append(value.decode() if isinstance(value, bytes) else value)
        return out

    def step(self, h: float):
        self.fmu.doStep(self.t, h)
        self.t += h

    def free(self):
        self.fmu.freeInstance()
        if _ROUTES.get(self.fmu.instanceName) is self:
            del _ROUTES[self.fmu.instanceName]


def fails(inst: Instance, call, *args) -> str:
    """The messages ``inst`` logged while ``call(*args)`` failed (it must raise FMICallException)."""
    import pytest
    from fmpy.fmi1 import FMICallException

    n = len(inst.log)
    with pytest.raises(FMICallException):
        call(*args)
    return " | ".join(inst.log[n:])


# ------------------------------------------------------------------ the native FMUs' saved state (fmukit)
#: bytes of fmukit's saved-state header: magic, size, checksum, version, mode, time, GUID
STATE_HEADER = 96
_CHECKED_FROM = 16  # the checksum (bytes 8..16) covers every byte after it


def fnv1a64(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def resign_state(blob: bytes) -> bytes:
    """``blob`` (a serialized native FMU state, edited) with its checksum made right again, so that the
    fields themselves are what the FMU checks."""
    blob = bytearray(blob)
    blob[8:16] = fnv1a64(bytes(blob[_CHECKED_FROM:])).to_bytes(8, "little")
    return bytes(blob)

"""SSP 1.0 export of a scenario's system, and helpers to run it in libcosim and fmpy.ssp.

``export_ssp(scn, fmu_paths, out)`` writes ``out`` (a zip) holding ``SystemStructure.ssd`` and
``resources/<File>.fmu``: one ``ssd:Component`` per instance with its connectors (the
connected variables, the signal-driven inputs and the recorded outputs), the scenario's
connections, and the scenario's parameters inline (``ssd:ParameterBindings`` /
``ssd:ParameterValues`` / ``ssv:ParameterSet``, which both libcosim and fmpy parse).
``ssd:DefaultExperiment`` carries the stop time and the Open Simulation Platform annotation
libcosim reads for its fixed-step algorithm::

    <ssd:Annotations>
      <ssc:Annotation type="com.opensimulationplatform">
        <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="0.002"/></osp:Algorithm>
      </ssc:Annotation>
    </ssd:Annotations>

(libcosim's ``ssp_parser.cpp`` looks for exactly ``osp:Algorithm/osp:FixedStepAlgorithm`` with
``baseStepSize``; any other child of ``osp:Algorithm`` is an error there.)

Scenario time signals (the square-wave set point, the disturbance pulses) cannot be written in
SSP 1.0: the driven inputs get their value at the start time as a constant start value
(``theta_ref`` = the square wave's value at t = 0, i.e. its offset; ``tau_d`` = 0), and the
export says so in its notes and in the ssd's description.
"""

from __future__ import annotations

import os
import sys
import sysconfig
import time
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

from .errors import UserError
from .fmu import check_built_value, coerce, is_built_value
from .fmu_file import read_fmu_description

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
for _p, _u in NS.items():
    ET.register_namespace(_p, _u)


def _q(tag: str) -> str:
    p, t = tag.split(":")
    return f"{{{NS[p]}}}{t}"


def _fmt(value, typ: str) -> str:
    if typ == "Real":
        return repr(float(value))
    if typ in ("Integer", "Enumeration"):
        return str(int(value))
    if typ == "Boolean":
        return "true" if value else "false"
    return str(value)


def export_ssp(scn, fmu_paths: dict[str, Path], out: str | Path) -> tuple[Path, list[str]]:
    """Write the SSP archive; returns its path and notes (what could not be expressed)."""
    out = Path(out)
    if out.suffix != ".ssp":
        raise UserError(f"the SSP file name must end in .ssp, got {out}")
    notes: list[str] = []
    mds = {name: read_fmu_description(fmu_paths[name], name) for name in scn.instances}
    variables = {name: {v.name: v for v in md.modelVariables} for name, md in mds.items()}

    def var(ref: str, causalities: tuple[str, ...], what: str):
        inst, name = ref.split(".", 1)
        v = variables[inst].get(name)
        if v is None:
            raise UserError(f"{ref}: {fmu_paths[inst].name} has no variable {name!r}")
        if v.causality not in causalities:
            raise UserError(f"{ref} is {'an' if v.causality[0] in 'aeiou' else 'a'} {v.causality}, not {what}")
        return v

    connectors: dict[str, dict[str, object]] = {name: {} for name in scn.instances}
    for src, dst in scn.connections:
        connectors[src.split(".")[0]][src.split(".", 1)[1]] = var(src, ("output",), "an output")
        connectors[dst.split(".")[0]][dst.split(".", 1)[1]] = var(dst, ("input",), "an input")
    constants: dict[str, dict[str, tuple[object, object]]] = {name: {} for name in scn.instances}
    for sname, sig in scn.signals.items():
        v = var(sig.target, ("input",), "an input")
        inst, name = sig.target.split(".", 1)
        # no connector for an unconnected input: fmpy.ssp (0.3.32, get_connections) wires an
        # input connector without a connection to the source of the input listed before it
        value = float(sig.evaluate(np.array([scn.start]))[0])
        constants[inst][name] = (v, value)
        if sig.type != "constant":
            notes.append(f"signal {sname!r} ({sig.type}) driving {sig.target} cannot be expressed in SSP 1.0: "
                         f"the SSP holds it constant at its start value {value:g}")
    for _col, ref in scn.record.items():
        inst, name = ref.split(".", 1)
        v = variables[inst].get(name)
        if v is not None and v.causality == "output":
            connectors[inst].setdefault(name, v)

    root = ET.Element(_q("ssd:SystemStructureDescription"), {"version": "1.0", "name": scn.name})
    system = ET.SubElement(root, _q("ssd:System"), {
        "name": scn.name,
        "description": (scn.description + " | exported by cosim: scenario time signals are constant at their "
                        "start values in this SSP"),
    })
    elements = ET.SubElement(system, _q("ssd:Elements"))
    for name, inst in scn.instances.items():
        comp = ET.SubElement(elements, _q("ssd:Component"), {
            "name": name, "source": f"resources/{fmu_paths[name].name}", "type": "application/x-fmu-sharedlibrary"})
        cons = ET.SubElement(comp, _q("ssd:Connectors"))
        for vname, v in connectors[name].items():
            c = ET.SubElement(cons, _q("ssd:Connector"), {"name": vname, "kind": v.causality})
            t = "Integer" if v.type == "Enumeration" else v.type
            attrs = {"unit": v.unit} if t == "Real" and getattr(v, "unit", None) else {}
            ET.SubElement(c, _q(f"ssc:{t}"), attrs)
        params: list[tuple[str, str, object]] = []
        for pname, p in inst.parameters.items():
            v = variables[name].get(pname)
            if v is None:
                raise UserError(f"{p.origin}: {fmu_paths[name].name} has no variable {pname!r}")
            if is_built_value(v):  # structural: the (variant) FMU carries it
                check_built_value(v, p.value, p.origin, fmu_paths[name].name)
                continue
            value = coerce(v, p.value, p.origin)
            if v.type == "String" and value == v.start:
                continue  # the FMU's own start value: no binding (OMSimulator takes no String binding)
            if v.type == "String":
                notes.append(f"{name}.{pname} = {value!r} is a String binding: libcosim and ecos apply it, "
                             "OMSimulator rejects it and fmpy.ssp cannot set it (the native controller carries "
                             "its String values in a variant instead)")
            params.append((pname, v.type, value))
        for vname, (v, value) in constants[name].items():
            params.append((vname, v.type, value))
        if params:
            pb = ET.SubElement(ET.SubElement(comp, _q("ssd:ParameterBindings")), _q("ssd:ParameterBinding"))
            pv = ET.SubElement(pb, _q("ssd:ParameterValues"))
            ps = ET.SubElement(pv, _q("ssv:ParameterSet"), {"version": "1.0", "name": scn.name})
            plist = ET.SubElement(ps, _q("ssv:Parameters"))
            for pname, typ, value in params:
                pe = ET.SubElement(plist, _q("ssv:Parameter"), {"name": pname})
                t = "Integer" if typ == "Enumeration" else typ
                ET.SubElement(pe, _q(f"ssv:{t}"), {"value": _fmt(value, t)})
    conns = ET.SubElement(system, _q("ssd:Connections"))
    for src, dst in scn.connections:
        (se, sc), (ee, ec) = src.split(".", 1), dst.split(".", 1)
        ET.SubElement(conns, _q("ssd:Connection"), {"startElement": se, "startConnector": sc,
                                                     "endElement": ee, "endConnector": ec})
    # OMSimulator makes a weakly coupled (co-simulation) system of a fixed-step master only from its
    # own annotation; without it: "[NewSystem] internal error"
    oms = ET.SubElement(ET.SubElement(ET.SubElement(ET.SubElement(system, _q("ssd:Annotations")), _q("ssc:Annotation"),
                                                    {"type": "org.openmodelica"}), _q("oms:Annotations")),
                        _q("oms:SimulationInformation"))
    ET.SubElement(oms, _q("oms:FixedStepMaster"), {"description": "oms-ma", "stepSize": repr(scn.step),
                                                   "absoluteTolerance": "0.0001", "relativeTolerance": "0.0001"})
    used = sorted({c.find(_q("ssc:Real")).get("unit") for c in root.iter(_q("ssd:Connector"))
                   if c.find(_q("ssc:Real")) is not None and c.find(_q("ssc:Real")).get("unit")})
    if used:  # every unit a connector names is defined (SSP 1.0, ssc:TUnits), as its FMU defines it
        defined = {u.name: u.baseUnit for md in mds.values() for u in md.unitDefinitions}
        units = ET.SubElement(root, _q("ssd:Units"))
        for unit in used:
            base = defined.get(unit)
            attrs = {}
            for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
                if base is not None and getattr(base, k):
                    attrs[k] = str(getattr(base, k))
            if base is not None and base.factor != 1.0:
                attrs["factor"] = repr(float(base.factor))
            if base is not None and base.offset != 0.0:
                attrs["offset"] = repr(float(base.offset))
            ET.SubElement(ET.SubElement(units, _q("ssc:Unit"), {"name": unit}), _q("ssc:BaseUnit"), attrs)
    de = ET.SubElement(root, _q("ssd:DefaultExperiment"),
                       {"startTime": repr(scn.start), "stopTime": repr(scn.start + scn.duration)})
    ann = ET.SubElement(ET.SubElement(de, _q("ssd:Annotations")), _q("ssc:Annotation"),
                        {"type": "com.opensimulationplatform"})
    alg = ET.SubElement(ann, _q("osp:Algorithm"))
    # numWorkerThreads = 0: libcosim steps the FMUs in its own thread (a worker pool costs ~13 us a step here)
    ET.SubElement(alg, _q("osp:FixedStepAlgorithm"), {"baseStepSize": repr(scn.step), "numWorkerThreads": "0"})
    ET.indent(root)
    xml = ET.tostring(root, encoding="UTF-8", xml_declaration=True)

    part = out.with_name(out.name + ".part")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            ssd = zipfile.ZipInfo("SystemStructure.ssd", date_time=time.localtime()[:6])
            ssd.compress_type = zipfile.ZIP_DEFLATED
            ssd.external_attr = 0o100644 << 16  # a regular file, rw-r--r-- when extracted
            z.writestr(ssd, xml)
            done = set()
            for name in scn.instances:
                p = fmu_paths[name]
                if p.name not in done:
                    z.write(p, f"resources/{p.name}")
                    done.add(p.name)
        os.replace(part, out)
    except OSError as e:
        try:
            part.unlink(missing_ok=True)
        except OSError:
            pass
        raise UserError(f"cannot write {out}: {e.strerror or e}") from None
    if any(inst.parameters for inst in scn.instances.values()) or any(constants.values()):
        notes.append(f"the bindings form the parameter set {scn.name!r}: ecos applies it only by that name "
                     f"(ecos simulate --parameterSet {scn.name}; ecospy: init(parameter_set={scn.name!r})), "
                     "fmpy.ssp only as simulate_ssp(parameter_set=...) (cosim.ssp.simulate_fmpy)")
    if scn.order != "jacobi":
        notes.append("SSP engines step all FMUs in parallel (Jacobi); compare with `cosim run --order jacobi`")
    return out, notes


def ssp_equivalent(scn):
    """A copy of the scenario as its SSP expresses it: each time signal replaced by a constant at
    its start value, Jacobi order (what SSP engines do).  ``cosim`` on this equals libcosim on
    the exported SSP."""
    import copy

    from .signals import Signal

    out = copy.deepcopy(scn)
    for name, sig in scn.signals.items():
        value = float(sig.evaluate(np.array([scn.start]))[0])
        out.signals[name] = Signal(name, sig.target, "constant", {"value": value})
    out.order = "jacobi"
    return out


# ---------------------------------------------------------------- running the SSP elsewhere
def python_fmu_host_env(base: dict | None = None) -> dict:
    """Environment for a C/C++ FMI host (libcosim, ...) loading a pythonfmu FMU.

    pythonfmu's binary is not linked to libpython: preload this interpreter's shared libpython
    (``LD_PRELOAD``) and put this environment's site-packages on ``PYTHONPATH`` so the slave
    finds numpy, scipy and piqp.
    """
    env = dict(os.environ if base is None else base)
    libdir, ldlib = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    if libdir and ldlib and (Path(libdir) / ldlib).is_file() and sysconfig.get_config_var("Py_ENABLE_SHARED"):
        pre = str(Path(libdir) / ldlib)
        env["LD_PRELOAD"] = pre + (":" + env["LD_PRELOAD"] if env.get("LD_PRELOAD") else "")
    site = sysconfig.get_paths()["purelib"]
    paths = [site, sysconfig.get_paths()["platlib"]]
    if env.get("PYTHONPATH"):
        paths.append(env["PYTHONPATH"])
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    return env


def fmpy_parameter_set(ssp: str | Path):
    """The SSP's component parameter bindings as one fmpy ``ParameterSet`` with
    ``component.name`` names: ``fmpy.ssp.simulation.simulate_ssp`` does not apply the ssd's
    bindings itself, it takes them as ``parameter_set``.  String parameters are left out
    (fmpy.ssp's ``set_value`` supports Real, Integer and Boolean only)."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

    ssd = read_ssd(str(ssp))
    out = ParameterSet(name="cosim")
    skipped = []
    for comp in ssd.system.elements:
        for binding in getattr(comp, "parameterBindings", []):
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    if p.type == "String":
                        skipped.append(f"{comp.name}.{p.name}")
                        continue
                    value = {"Real": float, "Integer": int}.get(p.type, lambda s: s in ("true", "1"))(p.value)
                    out.parameters.append(Parameter(name=f"{comp.name}.{p.name}", type=p.type, value=value))
    return out, skipped


def simulate_fmpy(ssp: str | Path, stop_time: float, step: float = 0.002, initial_outputs: bool = True):
    """Simulate the SSP with ``fmpy.ssp.simulation.simulate_ssp`` (its bindings applied).

    fmpy.ssp starts every connector at 0, so the controller's first sample would see theta = alpha =
    0 (upright) from a hanging pendulum, catch, and fault on the jump to pi that follows.  With
    ``initial_outputs`` the connections carry the FMUs' outputs after initialization into the first
    step (as libcosim, ecos and OMSimulator do): fmpy.ssp's ``do_step`` is wrapped for this run."""
    import fmpy.ssp.simulation as fs

    pset, _skipped = fmpy_parameter_set(ssp)
    if not initial_outputs:
        return fs.simulate_ssp(str(ssp), stop_time=stop_time, step_size=step, parameter_set=pset)
    with zipfile.ZipFile(ssp) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    links = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
             for c in root.iter(_q("ssd:Connection"))]
    made, started = {}, []
    original_instantiate, original_step = fs.instantiate_fmu, fs.do_step

    def instantiate(component, *args, **kwargs):
        original_instantiate(component, *args, **kwargs)
        made[component.name] = component

    def do_step(component, time, step_size):
        if not started:  # before the first step: every output, then along the connections
            started.append(time)
            ports = {(c.name, k.name): k for c in made.values() for k in c.connectors}
            for (comp, name), port in ports.items():
                if port.kind == "output":
                    port.value = fs.get_value(made[comp], name)
            for se, sc, ee, ec in links:
                ports[(ee, ec)].value = ports[(se, sc)].value
        original_step(component, time, step_size)

    fs.instantiate_fmu, fs.do_step = instantiate, do_step
    try:
        return fs.simulate_ssp(str(ssp), stop_time=stop_time, step_size=step, parameter_set=pset)
    finally:
        fs.instantiate_fmu, fs.do_step = original_instantiate, original_step


def _main(argv=None) -> int:
    """``python -m cosim.ssp [--ecos PARAMETER_SET] SSP STOP OUT.npz inst.var ...``: run the SSP in
    libcosim (default) or ecos and save each variable after every step (and the times)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "--ecos":
        return _ecos_main(args[1], args[2], float(args[3]), args[4], args[5:])
    return _libcosim_main(args[0], float(args[1]), args[2], args[3:])


def _ecos_main(parameter_set: str, ssp: str, stop: float, out: str, refs: list[str]) -> int:
    """ecos (ecospy) on the SSP with its bindings applied: ecos applies a parameter set only by name."""
    import xml.etree.ElementTree as XET

    from ecospy import EcosSimulation

    with zipfile.ZipFile(ssp) as z:
        root = XET.fromstring(z.read("SystemStructure.ssd"))
    step = float(root.find(f".//{_q('osp:FixedStepAlgorithm')}").get("baseStepSize"))
    sim = EcosSimulation(ssp_path=str(Path(ssp).resolve()), step_size=step)
    sim.init(parameter_set=parameter_set or None)
    types = {}
    for ref in refs:
        inst, name = ref.split(".", 1)
        try:
            sim.get_real(f"{inst}::{name}")
            types[ref] = sim.get_real
        except Exception:  # noqa: BLE001 - not a Real: an Integer
            types[ref] = sim.get_integer
    rows, times = [], []
    for _k in range(int(round(stop / step))):
        sim.step()
        times.append(sim.get_time())
        rows.append([float(types[ref](f"{ref.replace('.', '::', 1)}")) for ref in refs])
    sim.terminate()
    np.savez(out, time=np.array(times), data=np.array(rows).reshape(len(rows), len(refs)), refs=np.array(refs))
    return 0


def _libcosim_main(ssp: str, stop: float, out: str, refs: list[str]) -> int:
    """libcosim with the algorithm of the SSP's DefaultExperiment."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver

    ex = CosimExecution.from_ssp_file(str(Path(ssp).resolve()))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    index = {}
    for info in ex.slave_infos():
        index[info.name.decode()] = (info.index, {v.name.decode(): v for v in ex.slave_variables(info.index)})
    plan = []
    for ref in refs:
        inst, name = ref.split(".", 1)
        idx, variables = index[inst]
        plan.append((idx, variables[name].reference, variables[name].type))

    def read():
        row = []
        for idx, vr, typ in plan:
            if typ == CosimVariableType.REAL.value:
                row.append(obs.last_real_values(idx, [vr])[0])
            else:
                row.append(float(obs.last_integer_values(idx, [vr])[0]))
        return row

    rows, times = [], []
    t = 0.0
    while t < stop - 1e-9:
        if not ex.step(1):  # the first step also initializes
            print(f"libcosim: step failed at t = {t:g} s", file=sys.stderr)
            break
        t = ex.status().current_time * 1e-9
        rows.append(read())
        times.append(t)
    np.savez(out, time=np.array(times), data=np.array(rows).reshape(len(rows), len(refs)), refs=np.array(refs))
    return 0


def run_libcosim(ssp: str | Path, stop: float, refs: list[str], out: str | Path, timeout: float = 600.0):
    """Run the SSP in libcosim (libcosimpy) in a subprocess with :func:`python_fmu_host_env`;
    returns (time, {ref: values}) after each step (libcosim's observer values)."""
    import subprocess

    env = python_fmu_host_env()
    r = subprocess.run([sys.executable, "-m", "cosim.ssp", str(ssp), repr(float(stop)), str(out), *refs],
                       capture_output=True, text=True, env=env, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"libcosim run failed (exit {r.returncode}): {r.stderr.strip()[-2000:]}")
    d = np.load(out)
    return d["time"], {ref: d["data"][:, j] for j, ref in enumerate(refs)}


def run_ecos(ssp: str | Path, stop: float, refs: list[str], out: str | Path, parameter_set: str | None = None,
             timeout: float = 600.0):
    """Run the SSP in ecos (ecospy) in a subprocess with its parameter set ``parameter_set`` (default:
    the one the export wrote, named after the SSD); returns (time, {ref: values}) after each step."""
    import subprocess

    if parameter_set is None:
        with zipfile.ZipFile(ssp) as z:
            parameter_set = ET.fromstring(z.read("SystemStructure.ssd")).get("name")
    r = subprocess.run([sys.executable, "-m", "cosim.ssp", "--ecos", parameter_set, str(ssp), repr(float(stop)),
                        str(out), *refs], capture_output=True, text=True, env=python_fmu_host_env(), timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"ecos run failed (exit {r.returncode}): {r.stderr.strip()[-2000:]}")
    d = np.load(out)
    return d["time"], {ref: d["data"][:, j] for j, ref in enumerate(refs)}


from ._callable import make_callable  # noqa: E402

make_callable(__name__, "ssp")  # cosim.ssp(...) is cosim.api.ssp(...)

if __name__ == "__main__":
    sys.exit(_main())

"""AddressSanitizer + UndefinedBehaviorSanitizer run of the native FMUs and the master's C step loop.

    python benchmarks/asan_check.py [--out DIR] [--cases N] [--keep]

Builds the FMUs (``cosim build``), recompiles the controller's and the plant's shipped sources with
``-fsanitize=address,undefined`` (every UB check fatal), and runs under the sanitizers:

* the closed loop of both FMUs in a C host (tests/c_host/loop_host.c): balance, and swing-up from hanging;
* the state fuzz (tests/c_host/state_fuzz.c): get/set/serialize/deserialize of altered states and the
  steps after them, on two instances of each FMU at once (multi-instance use), several seeds;
* ``cosim run`` of the paper scenario through the master's C loop (cosim/c/master_loop.c, compiled with the
  sanitizers too) in Python, with the sanitizer runtimes preloaded (``LD_PRELOAD``, leaks not checked:
  the interpreter's own are not ours).

Prints one line per run and "asan_check: clean" when no sanitizer reported anything (exit 0); exit 1
with the reports otherwise, 2 when the compiler cannot build with the sanitizers.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
C_HOST = ROOT / "tests" / "c_host"
SAN = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1")
ENV = {"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0:strict_string_checks=1:detect_stack_use_after_return=1",
       "UBSAN_OPTIONS": "print_stacktrace=1:halt_on_error=1"}
REPORTS = ("ERROR: AddressSanitizer", "ERROR: LeakSanitizer", "runtime error:", "SUMMARY: UndefinedBehavior")


def compiler() -> str:
    from fmukit.build import find_compiler

    return find_compiler()


def sanitizers_work(cc: str, folder: Path) -> str:
    src = folder / "probe.c"
    src.write_text("int main(void) { return 0; }\n")
    r = subprocess.run([cc, *SAN, str(src), "-o", str(folder / "probe")], capture_output=True, text=True)
    return "" if r.returncode == 0 else (r.stderr.strip().splitlines() or ["no message"])[-1]


def run(cmd, cc, folder, what) -> None:
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=folder)
    if r.returncode != 0:
        raise SystemExit(f"asan_check: {what} failed ({cc}):\n{r.stderr[-3000:]}")


def sanitized_fmu(fmu: Path, identifier: str, cc: str, work: Path, out_dir: Path) -> Path:
    """``fmu`` unzipped into ``work``/identifier with its binary rebuilt from its sources with SAN, and
    zipped again into ``out_dir``; returns the unzipped folder."""
    d = work / identifier
    with zipfile.ZipFile(fmu) as z:
        z.extractall(d)
    src = d / "sources"
    lib = d / "binaries" / "linux64" / f"{identifier}.so"
    run([cc, "-std=c99", *SAN, "-fPIC", "-shared", "-ffp-contract=off", "-fno-builtin", "-D_POSIX_C_SOURCE=200809L",
         "-I", str(src), "-o", str(lib), *map(str, sorted(src.glob("*.c"))), "-lm"], cc, work, f"building {identifier}")
    out_dir.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(out_dir / fmu.name, "w", zipfile.ZIP_DEFLATED) as z:
        for p in sorted(d.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(d).as_posix())
    return d


def host(name: str, cc: str, work: Path, includes=()) -> Path:
    from fmukit.build import fmi_header_dir

    exe = work / name
    run([cc, "-std=c99", *SAN, "-D_POSIX_C_SOURCE=200809L", "-I", str(C_HOST), "-I", str(fmi_header_dir()),
         *(f"-I{i}" for i in includes), "-o", str(exe), str(C_HOST / f"{name}.c"), "-ldl", "-lm"], cc, work,
        f"building {name}")
    return exe


def check(what: str, cmd, env_extra=None, timeout=1800) -> tuple[bool, str]:
    env = {k: v for k, v in os.environ.items() if k != "LD_PRELOAD"} | ENV | (env_extra or {})
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    reports = [line for line in r.stderr.splitlines() if any(k in line for k in REPORTS)]
    clean = r.returncode == 0 and not reports
    last = (r.stdout.strip().splitlines() or [""])[-1][:160]
    print(f"{'clean ' if clean else 'FAILED'}  {what}: exit {r.returncode}; {last}")
    return clean, "" if clean else f"--- {what}\n{r.stderr[-6000:]}"


MASTER_RUN = """
import sys
import ctypes as ct
import cosim.fastloop as fl


def _load():  # the sanitized build of master_loop.c instead of the installed one
    dll = ct.CDLL(sys.argv[2])
    dll.ml_run.argtypes = [ct.POINTER(fl._Plan), ct.c_int64, ct.c_int64]
    dll.ml_run.restype = ct.c_int64
    return dll


fl._load = _load
from cosim import api
res, summary = api.run("paper", fmu_dir=sys.argv[1], auto_build=False, figures=False, out=None)
assert res.error is None, res.error
assert res.loop == "c", res.loop
vm = res["Vm"] if "Vm" in res else res["controller.Vm"]
print(f"paper scenario: {res.n_rows} steps in the C loop, max |Vm| = {abs(vm).max():.3f} V")
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="work folder (default: a temporary one, removed unless --keep)")
    ap.add_argument("--cases", type=int, default=20000, help="fuzz cases per seed (default 20000)")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    args = ap.parse_args(argv)
    work = Path(args.out or tempfile.mkdtemp(prefix="asan_check-"))
    work.mkdir(parents=True, exist_ok=True)
    cc = compiler()
    why = sanitizers_work(cc, work)
    if why:
        print(f"asan_check: {cc} cannot build with {' '.join(SAN[:1])}: {why}")
        return 2
    from fmpy import read_model_description

    from cosim.cli import main as cosim_main

    if cosim_main(["build", "--out", str(work / "fmus")]) != 0:
        return 2
    san_dir = work / "asan_fmus"
    ctrl = sanitized_fmu(work / "fmus" / "IHMPCController.fmu", "IHMPCController", cc, work, san_dir)
    plant = sanitized_fmu(work / "fmus" / "RotaryPendulum.fmu", "RotaryPendulum", cc, work, san_dir)
    loop = host("loop_host", cc, work)
    fuzz = host("state_fuzz", cc, work, (ctrl / "sources", plant / "sources"))
    cmd_, pmd = read_model_description(str(ctrl)), read_model_description(str(plant))
    cvr = {v.name: v.valueReference for v in cmd_.modelVariables}
    pvr = {v.name: v.valueReference for v in pmd.modelVariables}
    vrs = ",".join(map(str, [pvr["Vm"], pvr["theta"], pvr["alpha"], cvr["theta"], cvr["alpha"], cvr["theta_ref"],
                             cvr["Vm"], cvr["mode"]]))
    libs = {d: str(d / "binaries" / "linux64" / f"{d.name}.so") for d in (ctrl, plant)}
    loop_args = [str(loop), libs[plant], pmd.guid, (plant / "resources").as_uri(), libs[ctrl], cmd_.guid,
                 (ctrl / "resources").as_uri(), vrs]
    results = [
        check("closed loop, balance, 5000 steps (loop_host)",
              [*loop_args, "5000", f"P:{pvr['alpha0']}=0.05", f"CI:{cvr['start_mode']}=1"]),
        check("closed loop, swing-up from hanging, 10000 steps (loop_host)",
              [*loop_args, "10000", f"P:{pvr['alpha0']}={math.pi}", f"CI:{cvr['start_mode']}=0"]),
    ]
    for seed in (1, 2, 3):
        results.append(check(f"state fuzz, seed {seed}, {args.cases} cases, 2 instances of each FMU (state_fuzz)",
                             [str(fuzz), libs[ctrl], cmd_.guid, (ctrl / "resources").as_uri(), libs[plant], pmd.guid,
                              (plant / "resources").as_uri(), str(seed), str(args.cases)]))
    runtimes = [subprocess.run([cc, f"-print-file-name={n}"], capture_output=True, text=True).stdout.strip()
                for n in ("libasan.so", "libubsan.so")]
    master_loop = work / "master_loop_asan.so"
    subprocess.run([cc, "-std=c99", "-fPIC", "-shared", "-ffp-contract=off", *SAN, "-o", str(master_loop),
                    str(ROOT / "cosim" / "c" / "master_loop.c"), "-lm"], check=True)
    results.append(check("cosim run paper, the master's C loop (master_loop.c) in Python",
                         [sys.executable, "-c", MASTER_RUN, str(san_dir), str(master_loop)],
                         {"LD_PRELOAD": " ".join(runtimes), "ASAN_OPTIONS": "detect_leaks=0"}))
    failures = [text for ok, text in results if not ok]
    for text in failures:
        print(text)
    print("asan_check: clean" if not failures else f"asan_check: {len(failures)} of {len(results)} runs FAILED")
    if not args.out and not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    elif args.keep:
        print(f"work folder: {work}")
    return 0 if not failures else 1


if __name__ == "__main__":
    sys.exit(main())

"""A wheel that needs no compiler: build the project's wheel (`pip wheel`, which compiles all the C
once), install it into a fresh venv, and, with a PATH that has no C compiler and a HOME of its own,
run `cosim run paper`, `cosim build --set controller.m=12` (timed) and `cosim build` (all three
FMUs).  Fails (exit 1) when a step fails, a compiler is in reach, the tools write into ~/.cache,
or a part was not taken from the wheel.

    python benchmarks/wheel_check.py [--work DIR] [--wheel-dir DIR]

The venv gets the project's dependencies from this interpreter's site-packages (a .pth file), so
the check needs no download; the project itself comes from the wheel only.  CI runs it (.ci/run).
"""

from __future__ import annotations

import argparse
import os
import shutil
import site
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMPILERS = ("cc", "gcc", "clang", "c99", "x86_64-w64-mingw32-gcc")


def run(cmd, **kw) -> subprocess.CompletedProcess:
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        sys.exit(f"wheel check: {' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stdout[-2000:]}\n"
                 f"{r.stderr[-4000:]}")
    return r


def build_wheel(out: Path) -> Path:
    t = time.perf_counter()
    print("wheel check: building the wheel (compiles the native parts; minutes) ...", file=sys.stderr, flush=True)
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)])
    wheel = max(out.glob("ihmpc_pendulum-*.whl"), key=lambda p: p.stat().st_mtime)
    print(f"wheel check: {wheel.name} in {time.perf_counter() - t:.0f} s", file=sys.stderr)
    return wheel


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", help="working folder (default: a temporary one, removed)")
    ap.add_argument("--wheel-dir", help="take the newest wheel from here instead of building one")
    args = ap.parse_args(argv)
    work = Path(args.work or tempfile.mkdtemp(prefix="wheel-check-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        wheel = (max(Path(args.wheel_dir).glob("ihmpc_pendulum-*.whl"), key=lambda p: p.stat().st_mtime)
                 if args.wheel_dir else build_wheel(work / "wheel"))
        with zipfile.ZipFile(wheel) as z:
            names = set(z.namelist())
        need = {"ihmpc_pendulum_native/master_loop.so", "ihmpc_pendulum_native/linux64/IHMPCController.so",
                "ihmpc_pendulum_native/linux64/RotaryPendulum.so", "ihmpc_pendulum_native/libihmpc_runtime.so"}
        if not need <= names:
            sys.exit(f"wheel check: the wheel lacks {sorted(need - names)}")
        venv = work / "venv"
        run([sys.executable, "-m", "venv", str(venv)])
        py = venv / "bin" / "python"
        run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)])
        target = Path(run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip())
        (target / "zz_dependencies.pth").write_text("\n".join(site.getsitepackages()) + "\n")
        home = work / "home"
        home.mkdir(exist_ok=True)
        env = {k: v for k, v in os.environ.items() if k not in ("CC", "CXX", "COSIM_CACHE_DIR", "PYTHONPATH")}
        env.update(PATH=str(venv / "bin"), HOME=str(home))
        found = [c for c in COMPILERS if shutil.which(c, path=env["PATH"])]
        if found:
            sys.exit(f"wheel check: a compiler is on the check's PATH: {found}")
        cwd = work / "run"
        cwd.mkdir(exist_ok=True)
        where = run([str(py), "-c", "import cosim, fmukit.installed as i; from cosim import fastloop; "
                     "print(cosim.__file__); print(fastloop.library()._name); print(i.platforms())"],
                    env=env, cwd=cwd).stdout.split("\n")
        if not all(str(venv) in w for w in where[:2]):
            sys.exit(f"wheel check: the project was not taken from the wheel's venv: {where}")
        cosim = str(venv / "bin" / "cosim")
        t = time.perf_counter()
        run([cosim, "run", "paper", "--fmu-dir", "fmus", "--out", "paper", "--no-figures", "--quiet"], env=env,
            cwd=cwd)
        t_run = time.perf_counter() - t
        if not (cwd / "paper" / "summary.json").is_file():
            sys.exit("wheel check: cosim run paper wrote no summary.json")
        times = []
        for i, extra in enumerate(([], ["--set", "controller.R=0.2"], ["--set", "controller.m=15"])):
            t = time.perf_counter()
            run([cosim, "build", "--set", "controller.m=12", *extra, "--out", f"variant{i}"], env=env, cwd=cwd)
            times.append(time.perf_counter() - t)
            with zipfile.ZipFile(cwd / f"variant{i}" / "IHMPCController.fmu") as z:
                if "resources/ihmpc_starts.bin" not in z.namelist():
                    sys.exit("wheel check: the variant has no start-value table")
        t = time.perf_counter()
        run([cosim, "build", "--out", "all"], env=env, cwd=cwd)  # the three FMUs, the Python one's shim included
        t_all = time.perf_counter() - t
        missing = [n for n in ("RotaryPendulum.fmu", "IHMPCController.fmu", "IHMPCControllerPy.fmu")
                   if not (cwd / "all" / n).is_file()]
        if missing:
            sys.exit(f"wheel check: cosim build wrote no {missing}")
        if (home / ".cache").exists():
            wrote = sorted(p.name for p in (home / ".cache").iterdir())
            sys.exit(f"wheel check: the tools wrote into ~/.cache: {wrote}")
        print(f"wheel check: OK, {wheel.name}, platforms {where[2]}; no compiler on PATH; "
              f"cosim run paper {t_run:.1f} s (FMUs built there too); cosim build --set controller.m=12 "
              f"(a variant, whole command) {', '.join(f'{x:.2f}' for x in times)} s; "
              f"cosim build (all three) {t_all:.1f} s")
        return 0
    finally:
        if not args.work:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

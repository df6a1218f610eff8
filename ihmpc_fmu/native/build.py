"""Build the native runtime (c/ihmpc_runtime.c, c/ihmpc_data.c and the vendored DAQP) as a shared library
with the system C compiler: ``python -m ihmpc_fmu.native.build [--out DIR]``."""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

C_DIR = Path(__file__).parent / "c"
DAQP_DIR = C_DIR / "daqp"
#: the runtime's own sources (DAQP's are daqp_sources())
RUNTIME_SOURCES = ("ihmpc_runtime.c", "ihmpc_qp.c", "ihmpc_data.c", "balance_laws.c", "lqmpc_law.c", "lqr_law.c")
#: DAQP's flags as the daqp 0.11.0 wheel builds it (its setup.py), so that both solve alike
DAQP_FLAGS = ("-O3", "-DPROFILING", "-fassociative-math", "-fno-signed-zeros", "-fno-trapping-math")
#: the runtime's: -O3 vectorizes rowsum_t's loops over rows (no sum reordered: no -ffast-math); no fused
#: multiply-add, and -fno-builtin keeps pow(x, 2.0) a call to libm as Python's x**2 is
RUNTIME_FLAGS = ("-O3", "-std=c99", "-ffp-contract=off", "-fno-builtin", "-Wall", "-Wextra")
#: RUNTIME_FLAGS plus this times daqp_solve alone (ihmpc_output.daqp_time): two clock reads more per QP
TIME_DAQP = "-DIHMPC_TIME_DAQP"


def daqp_sources() -> list[Path]:
    return sorted((DAQP_DIR / "src").glob("*.c"))


def compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not cc:
        raise RuntimeError("no C compiler found (set CC, or install gcc)")
    return cc


def build_shared_library(out_dir, name: str = "libihmpc_runtime.so", extra_flags: tuple = ()) -> Path:
    """Compile into ``out_dir``/``name`` (the runtime's sources with ``extra_flags`` too, e.g. TIME_DAQP);
    raises RuntimeError with the compiler's message on failure."""
    out_dir = Path(out_dir)
    obj_dir = out_dir / "obj"
    obj_dir.mkdir(parents=True, exist_ok=True)
    cc = compiler()
    include = ["-I", str(DAQP_DIR / "include"), "-I", str(C_DIR)]
    objects = []
    jobs = [(src, DAQP_FLAGS) for src in daqp_sources()] + [(C_DIR / s, (*RUNTIME_FLAGS, *extra_flags))
                                                                  for s in RUNTIME_SOURCES]
    for src, flags in jobs:
        obj = obj_dir / (src.stem + ".o")
        _run([cc, *flags, "-fPIC", *include, "-c", str(src), "-o", str(obj)])
        objects.append(str(obj))
    lib = out_dir / name
    _run([cc, "-shared", "-o", str(lib), *objects, "-lm"])
    return lib


def _run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"compiler failed ({' '.join(cmd)}):\n{r.stderr}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="build/native")
    print(build_shared_library(ap.parse_args(argv).out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

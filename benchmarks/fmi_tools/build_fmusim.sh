#!/bin/sh
# Build fmusim (the command-line FMU simulator of modelica/Reference-FMUs) at the last commit that
# still has it, c8d4e6d, against Debian's libraries instead of the sources its CMake downloads.
# Usage: build_fmusim.sh [PREFIX]           (default /work/tools/fmusim; the binary is PREFIX/bin/fmusim)
# Environment: REFFMU_REPO (git URL or local mirror), SRC_DIR.
# apt needs (Debian 12): build-essential libxml2-dev libminizip-dev libsundials-dev zlib1g-dev
set -eu
PREFIX=${1:-/work/tools/fmusim}
REFFMU_REPO=${REFFMU_REPO:-https://github.com/modelica/Reference-FMUs.git}
REF=c8d4e6d
SRC_DIR=${SRC_DIR:-/work/tools/src/Reference-FMUs}

if [ ! -d "$SRC_DIR/.git" ]; then
    git clone -q --no-checkout "$REFFMU_REPO" "$SRC_DIR"
    git -C "$SRC_DIR" sparse-checkout set --no-cone '/fmusim/' '/include/' '/src/'
fi
cd "$SRC_DIR"
git checkout -q "$REF"
# its CSV recorder prints doubles with %.16g, which does not round-trip: 17 digits, so that a result
# can be compared bit for bit (the only change to the sources)
git checkout -q -- fmusim/FMIRecorder.c
sed -i 's/"%.16g", \*((fmi3Float64\*)value)/"%.17g", *((fmi3Float64*)value)/' fmusim/FMIRecorder.c
grep -q '"%.17g", \*((fmi3Float64' fmusim/FMIRecorder.c
mkdir -p "$PREFIX/bin"
git log -1 --format='Reference-FMUs %H %ad' > "$PREFIX/BUILT_COMMIT"

# sundials 6 (Debian 12) has no SUN_COMM_NULL; CVODE's context takes NULL there.
nice -n 10 cc -O2 -o "$PREFIX/bin/fmusim" \
    '-DFMUSIM_VERSION="c8d4e6d"' -DSUN_COMM_NULL=NULL \
    -Ifmusim -Iinclude -I/usr/include/libxml2 -I/usr/include/minizip \
    fmusim/*.c src/FMI.c src/FMI1.c src/FMI2.c src/FMI3.c \
    src/structured_variable_name.yy.c src/structured_variable_name.tab.c \
    -lxml2 -lminizip -lz -lsundials_cvode -lsundials_nvecserial -lm -ldl
"$PREFIX/bin/fmusim" --help | head -3

#!/bin/sh
# Build OMSimulator (OpenModelica's SSP/FMI co-simulation engine) from its public sources.
# Its registry package downloads binaries at build time, so offline it has to be built like this.
# Usage: build_omsimulator.sh [PREFIX]      (default /work/tools/omsimulator)
# Environment: OMS_REPO, OMS_3RDPARTY_REPO (git URLs or local mirrors), OMS_REF (tag), SRC_DIR, JOBS.
# Built and run here: tag v2.1.3 (commit 46fa40fcf72dad3513e029bfb34aebf8a4d99e10,
# 3rdParty 18bcec32f95eda812a8102be9fd1bd20c967d335); about 20-40 min on 2 shared cores.
# apt needs (Debian 12): build-essential cmake (the 3rdParty brings xerces, minizip, zlib, lua,
# sundials, pugixml and fmi4c in source form).
set -eu
PREFIX=${1:-/work/tools/omsimulator}
OMS_REPO=${OMS_REPO:-https://github.com/OpenModelica/OMSimulator.git}
OMS_3RDPARTY_REPO=${OMS_3RDPARTY_REPO:-https://github.com/OpenModelica/OMSimulator-3rdParty.git}
OMS_REF=${OMS_REF:-v2.1.3}
SRC_DIR=${SRC_DIR:-/work/tools/src/OMSimulator}
JOBS=${JOBS:-2}

if [ ! -d "$SRC_DIR/.git" ]; then
    # The testsuite (large binaries, off by default in CMake) is left out of the checkout.
    git clone -q --no-checkout "$OMS_REPO" "$SRC_DIR"
    git -C "$SRC_DIR" sparse-checkout set --no-cone '/*' '!/testsuite/'
fi
cd "$SRC_DIR"
git checkout -q "$OMS_REF"
git -c protocol.file.allow=always submodule set-url 3rdParty "$OMS_3RDPARTY_REPO" >/dev/null 2>&1 || true
git -c protocol.file.allow=always submodule update --init --recursive
git log -1 --format='OMSimulator %H %ad' > "$SRC_DIR/BUILT_COMMIT"
git -C 3rdParty log -1 --format='3rdParty %H' >> "$SRC_DIR/BUILT_COMMIT"

cmake -S . -B build -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX="$PREFIX"
nice -n 10 cmake --build build --target install -j "$JOBS"
cp "$SRC_DIR/BUILT_COMMIT" "$PREFIX/BUILT_COMMIT"
"$PREFIX/bin/OMSimulator" --version

#!/usr/bin/env bash
# The engine for standalone headsets: builds the engine, the tracker, libsage.so, the replay
# example and the portable tests for arm64 (Debian's cross compiler, no LibTorch) into
# build-arm64/, runs the tests under qemu-user (the neon backend's against generic's among them,
# tests/portable/test_backends.cpp), and checks that the arm64 bodies equal the x86 ones
# (generic backend on both; the x86 run comes from build/).
#   scripts/arm64.sh
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD=${SAGE_ARM64_BUILD_DIR:-build-arm64}
if [ ! -f "$BUILD/build.ninja" ]; then
  cmake -S . -B "$BUILD" -G Ninja -DCMAKE_BUILD_TYPE=Release -DSAGE_LIBTORCH=OFF \
    -DCMAKE_TOOLCHAIN_FILE=cmake/aarch64-linux-gnu.cmake >/dev/null
fi
cmake --build "$BUILD" -j "$(nproc)" --target test_portable sage_shared sage_replay
file "$BUILD/libsage.so.0.1.0" | grep "ARM aarch64" >/dev/null || { echo "arm64: libsage.so is not an arm64 library"; exit 1; }

reference=$(mktemp)
trap 'rm -f "$reference"' EXIT
SAGE_PORTABLE_WRITE="$reference" build/tests/portable/test_portable \
  --gtest_filter=Portable.BodiesMatchAnotherPlatformsRun >/dev/null
# One thread: qemu-user cannot start threads on this host (pthread_create spins), so the one
# test that watches a pushing thread from a second one runs on x86 only. Under qemu a push of
# the shipped model takes about 8 s, so the tests that push it hundreds of times more (their
# code is the same portable code) run on x86 only too: what arm64 must show is that its bodies,
# through the C++ tracker and the C API, are x86's, and that the rest of the suite holds.
on_x86_only=ThreadPriority.TrackerPushesRunAtFifoAndGiveTheSameBodies:Allocations.*:FootLock.TheTracker*
on_x86_only+=:Smoothing.TheTrackerAndTheCApiSmoothAsTheModelSays:Smoothing.TheStreamSmoothsItsFramesWhereTheModelSaysSo
on_x86_only+=:Calibration.TrackerAndCApiTakeTheBodyFile:Portable.TrackerPutsHeadAndHandsOnTheTrackedPoints
on_x86_only+=:Portable.EveryBackendGivesTheGenericBodies
SAGE_PORTABLE_COMPARE="$reference" OMP_NUM_THREADS=1 \
  qemu-aarch64 -L /usr/aarch64-linux-gnu "$BUILD/tests/portable/test_portable" \
  --gtest_filter="-$on_x86_only"
echo "arm64: libsage.so $(stat -c %s "$BUILD/libsage.so.0.1.0") bytes; needs: $(aarch64-linux-gnu-readelf -d "$BUILD/libsage.so.0.1.0" | grep -o 'Shared library: \[[^]]*\]' | sed 's/Shared library: //' | tr '\n' ' ')"

#!/usr/bin/env bash
# Builds everything and runs the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
./scripts/build.sh
ctest --test-dir "${SAGE_BUILD_DIR:-build}" --output-on-failure -j "$(nproc)" --timeout 600

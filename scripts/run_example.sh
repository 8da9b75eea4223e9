#!/usr/bin/env bash
# Sets up, builds and runs the main job on the example shipped in the repository.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
./scripts/build.sh
./build/sage version

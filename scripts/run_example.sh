#!/usr/bin/env bash
# Sets up, builds and runs the shipped model on the example recording: six seconds of headset
# and wrist poses in, the full body out as a BVH (for Blender), a glTF (for engines and the web)
# and an animated GIF.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
./scripts/build.sh --target sage
mkdir -p out
./build/sage version
./build/sage infer --model models/sage-small.sage --input examples/walk-elderly.csv \
  --output out/example.bvh
./build/sage -q infer --model models/sage-small.sage --input examples/walk-elderly.csv \
  --output out/example.glb
./build/sage render -i out/example.bvh -o out/example.gif

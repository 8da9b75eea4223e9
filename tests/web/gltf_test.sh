#!/usr/bin/env bash
# ctest web.gltf: `sage infer` of the example recording to .glb, then gltf_check.mjs (the Khronos
# validator, then three.js's GLTFLoader in headless Chromium). Exit 77 (skipped) without node,
# the npm packages or Chromium.
set -euo pipefail
sage=$1 source=$2 out=$3
here="$source/tests/web"
command -v node >/dev/null || { echo "node is not installed"; exit 77; }
[ -f "$here/node_modules/gltf-validator/package.json" ] || { echo "tests/web's npm packages are not installed (scripts/setup.sh)"; exit 77; }
[ -x /usr/bin/chromium ] || { echo "Debian's chromium is not installed"; exit 77; }
mkdir -p "$out"
"$sage" -q infer --model "$source/models/sage-small.sage" --input "$source/examples/walk-elderly.csv" \
  --output "$out/example.glb"
frames=$(grep -c '^[0-9]' "$source/examples/walk-elderly.csv")
node "$here/gltf_check.mjs" "$out/example.glb" --frames "$frames"

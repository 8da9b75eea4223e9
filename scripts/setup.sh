#!/usr/bin/env bash
# Installs every Debian package the project needs, and tests/web's npm packages. Idempotent:
# quiet and fast when all is there.
set -euo pipefail

PACKAGES=(
  build-essential cmake ninja-build pkg-config
  libtorch-dev libopenblas0-openmp
  libgloo-dev  # the headers of LibTorch's c10d Gloo process group (data-parallel training)
  zlib1g-dev nlohmann-json3-dev libcli11-dev
  googletest libgtest-dev libgmock-dev libbenchmark-dev
  python3-torch python3-numpy
  chromium  # the viewer and glTF tests open pages headless
  nodejs  # tests/web: the glTF validator and three.js (npm packages, below)
  clang libclang-rt-14-dev  # scripts/hardening.sh: ASan, UBSan and libFuzzer
  clang-format  # scripts/format.sh and the format.check test
  pybind11-dev python3-dev python3-pytest  # the Python module and its tests
  mono-mcs mono-runtime  # the C# (Unity) binding's test
  g++-aarch64-linux-gnu qemu-user zlib1g-dev:arm64  # the engine's arm64 build, tested under qemu
)

# The arm64 build links Debian's arm64 zlib (multiarch).
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
if ! dpkg --print-foreign-architectures | grep -qx arm64; then
  $SUDO dpkg --add-architecture arm64
fi

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# LibTorch parallelises with OpenMP; the pthread OpenBLAS would fight it for the cores, and the
# reference BLAS is several times slower. Point libblas, liblapack and libopenblas at the OpenMP one.
arch=$(dpkg-architecture -qDEB_HOST_MULTIARCH 2>/dev/null || echo x86_64-linux-gnu)
for lib in libblas.so.3 liblapack.so.3 libopenblas.so.0; do
  want=/usr/lib/$arch/openblas-openmp/$lib
  name=$lib-$arch
  if [ -e "$want" ] && [ "$(readlink -f /etc/alternatives/$name 2>/dev/null)" != "$want" ]; then
    ${SUDO:-} update-alternatives --quiet --set "$name" "$want"
  fi
done

# tests/web's npm packages (the Khronos glTF validator, three.js), pinned by package-lock.json.
if ! command -v npm >/dev/null; then
  $SUDO apt-get install -y -qq --no-install-recommends npm >/dev/null
fi
web="$(cd "$(dirname "$0")/.." && pwd)/tests/web"
if [ ! -f "$web/node_modules/gltf-validator/package.json" ]; then
  echo "setup: installing tests/web's npm packages"
  (cd "$web" && npm ci --no-audit --no-fund --loglevel=error >/dev/null)
fi

#!/usr/bin/env bash
# Installs the build into a fresh prefix and builds examples/replay.c out of tree against it, by
# pkg-config and by find_package(sage); both replays must run and give the in-tree replay's bodies.
#   tests/install/install_check.sh BUILD_DIR MODEL RECORDING
set -euo pipefail
build=$1 model=$2 recording=$3
root="$(cd "$(dirname "$0")/../.." && pwd)"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
trap 'echo "install check: failed at line $LINENO: $BASH_COMMAND" >&2; cat "$work/log" >&2 2>/dev/null' ERR
prefix="$work/prefix"
cmake --install "$build" --prefix "$prefix" >"$work/log" 2>&1

# pkg-config
export PKG_CONFIG_PATH="$prefix/lib/pkgconfig"
cc "$root/examples/replay.c" $(pkg-config --cflags --libs sage) -lm -o "$work/replay_pc"
# find_package
cmake -S "$root/tests/install" -B "$work/client" -DCMAKE_PREFIX_PATH="$prefix" \
  -DSAGE_EXAMPLE="$root/examples/replay.c" >"$work/log" 2>&1
cmake --build "$work/client" >"$work/log" 2>&1

export LD_LIBRARY_PATH="$prefix/lib"
head -n 122 "$recording" > "$work/recording.csv"  # two header lines and two seconds: quick to replay
recording="$work/recording.csv"
OMP_NUM_THREADS=1 "$build/sage_replay" "$model" "$recording" "$work/in_tree.csv" >/dev/null
for client in "$work/replay_pc" "$work/client/replay"; do
  OMP_NUM_THREADS=1 "$client" "$model" "$recording" "$work/out.csv" >/dev/null
  cmp "$work/in_tree.csv" "$work/out.csv"
  # The installed library, not the build tree's.
  ldd "$client" | grep "$prefix/lib/libsage.so" >/dev/null  # not -q: ldd must not get SIGPIPE
done
# The headers alone, with no include path but the prefix's: the C one as C, the C++ one as C++.
echo '#include <sage/sage.h>
int main(void) { return sage_version() == 0; }' > "$work/c.c"
cc -std=c99 -Wall -Werror -I"$prefix/include" "$work/c.c" -L"$prefix/lib" -lsage -o "$work/c"
echo '#include <sage/tracker.h>
int main() { return sage::Tracker::joint_names().size() == 22 ? 0 : 1; }' > "$work/cpp.cpp"
c++ -std=c++17 -Wall -Werror -I"$prefix/include" "$work/cpp.cpp" -L"$prefix/lib" -lsage -o "$work/cpp"
"$work/c" && "$work/cpp"
echo "install check: pkg-config and find_package clients replay like the in-tree example"

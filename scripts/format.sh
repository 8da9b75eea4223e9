#!/usr/bin/env bash
# Formats the project's C and C++ files with clang-format and the root .clang-format.
#   ./scripts/format.sh           rewrite the files in place
#   ./scripts/format.sh --check   list the files that differ from the style; exit 1 if any do
set -euo pipefail
cd "$(dirname "$0")/.."
case "${1:-}" in
  "") mode=fix ;;
  --check) mode=check ;;
  -h | --help) sed -n '2,4p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
  *) echo "format.sh: unknown option '$1' (expected --check or nothing)" >&2; exit 2 ;;
esac
CLANG_FORMAT=${CLANG_FORMAT:-clang-format}
command -v "$CLANG_FORMAT" >/dev/null || { echo "format.sh: $CLANG_FORMAT not found (./scripts/setup.sh installs it)" >&2; exit 2; }
mapfile -t files < <(git ls-files '*.c' '*.cpp' '*.h')
if [ "$mode" = fix ]; then
  "$CLANG_FORMAT" -i "${files[@]}"
  exit 0
fi
unformatted=()
for f in "${files[@]}"; do
  "$CLANG_FORMAT" --dry-run -Werror "$f" >/dev/null 2>&1 || unformatted+=("$f")
done
if [ ${#unformatted[@]} -gt 0 ]; then
  printf 'not in the project style (run ./scripts/format.sh): %s\n' "${unformatted[@]}" >&2
  exit 1
fi
echo "format.sh: ${#files[@]} files in the project style"

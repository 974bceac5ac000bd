#!/usr/bin/env bash
# The whole suite (make test) N times in a row (default 3), each with two CPU-bound stress-ng
# workers beside it: the "busy machine" check. Prints one line per run: exit code, wall, result.
# Needs Debian's stress-ng.
set -uo pipefail
cd "$(dirname "$0")/.."
runs="${1:-3}"
command -v stress-ng >/dev/null || { echo "suite_under_load: stress-ng is not installed" >&2; exit 2; }
failed=0
for i in $(seq 1 "$runs"); do
  stress-ng --cpu 2 --timeout 3600s >/dev/null 2>&1 &
  stress=$!
  start=$(date +%s)
  make test >"/tmp/suite_under_load_$i.log" 2>&1
  rc=$?
  kill "$stress" 2>/dev/null; wait "$stress" 2>/dev/null
  echo "run $i: exit $rc, $(( $(date +%s) - start )) s, $(tail -n 1 "/tmp/suite_under_load_$i.log")"
  [ "$rc" -eq 0 ] || failed=1
done
exit "$failed"

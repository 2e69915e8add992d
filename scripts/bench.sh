#!/usr/bin/env bash
# `make bench`: run the benchmark suite with a reduced budget, then regenerate the results page.
# bench/run_all.py, when present, is the suite's own driver. Otherwise every bench/*.py script that
# accepts --quick runs in turn (helpers such as report.py are not benchmarks), then bench/results_page.py.
# Every benchmark runs even if one fails; the exit code says whether any failed.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
FLAGS="${BENCH_FLAGS:---quick}"
T0=$(date +%s)
if [ -f bench/run_all.py ]; then exec $PY bench/run_all.py $FLAGS; fi
failed=0; ran=0
for f in bench/*.py; do
  [ -f "$f" ] || continue
  case "$(basename "$f")" in _*|report.py|results_page.py|common*.py|conftest.py) continue;; esac
  grep -q -- '--quick' "$f" && grep -q '__main__' "$f" || continue
  ran=$((ran + 1)); t=$(date +%s)
  echo "== $f $FLAGS"
  if $PY "$f" $FLAGS; then echo "== $f: ok ($(( $(date +%s) - t ))s)"; else echo "== $f: FAILED"; failed=1; fi
done
[ $ran -gt 0 ] || echo "no benchmarks in bench/ yet"
if [ -f bench/results_page.py ]; then $PY bench/results_page.py || failed=1; fi
echo "make bench: $ran benchmark(s) in $(( $(date +%s) - T0 ))s"
exit $failed

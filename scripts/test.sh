#!/usr/bin/env bash
# The stages of `make test`. Usage: scripts/test.sh [all|py|ui|e2e]
# (a subset of pytest: PYTEST_PATHS=tests/deploy PYTEST_ARGS="-k compose")
# Every stage runs even when an earlier one failed; the exit code is non-zero when any stage failed.
set -uo pipefail
cd "$(dirname "$0")/.."
WHAT="${1:-all}"
BIN=.venv/bin
E2E_PORT="${ITERS_E2E_PORT:-8765}"
declare -a RESULTS=()
FAILED=0
T_ALL=$(date +%s)

stage() {  # stage NAME CMD... : run, time and record
  local name="$1"; shift
  local t0=$(date +%s)
  echo
  echo "==================== $name ===================="
  "$@"
  local rc=$?
  local dt=$(( $(date +%s) - t0 ))
  if [ $rc -eq 0 ]; then RESULTS+=("PASS  $name (${dt}s)"); else RESULTS+=("FAIL  $name (exit $rc, ${dt}s)"); FAILED=1; fi
}

apt_install() {  # apt_install PKG... (only as root with apt-get; never fails the run)
  if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
    echo "note: cannot install $* (not root or no apt-get)"; return 0
  fi
  echo "installing $* with apt-get"
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q "$@" >/tmp/iters-apt.log 2>&1 \
    || { DEBIAN_FRONTEND=noninteractive apt-get update -q >>/tmp/iters-apt.log 2>&1 \
         && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "$@" >>/tmp/iters-apt.log 2>&1; } \
    || echo "warning: apt-get install $* failed (see /tmp/iters-apt.log)"
}

ensure_tools() {
  command -v docker-compose >/dev/null || apt_install docker-compose
  if ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null; then
    apt_install chromium
  fi
}

py_tests() {
  # Integration tests find the servers here (started by scripts/ensure-services.sh when down).
  export ITERS_TEST_PG_URL="${ITERS_TEST_PG_URL:-postgresql+psycopg://postgres@127.0.0.1:5432/postgres}"
  export ITERS_TEST_REDIS_URL="${ITERS_TEST_REDIS_URL:-redis://127.0.0.1:6379/7}"
  $BIN/python -m pytest ${PYTEST_PATHS:-tests} ${PYTEST_ARGS:---durations=10}
}

ui_tests() { (cd frontend && CI=1 npm test); }

e2e_tests() {
  make --no-print-directory ui || return $?
  local chromium
  chromium="$(command -v chromium || command -v chromium-browser || true)"
  export CHROMIUM_PATH="${CHROMIUM_PATH:-$chromium}"
  export PLAYWRIGHT_CHROMIUM_EXECUTABLE_PATH="${PLAYWRIGHT_CHROMIUM_EXECUTABLE_PATH:-$chromium}"
  # A throw-away SQLite database, embedded broker and artifact folder; API + one worker; stopped after.
  $BIN/python scripts/run_local.py --temp --port "$E2E_PORT" --ready-timeout 180 -- npm run e2e
}

case "$WHAT" in all|py|e2e) ensure_tools ;; esac
case "$WHAT" in all|py) bash scripts/ensure-services.sh ;; esac

case "$WHAT" in all|py) stage "python (pytest tests/)" py_tests ;; esac
case "$WHAT" in all|ui) stage "ui component tests (npm test)" ui_tests ;; esac
case "$WHAT" in all|e2e) stage "browser e2e (npm run e2e against API + worker)" e2e_tests ;; esac

echo
echo "==================== summary ($(( $(date +%s) - T_ALL ))s) ===================="
printf '%s\n' "${RESULTS[@]}"
exit $FAILED

#!/usr/bin/env bash
# Set up (scripts/setup.sh), then lint, type-check, run the test suite, and install the wheel into a fresh venv and
# run a short closed loop from it (scripts/wheel_smoke.sh, beside the lint and the suite).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
smoke_log=$(mktemp)
PYTHON=.venv/bin/python bash scripts/wheel_smoke.sh >"$smoke_log" 2>&1 &
smoke=$!
trap 'kill "$smoke" 2>/dev/null || true' EXIT
.venv/bin/ruff check src tests benchmarks examples
.venv/bin/ruff format --check src tests benchmarks examples
.venv/bin/mypy
# one pytest worker per core (HARVESTVS_TEST_WORKERS=0: in this process); worksteal keeps the slow
# whole-episode tests from ending up queued behind one worker
rc=0
.venv/bin/python -m pytest -q -n "${HARVESTVS_TEST_WORKERS:-auto}" --dist worksteal "$@" || rc=$?
if wait "$smoke"; then
  cat "$smoke_log"
else
  cat "$smoke_log"
  echo "wheel smoke: FAILED (a plain install does not run)" >&2
  [ "$rc" -ne 0 ] || rc=1
fi
exit "$rc"

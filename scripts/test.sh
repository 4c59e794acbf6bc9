#!/usr/bin/env bash
# Set up (scripts/setup.sh), then lint, type-check and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check src tests benchmarks examples
.venv/bin/ruff format --check src tests benchmarks examples
.venv/bin/mypy
# one pytest worker per core (HARVESTVS_TEST_WORKERS=0: in this process); worksteal keeps the slow
# whole-episode tests from ending up queued behind one worker
.venv/bin/python -m pytest -q -n "${HARVESTVS_TEST_WORKERS:-auto}" --dist worksteal "$@"

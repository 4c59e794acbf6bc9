#!/usr/bin/env bash
# The plain install, as a newcomer gets it: build the wheel, install it with no extras into a fresh venv, and run a
# short closed loop and a short drive of the twin from there (a run-time dependency missing from pyproject.toml fails here). `--all` also runs
# reproduce, harvest and eval-detector. Used by scripts/test.sh (and so .ci/run); the compiled kernels come from the
# machine's cache when the same sources compiled before (harvestvs/_numba_locator.py), else they compile (~1 min).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$PY" -m pip wheel -q --no-deps -w "$tmp/dist" . >/dev/null
"$PY" -m venv "$tmp/venv"
"$tmp/venv/bin/python" -m pip install -q --no-compile "$tmp"/dist/harvestvs-*.whl 2>&1 | grep -v "^WARNING: Location" || true
cd "$tmp"
hv="$tmp/venv/bin/harvestvs"
"$hv" config --dump >/dev/null
"$hv" run --duration 1 --set steady_from=0.5 --out run --quiet >/dev/null
"$hv" run --duration 1 --set steady_from=0.5 --set 'sensor.preset="realsense_d435"' --out run_rs --quiet >/dev/null
"$hv" drive --arm sim --camera sim --duration 0.3 --set steady_from=0.1 --out drive --quiet >/dev/null
test -f run/metrics.json && test -f run_rs/metrics.json && test -f drive/metrics.json
done="config, run and drive"
if [ "${1:-}" = "--all" ]; then
  "$hv" reproduce --seeds 1 --duration 1 --set steady_from=0.5 --out rep --quiet >/dev/null
  test -f rep/summary.json
  "$hv" harvest --set stops=1 --set max_duration=4 --out hv --quiet >/dev/null
  test -f hv/metrics.json
  "$hv" eval-detector --detector yolo --scenes 1 --out ev --quiet >/dev/null
  test -f ev/metrics.json
  done="config, run, reproduce, harvest and eval-detector"
fi
echo "wheel smoke: $done ran from a plain install of the wheel (no extras)"

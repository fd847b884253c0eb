#!/usr/bin/env bash
# One command for all benchmarks: Hector (hector-ts, non-commercial licence) goes into a private
# virtual environment outside the project, never into tlsnoise's dependencies.
set -euo pipefail
cd "$(dirname "$0")/.."
HECTOR_VENV="${HECTOR_VENV:-${TMPDIR:-/tmp}/tlsnoise-hector-venv}"
if [ ! -x "$HECTOR_VENV/bin/estimatetrend" ]; then
  python3 -m venv "$HECTOR_VENV" && "$HECTOR_VENV/bin/pip" install -q hector-ts
fi
PY="${PYTHON:-.venv/bin/python}"
HECTOR_BIN="$HECTOR_VENV/bin/estimatetrend" "$PY" benchmarks/run.py "$@"

#!/usr/bin/env bash
# Install everything the tests need, from scratch, and run them.
# This is the README's test command; .ci/run calls it.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
# --- optional system setup (middleware for the robot tests); see scripts/setup-ros.sh -------
if [ -x scripts/setup-ros.sh ]; then
    scripts/setup-ros.sh
fi
# --- the project and its test dependencies ------------------------------------------------
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[test]"
.venv/bin/ruff check $(ls -d src tests bench scripts 2>/dev/null)
.venv/bin/ruff format --check $(ls -d src tests bench scripts 2>/dev/null)
.venv/bin/python -m pytest "$@"

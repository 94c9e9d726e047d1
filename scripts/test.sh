#!/usr/bin/env bash
# Install the project with its test dependencies (in .venv, no root needed) and run ruff and
# the tests.  This is the README's test command; .ci/run calls it after scripts/setup-ros.sh.
#
# The ROS 1 tests need Debian's rospy, a system install (root or sudo) that this script does
# not do by itself: run `bash scripts/setup-ros.sh` once, or `SETUP_ROS=1 bash scripts/test.sh`.
# Without it they are skipped, with the reason (in CI, CI=true, they fail instead).
#
# By default the tests marked `slow` (end-to-end runs of a minute or more) are left out and the
# rest run on every core (pytest-xdist, one file per worker); CI=true or FULL=1 runs them all.
# The numba kernels are compiled once first (`mobius-formation warmup`), not once per worker.
# Extra arguments go to pytest (e.g. `bash scripts/test.sh tests/test_cli.py -n 0`).
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
if [ "${SETUP_ROS:-0}" = "1" ]; then
    bash scripts/setup-ros.sh
elif [ ! -x .venv-ros1/bin/python ]; then
    echo "test.sh: ROS 1 is not set up; its tests will be skipped" \
        "(bash scripts/setup-ros.sh installs it, as root or with sudo)" >&2
fi
# --- the project and its test dependencies ------------------------------------------------
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[test]"
.venv/bin/ruff check $(ls -d src tests bench scripts docs/hooks 2>/dev/null)
.venv/bin/ruff format --check $(ls -d src tests bench scripts docs/hooks 2>/dev/null)
.venv/bin/lint-imports
.venv/bin/mobius-formation warmup
SELECT=(-m "not slow")
if [ "${CI:-}" = "true" ] || [ "${FULL:-0}" = "1" ]; then
    SELECT=()
fi
.venv/bin/python -m pytest -n "${TEST_WORKERS:-auto}" --dist loadfile "${SELECT[@]}" "$@"

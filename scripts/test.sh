#!/usr/bin/env bash
# The test suite (unit, property, reliability, regression and the 1-day benchmark smoke
# test), with the Python scripts/install.sh installed into.
set -euo pipefail
cd "$(dirname "$0")/.."
python=python3
if [ -z "${VIRTUAL_ENV:-}" ] && [ -x .venv/bin/python ]; then
  python=.venv/bin/python
fi
# two processes, a test file each (pytest-xdist): CI has 2 cores, and a file's fixtures
# (a study run once for its tests, a broker) stay in one process
"$python" -m pytest -q -n 2 --dist loadfile "$@"

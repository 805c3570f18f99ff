#!/usr/bin/env bash
# The test suite (unit, property, reliability, regression and the 1-day benchmark smoke
# test), with the Python scripts/install.sh installed into.
set -euo pipefail
cd "$(dirname "$0")/.."
python=python3
if [ -z "${VIRTUAL_ENV:-}" ] && [ -x .venv/bin/python ]; then
  python=.venv/bin/python
fi
"$python" -m pytest -q "$@"

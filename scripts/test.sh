#!/usr/bin/env bash
# The test suite (unit, property, reliability and the 1-day benchmark smoke test).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pytest -q "$@"

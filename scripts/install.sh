#!/usr/bin/env bash
# Install resilient-hems with its test and benchmark extras (editable, into the current Python).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --disable-pip-version-check -q -e ".[test,bench]"

#!/usr/bin/env bash
# Install resilient-hems with its test and benchmark extras (editable).
#
# Where: the active virtual environment if there is one; else the first python3 on the PATH,
# unless that Python is "externally managed" (Debian, Ubuntu: pip refuses to install into
# it, PEP 668), in which case a project environment .venv is created (seeing the system's
# packages, so what is already installed is not downloaded again) and used: enter it with
# `source .venv/bin/activate` to run `hems`; scripts/test.sh finds it by itself.
set -euo pipefail
cd "$(dirname "$0")/.."
python=python3
if [ -z "${VIRTUAL_ENV:-}" ] && [ -x .venv/bin/python ]; then
  python=.venv/bin/python
elif [ -z "${VIRTUAL_ENV:-}" ] && python3 - <<'PY'
import pathlib, sys, sysconfig
sys.exit(0 if (pathlib.Path(sysconfig.get_path("stdlib")) / "EXTERNALLY-MANAGED").exists() else 1)
PY
then
  echo "python3 is externally managed: installing into a project environment, .venv" >&2
  if ! python3 -m venv --system-site-packages .venv; then
    # Debian ships venv's pip bootstrap separately
    if [ "$(id -u)" -eq 0 ] && command -v apt-get > /dev/null; then
      apt-get install -y -q python3-venv
    else
      echo "python3 cannot create a virtual environment: install python3-venv" >&2
      exit 1
    fi
    rm -rf .venv
    python3 -m venv --system-site-packages .venv
  fi
  python=.venv/bin/python
fi
"$python" -m pip install --disable-pip-version-check -q -e ".[test,bench]"
# The MPC's kernels are built ahead of time (control/mpc/dpaot.py) with C and C++ compilers
# (numba.pycc also compiles numba's C++ runtime) and Python's headers; without them they run
# on numba's JIT (the same plans, ~100 MB more memory a process).
if ! "$python" - <<'PY'
import pathlib, shutil, sys, sysconfig
headers = pathlib.Path(sysconfig.get_paths()["include"]) / "Python.h"
compilers = (shutil.which("cc") or shutil.which("gcc")) and (shutil.which("c++") or shutil.which("g++"))
sys.exit(0 if compilers and headers.exists() else 1)
PY
then
  if [ "$(id -u)" -eq 0 ] && command -v apt-get > /dev/null; then
    packages="gcc g++ python3-dev"
    apt-get install -y -q $packages || { apt-get update -q && apt-get install -y -q $packages; }
  else
    echo "no C/C++ compiler or Python headers: install gcc, g++ and python3-dev to build the MPC's kernels" >&2
  fi
fi
"$python" -m resilient_hems.cli kernels
if [ "$python" = .venv/bin/python ]; then
  echo "installed into .venv: run 'source .venv/bin/activate' to use the hems command" >&2
fi

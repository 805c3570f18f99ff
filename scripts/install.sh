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
# The MPC's kernels are a C extension of the package (setup.py), built by the pip install
# below if there is a C compiler and Python's headers; without them the install still
# succeeds and the kernels run on numba's JIT (the same plans, ~100 MB more memory a process).
if ! "$python" - <<'PY'
import pathlib, shutil, sys, sysconfig
headers = pathlib.Path(sysconfig.get_paths()["include"]) / "Python.h"
sys.exit(0 if (shutil.which("cc") or shutil.which("gcc")) and headers.exists() else 1)
PY
then
  if [ "$(id -u)" -eq 0 ] && command -v apt-get > /dev/null; then
    packages="gcc python3-dev"
    apt-get install -y -q $packages || { apt-get update -q && apt-get install -y -q $packages; }
  else
    echo "no C compiler or Python headers: install gcc and python3-dev to build the MPC's C kernels" >&2
  fi
fi
# The live service talks MQTT through a broker (SERVICE.md): Debian's mosquitto, which
# tests/service starts by itself on a free loopback port (it is not started as a service),
# and its clients (mosquitto_pub: the README's demo pulls the grid down with it).
if { ! command -v mosquitto > /dev/null && [ ! -x /usr/sbin/mosquitto ]; } \
    || ! command -v mosquitto_pub > /dev/null; then
  if [ "$(id -u)" -eq 0 ] && command -v apt-get > /dev/null; then
    apt-get install -y -q mosquitto mosquitto-clients \
      || { apt-get update -q && apt-get install -y -q mosquitto mosquitto-clients; }
  else
    echo "no MQTT broker or clients: install mosquitto and mosquitto-clients (Debian: apt-get install mosquitto mosquitto-clients) for the live service, its demo and its tests" >&2
  fi
fi
# The status page's test loads the page in a headless browser (tests/service/test_status.py):
# Debian's chromium.
if ! command -v chromium > /dev/null; then
  if [ "$(id -u)" -eq 0 ] && command -v apt-get > /dev/null; then
    apt-get install -y -q chromium || { apt-get update -q && apt-get install -y -q chromium; }
  else
    echo "no chromium: install it (Debian: apt-get install chromium) for the status page's browser test" >&2
  fi
fi
"$python" -m pip install --disable-pip-version-check -q -e ".[test,bench]"
# hems kernels with the C kernels required: it fails, saying why, if they were not built
if HEMS_KERNELS=aot "$python" -m resilient_hems.cli kernels; then
  echo "the MPC's C kernels were built" >&2
else
  echo "WARNING: the MPC's C kernels were not built (why: above): the MPC runs on numba's JIT, the same plans with about 100 MB more memory a process; install a C compiler and Python's headers, then run: $python -m pip install -e ." >&2
fi
if [ "$python" = .venv/bin/python ]; then
  echo "installed into .venv: run 'source .venv/bin/activate' to use the hems command" >&2
fi

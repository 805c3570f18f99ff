"""Where the compiled kernels come from (issue 18, items 1 and 17): the C extension inside
the installed package folder, like any of its ``.py`` files, and nothing from a cache a
user or another process could write. The kernel cache of the numba.pycc build is gone:
``HEMS_KERNEL_CACHE`` is not read, and a module planted where that cache was, in the
working directory or on ``PYTHONPATH``, is never loaded. The planted module is a shared
library whose constructor writes a marker file when it is loaded, so "never loaded" is
"no marker"."""

from __future__ import annotations

import importlib
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

import resilient_hems
from resilient_hems.control.mpc.dp import passes
from resilient_hems.control.mpc.dp.passes import KERNEL_SPEC

PLANTED_C = r"""
#include <stdio.h>
#include <stdlib.h>
__attribute__((constructor)) static void planted(void) {
    const char *path = getenv("HEMS_PLANTED_MARKER");
    FILE *f = path ? fopen(path, "w") : NULL;
    if (f) { fputs("someone else's code ran\n", f); fclose(f); }
}
"""
SRC = Path(resilient_hems.__file__).resolve().parent


@pytest.fixture(scope="module")
def planted(tmp_path_factory) -> Path:
    """A shared library that writes $HEMS_PLANTED_MARKER when it is loaded."""
    if shutil.which("cc") is None:
        pytest.skip("no C compiler")
    src = tmp_path_factory.mktemp("planted") / "planted.c"
    src.write_text(PLANTED_C)
    out = src.with_suffix(".so")
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(out), str(src)], check=True)
    return out


def test_the_c_module_is_the_one_in_the_package_folder() -> None:
    mod = importlib.import_module(KERNEL_SPEC.c_module)
    here = Path(passes.__file__).resolve().parent
    assert Path(mod.__file__).resolve().parent == here
    assert importlib.util.find_spec(KERNEL_SPEC.c_module).origin == mod.__file__
    assert passes.compiled().kind == "aot"
    assert passes.compiled().path == mod.__file__


def test_no_code_reads_a_kernel_cache() -> None:
    for path in SRC.rglob("*.py"):
        text = path.read_text()
        for needle in ("HEMS_KERNEL_CACHE", "ExtensionFileLoader", "spec_from_file_location",
                       "XDG_CACHE_HOME", "numba.pycc"):
            assert needle not in text, f"{path.relative_to(SRC)} mentions {needle}"


def test_a_module_planted_where_a_cache_or_path_could_be_is_never_loaded(tmp_path,
                                                                          planted) -> None:
    """An MPC process with HEMS_KERNEL_CACHE, XDG_CACHE_HOME and HOME pointing at folders
    that hold the planted library under the C module's file name (and under the pycc
    build's names), run from a working directory and with a PYTHONPATH that hold it too:
    the package's own module runs, no marker is written, and every extension module of
    the package that the process loaded is in the package folder."""
    suffix = sysconfig.get_config_var("EXT_SUFFIX")
    roots = {name: tmp_path / name for name in ("cache", "xdg", "home", "cwd", "path")}
    for root in roots.values():
        for rel in (f"_ckernels{suffix}", f"resilient-hems/kernels/_ckernels{suffix}",
                    f".cache/resilient-hems/kernels/_ckernels{suffix}"):
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(planted, root / rel)
    marker = tmp_path / "marker"
    before = sorted(tmp_path.rglob("*"))
    env = {**{k: v for k, v in os.environ.items() if k not in ("HEMS_KERNELS",)},
           "HEMS_KERNEL_CACHE": str(roots["cache"]), "XDG_CACHE_HOME": str(roots["xdg"]),
           "HOME": str(roots["home"]), "HEMS_PLANTED_MARKER": str(marker),
           "PYTHONPATH": os.pathsep.join([str(roots["path"]),
                                          *filter(None, [os.environ.get("PYTHONPATH")])])}
    code = ("import sys\n"
            "from resilient_hems.config import ScenarioConfig\n"
            "from resilient_hems.control.mpc.dp import warm_up_kernels\n"
            "from resilient_hems.control.mpc.dp.passes import compiled\n"
            "from resilient_hems.control.mpc.problem import controller_model\n"
            "warm_up_kernels(controller_model(ScenarioConfig()))\n"
            "print(compiled().kind, compiled().path)\n"
            "for name, m in sorted(sys.modules.items()):\n"
            "    f = getattr(m, '__file__', None) or ''\n"
            "    if name.startswith('resilient_hems') and not f.endswith('.py'):\n"
            "        print(name, f)\n")
    out = subprocess.run([sys.executable, "-W", "always", "-c", code], env=env,
                         cwd=roots["cwd"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert not marker.exists()
    kind, path = out.stdout.splitlines()[0].split()
    assert kind == "aot" and Path(path).resolve().parent == Path(passes.__file__).parent
    for line in out.stdout.splitlines()[1:]:
        file = line.split()[1]
        assert Path(file).resolve().is_relative_to(SRC), line
    assert "Warning" not in out.stderr
    assert sorted(tmp_path.rglob("*")) == before  # nothing written there either
    lib = roots["path"] / f"_ckernels{suffix}"
    control = subprocess.run([sys.executable, "-c", "import ctypes, sys; ctypes.CDLL(sys.argv[1])",
                              str(lib)], env=env, capture_output=True, text=True)
    assert control.returncode == 0 and marker.exists()  # the marker does show a load

"""The package's one compiled part: the DP's kernels as a C extension module
(``resilient_hems.control.mpc.dp._ckernels``; the metadata is in pyproject.toml). It is
optional: without a C compiler or Python's headers the install still succeeds and the
kernels run on numba's JIT (``hems kernels`` says which run, and why).

Flags (GCC, Clang): -O3; -ffp-contract=off, since GCC fuses multiply-adds by default and
numba does not, and the kernels must return numba's numbers bit for bit; never
-ffast-math. -march=native (the module is built on the machine that runs it, as numba's
JIT tunes for it; BENCHMARKS.md, "Kernels as a C extension", measures what it gains):
set HEMS_PORTABLE_KERNELS=1 to build for the architecture's baseline instead (a wheel
for other machines)."""

import hashlib
import os
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

DP = Path("src/resilient_hems/control/mpc/dp")
SOURCES = [DP / "_ckernels.c"]
DEPENDS = [DP / "_ckernels_values.h"]
SHA = hashlib.sha256(b"".join(p.read_bytes() for p in SOURCES + DEPENDS)).hexdigest()


class BuildExt(build_ext):
    """Adds the floating-point flags above for compilers that take GCC's options."""

    def build_extensions(self) -> None:
        if self.compiler.compiler_type == "unix":
            flags = ["-O3", "-ffp-contract=off", "-fno-fast-math"]
            if not os.environ.get("HEMS_PORTABLE_KERNELS"):
                flags.append("-march=native")
            for ext in self.extensions:
                ext.extra_compile_args = [*ext.extra_compile_args, *flags]
        super().build_extensions()


setup(
    ext_modules=[Extension(
        "resilient_hems.control.mpc.dp._ckernels", sources=[str(p) for p in SOURCES],
        depends=[str(p) for p in DEPENDS],
        define_macros=[("SOURCE_SHA256", f'"{SHA}"')], optional=True)],
    cmdclass={"build_ext": BuildExt},
)

"""Compiled kernels for a process: a C extension module of the package, built with it by
``pip install`` (``setup.py``), else numba's JIT of the same kernels, with a warning that
says why. What to load is a :class:`KernelSpec` (the DP's is
``control.mpc.dp.passes.KERNEL_SPEC``); nothing here imports numba, nor anything of this
package: the JIT's module is imported only when it runs.

Why a C extension: numba costs a process about 100 MB of memory even when it only loads
machine code from its cache (llvmlite's copy of LLVM, and the registries of numba's typing
and lowering: ``benchmarks/memory_breakdown.py``), a third of a worker's peak RSS. The C
module adds under 1 MB, is compiled by setuptools like any extension (no numba internals,
no numpy headers: it reads its arrays through the buffer protocol), and lives in the
package folder beside the ``.py`` files, so there is no cache outside the installation
to trust. It computes the JIT's numbers bit for bit (``tests/unit/test_dp_aot.py``).

* :func:`kernels` imports the spec's C module, checks it against the sources and
  constants it must match (:attr:`KernelSpec.check`: a module built from an older
  source, say, is not used), and dispatches each entry point to it. A call whose
  arguments the C module does not take (a non-contiguous array, another dtype) returns
  ``NotImplemented`` from it and runs on the JIT, which computes the same numbers.
* ``HEMS_KERNELS=jit`` chooses the JIT outright; ``HEMS_KERNELS=aot`` makes a missing or
  unusable C module an error (:class:`KernelBuildError`, which the command line reports
  in one line) instead of a warning and the JIT.
"""

from __future__ import annotations

import importlib
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Literal

KERNELS_ENV = "HEMS_KERNELS"
REBUILD = "pip install -e . builds it, given a C compiler and Python's headers"


@dataclass(frozen=True)
class KernelSpec:
    """What to load: ``c_module``, an extension module whose functions are the entry points
    ``entry_points`` of ``jit_module`` (a module of numba ``njit`` functions with
    ``KERNELS``, its entry points by name, and ``compile_report()``) with the same
    arguments; ``check(module)``
    says why a C module that imports cannot be used (None: it can). ``what`` names the
    kernels in messages."""

    what: str
    c_module: str
    jit_module: str
    entry_points: tuple[str, ...]
    check: Callable[[ModuleType], str | None]


class KernelBuildError(RuntimeError):
    """The C kernels are missing or unusable where they were required
    (``HEMS_KERNELS=aot``), or ``HEMS_KERNELS`` names neither choice: the command line
    reports it in one line."""


@dataclass
class _Dispatch:
    """One entry point: the C function, and the JIT kernel for a call it does not take."""

    name: str
    fn: Callable[..., Any]
    jit_module: str
    misses: int = 0

    def __call__(self, *args: Any) -> Any:
        out = self.fn(*args)
        if out is NotImplemented:
            self.misses += 1
            return getattr(importlib.import_module(self.jit_module), self.name)(*args)
        return out


@dataclass
class Kernels:
    """The kernels a pass calls, from the C module (``kind="aot"``) or numba's JIT
    (``"jit"``), with how they were obtained."""

    kind: Literal["aot", "jit"]
    calls: dict[str, Callable[..., Any]]
    detail: str
    jit_module: str
    path: str | None = None

    def __getattr__(self, name: str) -> Callable[..., Any]:
        try:
            return self.__dict__["calls"][name]
        except KeyError:
            raise AttributeError(name) from None

    def report(self) -> dict[str, Any]:
        """JSON-ready: which kernels, where from, and per entry point the calls the JIT
        served instead (C) or the JIT's compile report."""
        out: dict[str, Any] = {"kind": self.kind, "detail": self.detail, "path": self.path}
        if self.kind == "jit":
            out["entry_points"] = importlib.import_module(self.jit_module).compile_report()
        else:
            out["entry_points"] = {name: {"jit_calls": call.misses}
                                   for name, call in self.calls.items()
                                   if isinstance(call, _Dispatch)}
        return out


def _jit_kernels(spec: KernelSpec, detail: str) -> Kernels:
    """The spec's entry points as numba's JIT has them (it compiles them, or loads them
    from its own cache, on first call)."""
    calls = dict(importlib.import_module(spec.jit_module).KERNELS)
    return Kernels("jit", calls, detail, spec.jit_module)


def _c_kernels(spec: KernelSpec) -> Kernels:
    """The spec's C module, or :class:`KernelBuildError` saying why it cannot be used."""
    try:
        mod = importlib.import_module(spec.c_module)
    except ModuleNotFoundError as err:
        if err.name != spec.c_module:
            raise KernelBuildError(f"its C extension does not load ({err})") from err
        raise KernelBuildError(f"its C extension is not built ({REBUILD})") from err
    except ImportError as err:
        raise KernelBuildError(f"its C extension does not load ({err}); {REBUILD}"
                               ) from err
    why = spec.check(mod)
    if why:
        raise KernelBuildError(f"its C extension {mod.__file__} {why}")
    missing = [name for name in spec.entry_points if not callable(getattr(mod, name, None))]
    if missing:
        raise KernelBuildError(f"its C extension {mod.__file__} lacks {', '.join(missing)}")
    calls: dict[str, Callable[..., Any]] = {
        name: _Dispatch(name, getattr(mod, name), spec.jit_module)
        for name in spec.entry_points}
    return Kernels("aot", calls, "the C extension, built with the package", spec.jit_module,
                   path=mod.__file__)


def kernels(spec: KernelSpec) -> Kernels:
    """The spec's kernels for this process: the C module unless ``HEMS_KERNELS=jit``, or
    the JIT's with a warning if it is missing or unusable (an error with
    ``HEMS_KERNELS=aot``)."""
    choice = os.environ.get(KERNELS_ENV, "").strip().lower()
    if choice == "jit":
        return _jit_kernels(spec, f"numba's JIT, chosen by {KERNELS_ENV}=jit")
    if choice not in ("", "aot"):
        raise KernelBuildError(f"{KERNELS_ENV} must be 'aot' or 'jit', got {choice!r}")
    try:
        return _c_kernels(spec)
    except KernelBuildError as err:
        if choice == "aot":
            raise KernelBuildError(f"{spec.what} cannot run compiled ahead of time: {err} "
                                   f"({KERNELS_ENV}=aot rules out numba's JIT)") from None
        warnings.warn(f"{spec.what} cannot run compiled ahead of time: {err}; using numba's "
                      "JIT kernels: the same results, about 100 MB more memory",
                      RuntimeWarning, stacklevel=2)
        return _jit_kernels(spec, f"numba's JIT: {err}")

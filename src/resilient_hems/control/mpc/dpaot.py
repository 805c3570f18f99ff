"""The DP's kernels compiled ahead of time: ``dpkernels``'s source built by numba's AOT
compiler (``numba.pycc``) into an extension module, once per machine, so that a process
that runs the MPC loads machine code without importing numba.

Why: numba costs a process about 100 MB of memory even when it only loads machine code
from its disk cache: llvmlite's copy of LLVM (about 40 MB resident once imported) and the
registries of numba's typing and lowering, which its first call installs (about 45 MB for
a one-line kernel). That was a third of a worker's peak RSS, over issue 10's 300 MB
(``benchmarks/memory_breakdown.py``). The extension module is the same LLVM output of the
same source and adds under 1 MB; ``tests/unit/test_dp_aot.py`` checks its results against
the JIT's bit for bit.

How:

* ``kernels()`` looks in the kernel cache (``HEMS_KERNEL_CACHE``, default
  ``$XDG_CACHE_HOME/resilient-hems/kernels``, else ``~/.cache/...``) for the module whose
  name carries :func:`digest`: the kernels' source (``dpkernels.py``, ``dpcore.py``), the
  modules whose calls fix the argument types (``dp``, ``refine``, ``dpgrid``), this file,
  the versions of Python, numpy and numba, and the machine and its CPU. An edit or an upgrade
  therefore builds a new module; old ones are left (about 1 MB each).
* If it is missing it is built (:func:`build`, about 25 s, 12 s of it numba's JIT compile
  when numba's cache is cold) in a subprocess, under a file lock so that workers starting
  together build it once, into a temporary directory renamed into place when complete:
  a build that dies leaves at most a ``.dpaot_*`` temporary folder (removed by the next
  build of that module), never a module under its final name (its files are flushed to
  disk before the rename, and the module's checksum, in the manifest, is checked before
  it is loaded: a damaged module is built again); on Linux the build subprocess dies
  with the process that started it. A build that fails leaves a ``.failed`` note with its
  reason, so the processes after it do not each try again (delete it to retry). The build
  compiles each entry point with numba's JIT for the argument types ``dp.warm_up_kernels``
  passes (float32 and float64 values), exports every such signature under its own symbol,
  and writes a manifest of which symbol takes which argument types. It needs C and C++
  compilers (pycc also compiles numba's C++ runtime) and Python's headers
  (``scripts/install.sh`` installs them on Debian and builds the module).
* A call is dispatched on its arguments' types as numba's ``typeof`` sees them (dtype,
  dimensions, layout, writability); a combination not built (a non-contiguous array, say)
  is run by the JIT kernel, which computes the same numbers.
* The exported wrappers release the GIL, as the JIT's passes do (``nogil``; here every
  entry point, ``reachable_rows`` too), so the closed loop's deadline watcher runs while a
  pass does. ``pycc`` offers no option for it: the build sets numba's ``release_gil`` flag
  on the functions it exports, and fails if pycc stops reading the flags it patches.
* Code is tuned for this machine's CPU, as the JIT's is: pycc's default, the
  architecture's generic CPU, made a solve 20-25 % slower than the JIT here (median 5.05
  against 3.9-4.2 ms on the Irma week; host-tuned 4.2 ms: BENCHMARKS.md, "Latest run"). The
  digest therefore includes the CPU's identity (model and feature flags from
  ``/proc/cpuinfo``, elsewhere the processor and host names), so machines that share a
  home directory each build their own. The code may use the features the CPU reports,
  as the JIT's does (pycc's own choice, every feature the model's name implies, could
  fault on a virtual machine that hides some).
* If the module cannot be built or loaded, the JIT kernels are used (the same results,
  about 100 MB more memory) and a warning says why, once per process (a process keeps the
  kernels it first had: ``dpcore.compiled``); ``HEMS_KERNELS=jit`` chooses them outright,
  ``HEMS_KERNELS=aot`` makes a failed build an error.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.metadata
import importlib.util
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, Literal

import numpy as np

ENTRY_POINTS = ("reachable_rows", "backward_2d", "forward_2d", "backward_1d", "forward_1d",
                "rollout")
"""The kernels a pass calls (``dpkernels.KERNELS``; each compiles its helpers)."""

KERNELS_ENV = "HEMS_KERNELS"
CACHE_ENV = "HEMS_KERNEL_CACHE"
BUILD_TIMEOUT_S = 600.0
_HERE = Path(__file__).resolve().parent
_SOURCES = tuple(_HERE / f for f in ("dpkernels.py", "dpcore.py", "dpaot.py", "dp.py",
                                       "refine.py", "dpgrid.py"))
"""The kernels' source, and the modules whose calls fix their argument types."""


class KernelBuildError(RuntimeError):
    """The ahead-of-time module could not be built or loaded, where that was required
    (``HEMS_KERNELS=aot``), or ``HEMS_KERNELS`` names neither choice: the command line
    reports it in one line."""


def cache_dir() -> Path:
    """Where built modules live: ``HEMS_KERNEL_CACHE``, else the user's cache directory."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "resilient-hems" / "kernels"


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "absent"


def cpu_identity() -> str:
    """The CPU that host-tuned code is built for, read without LLVM: its model and
    feature flags (Linux: the first processor of ``/proc/cpuinfo``)."""
    keys = {"vendor_id", "cpu family", "model", "model name", "flags", "Features",
            "CPU implementer", "CPU architecture", "CPU variant", "CPU part"}
    try:
        first = Path("/proc/cpuinfo").read_text().split("\n\n")[0]
    except OSError:
        return f"{platform.processor()} {platform.node()}"
    return "\n".join(ln for ln in first.splitlines() if ln.split(":")[0].strip() in keys)


def digest(sources: tuple[Path, ...] = _SOURCES, cpu: str | None = None) -> str:
    """What the machine code depends on: the kernels' source, the interpreter, numpy's
    and numba's versions, the machine and its CPU (16 hex digits). The interpreter is its
    full version string, so two Pythons sharing a home directory each build their own."""
    h = hashlib.sha256()
    for path in sources:
        h.update(path.read_bytes())
    for part in (sys.version, platform.machine(), sys.platform,
                 _version("numpy"), _version("numba"), _version("llvmlite"),
                 cpu_identity() if cpu is None else cpu):
        h.update(b"\0" + part.encode())
    return h.hexdigest()[:16]


def type_key(value: Any) -> str:
    """An argument's type as numba's ``typeof`` tells it apart, as a string: arrays by
    dtype, dimensions, layout, writability and alignment (a byte-swapped array gets a key
    of its own, which nothing is built for); scalars by their numpy type."""
    if isinstance(value, np.ndarray):
        layout = "C" if value.flags.c_contiguous else "F" if value.flags.f_contiguous else "A"
        flags = (("" if value.flags.writeable else "r") + ("" if value.flags.aligned else "u")
                 + ("" if value.dtype.isnative else "S"))
        return f"{value.dtype.name}[{value.ndim}{layout}{flags}]"
    if isinstance(value, bool | np.bool_):
        return "bool"
    if isinstance(value, int):
        return "int64"
    if isinstance(value, float):
        return "float64"
    if isinstance(value, np.generic):
        return value.dtype.name
    return type(value).__name__


def _numba_key(ty: Any) -> str:
    """``type_key`` of a numba type (the build side of the manifest)."""
    from numba.core import types

    if isinstance(ty, types.Array):
        flags = ("" if ty.mutable else "r") + ("" if ty.aligned else "u")
        return f"{ty.dtype}[{ty.ndim}{ty.layout}{flags}]"
    return "bool" if isinstance(ty, types.Boolean) else str(ty)


@dataclass
class _Dispatch:
    """One entry point: the built symbol for each argument-type combination, and the JIT
    kernel for any other."""

    name: str
    table: dict[tuple[str, ...], Callable[..., Any]]
    misses: int = 0

    def __call__(self, *args: Any) -> Any:
        fn = self.table.get(tuple(map(type_key, args)))
        if fn is None:
            self.misses += 1
            return getattr(_jit(), self.name)(*args)
        return fn(*args)


@dataclass
class Kernels:
    """The kernels a pass calls, from the built module (``kind="aot"``) or numba's JIT
    (``"jit"``), with how they were obtained."""

    kind: Literal["aot", "jit"]
    calls: dict[str, Callable[..., Any]]
    detail: str
    path: str | None = None
    build_s: float | None = None

    def __getattr__(self, name: str) -> Callable[..., Any]:
        try:
            return self.__dict__["calls"][name]
        except KeyError:
            raise AttributeError(name) from None

    def report(self) -> dict[str, Any]:
        """JSON-ready: which kernels, where from, a build's seconds, and per entry point
        the signatures built (AOT: with the calls the JIT served instead) or the JIT's
        compile report."""
        out: dict[str, Any] = {"kind": self.kind, "detail": self.detail, "path": self.path,
                               "build_s": self.build_s}
        if self.kind == "jit":
            out["entry_points"] = _jit().compile_report()
        else:
            out["entry_points"] = {
                name: {"signatures": len(call.table), "jit_calls": call.misses}
                for name, call in self.calls.items() if isinstance(call, _Dispatch)}
        return out


def _jit() -> ModuleType:
    from resilient_hems.control.mpc import dpkernels

    return dpkernels


def _jit_kernels(detail: str) -> Kernels:
    mod = _jit()
    return Kernels("jit", {name: getattr(mod, name) for name in ENTRY_POINTS}, detail)


def module_name(key: str) -> str:
    return f"dpaot_{key}"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _load(folder: Path) -> tuple[ModuleType, dict[str, Any]]:
    manifest = json.loads((folder / "manifest.json").read_text())
    name = manifest["module"]
    path = folder / manifest["file"]
    # checked before loading: a damaged shared library can kill the process (SIGBUS)
    if _sha256(path) != manifest["sha256"]:
        raise KernelBuildError(f"{path} does not match its checksum")
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, path, loader=loader)
    if spec is None:
        raise KernelBuildError(f"cannot load {path}")
    mod = importlib.util.module_from_spec(spec)
    loader.exec_module(mod)
    return mod, manifest


def _aot_kernels(folder: Path, detail: str, build_s: float | None) -> Kernels:
    mod, manifest = _load(folder)
    calls: dict[str, Callable[..., Any]] = {
        name: _Dispatch(name, {tuple(e["args"]): getattr(mod, e["symbol"])
                               for e in manifest["entries"].get(name, [])})
        for name in ENTRY_POINTS}
    return Kernels("aot", calls, detail, path=str(folder / manifest["file"]),
                   build_s=build_s)


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (POSIX; elsewhere no lock, and a concurrent build
    is only wasted work: the rename into place is atomic)."""
    try:
        import fcntl
    except ImportError:
        yield
        return
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def ensure_built(root: Path | None = None, rebuild: bool = False
                 ) -> tuple[Path, float | None]:
    """The folder of the module for this source and machine, built if missing (or, with
    ``rebuild``, built anew); with the build's seconds (None when it was there). A failed
    build leaves a ``.failed`` note with its reason beside the lock, so that the processes
    that come after it (every Dask worker of a study) do not each retry it."""
    root = cache_dir() if root is None else root
    key = digest()
    name = module_name(key)
    folder, failed = root / name, root / f"{name}.failed"
    if not rebuild and (folder / "manifest.json").exists():
        return folder, None
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise KernelBuildError(f"cannot create the kernel cache {root}: {err}") from err
    with _locked(root / f"{name}.lock"):
        if failed.exists():  # here or in another process, perhaps while this one waited
            raise KernelBuildError(f"{failed.read_text().strip()} (an earlier build; delete "
                                   f"{failed} to try again)")
        if not rebuild and (folder / "manifest.json").exists():  # built meanwhile
            return folder, None
        for stale in root.glob(f".{name}-*"):  # of a build whose parent was killed
            shutil.rmtree(stale, ignore_errors=True)
        t0 = time.perf_counter()
        tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=root))
        try:
            _build_in_subprocess(tmp, key)
            for part in tmp.iterdir():  # on disk before the name says it is complete
                with open(part, "rb") as handle:
                    os.fsync(handle.fileno())
            tmp.chmod(0o755)  # mkdtemp's 0700 would hide a shared cache from other users
            if folder.exists():  # a broken build, or a folder without a manifest
                shutil.rmtree(folder)
            os.replace(tmp, folder)
        except KernelBuildError as err:
            with contextlib.suppress(OSError):
                failed.write_text(f"{err}\n")
            raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return folder, time.perf_counter() - t0


def _build_in_subprocess(out: Path, key: str) -> None:
    """``python -m resilient_hems.control.mpc.dpaot OUT KEY``: the JIT and pycc run in a
    child, so this process never imports numba. The child checks that the sources it
    imports have ``key`` (so a module is never filed under another source's digest), and
    runs without the NUMBA_* settings that change code generation but not the digest."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("NUMBA_") or k == "NUMBA_CACHE_DIR"}
    env[KERNELS_ENV] = "jit"
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "resilient_hems.control.mpc.dpaot", str(out), key],
            env=env, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    except subprocess.TimeoutExpired as err:
        raise KernelBuildError(f"the build took more than {BUILD_TIMEOUT_S:g} s") from err
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        raise KernelBuildError(
            f"the build failed ({lines[-1] if lines else f'exit {proc.returncode}'})")


def kernels() -> Kernels:
    """The kernels for this process: the built module (built now if missing, and built
    once more if the cached one does not load) unless ``HEMS_KERNELS=jit``, or the JIT's
    with a warning if it cannot be had."""
    choice = os.environ.get(KERNELS_ENV, "").strip().lower()
    if choice == "jit":
        return _jit_kernels(f"numba's JIT, chosen by {KERNELS_ENV}=jit")
    if choice not in ("", "aot"):
        raise KernelBuildError(f"{KERNELS_ENV} must be 'aot' or 'jit', got {choice!r}")
    try:
        folder, build_s = ensure_built()
        try:
            return _aot_kernels(folder, "built ahead of time now" if build_s is not None
                                else "built ahead of time, loaded from the kernel cache",
                                build_s)
        except Exception:
            if build_s is not None:
                raise
            folder, build_s = ensure_built(rebuild=True)
            return _aot_kernels(folder, "built ahead of time now (the cached module did "
                                "not load)", build_s)
    except Exception as err:
        reason = str(err) if isinstance(err, KernelBuildError) else \
            f"{type(err).__name__}: {err}"
        if choice == "aot":
            raise KernelBuildError(f"the DP kernels could not be built ahead of time: "
                                   f"{reason}") from err
        warnings.warn(f"the DP kernels could not be built ahead of time ({reason}); using "
                      "numba's JIT kernels: the same results, about 100 MB more memory",
                      RuntimeWarning, stacklevel=2)
        return _jit_kernels(f"numba's JIT: the ahead-of-time build failed ({reason})")


def build(out: Path, key: str | None = None) -> dict[str, Any]:
    """Build the module into ``out`` (run in a subprocess by :func:`ensure_built`; the
    JIT's compile needs this process's numba) and write its manifest; refuse if the
    sources are not those of ``key``."""
    t0 = time.perf_counter()
    if key is not None and digest() != key:
        raise KernelBuildError("the kernels' sources changed while the build waited")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pycc's pending deprecation
        import numba.pycc.compiler as pycc_compiler
        from numba.pycc import CC
    from numba.core import codegen
    from numba.core.compiler import Flags

    used: list[bool] = []

    class NoGilFlags(Flags):  # the exported wrappers release the GIL (see the docstring)
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.release_gil = True
            used.append(True)

    pycc_compiler.Flags = NoGilFlags  # type: ignore[misc]
    # pycc takes a CPU's features from its name; the JIT, and this build, from the CPU
    # itself (a virtual machine may hide features its model has)
    codegen.AOTCPUCodegen._customize_tm_features = (  # type: ignore[method-assign]
        lambda self: codegen.get_host_cpu_features())

    from resilient_hems.config import ScenarioConfig
    from resilient_hems.control.mpc.dp import warm_up_kernels
    from resilient_hems.control.mpc.problem import controller_model

    jit = _jit()
    model = controller_model(ScenarioConfig())
    for dtype in ("float32", "float64"):
        warm_up_kernels(model, dtype)
    key = digest()
    cc = CC(module_name(key))
    cc.output_dir = str(out)
    cc.target_cpu = "host"  # see the docstring: generic x86-64 code was 20-25 % slower
    entries: dict[str, list[dict[str, Any]]] = {}
    for name in ENTRY_POINTS:
        fn = jit.KERNELS[name]
        entries[name] = []
        for i, args in enumerate(fn.signatures):
            symbol = f"{name}_{i}"
            cc.export(symbol, fn.overloads[args].signature)(fn.py_func)
            entries[name].append({"symbol": symbol, "args": [_numba_key(a) for a in args]})
    cc.compile()
    if not used:
        raise KernelBuildError("numba.pycc no longer reads numba's compiler flags where "
                               "this build sets release_gil: the module would hold the GIL")
    manifest = {"module": module_name(key), "file": cc.output_file, "digest": key,
                "sha256": _sha256(out / cc.output_file),
                "entries": entries, "numba": _version("numba"),
                "python": sys.version.split()[0], "build_s": time.perf_counter() - t0}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    return manifest


def _die_with_parent() -> None:
    """Linux: the build ends when the process that started it is killed (``kill -9``
    included), instead of running on and writing into the cache."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)
    if os.getppid() == 1:  # the parent died before the line above
        sys.exit("the process that started the build is gone")


if __name__ == "__main__":
    _die_with_parent()
    build(Path(sys.argv[1]), sys.argv[2] if len(sys.argv) > 2 else None)

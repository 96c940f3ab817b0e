"""The engine compiled ahead of time: ``python -m wmr_exp.aot``.

Builds, with numba's ahead-of-time compiler (``numba.pycc``), an extension module holding the
entry points a run calls from Python (kernels marked ``@njit(aot=SIGNATURE)``, see
:mod:`wmr_exp._jit`), into the user's cache directory, keyed by the kernels' sources like
numba's own cache.  Runs then call its machine code and never import numba unless something
else needs the JIT: a command-line run starts ~0.4 s sooner.  The first run that finds the
module missing for the current sources builds it (:func:`build_for_run`); this command does
it beforehand (e.g. on a cluster's login node before a sweep).  It takes 10-30 s and a C
compiler (the one Python's own extension modules are built with); where the build fails,
runs use numba's JIT exactly as before.  ``--check`` only says whether the module for the
current sources is built; ``--force`` rebuilds it (and tries again after a failed build).

The build compiles the same Python functions with the JIT's options (numba's numpy error
model: a division by zero gives inf/nan, not an exception; the GIL released around a call),
for the architecture's baseline CPU (the module is shared by the machines that share the cache
directory; a failed build is remembered per machine).  Its reference counts are not atomic
(`_PlainRefcounts` says why that is safe): the engine ~11% faster than with numba's JIT.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

from . import _jit

#: The modules whose kernels are entry points (importing them registers every kernel).
ENTRY_MODULES = ("wmr_exp.plant", "wmr_exp.engine")


def entry_points() -> list:
    for name in ENTRY_MODULES:
        importlib.import_module(name)
    return [k for k in _jit.kernels() if k.aot]


def _pycc():
    """numba.pycc's CC and compiler module.  pycc is pending deprecation in numba (0.57 on) with
    no replacement yet; the warning is said once in the README, not at every build."""
    import warnings

    from numba.core.errors import NumbaPendingDeprecationWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NumbaPendingDeprecationWarning)
        from numba.pycc import CC
        from numba.pycc import compiler
    return CC, compiler


def _define_plain_inc_dec(nrtdynmod):
    """numba's ``_define_atomic_inc_dec`` (nrtdynmod) with a plain load, add and store, returning
    the new count as the atomic version does."""
    from llvmlite import ir

    word = nrtdynmod._word_type

    def define(module, op, ordering):
        fn = ir.Function(module, ir.FunctionType(word, [word.as_pointer()]), name=f"nrt_atomic_{op}")
        [ptr] = fn.args
        b = ir.IRBuilder(fn.append_basic_block())
        new = getattr(b, op)(b.load(ptr), ir.Constant(word, 1))
        b.store(new, ptr)
        b.ret(new)
        return fn

    return define


class _PlainRefcounts:
    """What pycc sees as ``numba.core.runtime.nrtdynmod`` during a build: the same module, except
    that the reference counting it compiles into the built module uses plain loads and stores.

    Why: numba counts the references of every array argument and every view with atomic
    read-modify-writes (``lock``-prefixed on x86): 11% of the paper run here, after the kernels
    were written to need few of them (25-26 against 28.6-29 ms, interleaved).  They need not be
    atomic in this module: each array argument of an entry point gets a meminfo of its own at
    the call (numba's ``NRT_adapt_ndarray_from_python`` wraps the array anew at every call),
    and every other meminfo a call touches is one the call allocated, so no meminfo is touched
    by two threads at once while kernels run side by side (the batch launcher's threads, the
    signal writer's).  An array a call returns keeps its meminfo when it is passed back (the
    work arrays of ``integrator.make_work``, which an external controller's tick loop hands to
    ``advance`` at every tick): it is one member's, used by the one thread that runs the loop.
    Such an array is released later by Python under the GIL through numba's C runtime, which
    stays atomic.  numba's own (process-wide) runtime, which the
    JIT uses, is not changed: the swap lasts the one call that makes the module's copy."""

    def __init__(self, nrtdynmod):
        self._nrtdynmod = nrtdynmod
        self._plain = _define_plain_inc_dec(nrtdynmod)

    def __getattr__(self, name):
        return getattr(self._nrtdynmod, name)

    def create_nrt_module(self, ctx):
        nd = self._nrtdynmod
        saved = nd._define_atomic_inc_dec
        nd._define_atomic_inc_dec = self._plain
        try:
            return nd.create_nrt_module(ctx)
        finally:
            nd._define_atomic_inc_dec = saved


def _nrt_for_pycc(nrtdynmod):
    """`_PlainRefcounts` where this numba has the private pieces it replaces, else numba's own
    module (atomic counts: slower, equally correct)."""
    if all(hasattr(nrtdynmod, n) for n in ("_define_atomic_inc_dec", "_word_type", "create_nrt_module")):
        try:
            from llvmlite import ir

            view = _PlainRefcounts(nrtdynmod)
            view._plain(ir.Module(name="probe"), "add", "monotonic")  # does it still define?
            return view
        except Exception:  # noqa: BLE001  (numba's or llvmlite's internals moved: keep numba's)
            pass
    return nrtdynmod


def build(*, force: bool = False, verbose: bool = False) -> Path:
    """Build the module for the current kernel sources (unless it is there) and return its path.

    The module is compiled in a temporary directory and moved into place in one rename, so a
    run never sees half a file and two builds at once leave one whole module."""
    target = _jit.aot_path()
    if target.is_file() and not force:
        return target
    kernels = entry_points()
    if not kernels:
        raise RuntimeError("no kernel is marked as an entry point (@njit(aot=...))")
    _jit.dispatchers()  # the entry points' callees, as numba compiles them
    from numba.core.compiler import Flags

    CC, pycc_compiler = _pycc()

    class _Flags(Flags):  # the JIT's options where pycc's defaults differ
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.error_model = _jit.JIT_OPTIONS["error_model"]  # pycc's default is Python's
            # nogil: the wrapper releases the GIL around the call, so the signal writer's thread
            # and the batch launcher's threads run beside the engine, as with the JIT
            self.release_gil = _jit.JIT_OPTIONS["nogil"]

    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=".build-", dir=target.parent))
    saved = pycc_compiler.Flags, getattr(pycc_compiler, "nrtdynmod", None)
    pycc_compiler.Flags = _Flags
    if saved[1] is not None:
        pycc_compiler.nrtdynmod = _nrt_for_pycc(saved[1])
    try:
        cc = CC("wmr_exp_kernels")
        cc.output_dir = str(work)
        cc.verbose = verbose
        # the architecture's baseline CPU, not this one's: a cache directory shared by a cluster's
        # nodes (a home directory) holds one module that runs on all of them.  The engine is
        # scalar code, and no CPU feature changes its IEEE results (fastmath off): the same bits
        # and the same speed as the JIT's code for this CPU (tests/test_aot.py, bench_startup.py)
        cc.target_cpu = ""
        for k in kernels:
            cc.export(_jit.export_name(k), k.aot)(k.py_func)
        cc.compile()
        built = work / target.name
        if not built.is_file():
            raise RuntimeError(f"numba.pycc wrote no {target.name} in {work}")
        os.replace(built, target)
    finally:
        pycc_compiler.Flags = saved[0]
        if saved[1] is not None:
            pycc_compiler.nrtdynmod = saved[1]
        shutil.rmtree(work, ignore_errors=True)
    return target


def _first_line(exc: BaseException) -> str:
    return next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")


def _failure_marker() -> Path:
    # per machine: a node without a C compiler does not stop the others that share the cache
    import socket

    return _jit.aot_path().with_name(f"build-failed-{socket.gethostname()}.txt")


def build_for_run() -> Path | None:
    """The module for the current sources, built now if it is missing (what a run's first
    kernel call does): in a child process (``python -m wmr_exp.aot``), so the run itself never
    imports numba, and under a lock in the cache directory, so that the runs of a sweep
    starting together build it once.  None if the build failed: the run goes on with numba's
    JIT, says why in one line, and later runs do not try again until ``--force`` (the reason is
    kept beside the module)."""
    import logging
    import subprocess

    log = logging.getLogger("wmr_exp")
    target, marker = _jit.aot_path(), _failure_marker()
    if marker.is_file():
        return None
    try:
        return _build_locked(target, marker, log, subprocess)
    except OSError as exc:  # a cache directory that cannot be written: the JIT, as numba's cache does
        log.warning("the ahead-of-time engine cannot be built in %s (%s): runs use numba's JIT",
                    target.parent, exc)
        return None


def _build_locked(target: Path, marker: Path, log, subprocess) -> Path | None:
    target.parent.mkdir(parents=True, exist_ok=True)
    with open(target.parent / ".lock", "w") as lock:
        try:
            import fcntl

            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file is closed
        except (ImportError, OSError):  # no locks here (Windows, some network file systems)
            pass
        if target.is_file() or marker.is_file():
            return target if target.is_file() else None
        log.info("compiling the engine ahead of time for these kernel sources (once, 10-30 s; later runs "
                 "load it)")
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "wmr_exp.aot"], capture_output=True, text=True,
                           env={**os.environ, "WMR_EXP_AOT": "1"})
        if p.returncode == 0 and target.is_file():
            log.info("compiled the engine ahead of time in %.0f s: %s", time.perf_counter() - t0, target)
            return target
        lines = [ln for ln in (p.stderr or p.stdout or "").splitlines() if ln.strip()]
        reason = lines[-1].strip() if lines else f"exit status {p.returncode}"
        inner = re.fullmatch(r"error: the ahead-of-time build failed \((.*)\); runs use numba's JIT", reason)
        reason = inner.group(1) if inner else reason
        marker.write_text(reason + "\n")
        log.warning("the ahead-of-time build failed (%s): this run and later ones use numba's JIT; "
                    "python -m wmr_exp.aot --force tries again", reason)
        return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wmr_exp.aot", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only say whether the module is built")
    ap.add_argument("--force", action="store_true", help="rebuild it even if it is there")
    ap.add_argument("--verbose", action="store_true", help="show the compiler's commands")
    args = ap.parse_args(argv)
    target = _jit.aot_path()
    if args.check:
        state = "built" if target.is_file() else "not built"
        print(f"ahead-of-time engine for these kernel sources: {state} ({target})")
        if not target.is_file() and _failure_marker().is_file():
            print(f"its last build failed ({_failure_marker().read_text().strip()}): runs use numba's JIT "
                  "until python -m wmr_exp.aot --force")
        if not _jit.aot_enabled():
            print("WMR_EXP_AOT is set to turn it off: runs use numba's JIT")
        return 0 if target.is_file() else 1
    if target.is_file() and not args.force:
        print(f"already built: {target}")
        return 0
    t0 = time.perf_counter()
    try:
        build(force=args.force, verbose=args.verbose)
    except Exception as exc:  # noqa: BLE001  (one line: runs go on with the JIT)
        print(f"error: the ahead-of-time build failed ({type(exc).__name__}: {_first_line(exc)}); runs use "
              "numba's JIT", file=sys.stderr)
        return 1
    _failure_marker().unlink(missing_ok=True)
    print(f"built {target} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Compiled kernels: numba's JIT, made on first use, or the engine compiled ahead of time.

``@njit`` marks a kernel.  Importing the kernel modules does not import numba: each kernel is a
:class:`Kernel` holding its Python function.  The first call that needs numba's JIT turns every
kernel into a numba dispatcher at once and puts the dispatchers in place of the kernels in the
package's module globals (where numba, compiling a caller, looks its callees up).

``@njit(aot=SIGNATURE)`` also marks an entry point of the ahead-of-time engine
(:mod:`wmr_exp.aot`): a call from Python goes to its machine code, and a run that needs
nothing else never imports numba (~0.4 s of a command-line run's ~1 s: numba's import, its
compiler context and the cached kernels).  The first run after an edit to a kernel module (or
on a new machine) builds that module for the current sources, once, as it would otherwise
compile the JIT's kernels; ``python -m wmr_exp.aot`` builds it beforehand.  The same LLVM compiles both, with the same
options; ``tests/test_aot.py`` checks their results bitwise equal.  ``WMR_EXP_AOT=0`` turns
the ahead-of-time engine off (the tests do, but for tests/test_aot.py).

Numba's on-disk cache only notices edits to the file that holds a cached function, not to the
files it calls into.  The kernels span several modules, so the cache directory is keyed by a
hash of all of their sources: any edit to any of them starts a fresh cache, and no stale
machine code is ever loaded (the ahead-of-time module is keyed the same way).  The cache lives
in the user's cache directory, which is writable even when the package is installed read-only.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

_PKG = Path(__file__).resolve().parent
# Every module whose functions are compiled; their sources key the cache.
_KERNEL_MODULES = (
    "_jit.py",
    "plant.py",
    "noise.py",
    "disturbance.py",
    "trajectory.py",
    "kinematics.py",
    "observer.py",
    "learners.py",
    "closedloop.py",
    "jacobian.py",
    "integrator.py",
    "engine.py",
    "aot.py",  # how the ahead-of-time module is built
)


def _source_hash() -> str:
    h = hashlib.sha1()
    for name in _KERNEL_MODULES:
        p = _PKG / name
        if p.exists():
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


SOURCE_HASH = _source_hash()
CACHE_ROOT = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "wmr_exp"

if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = str(CACHE_ROOT / "numba" / SOURCE_HASH)
    if "numba" in sys.modules:  # numba was imported first: make it see the directory anyway
        import numba.core.config

        numba.core.config.reload_config()

#: Compiled, cached, no Python objects; fastmath stays off so results are bitwise reproducible.
#: error_model="numpy": a float division by zero gives IEEE inf/nan (the engine reports a
#: non-finite state as divergence) instead of a Python exception, and the divisions need no
#: zero test (the paper run ~5% faster; identical results).  The ahead-of-time build uses the
#: same error model (:mod:`wmr_exp.aot`).
JIT_OPTIONS = {"cache": True, "nogil": True, "error_model": "numpy"}

_KERNELS: list["Kernel"] = []
_jit = None  # numba.njit(**JIT_OPTIONS) once the kernels are dispatchers
_aot_module = False  # False: not looked for yet; None: none usable


class Kernel:
    """A compiled function before numba is needed: calls go to the ahead-of-time engine's
    machine code if this is one of its entry points and the module is built, else to the numba
    dispatcher (made, with every other kernel's, on the first such call).  Other attributes
    (``signatures``, ``inspect_types``...) are the dispatcher's."""

    def __init__(self, fn, aot: str | None):
        self.py_func = fn
        self.aot = aot
        self.__name__, self.__qualname__ = fn.__name__, fn.__qualname__
        self.__module__, self.__doc__ = fn.__module__, fn.__doc__
        self.dispatcher = None
        self._call = None

    def __call__(self, *args):
        call = self._call
        if call is None:
            call = self._call = (self.aot and aot_function(self)) or dispatchers()[self]
        return call(*args)

    def __getattr__(self, name):  # only for names the kernel does not have itself
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(dispatchers()[self], name)

    def __reduce__(self):  # by reference, as numba pickles a dispatcher's callers
        return (_kernel, (self.__module__, self.__name__))

    def __repr__(self) -> str:
        return f"<kernel {self.__module__}.{self.__qualname__}>"


def _kernel(module: str, name: str):
    import importlib

    return getattr(importlib.import_module(module), name)


def njit(fn=None, *, aot: str | None = None):
    """Mark a kernel (see the module doc); ``aot``: its signature as an entry point of the
    ahead-of-time engine, in numba's notation."""
    if fn is None:
        return lambda f: njit(f, aot=aot)
    if _jit is not None:  # a module imported after the switch: numba's dispatcher at once
        return _jit(fn)
    k = Kernel(fn, aot)
    _KERNELS.append(k)
    return k


def dispatchers() -> dict:
    """Kernel -> numba dispatcher, every kernel switched to numba's JIT (imports numba): the
    dispatchers replace the kernels in the package's module globals, so that compiled callers
    find compiled callees, and Python callers that hold a kernel reach the same dispatcher."""
    global _jit
    if _jit is None:
        import numba

        jit = numba.njit(**JIT_OPTIONS)
        for k in _KERNELS:
            k.dispatcher = jit(k.py_func)
        swap = {id(k): k.dispatcher for k in _KERNELS}
        for name, mod in list(sys.modules.items()):
            if mod is not None and (name == __package__ or name.startswith(__package__ + ".")):
                for key, value in list(vars(mod).items()):
                    if id(value) in swap:
                        setattr(mod, key, swap[id(value)])
        _jit = jit
    return {k: k.dispatcher for k in _KERNELS}


def aot_path() -> Path:
    """Where the ahead-of-time module for the current kernel sources is (or would be) built."""
    import sysconfig

    return CACHE_ROOT / "aot" / SOURCE_HASH / f"wmr_exp_kernels{sysconfig.get_config_var('EXT_SUFFIX')}"


def aot_enabled() -> bool:
    return os.environ.get("WMR_EXP_AOT", "1").strip().lower() not in ("0", "false", "no", "off")


def aot_function(k: Kernel):
    """The ahead-of-time engine's function for kernel ``k``, or None (turned off, or its build
    failed).  The first call in a process where the module for these sources is missing builds
    it (:func:`wmr_exp.aot.build_for_run`)."""
    global _aot_module
    if _aot_module is False:
        _aot_module = None
        path = aot_path()
        if aot_enabled() and not path.is_file():
            from .aot import build_for_run

            build_for_run()  # once for these sources, in a child process; None if it failed
        if aot_enabled() and path.is_file():
            import importlib.util

            try:
                spec = importlib.util.spec_from_file_location("wmr_exp_kernels", path)
                mod = importlib.util.module_from_spec(spec)
                spec.loader.exec_module(mod)
                _aot_module = mod
            except ImportError:  # e.g. built against another numpy: the JIT works all the same
                _aot_module = None
    if _aot_module is None:
        return None
    return getattr(_aot_module, export_name(k), None)


def backend(k) -> str:
    """What calls to kernel ``k`` from Python run: ``"aot"`` (the ahead-of-time module) or
    ``"jit"`` (numba's dispatcher), as the run record says."""
    if isinstance(k, Kernel) and k._call is not None and k._call is not k.dispatcher:
        return "aot"
    return "jit"


def export_name(k: Kernel) -> str:
    return f"{k.__module__.rsplit('.', 1)[-1]}__{k.__name__}"


def kernels() -> list[Kernel]:
    return list(_KERNELS)

"""Numba set-up shared by every compiled module.

Numba's on-disk cache only notices edits to the file that holds a cached function, not to the
files it calls into.  The kernels here span several modules, so the cache directory is keyed by
a hash of all of their sources: any edit to any of them starts a fresh cache, and no stale
machine code is ever loaded.  The cache lives in the user's cache directory, which is writable
even when the package is installed read-only.
"""

from __future__ import annotations

import hashlib
import os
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
)


def _source_hash() -> str:
    h = hashlib.sha1()
    for name in _KERNEL_MODULES:
        p = _PKG / name
        if p.exists():
            h.update(p.read_bytes())
    return h.hexdigest()[:16]


import sys  # noqa: E402

if "NUMBA_CACHE_DIR" not in os.environ:
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    os.environ["NUMBA_CACHE_DIR"] = str(base / "wmr_exp" / "numba" / _source_hash())
    if "numba" in sys.modules:  # numba was imported first: make it see the directory anyway
        import numba.core.config

        numba.core.config.reload_config()

import numba  # noqa: E402  (must follow the cache-dir set-up)

#: Compiled, cached, no Python objects; fastmath stays off so results are bitwise reproducible.
#: error_model="numpy": a float division by zero gives IEEE inf/nan (the engine reports a
#: non-finite state as divergence) instead of a Python exception, and the divisions need no
#: zero test (the paper run ~5% faster; identical results).
njit = numba.njit(cache=True, nogil=True, error_model="numpy")

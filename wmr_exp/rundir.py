"""The run-directory contract (documented in the README) and atomic writes.

A run directory holds Hydra's ``.hydra/``, ``metrics.csv``, ``summary.json``,
``timeseries.parquet`` (every signal on the output grid) and ``signals.mcap``.  Files are
written to a temporary name and renamed, so a reader never sees a half-written file.
"""

from __future__ import annotations

import functools
import json
import math
import os
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np

SCHEMA_VERSION = 1
PACKAGES = ("wmr_exp", "numpy", "scipy", "pandas", "hydra-core", "omegaconf", "numba", "mcap", "torch")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def _clean(v):
    """JSON-safe: numpy to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_clean(x) for x in np.asarray(v, dtype=object).tolist()] if isinstance(v, np.ndarray) else [_clean(x) for x in v]
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def write_json(path: Path, obj) -> None:
    atomic_write_text(path, json.dumps(_clean(obj), indent=2, allow_nan=False) + "\n")


def write_csv(path: Path, frame) -> None:
    atomic_write_text(path, frame.to_csv(index=False, float_format="%.17g"))


def write_parquet(path: Path, frame) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    frame.to_parquet(tmp, index=False)
    os.replace(tmp, path)


@functools.lru_cache(maxsize=None)  # once per process: the jobs of a sweep share it
def _package_versions() -> tuple[tuple[str, str | None], ...]:
    out = []
    for name in PACKAGES:
        try:
            out.append((name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            out.append((name, None))
    return tuple(out)


def package_versions() -> dict[str, str | None]:
    return dict(_package_versions())


def git_revision(start: Path | None = None) -> dict[str, object]:
    """Revision and dirty flag of the checkout holding the code (None outside git)."""
    return dict(_git_revision(str(Path(start or Path(__file__).resolve().parent))))


@functools.lru_cache(maxsize=None)  # once per process: the code a process runs does not change
def _git_revision(where: str) -> tuple:
    return tuple(_ask_git(Path(where)).items())


def _ask_git(where: Path) -> dict[str, object]:
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=5)
        if rev.returncode != 0:
            return {"revision": None, "dirty": None}
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=where,
                               capture_output=True, text=True, timeout=5)
        return {"revision": rev.stdout.strip(), "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"revision": None, "dirty": None}

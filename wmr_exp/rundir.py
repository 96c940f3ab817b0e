"""The run-directory contract (documented in the README) and atomic writes.

A run directory holds Hydra's ``.hydra/``, ``metrics.csv``, ``summary.json``,
``timeseries.parquet`` (every signal on the output grid), ``signals.mcap`` and, for a torch
learner, ``learner.pt``.  Files are
written to a temporary name and renamed, so a reader never sees a half-written file.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import math
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

SCHEMA_VERSION = 1
PACKAGES = ("wmr_exp", "numpy", "scipy", "pandas", "hydra-core", "omegaconf", "numba", "llvmlite", "mcap",
            "pyarrow", "torch")

#: What Hydra writes into a job's directory before the task runs.
HYDRA_SUBDIR, HYDRA_FILES = ".hydra", frozenset({"config.yaml", "hydra.yaml", "overrides.yaml"})


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:  # an error or an interrupt mid-write: leave no stray temporary file
        tmp.unlink(missing_ok=True)
        raise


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
    """A DataFrame, or a list of row dicts (written as their DataFrame would be, without pandas
    for plain values: :func:`wmr_exp.columns.csv_text`)."""
    if isinstance(frame, list):
        from .columns import csv_text

        atomic_write_text(path, csv_text(frame))
        return
    atomic_write_text(path, frame.to_csv(index=False, float_format="%.17g"))


def write_parquet(path: Path, frame) -> None:
    """A DataFrame, a run's :class:`wmr_exp.columns.Columns`, or a list of row dicts (each the
    same file as its DataFrame's, without pandas for plain values:
    :func:`wmr_exp.columns.arrow_table`)."""
    from .columns import Columns, arrow_table

    path = Path(path)
    tmp = _tmp_name(path)
    try:
        table = arrow_table(frame) if isinstance(frame, list) else None
        if isinstance(frame, list) and table is None:
            import pandas as pd

            frame = pd.DataFrame(frame)
        if table is not None:
            import pyarrow as pa
            import pyarrow.parquet as pq

            # dictionary encoding where pandas' write below has it (not on floats)
            pq.write_table(table, tmp, use_dictionary=[f.name for f in table.schema
                                                        if not pa.types.is_floating(f.type)])
        elif isinstance(frame, Columns) or _all_floats(frame):
            _write_float_columns(tmp, frame)
        else:
            # Dictionary encoding only where values repeat: on float columns (every signal)
            # pyarrow builds a hash table per column and then falls back to plain pages, which
            # took ~80% of the write of a long run and made the file ~25% larger.
            dictionary = [str(c) for c, dt in frame.dtypes.items() if dt.kind not in "fc"]
            frame.to_parquet(tmp, index=False, use_dictionary=dictionary)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _write_float_columns(path: Path, frame) -> None:
    """A run's time series: the columns handed to Arrow as they are, which skips pandas'
    per-column conversion (9.4 -> 4.1 ms a 20 s run); it reads back as the same frame."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    def arrow(col):
        a = np.ascontiguousarray(col)
        if a.dtype == np.float64:  # as pa.array(a), which would import pandas to rule out its types
            return pa.Array.from_buffers(pa.float64(), len(a), [None, pa.py_buffer(a)])
        return pa.array(a)

    table = pa.Table.from_arrays([arrow(frame[c]) for c in frame.columns], names=[str(c) for c in frame.columns])
    pq.write_table(table, path, use_dictionary=False)


def _all_floats(frame) -> bool:
    """Only float columns, under unique string names (anything else goes through pandas)."""
    cols = list(frame.columns)
    return (all(isinstance(c, str) for c in cols) and len(set(cols)) == len(cols)
            and all(dt.kind == "f" for dt in frame.dtypes))


#: the files a run writes into its directory (the run directory contract, README)
RUN_FILES = ("summary.json", "metrics.csv", "timeseries.parquet", "signals.mcap", "learner.pt")


def clear_run_files(path: Path) -> None:
    """Remove an earlier run's files from ``path`` before a run writes there: a run that does not
    write one of them (``logging.mcap=false``, no torch learner, a failure) must not leave the
    earlier run's copy beside its own summary, where a reader would take it for this run's."""
    for name in RUN_FILES:
        try:
            (Path(path) / name).unlink()
        except FileNotFoundError:
            pass
        # and a temporary that a killed writer left (atomic_write_bytes: .NAME.tmp-PID)
        for stale in Path(path).glob(f".{name}.tmp-*"):
            with contextlib.suppress(FileNotFoundError):
                stale.unlink()


def is_bare(path: Path) -> bool:
    """Does the directory hold nothing but what Hydra writes before a job runs (.hydra/, *.log)?"""
    path = Path(path)
    if not path.is_dir():
        return False
    for e in path.iterdir():
        if e.name == HYDRA_SUBDIR and e.is_dir():
            if not {f.name for f in e.iterdir()} <= HYDRA_FILES:
                return False
        elif not (e.is_file() and e.suffix == ".log"):
            return False
    return True


def discard_if_bare(path: Path, *, below: Path | None = None) -> bool:
    """Remove a job directory that holds only Hydra's pre-run files (a run refused before it
    started); a directory holding anything else is left untouched.  Returns whether removed.
    ``below``: also remove the parents left empty, strictly inside this directory (the fixed
    part of the run-directory pattern: ``runs/<date>/`` of the default goes, ``runs/`` stays)."""
    path = Path(path)
    if not is_bare(path):
        return False
    shutil.rmtree(path, ignore_errors=True)
    if below is not None:
        remove_empty_parents(path, below)
    return not path.exists()


def remove_empty_parents(path: Path, below: Path) -> None:
    """Remove the parents of ``path`` that are left empty, strictly inside ``below``."""
    root, parent = Path(below).resolve(), Path(path).resolve().parent
    while root in parent.parents:
        try:
            parent.rmdir()  # only if empty
        except OSError:
            break
        parent = parent.parent


def check_directories(config, run_mode) -> None:
    """Refuse an empty run or sweep directory in the command line's config, before Hydra writes
    anything: Hydra takes "" for the current directory (a run's files and .hydra/ landed among
    the user's), and an empty sweep subdir gives every job the sweep directory itself."""
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    from .validate import ConfigError

    keys = ["hydra.run.dir"] if run_mode == RunMode.RUN else ["hydra.sweep.dir", "hydra.sweep.subdir"]
    for key in keys:
        parent, _, leaf = key.rpartition(".")
        node = OmegaConf.select(config, parent)
        raw = node._get_node(leaf)._value() if node is not None and leaf in node else None
        if run_mode != RunMode.RUN and isinstance(raw, str) and "${" in raw:
            # a multirun's patterns are resolved per job (${hydra.job.override_dirname} holds
            # the swept values there, and may be empty here)
            continue
        try:
            value = OmegaConf.select(config, key)
        except Exception:  # noqa: BLE001  (resolved where the job runs)
            continue
        if value is None or not str(value).strip():
            raise ConfigError(key, repr(value) if isinstance(value, str) else value,
                              "a directory (a path, or a pattern such as the default's)")


#: the directories reserve_timestamped made in this process -> the fixed directory of their
#: pattern (a sweep refused before its first job removes its sweep directory as one Hydra made;
#: the command line removes one left empty: release_reserved)
RESERVED: dict = {}


def release_reserved() -> None:
    """Remove the reserved directories that nothing was written into (a command refused after
    its composition, before Hydra wrote a file), with their parents left empty below the
    pattern's fixed part."""
    for path, root in list(RESERVED.items()):
        with contextlib.suppress(OSError):
            if path.is_dir() and not any(path.iterdir()):
                path.rmdir()
            if root is not None and not path.exists():  # removed here, or by a refused sweep's clean-up
                remove_empty_parents(path, root)
        RESERVED.pop(path, None)


def reserve_timestamped(config, run_mode) -> Path | None:
    """A run or sweep directory named by the time it starts (a pattern with ``${now:...}``, as
    the defaults) is meant to be new; two commands started within the same second got the same
    one, and the second replaced the first's files (or mixed its jobs into the first's sweep
    table).  Reserve it with an atomic mkdir; when it is taken, the first free name with
    ``_2``, ``_3``, ... is reserved instead and set in the config (``hydra.overrides.hydra`` too,
    from which a multirun composes its jobs).  A directory named without the time (a preset's
    ``runs/sweeps/NAME``, a ``hydra.run.dir`` the user gives) is used as it is, as before.
    Returns the reserved directory (None: not timestamped)."""
    from hydra.types import RunMode
    from omegaconf import OmegaConf, open_dict, read_write

    key = "hydra.run.dir" if run_mode == RunMode.RUN else "hydra.sweep.dir"
    parent, _, leaf = key.rpartition(".")
    node = OmegaConf.select(config, parent)
    raw = node._get_node(leaf)._value() if node is not None and leaf in node else None
    if not (isinstance(raw, str) and "${now:" in raw):
        return None
    try:
        path = Path(str(OmegaConf.select(config, key)))
    except Exception:  # noqa: BLE001  (an interpolation error is Hydra's to report)
        return None
    if OmegaConf.select(config, "resume", default=False):
        return None  # resume=true goes on in the directory it names, if there is one
    mine = None
    try:
        for k in range(1, 10_000):
            candidate = path if k == 1 else path.with_name(f"{path.name}_{k}")
            for _ in range(3):  # a parent removed meanwhile (an empty dated folder) is made again
                try:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    os.mkdir(candidate)
                    mine = candidate
                    break
                except FileNotFoundError:
                    continue
                except FileExistsError:
                    break
            if mine is not None:
                break
    except OSError:  # a name the file system refuses: Hydra's own mkdir says so, in one line
        return None
    if mine is None:
        return None
    root = pattern_root(raw)
    RESERVED[mine.resolve()] = None if root is None else root.resolve()
    if mine != path:
        with read_write(config), open_dict(config):
            OmegaConf.update(config, key, str(mine), merge=False)
            config.hydra.overrides.hydra.append(f"{key}={override_value(str(mine))}")
    return mine


def override_value(text: str) -> str:
    """A value as Hydra's override grammar reads it back unchanged: plain ASCII path characters
    as they are, anything else in single quotes (Hydra's lexer takes no other letters unquoted;
    in quotes a backslash escapes only the quote after it, or the quote that closes)."""
    if re.fullmatch(r"[A-Za-z0-9_./:+@-]+", text):
        return text
    body = re.sub(r"(\\*)'", lambda m: m.group(1) * 2 + "\\'", text)
    body = re.sub(r"(\\+)$", lambda m: m.group(1) * 2, body)
    return f"'{body}'"


def pattern_root(pattern: str) -> Path | None:
    """The fixed directory a run-directory pattern starts with (``runs`` for
    ``runs/${now:%Y-%m-%d}/...``): the directories below it are made for each run.  None for a
    pattern without interpolations (a directory the user named)."""
    if "${" not in pattern:
        return None
    head = pattern.split("${", 1)[0]
    return Path(head.rsplit("/", 1)[0]) if "/" in head else Path(".")


def _normalized(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _dist_info_versions() -> dict[str, str]:
    """Normalized name -> version, from the names of the ``*.dist-info`` directories on sys.path
    (``{name}-{version}.dist-info``), the first one found winning as in importlib.metadata:
    0.3 ms, against ~20 ms for importing importlib.metadata and asking it for each package."""
    found: dict[str, str] = {}
    for base in sys.path:
        try:
            entries = os.listdir(base or ".")
        except OSError:  # a zip file, a missing directory
            continue
        for entry in entries:
            if entry.endswith(".dist-info"):
                name, _, version = entry[: -len(".dist-info")].rpartition("-")
                if name and version:
                    found.setdefault(_normalized(name), version)
    return found


@functools.lru_cache(maxsize=None)  # once per process: the jobs of a sweep share it
def _package_versions() -> tuple[tuple[str, str | None], ...]:
    scanned = _dist_info_versions()
    out = []
    for name in PACKAGES:
        version = scanned.get(_normalized(name))
        if version is None:  # installed another way (an .egg-info...), or not at all
            from importlib import metadata

            try:
                version = metadata.version(name)
            except metadata.PackageNotFoundError:
                pass
        out.append((name, version))
    return tuple(out)


def package_versions() -> dict[str, str | None]:
    return dict(_package_versions())


def git_revision(start: Path | None = None) -> dict[str, object]:
    """Revision and dirty flag of the checkout holding the code (None outside git).

    Taken once per process (four ``git`` calls cost ~25 ms, a lot for a batch of short runs):
    a process runs the code it imported at its start, so that state is the one to record.

    Dirty means a change to a tracked file or an untracked file in the code or the configs
    (an uncommitted new module changes what runs as much as an edit does); ``diff_sha256``
    identifies the uncommitted state of tracked files (the hash of ``git diff HEAD``).
    """
    return dict(_git_revision(str(Path(start or Path(__file__).resolve().parent))))


@functools.lru_cache(maxsize=None)
def _git_revision(where: str) -> dict[str, object]:
    def git(*args):
        return subprocess.run(["git", *args], cwd=where, capture_output=True, text=True, timeout=10)

    try:
        rev = git("rev-parse", "HEAD")
        if rev.returncode != 0:
            return {"revision": None, "dirty": None}
        top = git("rev-parse", "--show-toplevel").stdout.strip()
        paths = [p for p in ("wmr_exp", "conf", "pyproject.toml") if (Path(top) / p).exists()]
        status = git("-C", top, "status", "--porcelain", "--", *paths).stdout
        diff = git("-C", top, "diff", "HEAD", "--", *paths).stdout
        return {
            "revision": rev.stdout.strip(),
            "dirty": bool(status.strip()),
            "changed": [line[3:] for line in status.splitlines()],
            "diff_sha256": hashlib.sha256(diff.encode()).hexdigest() if diff else None,
        }
    except (OSError, subprocess.SubprocessError):
        return {"revision": None, "dirty": None}


def environment() -> dict[str, object]:
    """The interpreter and machine a run used, and the environment variables that change how
    the compiled kernel is built (NUMBA_*) or how this program behaves (WMR_EXP_*)."""
    return {
        "python": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "env": {k: v for k, v in sorted(os.environ.items()) if k.startswith(("NUMBA_", "WMR_EXP_"))},
    }


def invocation() -> dict[str, object] | None:
    """How Hydra launched this job: its overrides and a command that reruns it alone."""
    try:
        from hydra.core.hydra_config import HydraConfig

        if not HydraConfig.initialized():
            return None
        hc = HydraConfig.get()
        overrides = [str(o) for o in hc.overrides.task]
        mode = str(getattr(hc.mode, "name", hc.mode))
        num = hc.job.get("num", None) if mode == "MULTIRUN" else None
        # where the configs came from beyond the package's: the job is rerun with them
        where = [a for src in hc.runtime.config_sources if src.provider == "command-line"
                 for a in ("--config-dir", str(src.path))]
        where += [_absolute_searchpath(str(o), str(hc.runtime.cwd)) for o in hc.overrides.hydra
                  if str(o).startswith("hydra.searchpath=")]
        if hc.job.config_name not in (None, "config"):
            where += ["--config-name", str(hc.job.config_name)]
    except Exception:  # outside a Hydra job: nothing to record
        return None
    return {
        "overrides": overrides,
        "command": " ".join(["python", "-m", "wmr_exp", *(shlex.quote(o) for o in (*where, *overrides))]),
        "mode": mode,
        "job_num": num,
        "argv": list(sys.argv) if mode == "RUN" else None,
    }


def _absolute_searchpath(override: str, cwd: str) -> str:
    """``hydra.searchpath=[file://rel, pkg://x]`` with each relative ``file://`` entry made
    absolute (against the directory the job was started in), so the command runs from anywhere."""
    def fix(m):
        path = m.group(1)
        return "file://" + (path if os.path.isabs(path) else os.path.normpath(os.path.join(cwd, path)))

    return re.sub(r"file://([^,\]\s'\"]+)", fix, override)


#: config keys that never change a run's results: left out of its digest, and a run directory
#: made with other values of them is still complete for resume (wmr_exp.sweep)
NEUTRAL = ("resume", "logging.progress")


def without_neutral(config: dict) -> dict:
    """The config as summary.json stores it (JSON round trip), less the NEUTRAL keys."""
    config = json.loads(json.dumps(config))
    for key in NEUTRAL:
        *path, leaf = key.split(".")
        node = config
        for part in path:
            node = node.get(part, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(leaf, None)
    return config


def config_digest(config: dict) -> str:
    """sha256 of the resolved config (canonical JSON) less the NEUTRAL keys: equal digests, equal
    results (a run resumed with resume=true has its first run's digest)."""
    return hashlib.sha256(json.dumps(without_neutral(_clean(config)), sort_keys=True).encode()).hexdigest()

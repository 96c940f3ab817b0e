"""Multirun sweeps: resume, failure isolation, progress and the end-of-sweep table.

* A run directory is *complete* when its summary.json has a final status (``ok`` or
  ``diverged``) for the same resolved config (keys that cannot change results aside), its
  metrics.csv reads, and the signal files its config asked for end as their formats end; all
  are written atomically, so one missing or cut was damaged after the run.  With
  ``resume=true`` the job of a complete run directory is skipped.
* Inside a multirun a run that raises is recorded (summary.json, status ``failed``) and the job
  returns normally, so the other jobs go on; :class:`SweepCallback` then counts the failures
  and makes the sweep exit non-zero.  A single run that raises still exits non-zero.
* A diverged run is a result, not a failure: it is counted and tabulated, the exit status is 0.
* The job's return value is the run's objective (the index ``J`` of summary.json: the cost
  (27) the paper's learner minimises, over the run; +inf if the run diverged), which is what
  the Optuna sweeper reads.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import shlex
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger("wmr_exp.sweep")

FINAL = ("ok", "diverged")
MCAP_MAGIC = b"\x89MCAP0\r\n"  # mcap_log.MAGIC, not imported: resume loads no engine module
STATUSES = ("ok", "diverged", "failed")


class SweepFailed(SystemExit):
    """Raised at the end of a multirun with failed or interrupted runs, or jobs that left no run
    directory: Python prints the message and exits 1.

    A SystemExit because Hydra turns a callback's ordinary exception into a warning (exit 0),
    and the callback is the one place that sees the end of every launcher's sweep."""


def _comparable(config: dict) -> dict:
    """The config as summary.json stores it, less the keys that never change results."""
    from .rundir import without_neutral

    return without_neutral(config)


def completed(run_dir: str | Path, cfg: DictConfig) -> dict | None:
    """The summary of ``run_dir`` if it is complete for ``cfg`` (see the module doc), else None."""
    from .rundir import _clean

    run_dir = Path(run_dir)
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict):  # valid JSON but no summary ([], "ok"): not complete
        return None
    if summary.get("status") not in FINAL or not _readable_metrics(run_dir / "metrics.csv"):
        return None
    if not _whole_signals(run_dir, summary):
        return None
    current = _clean(OmegaConf.to_container(cfg, resolve=True, enum_to_str=True))
    if _comparable(summary.get("config") or {}) != _comparable(current):
        return None
    return summary


_INDEX: dict[Path, dict[str, list[Path]]] = {}  # sweep dir -> config key -> complete-looking run dirs


def _key(config: dict) -> str:
    return json.dumps(_comparable(config), sort_keys=True)


def complete_run(run_dir: str | Path, cfg: DictConfig, sweep_dir: str | Path | None = None) -> tuple[Path, dict] | None:
    """(the directory, its summary) of a complete run of ``cfg``: ``run_dir`` itself, or with
    ``sweep_dir`` another run directory under it.  A job's directory is named after its number
    by default (``${hydra.job.num}_...``), which changes when a sweep's lists grow or are
    reordered, so a resumed sweep looks for each job's run across the sweep directory as well
    (an index of its summaries, read once per process: the runs complete before the sweep)."""
    from .rundir import _clean

    run_dir = Path(run_dir)
    summary = completed(run_dir, cfg)
    if summary is not None or sweep_dir is None:
        return None if summary is None else (run_dir, summary)
    root = Path(sweep_dir).resolve()
    if root not in _INDEX:
        from .progress import summary_files

        index: dict[str, list[Path]] = {}
        for path in summary_files(root):
            try:
                other = json.loads(path.read_text())
            except (OSError, ValueError):
                continue
            if isinstance(other, dict) and other.get("status") in FINAL and isinstance(other.get("config"), dict):
                index.setdefault(_key(other["config"]), []).append(path.parent)
        _INDEX[root] = index
    key = _key(_clean(OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)))
    for other in _INDEX[root].get(key, []):
        if other.resolve() != run_dir.resolve():
            summary = completed(other, cfg)
            if summary is not None:
                return other, summary
    return None


def skip(found: tuple[Path, dict], run_dir: str | Path, how: str) -> float:
    """Say that a job's run is complete (``found``, from :func:`complete_run`) and is ``how``
    (skipped by the job, not submitted by a launcher); the job's objective."""
    where, done = found
    run_dir = Path(run_dir)
    if where.resolve() == run_dir.resolve():
        log.info("resume: %s is complete (status %s), %s", run_dir, done["status"], how)
    else:  # the job's number changed (the sweep's lists did): its run is under another name
        log.info("resume: the run of %s is complete in %s (status %s), %s", run_dir.name, where, done["status"], how)
    # the sweep's progress counts a complete run as skipped once a job has reached it (its
    # marker touched; a job Hydra started in that very directory has written it already)
    with contextlib.suppress(OSError):
        os.utime(where / ".hydra" if (where / ".hydra").is_dir() else where / "summary.json")
    return objective(done)


def _readable_metrics(path: Path) -> bool:
    """metrics.csv is there and reads as the sweep table reads it (a header with the 'error'
    column): a run whose file was cut or overwritten is not complete."""
    from .aggregate import _read_metrics

    try:
        _read_metrics(path)
    except (OSError, ValueError):
        return False
    return True


def _whole_signals(run_dir: Path, summary: dict) -> bool:
    """The signal files the run's config asked for are there and end as their formats end
    (Parquet's and MCAP's closing magic): each is written whole under a temporary name, so one
    missing or cut was removed or damaged after the run, which then is not complete."""
    if summary.get("t_end") is None:  # no sample: nothing to write
        return True
    logging_cfg = (summary.get("config") or {}).get("logging") or {}
    wanted = [("timeseries.parquet", b"PAR1")] if logging_cfg.get("timeseries", True) else []
    if logging_cfg.get("mcap", True):
        wanted.append(("signals.mcap", MCAP_MAGIC))
    for name, magic in wanted:
        try:
            with open(run_dir / name, "rb") as f:
                if f.read(len(magic)) != magic:
                    return False
                f.seek(-len(magic), 2)
                if f.read() != magic:
                    return False
        except OSError:
            return False
    return True


def cost(summary: dict) -> float | None:
    """The run's cost (27), ∫ cost_rate dt (index J), from its summary."""
    return (summary.get("indices") or {}).get("J")


def resume_hint(sweep_dir: str | Path) -> str:
    """The overrides that run a sweep's missing jobs in its own folder: ``resume=true
    hydra.sweep.dir=DIR``, as the shell passes it (under resume=true a timestamped pattern, the
    default, would name a new folder and run every job again)."""
    from .rundir import override_value

    return "resume=true " + shlex.quote(f"hydra.sweep.dir={override_value(str(sweep_dir))}")


def record_failure(run_dir: str | Path, cfg: DictConfig, exc: BaseException) -> None:
    """Make sure a job that raised leaves summary.json with status failed and the reason.

    run() writes it for an error during the run; a config refused before the run started
    (validate.ConfigError) leaves none, and the sweep table must still show that job.  An
    earlier run's files in the directory (a sweep run again into it with a value now refused)
    are removed: its summary said ok, and the table took its numbers for this job's."""
    from . import rundir
    from .app import labels

    run_dir = Path(run_dir)
    if getattr(exc, "wmr_summary", None) is not None and (run_dir / "summary.json").is_file():
        return  # run() recorded it
    rundir.clear_run_files(run_dir)
    summary: dict = {"schema_version": rundir.SCHEMA_VERSION}
    try:
        summary.update(labels(cfg))
    except Exception:  # a config bad enough to break the labels still gets its summary
        pass
    summary.update(status="failed", reason=f"{type(exc).__name__}: {exc}", t_end=None,
                   config=OmegaConf.to_container(cfg, resolve=False, enum_to_str=True))
    run_dir.mkdir(parents=True, exist_ok=True)
    rundir.write_json(run_dir / "summary.json", summary)


def objective(summary: dict) -> float:
    """What a sweeper minimises: the run's cost (27); +inf when the run did not reach T."""
    cost_ = cost(summary)
    if summary.get("status") != "ok" or cost_ is None or not math.isfinite(cost_):
        return math.inf
    return float(cost_)


def in_multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def expected_jobs(config: DictConfig) -> int | None:
    """How many jobs the configured sweeper will launch (None if it cannot be told)."""
    sweeper = config.hydra.sweeper
    target = str(sweeper.get("_target_", ""))
    if target.endswith("BasicSweeper"):
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
        from hydra.core.global_hydra import GlobalHydra
        from hydra.core.override_parser.overrides_parser import OverridesParser

        args = [f"{k}={v}" for k, v in (sweeper.get("params") or {}).items()]
        args += list(config.hydra.overrides.task)
        loader = GlobalHydra.instance().config_loader() if GlobalHydra.instance().is_initialized() else None
        try:
            parsed = OverridesParser.create(config_loader=loader).parse_overrides(args)
            return sum(len(b) for b in BasicSweeper.split_arguments(parsed, None))
        except Exception:  # the sweeper itself reports bad sweeps; progress just has no total
            return None
    if "n_trials" in sweeper:
        return int(sweeper.n_trials)
    return None


def count_complete(sweep_dir: Path) -> int:
    """Run directories under ``sweep_dir`` with a final status, metrics and whole signal files
    (the config unchecked, and metrics.csv not parsed: :func:`completed` does both per job)."""
    from .progress import summary_files

    n = 0
    for path in summary_files(sweep_dir):
        try:
            summary = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        n += (isinstance(summary, dict) and summary.get("status") in FINAL and (path.parent / "metrics.csv").is_file()
              and _whole_signals(path.parent, summary))
    return n


def _untouched(sweep_dir: Path, runs: list[dict], since: float | None,
               statuses=("failed", "interrupted")) -> dict[str, str]:
    """Run -> status of the runs (of these statuses; None: any) whose directory nothing has
    written to since ``since`` (the sweep's start: Hydra writes .hydra/ for every job it starts,
    and a resumed job touches the complete run it finds)."""
    if since is None:
        return {}
    out = {}
    for r in runs:
        if statuses is not None and r["status"] not in statuses:
            continue
        d = sweep_dir / str(r["run"])
        try:
            latest = max([d.stat().st_mtime, *(p.stat().st_mtime for p in d.iterdir())])
        except (OSError, ValueError):
            continue
        if latest < since:
            out[str(r["run"])] = str(r["status"])
    return out


def missing_jobs(sweep_dir: Path, table, config: DictConfig, since: float | None) -> tuple[int, int | None]:
    """(jobs of the sweep that left no run directory, the sweep's jobs): its runs counted against
    the jobs its config launches, only the runs written to since ``since`` (the sweep's start;
    runs of an earlier sweep into the same folder that no job touched do not count)."""
    from . import aggregate

    total = expected_jobs(config)
    n_this = sum(aggregate.status_counts(table).values()) - len(
        _untouched(sweep_dir, aggregate._runs(table), since, statuses=None))
    return (total - n_this if total is not None and n_this < total else 0), total


#: sweep folder -> the descriptor that holds its lock in this process (lock_sweep_dir)
_HELD: dict = {}


def lock_sweep_dir(sweep_dir: Path) -> None:
    """Hold an exclusive lock on the sweep's folder (made now if new) until the sweep's end
    (:func:`release_sweep_dir`, after its table), or refuse the sweep with one line: two sweeps
    into one folder at once (a preset's fixed folder, started twice) replaced each other's run
    files, failed on each other's temporary files and counted each other's runs.  The lock is
    the folder's own (flock on it, no file left in it) and goes with the process that holds it,
    also when that one is killed.  Called by the sweepers as they start (an exception in a
    Hydra callback is only a warning); where the file system takes no locks, unguarded."""
    import fcntl

    from .rundir import RESERVED
    from .validate import ConfigError

    key = sweep_dir.absolute()
    if key in _HELD:
        return
    if not sweep_dir.exists():
        root = next((p for p in sweep_dir.absolute().parents if p.exists()), None)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        # made here, before the sweeper: removed again if the sweep is refused before a file is written
        RESERVED.setdefault(sweep_dir.resolve(), None if root is None else root.resolve())
    try:
        fd = os.open(sweep_dir, os.O_RDONLY)
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ConfigError("hydra.sweep.dir", str(sweep_dir), "a folder no other sweep is running in",
                          f"hydra.sweep.dir {sweep_dir}: another sweep is running in this folder (their runs and "
                          f"tables would mix); allowed: wait until it ends, or another hydra.sweep.dir") from None
    except OSError:  # a file system without locks (some network mounts): unguarded, as before
        os.close(fd)
        return
    _HELD[key] = fd


def release_sweep_dir(sweep_dir: Path) -> None:
    fd = _HELD.pop(sweep_dir.absolute(), None)
    if fd is not None:
        os.close(fd)


class SweepCallback(Callback):
    """``hydra.callbacks.sweep`` (conf/config.yaml): progress while a multirun goes on; at its
    end the sweep table, the counts, and a non-zero exit status if a run failed or was
    interrupted, or a job left no run directory."""

    def __init__(self) -> None:
        self._progress = None

    # Parallel launchers (joblib, submitit) pickle the callbacks to their workers; the progress
    # thread stays in the process that started the sweep.
    def __getstate__(self) -> dict:
        return {}

    def __setstate__(self, state: dict) -> None:
        self._progress = None

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        from hydra.types import RunMode

        from .rundir import reserve_timestamped

        # before Hydra makes the run's directory (Hydra.run: this callback, then run_job)
        reserve_timestamped(config, RunMode.RUN)

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        from hydra.types import RunMode

        from .progress import SweepProgress
        from .rundir import reserve_timestamped

        # before the sweeper and its launcher make the sweep's directory
        reserve_timestamped(config, RunMode.MULTIRUN)

        sweep_dir = Path(config.hydra.sweep.dir)
        _INDEX.clear()  # complete_run's index describes the runs complete before this sweep
        skipped = count_complete(sweep_dir) if config.get("resume", False) else 0
        period = float(OmegaConf.select(config, "logging.progress", default=10.0) or 0.0)
        total = expected_jobs(config)
        self._progress = SweepProgress(sweep_dir, total, period, skipped=skipped,
                                       marker=OmegaConf.select(config, "hydra.output_subdir"))
        log.info("sweep %s: %s job%s%s", sweep_dir, total if total is not None else "?", "" if total == 1 else "s",
                 f", {skipped} complete run directories in its folder (resume skips the jobs whose config one of "
                 f"them ran)" if skipped else "")
        self._progress.start()

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        from . import aggregate

        if self._progress is not None:
            self._progress.stop()
            log.info(self._progress.line(final=True))
        try:
            return self._end(config)
        finally:
            release_sweep_dir(Path(config.hydra.sweep.dir))  # the folder is free for the next sweep

    def _end(self, config: DictConfig) -> None:
        from . import aggregate

        sweep_dir = Path(config.hydra.sweep.dir)
        table = aggregate.write(sweep_dir)
        counts = aggregate.status_counts(table)
        if table.empty:  # nothing to write: no job left a run directory
            log.info("sweep %s: %s; no table (no run directory to gather)", sweep_dir, aggregate.describe(counts))
        else:
            log.info("sweep %s: %s; table %s.parquet, .csv", sweep_dir, aggregate.describe(counts),
                     sweep_dir / aggregate.TABLE_NAME)
        n = sum(counts.values())
        since = self._progress.t0 - 0.05 if self._progress is not None else None
        if since is not None:
            # the sweep's own multirun.yaml, written as it began, on the same file system: its
            # time has the file system's granularity and clock (1 s stamps, an NFS server behind)
            with contextlib.suppress(OSError):
                since = min(since, (sweep_dir / "multirun.yaml").stat().st_mtime)
        # jobs that left no run directory: a worker stopped by a signal of its own (a SLURM
        # preemption, a kill of one joblib worker) skips the jobs it had not started.  Counted
        # against this sweep's runs only: the runs of an earlier sweep into the same folder that
        # no job touched made a sweep whose every task died end "ok"
        missing, total = missing_jobs(sweep_dir, table, config, since)
        # failed or interrupted runs the folder held before this sweep, which none of its jobs
        # touched (other values, an earlier sweep into a preset's fixed folder): in the table, but
        # not this sweep's outcome
        old = _untouched(sweep_dir, aggregate._runs(table), since)
        if counts["failed"]:
            for run, reason in [fr for fr in aggregate.failed_runs(table) if fr[0] not in old][:10]:
                log.error("failed run %s: %s", run, reason)
        from . import cli

        if cli.signalled() is not None:  # the command line exits with the signal's status
            return
        if old:
            log.warning("sweep %s: the folder also holds %d failed or interrupted run%s from before this sweep "
                        "that none of its jobs ran again (%s): listed in the table, not counted in this sweep's "
                        "status", sweep_dir, len(old), "" if len(old) == 1 else "s", ", ".join(sorted(old)[:3])
                        + (", ..." if len(old) > 3 else ""))
            counts = {**counts}
            for status in old.values():
                counts[status] -= 1
        wrong = ([f"{counts['failed']} of {n} runs failed"] if counts["failed"] else []) + (
            [f"{counts['interrupted']} of {n} runs were interrupted"] if counts.get("interrupted") else []) + (
            [f"{missing} of {total} jobs left no run directory (stopped before they started, or given "
             f"one directory with another job by hydra.sweep.subdir)"] if missing else [])
        if wrong:
            where = (f"column 'reason' of {sweep_dir / aggregate.TABLE_NAME}.csv; " if n > counts["ok"] + counts["diverged"]
                     else "")
            refused = any(reason.startswith("ConfigError") for _, reason in aggregate.failed_runs(table))
            again = (f"the same command with {resume_hint(sweep_dir)} runs them again"
                     + ("; a refused config is refused again until it is corrected" if refused else ""))
            raise SweepFailed(f"sweep {sweep_dir}: {', '.join(wrong)} ({where}{again})")

"""``hydra/launcher=batch``: a multirun whose jobs are simulated as vectorized batches in one
process, then written one by one through Hydra's job machinery (same run directories,
``.hydra/`` files and logs as the basic launcher; Hydra's ``run_job`` without its repeated
copies, :mod:`.job`).

    python -m wmr_exp -m seed='range(64)' hydra/launcher=batch

Each compiled run starts on the cores as soon as its job is composed, validated and built
(threads over the GIL-free compiled kernel, ``hydra.launcher.threads``, default: all cores;
:class:`wmr_exp.batch.MemberPool`), while the launcher prepares the next jobs.  Every member's
results are bitwise identical to the same run done alone.  Runs of the MLP learner (an
external, Python-side controller) are batched by structure (mode, horizon, dt, tolerances,
architecture) after the compiled ones: one tick loop, the members' networks evaluated and
trained as batched tensors (:mod:`wmr_exp.external`).  Jobs whose scenario cannot be built run
as usual.
Job configs are composed once per shape (:mod:`wmr_exp.compose_cache`), not twice per job.

Writing the run directories (Hydra's job machinery, metrics, parquet, signals.mcap) costs more
than simulating a short run, so after the batch the jobs are split into ``hydra.launcher.writers``
contiguous parts written by as many processes (forked: they share the simulated results without
copying; default: the cores this process may use; 1: all in this process).  Each job is written
exactly as before, by one process; the children hand their jobs' returns back through a pipe.
Where ``os.fork`` is missing (Windows) or unsafe (macOS), the jobs are written here.
"""


import logging
import os
import pickle
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn, configure_log, filter_overrides, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

from .job import job_dir, run_job, task_config

log = logging.getLogger(__name__)


@dataclass
class BatchLauncherConf:
    _target_: str = "hydra_plugins.wmr_exp_batch.batch_launcher.BatchLauncher"
    threads: Optional[int] = None  # threads for the compiled runs (1..the usable cores); null: the usable cores
    writers: Optional[int] = None  # processes writing the run directories; null: the usable cores


ConfigStore.instance().store(group="hydra/launcher", name="batch", node=BatchLauncherConf)


class BatchLauncher(Launcher):
    def __init__(self, threads: Optional[int] = None, writers: Optional[int] = None) -> None:
        super().__init__()
        if writers is not None and int(writers) < 1:
            raise ValueError(f"hydra.launcher.writers must be >= 1 or null, got {writers}")
        if threads is not None:
            # the cores this process may use (a SLURM allocation, taskset), as the default
            most = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
            if not 1 <= int(threads) <= most:
                raise ValueError(f"hydra.launcher.threads must be null or 1..{most} (the cores this process may "
                                 f"use), got {threads}")
        self.threads = threads
        self.writers = writers
        self.plain_returns = False  # set by a launcher whose returns go further (plain_hydra_node)
        self.config: Optional[DictConfig] = None
        self.task_function: Optional[TaskFunction] = None
        self.hydra_context: Optional[HydraContext] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        from wmr_exp.compose_cache import SweepConfigCache

        self.config = config
        self.hydra_context = hydra_context
        self.task_function = task_function
        # jobs that differ only in values are derived from one composition (also for the
        # sweeper's legality check, which shares this loader)
        self.cache = SweepConfigCache(hydra_context.config_loader).install()

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from wmr_exp.interrupts import Interrupted

        setup_globals()
        assert self.hydra_context is not None and self.config is not None and self.task_function is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        log.info(f"Launching {len(job_overrides)} jobs as batches")

        try:
            with self.cache.launching():  # each job takes the config the sweeper's check made
                prepared = self._simulate(job_overrides, initial_job_idx)
        except Interrupted as exc:  # nothing of the batch is written: say so
            exc.context = (f" while the batch launcher simulated {len(job_overrides)} jobs; no run directory "
                           f"was written, so the same command runs them again")
            raise
        try:
            return self._write(job_overrides, initial_job_idx, *prepared)
        except Interrupted as exc:  # the writers stopped after the runs they were writing
            from wmr_exp.sweep import resume_hint

            configs = prepared[0]
            done = sum((job_dir(c) / "summary.json").is_file() for c in configs)
            exc.t = None  # the simulated time of whichever run was being written says nothing here
            exc.context = (f" while the batch launcher wrote the run directories: {done} of {len(configs)} jobs "
                           f"are written (each complete), the others left no directory; the same command with "
                           f"{resume_hint(self.config.hydra.sweep.dir)} writes them")
            raise

    def _simulate(self, job_overrides, initial_job_idx):
        """Prepare and simulate the jobs: their configs (with and without Hydra's node), the
        simulated results and each job's validation warnings, by job index."""
        from wmr_exp import sweep, validate
        from wmr_exp.batch import MemberPool, simulate_batch, structure_key
        from wmr_exp.engine import Scenario

        configs, task_cfgs, scenarios = [], [], []
        checked: dict = {}  # job index -> warnings of its validation (the run does not repeat it)
        results: dict = {}
        started: dict = {}  # job index -> Future of its compiled run, started as soon as prepared
        t0 = time.perf_counter()
        held = [0, 0]  # bytes and runs of the signals the batch holds until it writes them
        every = float(self.config.logging.progress)  # the sweep's period of progress lines
        # compiled runs simulate on the cores while the next jobs are prepared (Python)
        with MemberPool(total=len(job_overrides), progress=every, threads=self.threads) as pool:
            pool.expect(len(job_overrides), up_to=True)  # some jobs may be refused or external
            for i, overrides in enumerate(job_overrides):
                idx = initial_job_idx + i
                cfg = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
                with open_dict(cfg):
                    cfg.hydra.job.id = idx
                    cfg.hydra.job.num = idx
                configs.append(cfg)
                # what the job itself gets (the config without Hydra's node), validated here
                job_cfg = task_config(cfg)
                task_cfgs.append(job_cfg)
                if job_cfg.get("resume") and sweep.complete_run(job_dir(cfg), job_cfg, cfg.hydra.sweep.dir) is not None:
                    scenarios.append(None)  # skipped by the job itself (app.job), never simulated
                    continue
                built: list = []  # the scenario the validation builds, simulated as it is
                found = validate.problems(job_cfg, built=built, choices=OmegaConf.to_container(cfg.hydra.runtime.choices),
                                          sources=cfg.hydra.runtime.config_sources)
                if any(p.error for p in found):  # refused by the job itself, never simulated
                    scenarios.append(None)
                    continue
                checked[i] = [p.message for p in found]
                try:
                    sc = built[0] if built else Scenario.from_config(job_cfg)
                except Exception:  # reported by the job itself when it runs
                    scenarios.append(None)
                    continue
                scenarios.append(sc)
                _hold(held, sc, len(job_overrides))
                if not getattr(sc.controller, "external", False):
                    started[i] = pool.submit(sc)
            pool.expect(len(started))
            if started:
                log.info(f"	{len(started)} compiled simulations started while the jobs were prepared")
            for i, future in started.items():
                results[i] = (scenarios[i], future.result())
        if started:
            log.info(f"	{len(started)} compiled runs simulated in {time.perf_counter() - t0:.1f} s")
        # external controllers (the MLP learner): one batch per structure, after the compiled
        # runs (its parts are forked processes, which no running thread may hold a lock across)
        groups: dict = {}
        for i, sc in enumerate(scenarios):
            if sc is not None and i not in started:
                groups.setdefault(structure_key(sc), []).append(i)
        for members in groups.values():
            log.info(f"	batch of {len(members)} simulations")
            t0 = time.perf_counter()
            every = float(configs[members[0]].logging.progress)
            for i, res in zip(members, simulate_batch([scenarios[i] for i in members], progress=every)):
                results[i] = (scenarios[i], res)
            log.info(f"	batch of {len(members)} simulated in {time.perf_counter() - t0:.1f} s")
        # the sweep's progress line counts written runs: say when the simulations are done
        log.info("	simulations done; writing the run directories")
        return configs, task_cfgs, results, checked

    def _write(self, job_overrides, initial_job_idx, configs, task_cfgs, results, checked) -> List[JobReturn]:
        """Write the jobs' run directories (Hydra's job machinery) in ``writers`` processes."""
        from wmr_exp import app

        def write(i: int) -> JobReturn:
            log.info(f"\t#{initial_job_idx + i} : {' '.join(filter_overrides(job_overrides[i]))}")
            pre = results.get(i)
            # the precomputed run through the command line's job (resume, failures, objective)
            task = (self.task_function if pre is None else
                    (lambda c, pre=pre, w=checked[i]: app.job(c, precomputed=pre, checked=w)))
            ret = run_job(hydra_context=self.hydra_context, task_function=task, config=configs[i],
                          task_cfg=task_cfgs[i], job_dir_key="hydra.sweep.dir",
                          job_subdir_key="hydra.sweep.subdir")
            configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
            return ret

        return _write_all(write, len(configs), self._writer_count(len(configs)), plain=self.plain_returns)

    def _writer_count(self, jobs: int) -> int:
        if sys.platform != "linux" or not hasattr(os, "fork"):
            return 1
        n = self.writers if self.writers is not None else len(os.sched_getaffinity(0))
        return max(1, min(int(n), jobs))


def _hold(held: list, sc, n_jobs: int) -> None:
    """Count one more member's signals into ``held`` ([bytes, runs]), or refuse the batch in one
    line (before any run is written) when they pass the share of the machine's memory a run's
    own signals may take: each run is checked alone, but the batch keeps every member's signals
    until it writes them (~65 MB a run of 600 s)."""
    from wmr_exp import validate
    from wmr_exp.closedloop import N_SIG

    held[0] += int(sc.n_samples) * N_SIG * 8
    held[1] += 1
    limit = validate.MEMORY_SHARE * validate._physical_memory()
    if held[0] > limit:
        raise validate.ConfigError(
            "hydra.launcher", "batch", "",
            f"hydra/launcher=batch holds every run's signals until it writes them, and those of these {n_jobs} jobs "
            f"take more than {validate.MEMORY_SHARE:.0%} of this machine's memory ({held[0] / 2**30:.3g} GiB for the "
            f"first {held[1]}); allowed: fewer jobs a command (e.g. the seeds split over several), or a launcher "
            f"that holds one run at a time (basic, joblib)")


def _write_all(write, n_jobs: int, n_writers: int, plain: bool = False) -> List[JobReturn]:
    """``write(i)`` for i in range(n_jobs), in ``n_writers`` processes (contiguous parts; part 0
    in this one, :func:`wmr_exp.parallel.run_parts`); the returns in job order.  An interrupt
    (Ctrl-C reaches every process of the group) stops each process after the job it is writing,
    as in a single process, and is raised here once all writers have ended; a writer's own
    failure names its jobs.  ``plain``: the forked writers return each job's Hydra node as a plain
    config (:func:`plain_hydra_node`)."""
    from wmr_exp.parallel import PartFailed, run_parts

    parts = [p.tolist() for p in _split(n_jobs, n_writers)]
    # the forked writers' returns are pickled on the way back: made portable there
    tasks = [lambda p=p, j=j: [write(i) if j == 0 else _portable(plain_hydra_node(write(i)) if plain else write(i))
                               for i in p] for j, p in enumerate(parts)]
    try:
        done = run_parts(tasks)
    except PartFailed as exc:
        if isinstance(exc.error, OSError):  # a directory the file system refuses: as from this process
            raise exc.error from None
        part = parts[exc.part]
        raise RuntimeError(f"batch launcher: writing jobs {part[0]}..{part[-1]} failed: "
                           f"{type(exc.error).__name__}: {exc.error}") from None
    return [ret for rets in done for ret in rets]


def _split(n: int, k: int):
    import numpy as np

    return [p for p in np.array_split(np.arange(n), max(1, k)) if len(p)]


def plain_hydra_node(ret: JobReturn) -> JobReturn:
    """A job's return whose Hydra node holds plain values: a launcher's config class stored by
    a plugin module that Hydra's plugin scan imported twice (the submitit launchers') is not the
    class pickle finds under its name, so the node would not pickle."""
    if ret.hydra_cfg is not None:
        ret.hydra_cfg = OmegaConf.create(OmegaConf.to_container(ret.hydra_cfg))
    return ret


def _portable(ret: JobReturn) -> JobReturn:
    """A job's return that survives pickling: an exception that does not pickle is replaced by a
    RuntimeError with its text (the job's own summary.json has the details)."""
    value = ret._return_value
    if isinstance(value, BaseException):
        try:
            pickle.dumps(value)
        except Exception:  # noqa: BLE001
            ret._return_value = RuntimeError(f"{type(value).__name__}: {value}")
    return ret

"""``hydra/launcher=joblib`` for this project: Hydra's joblib launcher, with jobs sent to the
workers in chunks.  It is stored under the plugin's own name ``joblib``, replacing the plugin's
entry, so every command and preset that picks joblib gets it, with the plugin's settings
(``n_jobs``, ``timeout``, ...) unchanged.  (Hydra's plugin scan executes every plugin module
again, in path order, so the plugin's own entry could come back after ours: the entry is made
again by a search-path plugin, which Hydra runs once the scan is over and before it composes
anything.)

Hydra's joblib launcher sends every job on its own: each job unpickles Hydra's global state
(the config store and the launcher's context) and composes its config from scratch in the
worker, about 0.4 s of CPU a job here, as much as a 300 s run.  Here the jobs go in contiguous
chunks, about two per worker: a chunk sets Hydra's state once, composes its first job, and
derives the others from it (:mod:`wmr_exp.compose_cache`, checked equal to Hydra's own
composition).  Each job then runs through Hydra's ``run_job`` as redone for the batch launcher
(:mod:`.job`: same run directories, ``.hydra/`` files and logs, without Hydra's repeated copies);
the returns come back in job order.  joblib's
``timeout`` applies to a chunk, since a chunk is one joblib task.

Workers (on Linux, with ``hydra.launcher.backend`` and ``timeout`` null, the defaults) are
forked from this process once it has loaded what every job needs: the project's modules,
the compiled engine (ahead of time, or numba's JIT kernels; by a zero-length simulation of the first job that will run: with
``resume=true``, the first whose run directory is not complete; nothing when every one is) and
the run record's package versions.  loky's workers start a new Python each and load all of it again: ~1.5 s of
CPU per worker here, which on two cores is wall time, against ~0.5 s once in this process
before the fork.  The job configs are derived from the compositions this process made for the
sweeper's check (the cache is inherited); the jobs reach the workers through the fork, one
job a chunk (:func:`wmr_exp.parallel.fork_map`: each worker takes the next job when it is free,
so long and short jobs balance), and only the returns are pickled, on the way back.  The workers get the thread limits loky sets
(``cpu_count() // n_jobs`` threads for OpenMP, BLAS and the like, for the libraries a job
imports: torch), and a signal outside a run only stops the jobs still to come
(:func:`wmr_exp.interrupts.between_runs`).  Of joblib's settings ``n_jobs`` applies; the others
(``pre_dispatch``, ``batch_size``, ``verbose``, memmapping) concern loky's own dispatch, which
the fork does not use.  ``hydra.launcher.backend=loky``, a ``timeout`` (which loky enforces) and
every platform but Linux give loky's fresh workers.
"""

import logging
import math
import multiprocessing
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from hydra_plugins.hydra_joblib_launcher.config import JobLibLauncherConf
from hydra_plugins.hydra_joblib_launcher.joblib_launcher import JoblibLauncher

from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, configure_log, filter_overrides, setup_globals
from hydra.plugins.search_path_plugin import SearchPathPlugin
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, open_dict

from hydra_plugins.wmr_exp_batch.job import job_dir, run_job, task_config

log = logging.getLogger(__name__)

CHUNKS_PER_WORKER = 2  # some balance between workers when jobs differ in length


@dataclass
class ChunkedJoblibLauncherConf(JobLibLauncherConf):
    _target_: str = "hydra_plugins.wmr_exp_batch.joblib_launcher.ChunkedJoblibLauncher"


def _register() -> None:
    ConfigStore.instance().store(group="hydra/launcher", name="joblib", node=ChunkedJoblibLauncherConf,
                                 provider="wmr_exp")


_register()


class ChunkedJoblibRegistration(SearchPathPlugin):
    """Makes our ``joblib`` entry the last one (see the module docstring); the search path
    itself is left as it is."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        _register()


def chunks(n_jobs: int, workers: int) -> List[range]:
    """Contiguous chunks of job indices, about CHUNKS_PER_WORKER per worker, none empty."""
    if n_jobs <= 0:
        return []
    k = min(n_jobs, max(1, workers) * CHUNKS_PER_WORKER)
    size = math.ceil(n_jobs / k)
    return [range(a, min(a + size, n_jobs)) for a in range(0, n_jobs, size)]


def _execute_chunk(jobs: Sequence[tuple], hydra_context: HydraContext, config: DictConfig,
                   task_function: TaskFunction, singleton_state: Dict[Any, Any]) -> List[JobReturn]:
    """Hydra's joblib ``execute_job`` for several jobs: the global state set once, the configs
    composed through one cache."""
    import gc

    from wmr_exp.cli import GC_GEN0
    from wmr_exp.compose_cache import SweepConfigCache

    # a worker runs jobs as the command line does: with its collector settings (cli.own_process)
    gc.set_threshold(GC_GEN0, 20, 20)
    setup_globals()
    Singleton.set_state(singleton_state)
    loader = hydra_context.config_loader
    if not isinstance(getattr(loader.load_sweep_config, "__self__", None), SweepConfigCache):
        SweepConfigCache(loader, keep=False).install()  # a forked worker inherits the launcher's
    returns = []
    for idx, overrides in jobs:
        sweep_config = loader.load_sweep_config(config, list(overrides))
        with open_dict(sweep_config):
            sweep_config.hydra.job.id = "{}_{}".format(sweep_config.hydra.job.name, idx)
            sweep_config.hydra.job.num = idx
        HydraConfig.instance().set_config(sweep_config)
        returns.append(run_job(hydra_context=hydra_context, config=sweep_config, task_cfg=task_config(sweep_config),
                               task_function=task_function, job_dir_key="hydra.sweep.dir",
                               job_subdir_key="hydra.sweep.subdir"))
    return returns


def _forked_chunk(*call) -> List[JobReturn]:
    """A chunk in a forked worker; its returns pickle with the standard pickle (the way back)."""
    from hydra_plugins.wmr_exp_batch.batch_launcher import _portable, plain_hydra_node

    # the Hydra node refers to this module's config class, which pickle cannot name (Hydra
    # imports plugin modules twice); the sweeper reads only status and return value
    return [_portable(plain_hydra_node(ret)) for ret in _execute_chunk(*call)]


def _worker_init(env: Dict[str, str]) -> None:
    """A forked worker's start: loky's thread limits, and the signal handler of a worker
    between runs (the command line's, inherited, would raise in a worker waiting for its next
    chunk, which then died instead of skipping the chunks still queued)."""
    import os
    import signal

    from wmr_exp import interrupts

    os.environ.update(env)
    for s in interrupts.SIGNALS:
        signal.signal(s, interrupts.between_runs)


def loky_thread_limits(workers: int) -> Dict[str, str]:
    """The environment loky gives its workers: OpenMP, BLAS and the like limited to
    ``cpu_count() // workers`` threads (unless set here already)."""
    from joblib._parallel_backends import LokyBackend

    return LokyBackend()._prepare_worker_env(workers)


def warm(config: DictConfig) -> None:
    """Load in this process what a job of ``config`` needs (see the module docstring).  Only for
    a compiled controller: an external one (the MLP learner) would load torch, whose thread pool
    must not be inherited; its workers load torch themselves.  A config that does not build
    loads the modules only: its job reports the problem itself."""
    import dataclasses

    import pyarrow.parquet  # noqa: F401  (timeseries.parquet)

    from wmr_exp import app, controllers, mcap_log, metrics, rundir, validate  # noqa: F401
    from wmr_exp.engine import simulate

    rundir._package_versions()
    try:
        job_cfg = task_config(config)
        if controllers.is_external(job_cfg.controller):
            return
        built: list = []
        found = validate.problems(job_cfg, built=built)
        if built and not any(p.error for p in found):
            simulate(dataclasses.replace(built[0], T=0.0))  # loads the kernels of the run
    except Exception:  # noqa: BLE001  (only a head start: the job itself reports any problem)
        return


#: jobs that `first_to_run` looks at, at most (~15 ms each: a derived config and its summary)
RESUME_SCAN = 32


def first_to_run(loader, config: DictConfig, jobs: Sequence[tuple]) -> Optional[DictConfig]:
    """The config of the first of ``jobs`` ((index, overrides) pairs) that will run: the first
    one, or with ``resume=true`` the first whose run directory is not complete; None if every
    one is (a resumed sweep that is done loads nothing before its workers skip every job).  A
    job whose directory cannot be worked out here counts as one that runs.  Only the first
    ``RESUME_SCAN`` jobs are looked at (a large resumed sweep would otherwise check every run
    directory here before the workers check them again): beyond them, the next job is taken."""
    from wmr_exp import sweep

    if len(jobs) > RESUME_SCAN:
        head = first_to_run(loader, config, jobs[:RESUME_SCAN])
        return head if head is not None else loader.load_sweep_config(config, list(jobs[RESUME_SCAN][1]))
    for idx, overrides in jobs:
        cfg = loader.load_sweep_config(config, list(overrides))
        if not cfg.get("resume"):
            return cfg
        try:
            with open_dict(cfg):  # as the job runner sets them: the directory may use them
                cfg.hydra.job.id = cfg.hydra.job.num = idx
            if sweep.complete_run(job_dir(cfg), task_config(cfg), cfg.hydra.sweep.dir) is None:
                return cfg
        except Exception:  # noqa: BLE001  (the job itself finds out)
            return cfg
    return None


class ChunkedJoblibLauncher(JoblibLauncher):
    def __init__(self, **kwargs: Any) -> None:
        import os
        import sys

        # joblib refuses 0 only when the jobs are launched, as every job's failure
        n_jobs = kwargs.get("n_jobs")
        if n_jobs is not None and int(n_jobs) == 0:
            raise ValueError("hydra.launcher.n_jobs must be a number of workers (> 0), a negative one "
                             "(-1: every core, -2: all but one) or null, got 0")
        timeout = kwargs.get("timeout")
        if timeout is not None and not (isinstance(timeout, (int, float)) and not isinstance(timeout, bool)
                                        and math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"hydra.launcher.timeout must be the seconds a chunk of jobs may take (> 0) or null "
                             f"(no limit), got {timeout!r}")
        super().__init__(**kwargs)
        # forked workers (module docstring); joblib's timeout needs loky, which enforces it
        self.fork = (kwargs.get("backend") is None and kwargs.get("timeout") is None
                     and sys.platform == "linux" and hasattr(os, "fork"))

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        super().setup(hydra_context=hydra_context, task_function=task_function, config=config)
        if self.fork:
            from wmr_exp.compose_cache import SweepConfigCache

            # the sweeper's check composes through it; the forked workers inherit its bases
            SweepConfigCache(hydra_context.config_loader, keep=False).install()

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from hydra_plugins.hydra_joblib_launcher._core import process_joblib_cfg
        from joblib import Parallel, delayed, effective_n_jobs

        setup_globals()
        assert self.config is not None and self.task_function is not None and self.hydra_context is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        joblib_cfg = self.joblib
        joblib_cfg["backend"] = "loky"  # as Hydra's launcher: the threading backend cannot run Hydra jobs
        process_joblib_cfg(joblib_cfg)
        workers = effective_n_jobs(joblib_cfg.get("n_jobs"))
        # a forked worker starts a job for the cost of deriving its config, so each job is a
        # chunk of its own there, handed to whichever worker is free (long and short jobs
        # balance); loky's workers pay for every chunk (Hydra's state unpickled, a composition)
        parts = ([range(i, i + 1) for i in range(len(job_overrides))] if self.fork
                 else chunks(len(job_overrides), workers))
        shown = {**joblib_cfg, "backend": "fork" if self.fork else "loky"}
        log.info("Joblib.Parallel({}) is launching {} jobs in {} chunks".format(
            ",".join([f"{k}={v}" for k, v in shown.items()]), len(job_overrides), len(parts)))
        log.info("Launching jobs, sweep output dir : {}".format(sweep_dir))
        for idx, overrides in enumerate(job_overrides):
            log.info("\t#{} : {}".format(idx, " ".join(filter_overrides(overrides))))
        singleton_state = Singleton.get_state()
        calls = [([(initial_job_idx + i, job_overrides[i]) for i in part], self.hydra_context, self.config,
                  self.task_function, singleton_state) for part in parts]
        if self.fork:
            out = self._forked(calls, workers)
        else:
            try:
                out = Parallel(**joblib_cfg)(delayed(_execute_chunk)(*call) for call in calls)
            except (TimeoutError, multiprocessing.TimeoutError) as exc:  # joblib's says nothing
                from wmr_exp.cli import Stopped
                from wmr_exp.sweep import resume_hint

                raise Stopped(f"hydra.launcher.timeout: a chunk of jobs took longer than "
                              f"{joblib_cfg.get('timeout')} s and was stopped; the jobs not finished left "
                              f"their run directories incomplete (the same command with {resume_hint(sweep_dir)} "
                              f"runs them again)") from exc
        runs = [r for chunk in out for r in chunk]
        assert len(runs) == len(job_overrides) and all(isinstance(r, JobReturn) for r in runs)
        return runs

    def _forked(self, calls: list, workers: int) -> list:
        import functools

        from wmr_exp.parallel import fork_map

        if not calls:
            return []
        assert self.hydra_context is not None and self.config is not None
        t0 = time.perf_counter()
        job = first_to_run(self.hydra_context.config_loader, self.config, [job for c in calls for job in c[0]])
        if job is None:
            log.info(f"Every job's run directory is complete (resume): nothing loaded; forking "
                     f"{min(workers, len(calls))} workers")
        else:
            warm(job)
            log.info(f"Loaded the jobs' modules and kernels in {time.perf_counter() - t0:.1f} s; forking "
                     f"{min(workers, len(calls))} workers")
        env = loky_thread_limits(workers)
        # the workers see the chunks through the fork: only an index goes to a worker, only its
        # returns come back
        def lost(k: int) -> List[JobReturn]:
            # a worker killed on its chunk (SIGKILL, the out-of-memory killer): its jobs count as
            # failed runs (no summary.json) and the sweep goes on, as under the submitit launchers
            from hydra.core.utils import JobStatus

            jobs = calls[k][0]
            which = (f"job #{jobs[0][0]} ({' '.join(filter_overrides(jobs[0][1]))})" if len(jobs) == 1
                     else f"the chunk of jobs #{jobs[0][0]}..#{jobs[-1][0]}")
            log.error(f"{which}: its worker process ended without its result (killed?); a new worker "
                      f"takes the jobs still to come")
            rets = []
            for _, overrides in jobs:
                ret = JobReturn(overrides=list(overrides), status=JobStatus.COMPLETED)
                ret.return_value = None
                rets.append(ret)
            return rets

        return fork_map([functools.partial(_forked_chunk, *call) for call in calls], workers,
                        init=functools.partial(_worker_init, env), lost=lost)

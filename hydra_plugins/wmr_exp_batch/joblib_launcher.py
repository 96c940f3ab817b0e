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
"""

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Sequence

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

from hydra_plugins.wmr_exp_batch.job import run_job, task_config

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
    SweepConfigCache(loader, keep=False).install()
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


class ChunkedJoblibLauncher(JoblibLauncher):
    def __init__(self, **kwargs: Any) -> None:
        # joblib refuses 0 only when the jobs are launched, as every job's failure
        n_jobs = kwargs.get("n_jobs")
        if n_jobs is not None and int(n_jobs) == 0:
            raise ValueError("hydra.launcher.n_jobs must be a number of workers (> 0), a negative one "
                             "(-1: every core, -2: all but one) or null, got 0")
        super().__init__(**kwargs)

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
        parts = chunks(len(job_overrides), effective_n_jobs(joblib_cfg.get("n_jobs")))
        log.info("Joblib.Parallel({}) is launching {} jobs in {} chunks".format(
            ",".join([f"{k}={v}" for k, v in joblib_cfg.items()]), len(job_overrides), len(parts)))
        log.info("Launching jobs, sweep output dir : {}".format(sweep_dir))
        for idx, overrides in enumerate(job_overrides):
            log.info("\t#{} : {}".format(idx, " ".join(filter_overrides(overrides))))
        singleton_state = Singleton.get_state()
        out = Parallel(**joblib_cfg)(
            delayed(_execute_chunk)([(initial_job_idx + i, job_overrides[i]) for i in part], self.hydra_context,
                                    self.config, self.task_function, singleton_state)
            for part in parts)
        runs = [r for chunk in out for r in chunk]
        assert len(runs) == len(job_overrides) and all(isinstance(r, JobReturn) for r in runs)
        return runs

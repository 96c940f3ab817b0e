"""``hydra/launcher=submitit_slurm`` and ``submitit_local`` for this project: the submitit
plugin's launchers, stored under the plugin's own names (replacing its entries, as
:mod:`.joblib_launcher` does for joblib), with one change: a job that ends without its result
does not end the sweep.

The plugin collects the jobs' returns with ``[j.results()[0] for j in jobs]``, so one task that
dies without a result (SIGKILL, the out-of-memory killer, a lost node, a SIGTERM while it was
still starting) raised submitit's ``UncompletedJobError`` in the launching process: a traceback,
no sweep table, and the array's other jobs no longer waited for.  Here each job is waited for
in turn; one that ended without a result is logged in one line and returns None, as a job whose
run failed does (``app.job``), and the end of the sweep counts its run directory as failed (no
summary.json) or its job as one that left no run directory, and exits 1 (:mod:`wmr_exp.sweep`).
``launch`` is the plugin's (hydra-submitit-launcher 1.2) but for that last step.

``hydra.launcher.jobs_per_task=K`` (default 1, the plugin's one job a task) makes each array
task run K consecutive jobs of the sweep as a batch (:class:`.batch_launcher.BatchLauncher`, in
the task, on the cores SLURM gives it: ``cpus_per_task``): a sweep of thousands of short runs
becomes an array of a few tasks, each paying Python's and Hydra's start-up once and simulating its
runs side by side, and stays under a cluster's array size limit (``MaxArraySize``, often 1001).
A task that ends without its result counts all K of its jobs so.

With ``resume=true`` the jobs whose run directory is complete are found here, before the
submission, and a task whose jobs are all complete is not submitted (each would wait in the
cluster's queue and start Python only to skip its run).
"""

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf, LocalQueueConf, SlurmQueueConf
from hydra_plugins.hydra_submitit_launcher.submitit_launcher import LocalLauncher, SlurmLauncher

from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.config_store import ConfigStore
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, filter_overrides
from hydra.plugins.search_path_plugin import SearchPathPlugin
from omegaconf import OmegaConf

log = logging.getLogger(__name__)


@dataclass
class SettledLocalQueueConf(LocalQueueConf):
    _target_: str = "hydra_plugins.wmr_exp_batch.submitit_launchers.SettledLocalLauncher"
    jobs_per_task: int = 1  # consecutive jobs a task runs as one batch (module docstring)


@dataclass
class SettledSlurmQueueConf(SlurmQueueConf):
    _target_: str = "hydra_plugins.wmr_exp_batch.submitit_launchers.SettledSlurmLauncher"
    jobs_per_task: int = 1  # consecutive jobs an array task runs as one batch (module docstring)


def _register() -> None:
    cs = ConfigStore.instance()
    cs.store(group="hydra/launcher", name="submitit_local", node=SettledLocalQueueConf, provider="wmr_exp")
    cs.store(group="hydra/launcher", name="submitit_slurm", node=SettledSlurmQueueConf, provider="wmr_exp")


_register()


class SettledSubmititRegistration(SearchPathPlugin):
    """Makes our entries the last ones (Hydra's plugin scan may store the plugin's again after
    ours); the search path itself is left as it is."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        _register()


def settle(jobs: Sequence[Any], first_idx: int, overrides: Sequence[Sequence[str]],
           groups: Optional[Sequence[range]] = None, sweep_dir: Any = None) -> List[JobReturn]:
    """Every job's return, in order; a job that ended without one (submitit's
    UncompletedJobError) logged and returned as None, like a job whose run failed.  With
    ``groups`` (``jobs_per_task``) each submitit job is a task that returns the list of its
    group's returns; a task without its result counts every job of its group so.  Stopped while
    it waits (Ctrl-C), it says how to stop a SLURM array that goes on without it."""
    try:
        return _settle(jobs, first_idx, overrides, groups)
    except KeyboardInterrupt:
        ids = sorted({str(job.job_id).split("_")[0] for job in jobs if type(job).__name__ == "SlurmJob"})
        if ids:
            log.warning(f"the array job{'s' if len(ids) > 1 else ''} {', '.join(ids)} go{'' if len(ids) > 1 else 'es'} "
                        f"on in SLURM: scancel {' '.join(ids)} stops {'them' if len(ids) > 1 else 'it'}; once "
                        f"{'they are' if len(ids) > 1 else 'it is'} done, python -m wmr_exp.aggregate {sweep_dir} "
                        f"makes the table")
        raise


def _settle(jobs, first_idx, overrides, groups):
    import submitit

    from wmr_exp.cli import signalled

    groups = groups if groups is not None else [range(i, i + 1) for i in range(len(jobs))]
    out = []
    for job, group in zip(jobs, groups):
        if signalled() is not None and hasattr(job, "_results_timeout_s"):
            # submitit waits 15 s for a missing result (a slow shared file system); after an
            # interrupt the missing ones are the stopped tasks: one second each, not 15
            job._results_timeout_s = min(job._results_timeout_s, 1)
        try:
            result = job.results()[0]
            out.extend(result if isinstance(result, list) else [result])
        except submitit.core.utils.UncompletedJobError as exc:
            lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
            first = lines[0] if lines else type(exc).__name__
            if len(lines) > 1 and "failed during processing" in first:  # the error is the trace's last line
                first = f"{first.rstrip(':')}: {lines[-1]}"
            elif len(lines) > 1 and lines[1].startswith("has not produced any output"):  # its state is there
                first = f"{first} {lines[1]}"
            which = (f"job #{first_idx + group[0]} ({' '.join(filter_overrides(overrides[group[0]]))})" if len(group) == 1
                     else f"the task of jobs #{first_idx + group[0]}..#{first_idx + group[-1]}")
            log.error(f"{which} ended without its result (killed?): {first}")
            for i in group:
                ret = JobReturn(overrides=list(overrides[i]), status=JobStatus.COMPLETED)
                ret.return_value = None
                out.append(ret)
    return out


def _run_batch(launcher: Any, jobs: List[List[str]], first_idx: int,
               singleton_state: Dict[type, Singleton]) -> List[JobReturn]:
    """An array task of ``jobs_per_task``: its jobs run as one batch by the batch launcher (the
    same run directories as one job a task); the returns made plain for the way back."""
    from hydra.core.utils import setup_globals

    from hydra_plugins.wmr_exp_batch.batch_launcher import BatchLauncher, _portable, plain_hydra_node

    Singleton.set_state(singleton_state)
    setup_globals()
    batch = BatchLauncher()
    batch.plain_returns = True
    batch.setup(hydra_context=launcher.hydra_context, task_function=launcher.task_function, config=launcher.config)
    return [_portable(plain_hydra_node(ret)) for ret in batch.launch(jobs, first_idx)]


class _Settled:
    """The plugin's ``launch``, its returns collected by :func:`settle`; ``jobs_per_task``."""

    def __init__(self, **params: Any) -> None:
        k = params.pop("jobs_per_task", 1)
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"hydra.launcher.jobs_per_task must be the number of jobs an array task runs "
                             f"(an integer >= 1), got {k!r}")
        self.jobs_per_task = k
        t = params.get("timeout_min")
        least = 0 if self._EXECUTOR == "slurm" else 1  # SLURM's --time=0 is no limit; a local job's 0 killed it
        if t is not None and (isinstance(t, bool) or not isinstance(t, int) or t < least):
            raise ValueError(f"hydra.launcher.timeout_min = {t!r} is not allowed; allowed: the minutes a task may "
                             f"run, an integer >= {least}" + (" (0: no limit)" if least == 0 else ""))
        super().__init__(**params)

    def run_batch(self, jobs: List[List[str]], first_idx: int, singleton_state: Dict[type, Singleton]) -> List[JobReturn]:
        return _run_batch(self, jobs, first_idx, singleton_state)

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import submitit

        from wmr_exp import sweep

        assert self.config is not None
        assert len(job_overrides) > 0
        if self._EXECUTOR == "slurm":
            import shutil

            missing = [c for c in ("sbatch", "srun") if shutil.which(c) is None]
            if missing:  # submitit's own error came as an internal failure, with its trace
                from wmr_exp.validate import ConfigError

                raise ConfigError("hydra/launcher", "submitit_slurm", "",
                                  f"hydra/launcher=submitit_slurm needs SLURM's {' and '.join(missing)} on PATH, "
                                  f"which this machine has not; allowed: a cluster's login node, or "
                                  f"hydra/launcher=submitit_local to try the sweep here")
        params = self.params
        init_params = {"folder": self.params["submitit_folder"]}
        specific_init_keys = {"max_num_timeout"}
        init_params.update(**{f"{self._EXECUTOR}_{x}": y for x, y in params.items() if x in specific_init_keys})
        init_keys = specific_init_keys | {"submitit_folder"}
        executor = submitit.AutoExecutor(cluster=self._EXECUTOR, **init_params)
        baseparams = set(OmegaConf.structured(BaseQueueConf).keys())
        params = {x if x in baseparams else f"{self._EXECUTOR}_{x}": y for x, y in params.items() if x not in init_keys}
        executor.update_parameters(**params)
        log.info(f"Submitit '{self._EXECUTOR}' sweep output dir : {self.config.hydra.sweep.dir}")
        sweep_dir = Path(str(self.config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        if "mode" in self.config.hydra.sweep:
            os.chmod(sweep_dir, mode=int(str(self.config.hydra.sweep.mode), 8))
        for idx, overrides in enumerate(job_overrides):
            log.info(f"\t#{initial_job_idx + idx} : {' '.join(filter_overrides(overrides))}")
        k, n = self.jobs_per_task, len(job_overrides)
        complete = self._complete(job_overrides, initial_job_idx)
        # a task whose jobs are all complete is not submitted: on a cluster each one would wait in
        # the queue and start Python only to find its run there (a complete job in a submitted
        # task is skipped by the task)
        groups = [g for g in (range(a, min(a + k, n)) for a in range(0, n, k)) if any(i not in complete for i in g)]
        submitted = {i for g in groups for i in g}
        done: Dict[int, JobReturn] = {}
        for i, (found, where) in complete.items():
            if i not in submitted:
                done[i] = JobReturn(overrides=list(job_overrides[i]), status=JobStatus.COMPLETED)
                done[i].return_value = sweep.skip(found, where, "not submitted")
        if complete:
            log.info(f"resume: {len(complete)} of {n} jobs complete; {len(groups)} task{'' if len(groups) == 1 else 's'} "
                     f"submitted")
        if not groups:
            return [done[i] for i in range(n)]
        if k > 1:
            log.info(f"{len(submitted)} jobs in {len(groups)} tasks of at most {k} (hydra.launcher.jobs_per_task), "
                     f"each a batch")
            jobs = executor.map_array(self.run_batch, [[list(job_overrides[i]) for i in g] for g in groups],
                                      [initial_job_idx + g[0] for g in groups], [Singleton.get_state()] * len(groups))
        else:
            job_params: List[Any] = []
            for (idx,) in groups:
                idx = initial_job_idx + idx
                job_params.append((list(job_overrides[idx - initial_job_idx]), "hydra.sweep.dir", idx,
                                   f"job_id_for_{idx}", Singleton.get_state()))
            jobs = executor.map_array(self, *zip(*job_params))
        settled = iter(settle(jobs, initial_job_idx, job_overrides, groups, sweep_dir))
        return [next(settled) if i in submitted else done[i] for i in range(n)]

    def _complete(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Dict[int, Any]:
        """With ``resume=true``: the jobs whose run is complete, by index in ``job_overrides``:
        (what :func:`wmr_exp.sweep.complete_run` found, the job's directory), each job composed
        here as its task would compose it."""
        from hydra_plugins.wmr_exp_batch.job import job_dir, task_config
        from omegaconf import open_dict

        from wmr_exp import sweep

        if not self.config.get("resume") and not any(str(o).lstrip("+~").startswith("resume=")
                                                     for overrides in job_overrides for o in overrides):
            return {}
        from wmr_exp.compose_cache import SweepConfigCache

        # jobs that differ in values derived from one composition (the loader itself, which the
        # tasks receive, is left as it is)
        cache = SweepConfigCache(self.hydra_context.config_loader, keep=False)
        done: Dict[int, Any] = {}
        for i, overrides in enumerate(job_overrides):
            with cache.launching():
                cfg = cache.load_sweep_config(self.config, list(overrides))
            with open_dict(cfg):
                cfg.hydra.job.num = initial_job_idx + i
            job_cfg = task_config(cfg)
            if not job_cfg.get("resume"):
                continue
            try:
                found = sweep.complete_run(job_dir(cfg), job_cfg, cfg.hydra.sweep.dir)
            except Exception:  # noqa: BLE001  (a directory only its task can name: ${hydra.job.id}, ...)
                continue  # submitted: the task looks for its run itself
            if found is not None:
                done[i] = (found, job_dir(cfg))
        return done


class SettledLocalLauncher(_Settled, LocalLauncher):
    pass


class SettledSlurmLauncher(_Settled, SlurmLauncher):
    pass

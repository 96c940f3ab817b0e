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
"""

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, List, Sequence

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


@dataclass
class SettledSlurmQueueConf(SlurmQueueConf):
    _target_: str = "hydra_plugins.wmr_exp_batch.submitit_launchers.SettledSlurmLauncher"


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


def settle(jobs: Sequence[Any], first_idx: int, overrides: Sequence[Sequence[str]]) -> List[JobReturn]:
    """Every job's return, in order; a job that ended without one (submitit's
    UncompletedJobError) logged and returned as None, like a job whose run failed."""
    import submitit

    from wmr_exp.cli import signalled

    out = []
    for i, job in enumerate(jobs):
        if signalled() is not None and hasattr(job, "_results_timeout_s"):
            # submitit waits 15 s for a missing result (a slow shared file system); after an
            # interrupt the missing ones are the stopped tasks: one second each, not 15
            job._results_timeout_s = min(job._results_timeout_s, 1)
        try:
            out.append(job.results()[0])
        except submitit.core.utils.UncompletedJobError as exc:
            first = next((line for line in str(exc).splitlines() if line.strip()), type(exc).__name__)
            log.error(f"job #{first_idx + i} ({' '.join(filter_overrides(overrides[i]))}) ended without its "
                      f"result (killed?): {first}")
            ret = JobReturn(overrides=list(overrides[i]), status=JobStatus.COMPLETED)
            ret.return_value = None
            out.append(ret)
    return out


class _Settled:
    """The plugin's ``launch``, its returns collected by :func:`settle`."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import submitit

        assert self.config is not None
        assert len(job_overrides) > 0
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
        job_params: List[Any] = []
        for idx, overrides in enumerate(job_overrides):
            idx = initial_job_idx + idx
            log.info(f"\t#{idx} : {' '.join(filter_overrides(overrides))}")
            job_params.append((list(overrides), "hydra.sweep.dir", idx, f"job_id_for_{idx}", Singleton.get_state()))
        jobs = executor.map_array(self, *zip(*job_params))
        return settle(jobs, initial_job_idx, job_overrides)


class SettledLocalLauncher(_Settled, LocalLauncher):
    pass


class SettledSlurmLauncher(_Settled, SlurmLauncher):
    pass

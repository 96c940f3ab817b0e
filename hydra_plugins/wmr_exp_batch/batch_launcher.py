"""``hydra/launcher=batch``: a multirun whose jobs are simulated as vectorized batches in one
process, then written one by one through Hydra's usual job machinery (same run directories,
``.hydra/`` files and logs as the basic launcher).

    python -m wmr_exp -m seed='range(64)' hydra/launcher=batch

Jobs are grouped by structure (mode, horizon, dt, tolerances); each group is one compiled call
that runs its members in parallel (``hydra.launcher.threads``, default: all cores).  Every
member's results are bitwise identical to the same run done alone.  Runs of the MLP learner
(an external, Python-side controller) are batched too: one tick loop, the members' networks
evaluated and trained as batched tensors (:mod:`wmr_exp.external`).  Jobs whose scenario cannot
be built run as usual.
Job configs are composed once per shape (:mod:`wmr_exp.compose_cache`), not twice per job.
"""


import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.utils import JobReturn, configure_log, filter_overrides, run_job, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

log = logging.getLogger(__name__)


@dataclass
class BatchLauncherConf:
    _target_: str = "hydra_plugins.wmr_exp_batch.batch_launcher.BatchLauncher"
    threads: Optional[int] = None  # numba threads for the batch; null: all cores


ConfigStore.instance().store(group="hydra/launcher", name="batch", node=BatchLauncherConf)


class BatchLauncher(Launcher):
    def __init__(self, threads: Optional[int] = None) -> None:
        super().__init__()
        self.threads = threads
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
        from wmr_exp import app, validate
        from wmr_exp.batch import simulate_batch, structure_key
        from wmr_exp.engine import Scenario

        setup_globals()
        assert self.hydra_context is not None and self.config is not None and self.task_function is not None
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        log.info(f"Launching {len(job_overrides)} jobs as batches")
        if self.threads:
            import numba

            numba.set_num_threads(int(self.threads))

        configs, scenarios = [], []
        checked: dict = {}  # job index -> warnings of its validation (the run does not repeat it)
        for i, overrides in enumerate(job_overrides):
            idx = initial_job_idx + i
            cfg = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            with open_dict(cfg):
                cfg.hydra.job.id = idx
                cfg.hydra.job.num = idx
            configs.append(cfg)
            # what the job itself sees: the config without Hydra's node
            job_cfg = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
            found = validate.problems(job_cfg)
            if any(p.error for p in found):  # refused by the job itself, never simulated
                scenarios.append(None)
                continue
            checked[i] = [p.message for p in found]
            try:
                sc = Scenario.from_config(job_cfg)
                scenarios.append(sc)
            except Exception:  # reported by the job itself when it runs
                scenarios.append(None)

        groups: dict = {}
        for i, sc in enumerate(scenarios):
            if sc is not None:
                groups.setdefault(structure_key(sc), []).append(i)
        results: dict = {}
        for members in groups.values():
            log.info(f"\tbatch of {len(members)} simulations")
            t0 = time.perf_counter()
            for i, res in zip(members, simulate_batch([scenarios[i] for i in members])):
                results[i] = (scenarios[i], res)
            # the sweep's progress line counts written runs: say when the simulations are done
            log.info(f"\tbatch of {len(members)} simulated in {time.perf_counter() - t0:.1f} s; writing the run directories")

        runs: List[JobReturn] = []
        for i, (cfg, overrides) in enumerate(zip(configs, job_overrides)):
            log.info(f"\t#{initial_job_idx + i} : {' '.join(filter_overrides(overrides))}")
            pre = results.pop(i, None)
            task = (self.task_function if pre is None else
                    (lambda c, pre=pre, w=checked[i]: app.run(c, precomputed=pre, checked=w)))
            runs.append(run_job(hydra_context=self.hydra_context, task_function=task, config=cfg,
                                job_dir_key="hydra.sweep.dir", job_subdir_key="hydra.sweep.subdir"))
            configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        return runs

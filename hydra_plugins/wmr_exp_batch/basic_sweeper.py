"""``hydra/sweeper=basic`` for this project: Hydra's basic sweeper, whose check that every job of
a batch composes uses :mod:`wmr_exp.compose_cache`.  It is registered under Hydra's own name
``basic`` (after Hydra's registration, which it replaces), so every multirun and every preset
that picks another sweeper (Optuna) compose exactly as before.

The basic sweeper composes every job in the launching process before launching it, serially;
for a parallel launcher (joblib, submitit) that serial pass is the part that does not scale
(0.1-0.5 s a job).  Here jobs that differ only in values are checked by deriving their configs
from one composition per shape, with Hydra's own override code, so a bad value is still
refused before anything runs, with Hydra's message; where the launcher composes the jobs again
(basic, joblib), the check makes no config a job: it applies each job's values to one scratch
copy (``SweepConfigCache.check``).  With Hydra's basic (serial, in-process)
launcher, which composes each job once more before running it, the launcher's compositions
go through the same cache.  Sweeping, batching and launching are the basic sweeper's,
unchanged.
"""

import contextlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, List, Sequence

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper, BasicSweeperConf
from hydra.core.config_store import ConfigStore


@dataclass
class CachedBasicSweeperConf(BasicSweeperConf):
    _target_: str = "hydra_plugins.wmr_exp_batch.basic_sweeper.CachedBasicSweeper"


ConfigStore.instance().store(group="hydra/sweeper", name="basic", node=CachedBasicSweeperConf, provider="wmr_exp")


class CachedBasicSweeper(BasicSweeper):
    def setup(self, *, hydra_context, task_function, config) -> None:
        from hydra._internal.core_plugins.basic_launcher import BasicLauncher

        from wmr_exp.compose_cache import SweepConfigCache

        super().setup(hydra_context=hydra_context, task_function=task_function, config=config)
        if type(self.launcher) is BasicLauncher:
            # in-process launcher: its per-job composition is derived too.  keep=False: the
            # check derives every job before the launch, and holding all their configs until
            # then would grow with the sweep; a second derivation costs ~15 ms
            SweepConfigCache(hydra_context.config_loader, keep=False).install()

    def sweep(self, arguments: List[str]) -> Any:
        # a sweep refused before any job ran (a value its check refuses) leaves nothing behind:
        # the sweep directory it made holds only Hydra's multirun.yaml then
        sweep_dir = Path(str(self.config.hydra.sweep.dir)) if self.config is not None else None
        # (fresh: made for this sweep, by Hydra or as the command line reserved it)
        from wmr_exp.rundir import RESERVED

        fresh = sweep_dir is not None and (not sweep_dir.exists() or sweep_dir.resolve() in RESERVED)
        started = launched = False
        earlier = None  # the folder's multirun.yaml before this sweep (Hydra's sweep replaces it first)
        try:
            if sweep_dir is not None:  # refused while another sweep runs in the folder
                from wmr_exp.sweep import lock_sweep_dir

                lock_sweep_dir(sweep_dir)
                with contextlib.suppress(OSError):
                    stat = (sweep_dir / "multirun.yaml").stat()
                    earlier = ((sweep_dir / "multirun.yaml").read_bytes(), (stat.st_atime_ns, stat.st_mtime_ns))
            launch = self.launcher.launch

            def launching(*args, **kwargs):
                nonlocal launched
                launched = True
                return launch(*args, **kwargs)

            self.launcher.launch = launching
            started = True
            return super().sweep(arguments)
        except BaseException:
            if sweep_dir is not None:  # the sweep ends here, without the callback's end
                from wmr_exp.sweep import release_sweep_dir

                release_sweep_dir(sweep_dir)
            if started and not launched and not fresh and sweep_dir is not None:
                # refused before any job: the folder's last sweep is still the one before (its
                # multirun.yaml is what the aggregate counts the folder's jobs against)
                from wmr_exp.rundir import atomic_write_bytes

                with contextlib.suppress(OSError):
                    if earlier is not None:  # its time too: the aggregate counts the runs written since
                        atomic_write_bytes(sweep_dir / "multirun.yaml", earlier[0])
                        os.utime(sweep_dir / "multirun.yaml", ns=earlier[1])
                    else:
                        (sweep_dir / "multirun.yaml").unlink(missing_ok=True)
            if fresh and sweep_dir.is_dir() and {p.name for p in sweep_dir.iterdir()} <= {"multirun.yaml"}:
                from omegaconf import OmegaConf

                from wmr_exp.rundir import pattern_root, remove_empty_parents

                shutil.rmtree(sweep_dir, ignore_errors=True)
                # and the dated parents made for it (runs/multirun/<date>/; runs/multirun/ stays)
                root = pattern_root(str(OmegaConf.to_container(self.config.hydra.sweep, resolve=False)["dir"]))
                if root is not None:
                    remove_empty_parents(sweep_dir, root)
            raise

    @staticmethod
    def split_arguments(overrides, max_batch_size):
        # a sweep with no values (seed='range(0)', a glob that matches nothing) would launch no
        # job and end "ok" with no table; a range with step 0 raised out of Hydra's iterator
        from wmr_exp.validate import ConfigError

        for o in overrides:
            if o.is_sweep_override() and o.key_or_group == "experiment":
                # each job would run one preset's defaults once, not the preset's own sweep, in
                # the preset's fixed folder: nothing anyone means by it
                text = o.input_line.split("=", 1)[-1]
                raise ConfigError("experiment", text, "one preset a sweep",
                                  f"{o.input_line}: a sweep over presets runs each preset's defaults once, not "
                                  f"its sweep; allowed: one preset a command, python -m wmr_exp -m +experiment=NAME")
            if o.is_sweep_override() and o.is_discrete_sweep():
                key, text = o.get_key_element(), o.input_line.split("=", 1)[-1]
                try:
                    values = list(o.sweep_string_iterator())
                except Exception as exc:  # noqa: BLE001  (Hydra's own: range(0, 3, 0))
                    raise ConfigError(key, text, "a sweep with at least one value",
                                      f"{key}: the sweep {text} cannot be expanded ({exc}); allowed: a sweep "
                                      f"with at least one value") from None
                if not values:
                    raise ConfigError(key, text, "a sweep with at least one value",
                                      f"{key}: the sweep {text} has no values, so the multirun would launch "
                                      f"no job; allowed: a sweep with at least one value") from None
        return BasicSweeper.split_arguments(overrides, max_batch_size)

    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        from wmr_exp.compose_cache import SweepConfigCache

        assert self.hydra_context is not None and self.config is not None
        loader = self.hydra_context.config_loader
        cache = getattr(loader.load_sweep_config, "__self__", None)
        if not isinstance(cache, SweepConfigCache):  # launcher without the cache: check on our own
            cache = SweepConfigCache(loader, keep=False)
        for overrides in batch:
            cache.check(self.config, list(overrides))
        if self.overrides is not None and len(self.overrides) == 1:  # the batch is the whole sweep
            shared_subdir(cache, self.config, batch)
            refused_sweep(cache, self.config, batch)


#: what names each job's directory apart in any sweep (hydra.sweep.subdir)
_PER_JOB = ("hydra.job.num", "hydra.job.id", "hydra.job.override_dirname")


def shared_subdir(cache, master_config, jobs: Sequence[Sequence[str]]) -> None:
    """Refuse a hydra.sweep.subdir that gives the first two jobs one directory (``subdir=same``,
    or ``${seed}`` in a sweep of gains): the second job's run replaced the first's, and the sweep
    ended with a job "that left no run directory", which resume=true could not help.  A pattern
    with the job's number, id or overrides names every job apart and is not derived."""
    from hydra_plugins.wmr_exp_batch.job import job_dir
    from omegaconf import OmegaConf, open_dict

    from wmr_exp import validate

    if len(jobs) < 2:
        return
    raw = str(OmegaConf.to_container(master_config.hydra.sweep, resolve=False).get("subdir"))
    if any(k in raw for k in _PER_JOB):
        return
    dirs = []
    for num in (0, 1):
        cfg = cache._load(master_config, list(jobs[num]))
        with open_dict(cfg):
            cfg.hydra.job.id = cfg.hydra.job.num = num
        try:
            dirs.append(job_dir(cfg))
        except Exception:  # noqa: BLE001  (an interpolation only a running job resolves)
            return
    if dirs[0] == dirs[1]:
        allowed = "a pattern that names each job apart, e.g. ${hydra.job.num}_${hydra.job.override_dirname} (the default)"
        raise validate.ConfigError("hydra.sweep.subdir", raw, allowed,
                                   f"hydra.sweep.subdir = {raw} gives jobs 0 and 1 one directory ({dirs[0]}), so "
                                   f"one run would replace the other; allowed: {allowed}")


def refused_sweep(cache, master_config, jobs: Sequence[Sequence[str]]) -> None:
    """Refuse a sweep whose every job the run's validation refuses (a bad value that is not
    swept, ``-m seed=0,1 plant.m=-1``): one line before any job runs, not one failed run directory
    a job.  Jobs are validated in order until one passes, so a sweep whose first job passes pays one
    validation; a sweep with some refused jobs runs, each refused one recorded as a failed run.
    The first job's directory name is checked against the file system's limit here too (a long
    value names every job's directory: ``hydra.job.override_dirname``)."""
    from hydra_plugins.wmr_exp_batch.job import job_dir, task_config
    from omegaconf import OmegaConf, open_dict

    from wmr_exp import sweep, validate

    first = None
    for num, overrides in enumerate(jobs):
        cfg = cache._load(master_config, list(overrides))  # not kept: the launcher makes its own
        with open_dict(cfg):
            cfg.hydra.job.id = cfg.hydra.job.num = num
        if num == 0:
            _check_name_length(cfg)
        job_cfg = task_config(cfg)
        if job_cfg.get("resume") and sweep.complete_run(job_dir(cfg), job_cfg, cfg.hydra.sweep.dir) is not None:
            return  # a complete run the job skips: nothing of the sweep to refuse
        errors = [p for p in validate.problems(job_cfg, choices=OmegaConf.to_container(cfg.hydra.runtime.choices),
                                                 sources=cfg.hydra.runtime.config_sources) if p.error]
        if not errors:
            return
        first = first or errors[0]
    if first is not None:
        every = "the sweep's only job" if len(jobs) == 1 else f"every one of its {len(jobs)} jobs"
        raise validate.ConfigError(first.key, first.value, first.allowed,
                                   f"{first.message} (job 0; {every} is refused, so none was run)")


def _check_name_length(cfg) -> None:
    """OSError(ENAMETOOLONG) for a job directory with a name longer than the file system takes
    (the command line's one line for it, exit 2), before the launch instead of at the first job."""
    import errno
    import os

    from hydra_plugins.wmr_exp_batch.job import job_dir
    from wmr_exp.cli import name_max

    try:
        path = str(job_dir(cfg))
    except Exception:  # noqa: BLE001  (an interpolation only a running job resolves: Hydra makes it)
        return
    longest = max(path.split(os.sep), key=lambda n: len(os.fsencode(n)), default="")
    if len(os.fsencode(longest)) > name_max(path):
        raise OSError(errno.ENAMETOOLONG, os.strerror(errno.ENAMETOOLONG), path)

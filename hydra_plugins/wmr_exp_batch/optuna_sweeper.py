"""``hydra/sweeper=optuna`` for this project: the Optuna sweeper of hydra-optuna-sweeper, whose
settings are checked when it is made.  Optuna took ``n_trials=0`` and ended with a traceback
("No trials are completed yet"), and a ``direction`` of neither minimize nor maximize with its own;
here each is one line naming the key and its allowed values, before any trial runs.  Stored
under the plugin's own name, replacing the plugin's entry, and stored again by a search-path
plugin once Hydra's plugin scan is over (the scan executes every plugin module again, in path
order: see ``joblib_launcher.py``); sampling, trials and results are the plugin's, unchanged.
"""

import dataclasses
import logging
from typing import Any

from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.config_store import ConfigStore
from hydra.plugins.search_path_plugin import SearchPathPlugin
from hydra_plugins.hydra_optuna_sweeper.optuna_sweeper import OptunaSweeper

DIRECTIONS = ("minimize", "maximize")
log = logging.getLogger(__name__)

# optuna imports alembic, whose INFO lines ("setup plugin alembic.autogenerate.schemas", seven
# of them) reached every tune_pd sweep's log through Hydra's root handler
logging.getLogger("alembic").setLevel(logging.WARNING)

TARGET = "hydra_plugins.wmr_exp_batch.optuna_sweeper.CheckedOptunaSweeper"


def _register() -> None:
    """Store our entry, a subclass of the plugin's config class as the plugin's module holds it
    now: the scan executes that module again, with new classes (the sampler's among them), and
    a config typed with the earlier ones does not pickle (the batch launcher's writers pickle
    their jobs' returns)."""
    global CheckedOptunaSweeperConf
    from hydra_plugins.hydra_optuna_sweeper import config as plugin

    cls = dataclasses.make_dataclass("CheckedOptunaSweeperConf", [("_target_", str, dataclasses.field(default=TARGET))],
                                     bases=(plugin.OptunaSweeperConf,))
    cls.__module__ = __name__  # pickled by name, found here
    CheckedOptunaSweeperConf = cls
    ConfigStore.instance().store(group="hydra/sweeper", name="optuna", node=cls, provider="wmr_exp")


_register()


class CheckedOptunaRegistration(SearchPathPlugin):
    """Makes our ``optuna`` entry the last one; the search path itself is left as it is."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        _register()


def _count(key: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"hydra.sweeper.{key} = {value!r} is not allowed; allowed: an integer ≥ 1")


def check(*, direction: Any, n_trials: Any, n_jobs: Any, max_failure_rate: Any = 0.0, storage: Any = None) -> None:
    """One-line ValueError for a setting the Optuna sweeper cannot run with."""
    _count("n_trials", n_trials)
    _count("n_jobs", n_jobs)
    if isinstance(max_failure_rate, bool) or not isinstance(max_failure_rate, (int, float)) \
            or not 0.0 <= max_failure_rate <= 1.0:  # the plugin asserted it, with an empty message
        raise ValueError(f"hydra.sweeper.max_failure_rate = {max_failure_rate!r} is not allowed; allowed: a number "
                         f"in [0, 1] (the share of failed trials a batch may have)")
    if storage is not None:  # optuna 2.10's database storage does not run with SQLAlchemy 2
        raise ValueError(f"hydra.sweeper.storage = {storage!r} is not allowed; allowed: null (the study in memory; "
                         f"its results are in optimization_results.yaml)")
    names = [direction] if isinstance(direction, str) or not hasattr(direction, "__iter__") else list(direction)
    names = [getattr(d, "name", d) for d in names]
    if not names or any(d not in DIRECTIONS for d in names):
        raise ValueError(f"hydra.sweeper.direction = {direction!r} is not allowed; allowed: "
                         f"{' or '.join(DIRECTIONS)}, or a list of them (one per objective)")


class TrialFailed(RuntimeError):
    """A trial whose run failed (its job recorded it and returned no objective)."""


def _failed_trials(returns: list) -> list:
    """The project's jobs record a failed run and return None, so that other launchers' sweeps go
    on; to the Optuna plugin such a trial is a failure only if it raises: each is made a failed
    return whose error is the run's reason (from its summary.json), so that
    ``max_failure_rate`` applies and the plugin's log names the cause."""
    import json
    from pathlib import Path

    from hydra.core.utils import JobStatus
    from omegaconf import OmegaConf

    for ret in returns:
        if ret.status != JobStatus.COMPLETED or ret._return_value is not None:
            continue
        out = OmegaConf.select(ret.hydra_cfg, "hydra.runtime.output_dir") if ret.hydra_cfg is not None else None
        reason = "no summary.json"
        try:
            reason = json.loads((Path(str(out)) / "summary.json").read_text()).get("reason") or "failed"
        except (OSError, ValueError, TypeError):
            pass
        ret.status = JobStatus.FAILED
        ret._return_value = TrialFailed(f"trial {' '.join(ret.overrides or [])}: {reason}")
    return returns


class CheckedOptunaSweeper(OptunaSweeper):
    def __init__(self, **kwargs: Any) -> None:
        check(direction=kwargs.get("direction"), n_trials=kwargs.get("n_trials"), n_jobs=kwargs.get("n_jobs"),
              max_failure_rate=kwargs.get("max_failure_rate", 0.0), storage=kwargs.get("storage"))
        self._max_failure_rate = kwargs.get("max_failure_rate", 0.0)
        super().__init__(**kwargs)

    def setup(self, *, hydra_context: Any, task_function: Any, config: Any) -> None:
        super().setup(hydra_context=hydra_context, task_function=task_function, config=config)
        launcher = self.sweeper.launcher
        launch = launcher.launch
        launcher.launch = lambda overrides, initial_job_idx: _failed_trials(list(launch(overrides, initial_job_idx)))

    def sweep(self, arguments: Any) -> Any:
        from pathlib import Path

        from wmr_exp.cli import Stopped
        from wmr_exp.sweep import lock_sweep_dir, release_sweep_dir

        folder = Path(str(self.sweeper.config.hydra.sweep.dir))
        lock_sweep_dir(folder)  # refused while another sweep runs there
        try:
            return super().sweep(arguments)
        except TrialFailed as exc:  # more failed trials than max_failure_rate allows: the study stops
            why = (f"the study stopped at a failed trial (hydra.sweeper.max_failure_rate = "
                   f"{self._max_failure_rate}): {exc}")
        except ValueError as exc:
            if "No trials are completed yet" not in str(exc):
                release_sweep_dir(folder)  # the sweep ends here, without the callback's end
                raise
            why = "every trial of the study failed, so it has no best trial"
        except BaseException:
            release_sweep_dir(folder)
            raise
        log.error(why)
        # the table of the trials run so far, and the count of their failures (it raises, and
        # frees the folder); the trials the study never asked are no jobs lost
        from omegaconf import open_dict

        config = self.sweeper.config.copy()
        with open_dict(config):
            config.hydra.sweeper.n_trials = self.sweeper.job_idx
        self.sweeper.hydra_context.callbacks.on_multirun_end(config=config)
        raise Stopped(why)

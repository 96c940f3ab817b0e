"""Hydra's ``run_job`` (hydra-core 1.3) for the batch launcher's many short jobs, without its
repeated copies.

Hydra's ``run_job`` deep-copies a job's config twice and its Hydra node twice and writes the
three ``.hydra/*.yaml`` files with PyYAML's pure-Python emitter: ~35 ms a job, a third of what a
batched job costs to write.  `run_job` here does the same steps in the same order, with the same
files, logging, callbacks, working directory and ``JobReturn``, but

- takes the job's config without its Hydra node (``task_cfg``, made by `task_config` the way
  Hydra makes it) from the caller, which has validated that very copy;
- copies the Hydra node into ``HydraConfig`` once, not twice;
- returns the Hydra node that ``HydraConfig`` holds (read-only, replaced, never changed, by the
  next job) instead of a copy of it;
- writes the YAML files with OmegaConf's own dumper, emitting each section of a config once per
  distinct value (`YamlCache`): the same bytes as ``OmegaConf.to_yaml``.
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import Any, Optional

import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobRuntime, JobStatus, _flush_loggers, configure_log, env_override
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict, read_write
from omegaconf._utils import get_omega_conf_dumper


def task_config(config: DictConfig) -> DictConfig:
    """A job's config without its Hydra node: what Hydra's ``run_job`` makes by deep-copying the
    whole config and deleting the node, made without copying the node (the deep copy is handed
    a stand-in for it, which is then deleted)."""
    stand_in = DictConfig({})
    task_cfg = copy.deepcopy(config, {id(config._get_node("hydra")): stand_in})
    with read_write(task_cfg):
        with open_dict(task_cfg):
            del task_cfg["hydra"]
    return task_cfg


def job_dir(config: DictConfig) -> Path:
    """A multirun job's directory (hydra.sweep.dir / hydra.sweep.subdir) from its config, with
    ``hydra.job.id`` and ``num`` set as the launcher sets them."""
    return Path(str(OmegaConf.select(config, "hydra.sweep.dir"))) / str(OmegaConf.select(config, "hydra.sweep.subdir"))


class YamlCache:
    """``OmegaConf.to_yaml`` of many similar configs: the same bytes, with each section (a
    top-level entry, or an entry one level down under a top-level mapping) emitted once per
    distinct value.  A block mapping's entries are emitted one after the other, each in its
    place's indentation, so dumping ``{k: {k2: v}}`` and dropping its first line gives the
    section's bytes exactly; ``tests/test_batch_job.py`` checks the whole against
    ``OmegaConf.to_yaml`` for every preset."""

    def __init__(self, size: int = 4096) -> None:
        self._texts: dict = {}
        self._size = size

    def _dump(self, obj: Any) -> str:
        return yaml.dump(obj, default_flow_style=False, allow_unicode=True, sort_keys=False,
                         Dumper=get_omega_conf_dumper())

    def _section(self, path: tuple, value: Any) -> str:
        key = (path, repr(value))  # repr, not ==: 1, 1.0 and True are equal but dump differently
        text = self._texts.get(key)
        if text is None:
            obj = value
            for k in reversed(path):
                obj = {k: obj}
            if path[-1] is None:  # the head line of a top-level mapping
                text = self._dump({path[0]: {0: 0}}).split("\n", 1)[0] + "\n"
            else:
                text = self._dump(obj)
                if len(path) == 2:
                    text = text.split("\n", 1)[1]
            if len(self._texts) >= self._size:
                self._texts.clear()
            self._texts[key] = text
        return text

    def to_yaml(self, cfg: Any) -> str:
        container = OmegaConf.to_container(cfg, resolve=False, enum_to_str=True)
        if not isinstance(container, dict) or not container:
            return self._dump(container)
        out = []
        for k, v in container.items():
            if isinstance(v, dict) and v and isinstance(k, str):
                out.append(self._section((k, None), None))  # the line "k:"
                out.extend(self._section((k, k2), v2) for k2, v2 in v.items())
            else:
                out.append(self._section((k,), v))
        return "".join(out)


_YAML = YamlCache()


def _save(cfg: Any, filename: str, output_dir: Path) -> None:
    output_dir.mkdir(parents=True, exist_ok=True)
    with open(output_dir / filename, "w", encoding="utf-8") as f:
        f.write(_YAML.to_yaml(cfg))


def run_job(*, task_function: TaskFunction, config: DictConfig, task_cfg: DictConfig, job_dir_key: str,
            job_subdir_key: Optional[str], hydra_context: HydraContext) -> JobReturn:
    """Hydra 1.3's ``run_job(task_function, config, job_dir_key, job_subdir_key, hydra_context)``
    with the job's ``task_cfg`` (see the module docstring)."""
    callbacks = hydra_context.callbacks
    old_cwd = os.getcwd()
    orig_hydra_cfg = HydraConfig.instance().cfg
    HydraConfig.instance().set_config(config)  # the job's dir keys may interpolate ${hydra:...}
    output_dir = str(OmegaConf.select(config, job_dir_key))
    if job_subdir_key is not None:
        output_dir = os.path.join(output_dir, str(OmegaConf.select(config, job_subdir_key)))
    # the one change Hydra then makes, made in the job's config and in HydraConfig's copy of its
    # node (Hydra copies the node a second time instead)
    held = HydraConfig.instance().cfg.hydra  # type: ignore[union-attr]
    for node in (config.hydra, held):
        with read_write(node.runtime):
            with open_dict(node.runtime):
                node.runtime.output_dir = os.path.abspath(output_dir)
    _chdir = None
    started = False
    # absolute, for a clean-up after hydra.job.chdir=true has moved into the job's directory
    bare_dir = Path(os.path.abspath(output_dir))
    bare_below = Path(os.path.abspath(str(OmegaConf.select(config, job_dir_key))))
    try:
        ret = JobReturn()
        ret.cfg = task_cfg
        hydra_cfg = HydraConfig.instance().cfg
        assert isinstance(hydra_cfg, DictConfig)
        ret.hydra_cfg = hydra_cfg
        overrides = OmegaConf.to_container(config.hydra.overrides.task)
        assert isinstance(overrides, list)
        ret.overrides = overrides
        Path(output_dir).mkdir(parents=True, exist_ok=True)
        # version_base 1.3 (the project's): no chdir unless hydra.job.chdir=true
        _chdir = bool(hydra_cfg.hydra.job.chdir)
        if _chdir:
            os.chdir(output_dir)
            ret.working_dir = output_dir
        else:
            ret.working_dir = os.getcwd()
        configure_log(config.hydra.job_logging, config.hydra.verbose)
        if config.hydra.output_subdir is not None:
            hydra_output = Path(config.hydra.runtime.output_dir) / Path(config.hydra.output_subdir)
            _save(task_cfg, "config.yaml", hydra_output)
            _save(hydra_cfg, "hydra.yaml", hydra_output)
            _save(config.hydra.overrides.task, "overrides.yaml", hydra_output)
        with env_override(hydra_cfg.hydra.job.env_set):
            callbacks.on_job_start(config=config, task_function=task_function)
            try:
                started = True
                ret.return_value = task_function(task_cfg)
                ret.status = JobStatus.COMPLETED
            except Exception as e:
                ret.return_value = e
                ret.status = JobStatus.FAILED
        ret.task_name = JobRuntime.instance().get("name")
        _flush_loggers()
        callbacks.on_job_end(config=config, job_return=ret)
        return ret
    except BaseException:
        if not started:  # a signal while the job's directory was being made: no bare directory stays
            from wmr_exp.rundir import discard_if_bare

            discard_if_bare(bare_dir, below=bare_below)
        raise
    finally:
        HydraConfig.instance().cfg = orig_hydra_cfg
        if _chdir:
            os.chdir(old_cwd)

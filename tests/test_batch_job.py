"""The batch launcher's job runner (hydra_plugins/wmr_exp_batch/job.py) against Hydra's own:
the same task config node by node, the same YAML bytes, the same job directories."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from conftest import same_nodes
from hydra_plugins.wmr_exp_batch.job import YamlCache, task_config
from wmr_exp.app import CONF_DIR

PRESETS = sorted(p.stem for p in (Path(CONF_DIR) / "experiment").glob("*.yaml"))
CASES = [[], ["controller=mlp_actor_critic"], ["controller=pd", "seed=3", "disturbance=random"],
         *[[f"+experiment={p}"] for p in PRESETS]]


@pytest.fixture(scope="module")
def composed():
    import wmr_exp.app  # noqa: F401  (registers the schemas)

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        yield [compose("config", overrides=o, return_hydra_config=True) for o in CASES]


def _hydra_task_config(config: DictConfig) -> DictConfig:
    """What hydra.core.utils.run_job hands the task."""
    task_cfg = copy.deepcopy(config)
    with read_write(task_cfg):
        with open_dict(task_cfg):
            del task_cfg["hydra"]
    return task_cfg


def test_task_config_is_hydras_node_by_node(composed):
    for cfg in composed:
        ours, hydras = task_config(cfg), _hydra_task_config(cfg)
        same_nodes(ours, hydras)
        assert ours._get_parent() is None and OmegaConf.is_struct(ours)
        assert "hydra" in cfg  # the job's own config keeps its node


def test_yaml_cache_writes_omegaconfs_bytes(composed):
    cache = YamlCache()
    for _ in range(2):  # the second pass is served from the cache
        for cfg in composed:
            for part in (cfg, cfg.hydra, task_config(cfg), cfg.hydra.overrides.task):
                assert cache.to_yaml(part) == OmegaConf.to_yaml(part)
    # values equal under == but written differently, a long string folded at its depth, odd keys
    for value in (1, 1.0, True, "1", "true", None, [1, 2], {}, "x " * 60, "a: b"):
        c = OmegaConf.create({"top": {"k": value, "other": 2}, "flat": value, "key: odd": {"n": value}})
        assert cache.to_yaml(c) == OmegaConf.to_yaml(c), value
    assert cache.to_yaml(OmegaConf.create({})) == OmegaConf.to_yaml(OmegaConf.create({}))
    assert cache.to_yaml(OmegaConf.create([1, "2"])) == OmegaConf.to_yaml(OmegaConf.create([1, "2"]))


def test_batch_jobs_write_the_basic_launchers_files(tmp_path):
    """The same sweep through Hydra's basic launcher and the batch launcher: the same
    .hydra/config.yaml and overrides.yaml bytes, and hydra.yaml the same but for the launcher."""
    dirs = {}
    for launcher in ("basic", "batch"):
        sweep = tmp_path / launcher
        p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1", "controller.kc=2", "sim.T=0.2",
                            f"hydra/launcher={launcher}", f"hydra.sweep.dir={sweep}", "logging.progress=0"],
                           capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        dirs[launcher] = sorted(d for d in sweep.iterdir() if d.is_dir())
    assert [d.name for d in dirs["basic"]] == [d.name for d in dirs["batch"]] and len(dirs["basic"]) == 2
    for a, b in zip(dirs["basic"], dirs["batch"]):
        for name in ("config.yaml", "overrides.yaml"):
            assert (a / ".hydra" / name).read_bytes() == (b / ".hydra" / name).read_bytes(), name
        ha, hb = (yaml.safe_load((d / ".hydra" / "hydra.yaml").read_text())["hydra"] for d in (a, b))
        for h, d in ((ha, a), (hb, b)):
            assert h["runtime"]["output_dir"] == str(d)
            assert h["job"]["num"] == int(d.name.split("_")[0])
            for key in ("launcher", "sweep"):
                h.pop(key)
            h["runtime"].pop("output_dir")
            h["runtime"]["choices"].pop("hydra/launcher")
            h["overrides"].pop("hydra")  # hydra/launcher=..., hydra.sweep.dir=...
        assert ha == hb
        assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())


def test_a_signal_while_a_jobs_directory_is_made_leaves_no_directory(composed, tmp_path, monkeypatch):
    """SIGTERM to the batch launcher reached a forked writer inside run_job, after it made the
    job's directory, app.log and part of .hydra/ but before the run: a bare directory stayed
    (resume ran it again, the aggregate counted it failed).  It is removed; a job that ran
    keeps its directory."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import HydraContext

    from hydra_plugins.wmr_exp_batch import job
    from wmr_exp.interrupts import Interrupted

    cfg = copy.deepcopy(composed[0])
    with open_dict(cfg):
        cfg.hydra.sweep.dir = str(tmp_path / "sweep")
        cfg.hydra.sweep.subdir = "0_job"
        cfg.hydra.job.num = cfg.hydra.job.id = 0
    context = HydraContext(config_loader=None, callbacks=type("NoCallbacks", (), {
        "on_job_start": lambda self, **kw: None, "on_job_end": lambda self, **kw: None})())
    real, calls = job._save, []

    def save(c, filename, output_dir):
        real(c, filename, output_dir)
        calls.append(filename)
        if filename == "hydra.yaml":  # the signal, between two of Hydra's files
            raise Interrupted(15)

    def run_job():
        return job.run_job(task_function=lambda c: 1.0, config=cfg, task_cfg=task_config(cfg),
                           job_dir_key="hydra.sweep.dir", job_subdir_key="hydra.sweep.subdir", hydra_context=context)

    previous = HydraConfig.instance().cfg
    HydraConfig.instance().set_config(cfg)
    try:
        monkeypatch.setattr(job, "_save", save)
        with pytest.raises(Interrupted):
            run_job()
        assert calls == ["config.yaml", "hydra.yaml"] and not (tmp_path / "sweep" / "0_job").exists()
        monkeypatch.setattr(job, "_save", real)
        ret = run_job()
        assert ret.return_value == 1.0 and (tmp_path / "sweep" / "0_job" / ".hydra" / "overrides.yaml").is_file()
        # hydra.job.chdir=true and a relative sweep directory (the default's): the clean-up,
        # after the chdir into the job's directory, looked for the relative path there
        monkeypatch.chdir(tmp_path)
        with read_write(cfg.hydra.job), read_write(cfg.hydra.sweep):
            cfg.hydra.job.chdir = True
            cfg.hydra.sweep.dir = "rel"
        HydraConfig.instance().set_config(cfg)
        monkeypatch.setattr(job, "_save", save)
        with pytest.raises(Interrupted):
            run_job()
        assert Path.cwd() == tmp_path and not (tmp_path / "rel" / "0_job").exists()
    finally:  # the other tests see no Hydra job (run() would take its directory for theirs)
        HydraConfig.instance().cfg = previous

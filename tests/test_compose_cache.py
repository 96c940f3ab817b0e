"""The batch launcher's compose cache gives exactly the configs Hydra composes itself."""

from __future__ import annotations

import pytest
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import ConfigCompositionException
from hydra.types import RunMode
from omegaconf import OmegaConf

import wmr_exp.schema  # noqa: F401
from wmr_exp.app import CONF_DIR
from wmr_exp.compose_cache import SweepConfigCache


@pytest.fixture
def loader():
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("config", overrides=["hydra/launcher=batch", "sim.T=1"],
                                           run_mode=RunMode.MULTIRUN)
        yield loader, master


def real(loader, master, overrides):
    return type(loader).load_sweep_config(loader, master, list(overrides))


JOBS = [
    ["seed=0", "controller.kc=10.0"],
    ["seed=1", "controller.kc=2.5"],
    ["seed=7", "controller.kc=3"],  # an int into a float field: converted as Hydra converts it
    ["seed=2", "controller=pd"],  # another group choice: composed, not derived
    ["seed=3", "controller=pd"],
    ["seed=4", "controller.xi=[5,7]"],  # another shape
    ["seed=5", "controller.xi=[1,2.5]"],
    ["disturbance=random", "seed=1"],
    ["disturbance=random", "seed=2"],
    ["seed=9", "+extra_key=1"],  # an addition (the same in every job of its shape)
    ["seed=10", "+extra_key=1"],
    ["controller=pd", "seed=1", "+experiment=paper_comparison"],  # a preset: its group choice is fixed
    ["controller=pd", "seed=2", "+experiment=paper_comparison"],
    ["controller=lqr", "seed=2", "+experiment=paper_comparison"],
    ["seed=11", "+extra_key=2"],  # another added value: composed
]


def test_derived_configs_equal_hydras_own_composition(loader):
    loader, master = loader
    cache = SweepConfigCache(loader)
    for job in JOBS:
        try:
            want = OmegaConf.to_yaml(real(loader, master, job))
        except ConfigCompositionException as exc:
            with pytest.raises(ConfigCompositionException, match=str(exc)[:40]):
                cache.load_sweep_config(master, job)
            continue
        got = OmegaConf.to_yaml(cache.load_sweep_config(master, job))
        assert got == want, job
    # one composition per shape and group choice; the rest derived
    assert (cache.composed, cache.derived) == (8, 7)


def test_rejected_value_reads_as_hydras_message(loader):
    loader, master = loader
    cache = SweepConfigCache(loader)
    cache.load_sweep_config(master, ["controller.kc=1.0"])
    with pytest.raises(ConfigCompositionException) as mine:
        cache.load_sweep_config(master, ["controller.kc=abc"])
    with pytest.raises(ConfigCompositionException) as hydras:
        real(loader, master, ["controller.kc=abc"])
    assert str(mine.value) == str(hydras.value)


def test_legality_check_and_launch_share_one_composition(loader):
    loader, master = loader
    cache = SweepConfigCache(loader).install()
    jobs = [[f"seed={i}"] for i in range(6)]
    for job in jobs:  # the sweeper's check
        loader.load_sweep_config(master, job)
    first = [loader.load_sweep_config(master, job) for job in jobs]  # the launcher
    assert (cache.composed, cache.derived) == (1, 5)
    assert [int(c.seed) for c in first] == list(range(6))
    assert first[3].hydra.overrides.task == ["seed=3"]
    assert first[3].hydra.job.override_dirname == "seed=3"


def test_multiruns_check_their_jobs_through_the_cache():
    from hydra import compose

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", return_hydra_config=True)
        optuna = compose(config_name="config", overrides=["+experiment=tune_pd"], return_hydra_config=True)
    assert cfg.hydra.sweeper._target_.endswith("basic_sweeper.CachedBasicSweeper")
    assert "optuna" in optuna.hydra.sweeper._target_  # presets choosing another sweeper keep it


COUNT_COMPOSITIONS = """
import sys
from hydra._internal.config_loader_impl import ConfigLoaderImpl
real, n = ConfigLoaderImpl.load_sweep_config, []
def counted(self, *a, **k):
    n.append(1)
    return real(self, *a, **k)
ConfigLoaderImpl.load_sweep_config = counted
from wmr_exp import app
sys.argv = ["wmr_exp", "-m", "seed=0,1,2,3", "sim.T=0.05", "logging.timeseries=false", "logging.mcap=false",
            "hydra.sweep.dir=" + sys.argv[1]]
try:
    app.main()
finally:
    print("compositions", len(n))
"""


def test_basic_launcher_composes_once_per_shape(tmp_path):
    """Hydra's serial launcher composes every job again before running it; with the sweeper's
    cache installed, a 4-seed sweep is composed once (the check's first job) and the rest
    derived, with the same run directories as always."""
    import os
    import subprocess
    import sys

    from conftest import ROOT

    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, "-c", COUNT_COMPOSITIONS, str(tmp_path)], capture_output=True, text=True,
                       cwd=ROOT, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "compositions 1" in p.stdout, p.stdout
    seeds = sorted(int(OmegaConf.load(f).seed) for f in tmp_path.glob("*/.hydra/config.yaml"))
    assert seeds == [0, 1, 2, 3]
    assert len(list(tmp_path.glob("*/summary.json"))) == 4

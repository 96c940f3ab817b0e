"""Config composition: every group option composes; bad overrides fail at compose time."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from hydra.errors import ConfigCompositionException
from omegaconf.errors import ConfigKeyError, ValidationError

from conftest import ROOT, make_cfg

GROUPS = ["plant", "disturbance", "trajectory", "controller", "sim", "logging"]


def options(group):
    return sorted(p.stem for p in (ROOT / "conf" / group).glob("*.yaml"))


@pytest.mark.parametrize("group,option", [(g, o) for g in GROUPS for o in options(g)])
def test_every_option_composes(group, option):
    cfg = make_cfg(f"{group}={option}")
    node = cfg[group]
    if "name" in node:
        assert str(getattr(node.name, "value", node.name)) == option


def test_group_options_are_the_conf_files_and_every_schema_is_used():
    """A group's options (what --help lists and glob(*) sweeps) are its conf files; the schemas
    they build on are in group schema, each the base of some option."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from wmr_exp.app import CONF_DIR
    from wmr_exp.schema import SCHEMA_GROUP, SCHEMAS

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        for group in [*GROUPS, "experiment", "ablation"]:
            assert sorted(loader.get_group_options(group)) == options(group), group
        assert sorted(loader.get_group_options(SCHEMA_GROUP)) == sorted(SCHEMAS)
    used = {line.strip()[len("- /schema/"):-len("@_here_")] for f in (ROOT / "conf").rglob("*.yaml")
            for line in f.read_text().splitlines() if line.strip().startswith("- /schema/")}
    assert used == set(SCHEMAS)


def test_fixed_key_names():
    cfg = make_cfg()
    assert (cfg.plant.m, cfg.plant.I, cfg.plant.b, cfg.plant.r) == (4.5, 2.7, 0.1, 0.05)
    assert cfg.sim.T == 20.0 and cfg.seed == 0
    assert list(cfg.controller.Wc0) == [10.0, 1.0, 20.0]


@pytest.mark.parametrize(
    "override,exc",
    [
        ("plant.m=abc", ValidationError),
        ("controller.kc=abc", ValidationError),
        ("controller.kc2=1", ConfigKeyError),
        ("plant.input_matrix=sideways", ValidationError),
        ("sim.mode=fast", ValidationError),
    ],
)
def test_bad_values_fail_at_compose(override, exc):
    with pytest.raises((ConfigCompositionException, exc)):
        make_cfg(override)


def test_unknown_option_fails_at_compose():
    with pytest.raises(Exception, match="nope"):
        make_cfg("controller=nope")


def test_pd_has_no_learner_keys():
    with pytest.raises((ConfigCompositionException, ConfigKeyError)):
        make_cfg("controller=pd", "controller.kc=3")


@pytest.mark.parametrize("override,needle", [("controller=nope", "nope"), ("plant.m=abc", "plant.m")])
def test_cli_bad_override_exits_nonzero(override, needle, tmp_path):
    p = subprocess.run([sys.executable, "-m", "wmr_exp", override, f"hydra.run.dir={tmp_path}/r"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert p.returncode != 0
    assert needle in p.stderr
    assert not (Path(tmp_path) / "r" / "summary.json").exists()

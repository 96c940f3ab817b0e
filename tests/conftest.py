"""Shared fixtures: compose configs with Hydra's compose API, run on short horizons."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

import wmr_exp.schema  # noqa: F401  (registers the structured configs)
from wmr_exp.app import CONF_DIR

ROOT = Path(__file__).resolve().parent.parent


def make_cfg(*overrides: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


@pytest.fixture
def cfg_factory():
    return make_cfg

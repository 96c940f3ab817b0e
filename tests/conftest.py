"""Shared fixtures: compose configs with Hydra's compose API, run on short horizons."""

from __future__ import annotations

import os
from pathlib import Path

# The tests exercise numba's JIT whatever the developer has built; tests/test_aot.py builds and
# checks the ahead-of-time engine on its own (set before any kernel is called).
os.environ.setdefault("WMR_EXP_AOT", "0")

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


def same_nodes(a, b, path: str = "") -> None:
    """Assert two OmegaConf trees are equal node for node: types, metadata (ref and object
    types, flags, keys), parents, key order and values as their repr (1, 1.0 and True differ)."""
    from omegaconf import DictConfig, ListConfig

    assert type(a) is type(b), path
    assert a._metadata == b._metadata, path
    if isinstance(a, DictConfig):
        assert list(a.keys()) == list(b.keys()), path
        for k in a.keys():
            x, y = a._get_node(k), b._get_node(k)
            assert x._get_parent() is a and y._get_parent() is b, path
            same_nodes(x, y, f"{path}.{k}")
    elif isinstance(a, ListConfig):
        assert len(a) == len(b), path
        for i in range(len(a)):
            same_nodes(a._get_node(i), b._get_node(i), f"{path}[{i}]")
    else:
        assert repr(a._value()) == repr(b._value()), path

"""Batched simulation: each member equals the same run done alone; failures stay isolated."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd

from conftest import make_cfg
from wmr_exp.app import run
from wmr_exp.batch import simulate_batch
from wmr_exp.engine import Scenario, simulate


def scenarios(*overrides_per_member):
    return [Scenario.from_config(make_cfg(*o)) for o in overrides_per_member]


def test_members_equal_solo_runs_and_divergence_is_isolated():
    members = [("disturbance=random", f"seed={s}", "sim.T=2") for s in range(3)]
    members += [("controller.kc=25", "controller.xi=[4.0,12.0]", "sim.T=2"),
                ("controller=actor_critic", "sim.T=2", "plant.mismatch.m=1.3"),
                ("sim.T=2", "controller.c1=500", "sim.bound=50")]  # diverges
    scs = scenarios(*members)
    batch = simulate_batch(scs)
    for sc, b in zip(scs, batch):
        solo = simulate(sc)
        assert b.status == solo.status and b.reason == solo.reason
        assert b.signals.shape == solo.signals.shape
        assert b.signals.tobytes() == solo.signals.tobytes()  # bitwise, hence within 1e-9
    assert [r.status for r in batch] == ["ok"] * 5 + ["diverged"]
    assert "bound" in batch[-1].reason


def test_sampled_members_equal_solo_runs():
    scs = scenarios(*[("sim=sampled", "controller=pd", "sim.T=1", f"controller.kp=[{k},{k}]") for k in (2, 5, 9)])
    for sc, b in zip(scs, simulate_batch(scs)):
        assert b.signals.tobytes() == simulate(sc).signals.tobytes()


def test_batch_launcher_writes_the_same_run_directories(tmp_path):
    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1", "disturbance=random", "sim.T=1",
                        "hydra/launcher=batch", f"hydra.sweep.dir={sweep}"], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    for seed in (0, 1):
        job = next(sweep.glob(f"*seed={seed},*"))
        assert (job / ".hydra" / "config.yaml").exists()
        solo = tmp_path / f"solo{seed}"
        run(make_cfg(f"seed={seed}", "disturbance=random", "sim.T=1"), solo)
        a, b = pd.read_csv(job / "metrics.csv"), pd.read_csv(solo / "metrics.csv")
        np.testing.assert_array_equal(a.select_dtypes("number").to_numpy(), b.select_dtypes("number").to_numpy())


def test_batch_launcher_keeps_each_jobs_warnings(tmp_path):
    """The launcher's validation stands for the run's own: its warnings reach summary.json."""
    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "controller.xi=[0.3,0.3],[5.0,5.0]", "sim.T=0.5",
                        "hydra/launcher=batch", f"hydra.sweep.dir={sweep}"], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    weak = json.loads(next(sweep.glob("*0.3*")).joinpath("summary.json").read_text())
    strong = json.loads(next(sweep.glob("*5.0*")).joinpath("summary.json").read_text())
    solo = run(make_cfg("controller.xi=[0.3,0.3]", "sim.T=0.5"), tmp_path / "solo")
    assert weak["warnings"] == solo["warnings"] and any("Theorem 2" in w or "0.5" in w for w in weak["warnings"])
    assert strong["warnings"] == []

"""Reliability: bad input fails in one line with status 2 and leaves nothing behind; random valid
configs run or fail cleanly; divergence and interrupts finalize the run directory; SIGKILL never
leaves a half-written file; the same config and seed give the same bytes."""

from __future__ import annotations

import json
import os
import pickle
import signal
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import ROOT, make_cfg
from wmr_exp import app, interrupts, rundir, validate
from wmr_exp.engine import Scenario
from wmr_exp.engine import simulate as engine_simulate
from wmr_exp.interrupts import REPEAT, Guard, Interrupted
from wmr_exp.metrics import ERRORS

SHORT = "sim.T=0.05"


def cli(capsys, args, run_dir):
    """The command line in-process: exit status, stdout, stderr (the same code path as
    ``python -m wmr_exp``; the subprocess test below checks the equivalence)."""
    argv = ["wmr_exp", *args, f"hydra.run.dir={run_dir}"]
    with mock.patch.object(sys, "argv", argv), pytest.raises(SystemExit) as exc:
        app.main()
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def subprocess_cli(args, run_dir, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "wmr_exp", *args, f"hydra.run.dir={run_dir}"],
                          capture_output=True, text=True, timeout=300, cwd=run_dir.parent,
                          env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}, **kw)


# ---- bad input ------------------------------------------------------------------------------------
# (overrides, the key the one line must name)
BAD = [
    (["plant.m=-1"], "plant.m"),
    (["plant.m=0"], "plant.m"),
    (["plant.m=abc"], "plant.m"),
    (["plant.m=null"], "plant.m"),
    (["plant.m=[1"], "plant.m"),
    (["plant.m=${oops}"], "plant.m"),
    (["plant.I=-2.7"], "plant.I"),
    (["plant.b=0"], "plant.b"),
    (["plant.r=nan"], "plant.r"),
    (["plant.r=inf"], "plant.r"),
    (["plant.tau_max=-1"], "plant.tau_max"),
    (["plant.mismatch.m=0"], "plant.mismatch.m"),
    (["plant.noise.pose=-0.1"], "plant.noise.pose"),
    (["plant.input_matrix=sideways"], "plant.input_matrix"),
    (["plant=foo"], "plant"),
    (["controller=nope"], "controller"),
    (["contoller=pd"], "contoller"),
    (["controller.kc2=1"], "controller.kc2"),
    (["+foo=1"], "foo"),
    (["+controller.bar=2"], "controller.bar"),
    (["controller=pd", "controller.kc=3"], "controller.kc"),
    (["controller.c1=0"], "controller.c1"),
    (["controller.c2=-4"], "controller.c2"),
    (["controller.c3=nan"], "controller.c3"),
    (["controller.xi=[10.0]"], "controller.xi"),
    (["controller.xi=[10.0,-1.0]"], "controller.xi"),
    (["controller.observer=maybe"], "controller.observer"),
    (["controller.observer.xi=3"], "controller.observer is a single value, it has no key 'xi'"),
    (["controller.xi=3"], "controller.xi: takes a list"),
    (["controller.Q=[[1.0,2.0],[2.0,1.0]]"], "controller.Q"),  # indefinite
    (["controller.Q=[[5.0,1.0],[0.0,5.0]]"], "controller.Q"),  # not symmetric
    (["controller.Q=[[1e300,0.0],[0.0,1.0]]"], "controller.Q"),  # ill-conditioned
    (["controller.R=[[1.0]]"], "controller.R"),
    (["controller.R=[[0.0,0.0],[0.0,1.0]]"], "controller.R"),
    (["controller.kc=0"], "controller.kc"),
    (["controller.ka1=-50"], "controller.ka1"),
    (["controller.sigma=-0.005"], "controller.sigma"),
    (["controller.kappa=0"], "controller.kappa"),
    (["controller.Wc0=[10.0,1.0]"], "controller.Wc0"),
    (["controller.reset_below=5000"], "controller.reset_below"),
    (["controller.extrapolation.n=20"], "controller.extrapolation.n"),
    (["controller=mlp_actor_critic", "controller.extrapolation.extent=[1e-300,1e-300]"], "controller.extrapolation.extent"),
    (["controller=mlp_actor_critic", "controller.lr_warmup=-5"], "controller.lr_warmup"),
    (["controller=mlp_actor_critic", "controller.prior=[-10.0,0.0,-20.0]"], "controller.prior"),  # not definite
    (["controller=mlp_actor_critic", "controller.prior=[1.0,5.0,1.0]"], "controller.prior"),  # indefinite
    (["controller.name=../../elsewhere"], "controller.name"),
    ([f"controller.name={'a' * 101}"], "controller.name"),  # names a directory: at most 100 characters
    (["controller=pd", "controller.kp=[5.0,-1.0]"], "controller.kp"),
    (["controller=pd", "controller.t_filter=0"], "controller.t_filter"),
    (["sim.T=0"], "sim.T"),
    (["sim.T=-5"], "sim.T"),
    (["sim.T=1.0001"], "sim.T"),  # not a whole number of output periods
    (["sim.T=1e12"], "sim.T"),  # the signals would not fit in memory
    (["sim.T=1e300"], "sim.T"),  # and the numbers in the message stay readable
    (["sim.dt=0"], "sim.dt"),
    (["sim.dt=2", "sim.T=1"], "sim.dt"),
    (["sim.rtol=0"], "sim.rtol"),
    (["sim.atol=-1e-10"], "sim.atol"),
    (["sim.h_min=0.01"], "sim.h_min"),
    (["sim.bound=100"], "sim.bound"),  # below Γ(0) = 2000 I
    (["sim.max_steps=0"], "sim.max_steps"),
    (["sim.q0=[1.0,1.0]"], "sim.q0"),
    (["sim.q0_spread=[0.5,-0.1,0.0]"], "sim.q0_spread"),
    (["sim.q0_spread=[0.5,0.1]"], "sim.q0_spread"),
    (["sim.q0_spread=[0.0,0.0,1000.0]"], "sim.q0_spread"),  # a heading beyond ±π is the same heading
    (["sim.bound=2500", "sim.q0_spread=[3000.0,0.0,0.0]"], "sim.bound"),  # the farthest pose drawn
    (["controller=lqr", "sim.eta0=[1.0,0.0]", "sim.bound=5"], "sim.bound"),  # the observer's ζ(0) = −Ξη(0)
    # the PD filter starts at e_η(0) = −η_d(0) (|v_d(0)| = 2.3): the run 'diverged' at t = 0
    (["controller=pd", "sim.bound=2.1"], "sim.bound"),
    (["sim.mode=fast"], "sim.mode"),
    (["seed=-1"], "seed"),
    (["seed=1.5"], "seed"),
    (["seed=9007199254740992"], "seed"),  # 2^53: the noise stream's key would repeat seed 0's
    (["trajectory.v_r=-0.5"], "trajectory.v_r"),
    (["trajectory.v_r=0"], "trajectory.v_r"),
    (["trajectory.name=varying", "trajectory.a_v=0.6"], "trajectory.a_v"),
    (["trajectory.name=figure8", "trajectory.period=0"], "trajectory.period"),
    (["trajectory.name=spiral"], "trajectory.name"),
    (["disturbance.profiles=[pepper]"], "disturbance.profiles"),
    (["disturbance=paper", "disturbance.profiles=[step]"], "disturbance.profiles"),
    (["disturbance.random.n_modes=0"], "disturbance.random.n_modes"),
    (["disturbance.impulse.width=0"], "disturbance.impulse.width"),
    (["disturbance=impulse", "disturbance.impulse.width=1e-300"], "disturbance.impulse.width"),  # t_on + width = t_on
    (["disturbance.fast.frequency=-5"], "disturbance.fast.frequency"),
    # more integrator steps than sim.max_steps: the run could only diverge, after minutes
    (["disturbance=fast", "disturbance.fast.frequency=1e12", "sim.T=0.2"], "disturbance.fast.frequency"),
    (["disturbance=random", "disturbance.random.cutoff=1e12"], "disturbance.random.cutoff"),
    (["disturbance.paper.carrier=1e15"], "disturbance.paper.carrier"),
    (["disturbance.step.amplitude=[0.3]"], "disturbance.step.amplitude"),
    (["logging.decimation=0"], "logging.decimation"),
    # numbers of keys with no rule of their own (a user's) are finite too, in lists as well
    (["+vars.k=nan"], "vars.k = nan"),
    (["+vars.k=[1.0,nan]"], "vars.k = [1.0, nan]"),
    (["+vars.k=[[1.0,2.0],[inf,1.0]]"], "vars.k = [[1.0, 2.0], [inf, 1.0]]"),
    # the model modules' own checks, run by the validator through the scenario build
    (["controller.kind=mlp"], "controller.kind"),
    (["plant.noise.pose=0.01"], "plant.noise"),  # needs sim=sampled
    (["trajectory.name=line", "trajectory.w_r=0.3"], "trajectory.w_r"),
    (["disturbance=step", "disturbance.step.t_on=5", "disturbance.step.t_off=2"], "disturbance.step.t_off"),
    # the schemas are not options of their groups (group schema), nor options on their own
    (["controller=base_pd"], "controller/base_pd"),
    (["controller=pd_schema"], "actor_critic_plus, lqr"),
    (["schema=pd"], "schema: group schema holds the typed schemas that the options of the other groups build "
                    "on; it is not a choice; allowed: an option of controller, disturbance,"),
    (["+schema=pd"], "schema=pd: group schema holds the typed schemas"),
    (["controller.name=???"], "controller.name has no value"),  # a required value left unset
    # a plant or controller named after another option of its group (the name labels tables)
    (["plant.name=textbook"], "plant.name = textbook is not allowed; allowed: a name of this plant's own (it is "
                              "plant=paper; 'textbook' is the option plant=textbook"),
    (["controller=actor_critic", "controller.name=lqr"], "controller.name"),
    # a number for a group (Hydra raises a bare ValueError that names no key)
    (["controller=5"], "controller=5: a config group takes an option's name, not a number; available "
                       "options in 'controller': actor_critic,"),
    (["disturbance=2.5"], "available options in 'disturbance': bias,"),
    # sizes and counts beyond one machine (they crashed the run or hung it), and integers that
    # overflowed the engine's
    (["controller=actor_critic_plus", "controller.extrapolation.n=1000000"], "controller.extrapolation.n"),
    (["controller=mlp_actor_critic", "controller.critic.width=1000000"], "controller.critic.width"),
    (["controller=mlp_actor_critic", "controller.actor.depth=1000000"], "controller.actor.depth"),
    (["controller=mlp_actor_critic", "controller.updates=1000000"], "controller.updates"),
    (["controller=mlp_actor_critic", "controller.prior_steps=100000000"], "controller.prior_steps"),
    (["sim.max_steps=100000000000000000000"], "sim.max_steps"),
    (["logging.decimation=100000000000000000000"], "logging.decimation"),
    (["logging.scene_period=1e300"], "logging.scene_period"),
    # another law under this option's name (ran LQR labelled actor_critic, or failed on a key)
    (["controller=actor_critic", "controller.kind=lqr"], "controller.kind = lqr is not allowed; allowed: actor_critic"),
    (["controller=actor_critic", "controller.kind=pd"], "controller.kind"),
    (["disturbance=sum", "disturbance.profiles=[]"], "disturbance.profiles"),
    # a group with no default option, chosen without its + (Hydra's line named neither)
    (["experiment=ablation"], "Group experiment has no default option: add one with a +, +experiment=NAME; "
                              "available options in 'experiment': ablation,"),
    (["ablation=frozen"], "+ablation=NAME; available options in 'ablation': frozen, full,"),
]

#: bad sweeps: (command line after -m, what the one line says)
BAD_SWEEPS = [
    # each job would run one preset's defaults once, in the preset's fixed folder
    (["+experiment=ablation,gains_cost"], "+experiment=ablation,gains_cost: a sweep over presets runs each preset's "
                                          "defaults once, not its sweep; allowed: one preset a command"),
    (["+experiment=glob(*)"], "+experiment=glob(*): a sweep over presets"),
    # a key of the swept options that the default option lacks: Hydra composes the default first
    # (the line listed the default's keys only, as if kp were a typo)
    (["controller=pd,pd_tuned", "controller.kp=[1,1]"],
     "controller.kp: a key of controller pd, pd_tuned but not of the default controller option, which Hydra "
     "composes before the sweep controller=pd,pd_tuned picks each job's; ++controller.kp=[1,1] sets it in every job"),
    (["controller=pd,lqr", "controller.kp=[1,1]"], "controller.kp: a key of controller pd but not of the default "
     "controller option, which Hydra composes before the sweep controller=pd,lqr picks each job's; ++controller.kp=[1,1] "
     "sets it in every job (the jobs of lqr, without the key, are then refused)"),
    # a key no swept option has is a typo, with its "did you mean"; a key the default has and a swept
    # option lacks is that option's own job's error (the keys listed are that option's)
    # one directory for two jobs: one run replaced the other, and resume=true could not help
    (["seed=0,1", "hydra.sweep.subdir=same"], "hydra.sweep.subdir = same gives jobs 0 and 1 one directory ("),
    (["controller.c1=1,2", "hydra.sweep.subdir=s${seed}"], "hydra.sweep.subdir = s${seed} gives jobs 0 and 1 one "),
    # (suggested from, and listed with, the swept options' keys: the default's kc and kappa were)
    (["controller=pd,lqr", "controller.kcc=1"], "controller.kcc: unknown key; allowed: a key of controller pd, lqr "
                                                "(the options the sweep controller=pd,lqr picks): Q, R, c1, "),
    (["controller=pd,lqr", "controller.kpp=[1,1]"], "controller.kpp: unknown key (did you mean controller.kp?); "
                                                    "allowed: a key of controller pd, lqr"),
    (["controller=actor_critic,pd", "controller.kc=20"], "controller.kc: unknown key; allowed: Q, R, c1, c2, c3, "
                                                         "exploration, feedforward, kd, kind, kp"),
]


def test_a_key_of_the_free_vars_mapping_is_added_with_a_plus(tmp_path, capsys):
    """vars holds free scalars: a key it does not hold yet is added (+vars.x=1), which the line
    says (it said "allowed: a key of the schema", and vars has none)."""
    code, _, err = cli(capsys, ["vars.x=1", SHORT], tmp_path / "run")
    assert code == 2 and err.strip().splitlines()[-1] == (
        "wmr_exp: error: vars.x: unknown key; allowed: a key added with +vars.x=VALUE (vars has no key 'x' to set)")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("args,line", BAD_SWEEPS, ids=[" ".join(a) for a, _ in BAD_SWEEPS])
def test_bad_sweeps_are_one_line_exit_2_and_leave_nothing(args, line, tmp_path, capsys):
    code, out, err = cli(capsys, ["-m", SHORT, *args, f"hydra.sweep.dir={tmp_path / 'sweep'}"], tmp_path / "run")
    lines = [ln for ln in err.splitlines() if "error" in ln]
    assert code == 2 and len(lines) == 1 and lines[0].startswith(f"wmr_exp: error: {line}"), err
    assert not (tmp_path / "sweep").exists() and "Traceback" not in err + out
    import threading

    # no progress line left running (it went on logging into the next tests' output)
    assert not [t for t in threading.enumerate() if t.name == "sweep-progress" and t.is_alive()]


def test_enough_bad_inputs():
    assert len(BAD) >= 30


@pytest.mark.parametrize("args,key", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_one_line_exit_2(args, key, tmp_path, capsys):
    run_dir = tmp_path / "run"
    code, out, err = cli(capsys, [SHORT, *args], run_dir)
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("wmr_exp: error: ") and key in lines[0], lines[0]
    assert len(lines[0]) < 400, lines[0]  # one readable line (no 300-digit numbers)
    assert "Traceback" not in err + out
    assert not run_dir.exists(), sorted(p.name for p in run_dir.rglob("*"))


def test_an_unknown_option_names_the_options(tmp_path, capsys):
    code, _, err = cli(capsys, [SHORT, "controller=nope"], tmp_path / "run")
    assert code == 2 and err.strip() == ("wmr_exp: error: Could not find 'controller/nope'; available options in "
                                         "'controller': actor_critic, actor_critic_plus, lqr, mlp_actor_critic, pd, "
                                         "pd_tuned"), err  # without Hydra's "In 'base_config': "


@pytest.mark.parametrize("args,line", [
    (["seed=0,1"], "seed=0,1: a comma-separated value is a sweep, which needs -m (--multirun): python -m wmr_exp -m "
                   "seed=0,1 ...; a list is seed=[0,1], a string seed='0,1'"),
    (["controller=pd,lqr"], "controller=pd,lqr: a comma-separated value is a sweep, which needs -m (--multirun): "
                            "python -m wmr_exp -m controller=pd,lqr ..."),
])
def test_a_sweep_without_multirun_says_to_add_m(args, line, tmp_path, capsys):
    """Hydra's 'Ambiguous value' error lists three remedies; its first line alone (the one line
    the command line kept) named none, and a forgotten -m is the usual cause."""
    code, _, err = cli(capsys, [SHORT, *args], tmp_path / "run")
    assert code == 2 and err.strip() == f"wmr_exp: error: {line}", err


@pytest.mark.parametrize("args,allowed", [
    (["plant.m=abc"], "; allowed: a finite number > 0 (mass m [kg])"),
    (["seed=abc"], "; allowed: an integer in [0, 9007199254740991]"),
    (["controller=pd", "controller.kp=[a,1]"], "; allowed: a list of 2 entries, each a finite number ≥ 0"),
    (["logging.mcap=maybe"], "; allowed: true or false"),
])
def test_a_value_of_the_wrong_type_says_what_the_key_takes(args, allowed, tmp_path, capsys):
    """Hydra's type errors name the key and the type; the line adds what the key takes."""
    code, _, err = cli(capsys, [SHORT, *args], tmp_path / "run")
    assert code == 2 and allowed in err.strip(), err


@pytest.mark.parametrize("args,key", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_the_validator_refuses_what_the_command_line_refuses(args, key, capsys):
    assert validate.main([SHORT, *args]) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines and all(line.startswith("wmr_exp: ") for line in lines) and key in err, err


@pytest.mark.parametrize("args,key", [(["plant.m=-1"], "plant.m"), (["controller.kc2=1"], "controller.kc2"),
                                      (["controller=nope"], "controller"), (["controller=base_pd"], "pd_tuned"),
                                      # Hydra merges a list of options: its error dumped a schema
                                      (["controller=[pd,lqr]"], "-m controller=pd,lqr")])
def test_bad_input_subprocess(args, key, tmp_path):
    """The real command line behaves like the in-process one: status 2, one line, nothing left."""
    run_dir = tmp_path / "run"
    p = subprocess_cli([SHORT, *args], run_dir)
    assert p.returncode == 2, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in p.stderr + p.stdout, p.stderr
    assert not run_dir.exists()


@pytest.mark.parametrize("args,key", [
    (["plant.m=abc,1"], "plant.m"), (["controller=1,pd"], "controller=1,pd"),
    # a sweep that expands to no job (it ended "ok" with no table) or not at all (a traceback)
    (["seed=range(0)"], "seed: the sweep range(0) has no values"),
    (["seed=range(5,1)", "hydra/launcher=batch"], "seed: the sweep range(5,1) has no values"),
    (["controller=glob(zzz*)"], "controller: the sweep glob(zzz*) has no values"),
    (["seed=range(0,3,0)"], "seed: the sweep range(0,3,0) cannot be expanded"),
    # the Optuna sweeper's settings (Optuna ended n_trials=0 with a traceback, after the sweep)
    (["+experiment=tune_pd", "hydra.sweeper.n_trials=0"], "hydra.sweeper.n_trials = 0 is not allowed"),
    (["+experiment=tune_pd", "hydra.sweeper.direction=up"], "hydra.sweeper.direction = 'up' is not allowed"),
    # the plugin asserted these (an empty error line; a traceback after the study's set-up)
    (["+experiment=tune_pd", "hydra.sweeper.max_failure_rate=2"], "hydra.sweeper.max_failure_rate = 2.0 is not allowed"),
    (["+experiment=tune_pd", "hydra.sweeper.storage=sqlite:///x.db"], "hydra.sweeper.storage = 'sqlite:///x.db' is not"),
    # a launcher's settings
    (["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=0"], "hydra.launcher.timeout_min = 0 is not allowed")])
def test_refused_multirun_leaves_no_sweep_directory(args, key, tmp_path):
    """A sweep whose check refuses a job before any ran: one line, status 2, and the sweep
    directory it made (Hydra's multirun.yaml only) is gone; an existing one stays."""
    for sweep_dir in (tmp_path / "new", tmp_path / "old"):
        if sweep_dir.name == "old":
            sweep_dir.mkdir()
        p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", SHORT, *args, f"hydra.sweep.dir={sweep_dir}"],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert p.returncode == 2, p.stderr
        errors = [line for line in p.stderr.splitlines() if "error" in line]
        assert len(errors) == 1 and key in errors[0] and "Traceback" not in p.stderr, p.stderr
        assert sweep_dir.exists() == (sweep_dir.name == "old")


def test_a_run_directory_name_too_long_is_bad_input_in_one_line(tmp_path):
    # a sweep over a long value names each job's directory after it: the file system refused it
    # at the first job ([Errno 36] File name too long, "the run directory could not be written", exit 1)
    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", SHORT, "seed=0,1", f"+vars.x={'a' * 300}",
                        f"hydra.sweep.dir={sweep}"], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("wmr_exp: error: a run directory's name is ") and "hydra.sweep.subdir" in last, last
    assert "Launching" not in p.stderr + p.stdout  # refused before the launch (it was at the first job)
    assert not sweep.exists()


@pytest.mark.parametrize("args", [["hydra.run.dir="], ["hydra.run.dir= "], ["-m", "seed=0,1", "hydra.sweep.dir="],
                                  ["-m", "seed=0,1", "hydra.sweep.subdir="]])
def test_an_empty_run_or_sweep_directory_is_refused_before_anything_is_written(args, tmp_path):
    """Hydra takes an empty directory for the current one: the run's files and .hydra/ landed in
    the user's working directory (an empty subdir: every job in the sweep directory itself)."""
    key = args[-1].split("=")[0]
    extra = [f"hydra.sweep.dir={tmp_path / 'sweep'}"] if key == "hydra.sweep.subdir" else []
    p = subprocess.run([sys.executable, "-m", "wmr_exp", *args, SHORT, *extra], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"wmr_exp: error: {key} = '") and "allowed: a directory" in lines[0], \
        p.stderr
    assert list(tmp_path.iterdir()) == []


def test_multirun_with_cfg_is_bad_input(tmp_path):
    """Hydra refuses -m with --cfg (a bare ValueError): one line that says what to do, status 2."""
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "--cfg", "job", "controller=pd",
                        f"hydra.sweep.dir={tmp_path / 'sweep'}"], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2, p.stderr
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "drop -m" in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / "sweep").exists()


@pytest.mark.parametrize("how", [{"WMR_EXP_DEBUG": "1"}, "hydra.verbose=true"])
def test_verbosity_adds_the_traceback(how, tmp_path, capsys):
    args = ["plant.m=-1", SHORT] + ([how] if isinstance(how, str) else [])
    with mock.patch.dict(os.environ, how if isinstance(how, dict) else {}):
        code, _, err = cli(capsys, args, tmp_path / "run")
    assert code == 2 and "Traceback" in err and err.strip().splitlines()[-1].startswith("wmr_exp: error: plant.m")


def test_refused_run_with_the_default_directory_leaves_no_empty_date_folder(tmp_path):
    """runs/<date>/<time>_.../ of a refused run goes, and so does runs/<date>/ if that leaves it
    empty; the pattern's fixed part (runs/) stays, and so does a date folder holding runs."""
    from wmr_exp.rundir import pattern_root

    assert pattern_root("runs/${now:%Y-%m-%d}/${now:%H-%M-%S}_x") == Path("runs")
    assert pattern_root("out/exp_${seed}") == Path("out") and pattern_root("${oc.env:SCRATCH}/r") == Path(".")
    assert pattern_root("/data/my_run") is None  # a directory the user named: only it is removed
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "plant.m=-1", SHORT], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path, env=env)
    assert p.returncode == 2, p.stderr
    assert [e.name for e in tmp_path.iterdir()] == ["runs"] and not any((tmp_path / "runs").iterdir())
    day = tmp_path / "runs" / "2000-01-01"
    (day / "kept_run").mkdir(parents=True)
    user = tmp_path / "mine"
    user.mkdir()
    for args in (["hydra.run.dir=runs/2000-01-01/${now:%H-%M-%S}_refused"], [f"hydra.run.dir={user}/run"]):
        p = subprocess.run([sys.executable, "-m", "wmr_exp", "plant.m=-1", SHORT, *args], capture_output=True,
                           text=True, timeout=300, cwd=tmp_path, env=env)
        assert p.returncode == 2, p.stderr
    assert [e.name for e in day.iterdir()] == ["kept_run"] and user.is_dir() and not any(user.iterdir())


def test_bad_value_leaves_existing_results_alone(tmp_path, capsys):
    """A refused run never deletes a directory that holds more than Hydra's pre-run files."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "notes.txt").write_text("keep")
    code, _, _ = cli(capsys, ["plant.m=-1", SHORT], run_dir)
    assert code == 2 and (run_dir / "notes.txt").read_text() == "keep"


def test_validate_on_its_own():
    assert validate.validate(make_cfg()) == []
    assert validate.validate(make_cfg("controller.Q=[[10,0],[0,10]]")) == []  # ints are numbers too
    with pytest.raises(validate.ConfigError, match=r"^controller\.kc = -1\.0 is not allowed; allowed: "):
        validate.validate(make_cfg("controller.kc=-1"))
    found = validate.problems(make_cfg("plant.m=-1", "controller.kc=0", "sim.dt=0"))
    assert [p.key for p in found] == ["plant.m", "controller.kc", "sim.dt"]


def test_validate_module_cli(capsys):
    assert validate.main(["controller=pd"]) == 0
    assert validate.main(["plant.r=-1"]) == 2
    assert "plant.r = -1.0" in capsys.readouterr().err
    assert validate.main(["--help"]) == 0 and capsys.readouterr().out.startswith("usage: python -m wmr_exp.validate")
    # what the run refuses before writing anything, the check refuses too
    assert validate.main(["hydra.run.dir="]) == 2
    assert "hydra.run.dir = '' is not allowed" in capsys.readouterr().err


@pytest.mark.parametrize("group,option", [(g, p.stem) for g in ("plant", "disturbance", "trajectory", "controller",
                                                                 "sim", "logging")
                                          for p in sorted((ROOT / "conf" / g).glob("*.yaml"))])
def test_every_shipped_option_is_valid(group, option):
    assert not [p.message for p in validate.problems(make_cfg(f"{group}={option}")) if p.error]


def test_every_value_has_a_range():
    """Every leaf of every shipped config has a rule (a new key must get one here)."""
    rules = set(validate.RULES)
    enums_and_flags = {"plant.input_matrix", "plant.model", "disturbance.profiles", "trajectory.name",
                       "controller.kind", "controller.observer", "controller.feedforward", "controller.exploration",
                       "controller.freeze", "sim.mode", "logging.mcap", "logging.timeseries", "plant.payload.known",
                       "logging.background", "logging.fsync"}
    for controller in ("actor_critic", "pd", "lqr"):
        cfg = make_cfg(f"controller={controller}")
        leaves = {k for k, _ in validate._leaves(cfg)}
        assert leaves - rules - enums_and_flags == set()


def test_grid_rule_matches_the_engine():
    """A horizon the validator accepts is exactly the engine's output grid end."""
    for T, dt in [(0.3, 0.1), (20.0, 0.005), (1.0, 0.001), (7.0, 0.7)]:
        cfg = make_cfg(f"sim.T={T}", f"sim.dt={dt}")
        validate.validate(cfg)
        sc = Scenario.from_config(cfg)
        assert abs((sc.n_samples - 1) * sc.dt - T) <= 1e-9 * T
    # the bare engine path refuses a horizon off the grid as run() does (it ran to 2.005 s)
    with pytest.raises(validate.ConfigError, match=r"^sim\.T = 2\.004 is not allowed; allowed: a whole multiple of sim\.dt"):
        Scenario.from_config(make_cfg("sim.T=2.004"))


def test_theorem2_is_a_warning(tmp_path, capsys):
    run_dir = tmp_path / "run"
    code, out, err = cli(capsys, ["controller.xi=[0.3,10.0]", SHORT], run_dir)
    assert code == 0, err
    assert "Theorem 2" in out + err and "controller.xi" in out + err
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "ok" and len(s["warnings"]) == 1 and "λmin(Ξ) > 0.5" in s["warnings"][0]
    # the condition only concerns the observer (whose gain then has no effect at all)
    assert validate.validate(make_cfg("controller.xi=[0.3,10.0]", "controller.observer=false")) == [
        "controller.xi = [0.3, 10.0] has no effect in this run: controller.observer is false"]


@pytest.mark.parametrize("args, warning", [
    (["disturbance.step.t_on=3"], "disturbance.step.t_on = 3.0 has no effect in this run: disturbance.profiles = "
                                  "[paper] does not include step"),
    (["disturbance=sum", "disturbance.random.amplitude=[0.1,0.1]"],
     "disturbance.random.amplitude = [0.1, 0.1] has no effect in this run: disturbance.profiles = [paper, step] does "
     "not include random"),
    (["trajectory=figure8", "trajectory.v_r=0.7"], "trajectory.v_r = 0.7 has no effect in this run: trajectory.name = "
                                                   "figure8 does not use it"),
    (["trajectory.size=3"], "trajectory.size = 3.0 has no effect in this run: trajectory.name = circle does not use it"),
    (["controller=pd", "controller.xi=[5,5]"], "controller.xi = [5.0, 5.0] has no effect in this run: "
                                               "controller.observer is false"),
    (["controller.exploration=false", "controller.t_explore=4"],
     "controller.t_explore = 4.0 has no effect in this run: controller.exploration is false"),
    (["controller.gamma_max=100"], "controller.gamma_max = 100.0 has no effect in this run: controller.forgetting is 0 "
                                   "(Γ_max bounds the forgetting)"),
    (["controller.extrapolation.extent=2"], "controller.extrapolation.extent = 2.0 has no effect in this run: "
                                            "controller.extrapolation.n is 0"),
    (["plant.baumgarte=2"], "plant.baumgarte = 2.0 has no effect in this run: plant.model = reduced (it is the "
                            "lagrangian model's)")])
def test_a_value_the_run_does_not_read_is_warned_about(args, warning):
    """A key of a section the chosen options do not read was accepted silently: a sweep over it
    gave equal runs under different names."""
    assert validate.validate(make_cfg(*args)) == [warning]


def test_a_value_the_chosen_option_sets_is_not_the_users_and_is_not_warned_about():
    """actor_critic_plus sets extrapolation.gain = 5; with extrapolation.n=0 that gain has no
    effect, but the user did not set it (Hydra's choices name the option).  The MLP learner
    reads its extrapolation.extent with n = 0 too (its prior fit and V_err grid)."""
    choices = {"controller": "actor_critic_plus"}
    assert validate.validate(make_cfg("controller=actor_critic_plus", "controller.extrapolation.n=0"),
                             choices=choices) == []
    assert validate.validate(make_cfg("controller=actor_critic_plus", "controller.extrapolation.n=0",
                                      "controller.extrapolation.gain=3"), choices=choices) == [
        "controller.extrapolation.gain = 3.0 has no effect in this run: controller.extrapolation.n is 0"]
    assert validate.validate(make_cfg("controller=mlp_actor_critic", "controller.extrapolation.n=0",
                                      "controller.extrapolation.extent=[0.5,0.5]")) == []


def test_a_sweep_subdir_pattern_is_resolved_per_job_not_refused():
    """${hydra.job.override_dirname} is empty in a preset's multirun config (its values come from
    hydra.sweeper.params) and names every job: it was refused as an empty directory."""
    from hydra import compose, initialize_config_dir
    from hydra.types import RunMode

    from wmr_exp.app import CONF_DIR

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        ok = compose(config_name="config", overrides=["+experiment=ablation",
                                                      "hydra.sweep.subdir=${hydra.job.override_dirname}"],
                     return_hydra_config=True)
        empty = compose(config_name="config", overrides=["hydra.sweep.subdir="], return_hydra_config=True)
    rundir.check_directories(ok, RunMode.MULTIRUN)
    with pytest.raises(validate.ConfigError, match="hydra.sweep.subdir = '' is not allowed"):
        rundir.check_directories(empty, RunMode.MULTIRUN)


@pytest.mark.parametrize("group", ["plant", "disturbance", "trajectory", "controller", "ablation"])
def test_no_option_sets_a_value_its_run_does_not_read(group):
    options = sorted(p.stem for p in (ROOT / "conf" / group).glob("*.yaml"))
    assert options
    for option in options:
        found = validate.problems(make_cfg(f"+ablation={option}" if group == "ablation" else f"{group}={option}"))
        assert not [p.message for p in found if "has no effect" in p.message], option
    # the same value as the default is no change, wherever it is
    assert validate.validate(make_cfg("disturbance.step.t_on=5.0", "trajectory.size=2")) == []


def test_a_run_that_keeps_no_signals_is_warned_about():
    """Both signal files off: valid (a sweep of indices), but the report cannot use the run."""
    w = validate.validate(make_cfg("logging.timeseries=false", "logging.mcap=false"))
    assert len(w) == 1 and "keeps no signals" in w[0] and "wmr_exp.report skips it" in w[0], w
    assert validate.validate(make_cfg("logging.mcap=false")) == []
    assert validate.validate(make_cfg("logging.timeseries=false")) == []


def test_a_disturbance_switched_on_after_the_end_is_warned_about():
    """disturbance=step with its default t_on = 5 s in a 2 s run: a run without the disturbance,
    labelled with it."""
    w = validate.validate(make_cfg("disturbance=step", "sim.T=2"))
    assert w == ["disturbance.step.t_on = 5 s is not before sim.T = 2 s: the step profile never acts in this run"]
    assert validate.validate(make_cfg("disturbance=step", "sim.T=6")) == []
    w = validate.validate(make_cfg("disturbance=sum", "disturbance.profiles=[paper,impulse]", "sim.T=8"))
    assert len(w) == 1 and w[0].startswith("disturbance.impulse.t_on = 8 s"), w
    assert validate.validate(make_cfg("disturbance=paper", "sim.T=2")) == []


# ---- property-based: random configs ---------------------------------------------------------------------
def _spd(lo, hi):
    return st.tuples(st.floats(lo, hi), st.floats(lo, hi), st.floats(-0.9, 0.9)).map(
        lambda t: f"[[{t[0]!r},{t[2] * (t[0] * t[1]) ** 0.5!r}],[{t[2] * (t[0] * t[1]) ** 0.5!r},{t[1]!r}]]")


def _pair(lo, hi):
    return st.tuples(st.floats(lo, hi), st.floats(lo, hi)).map(lambda t: f"[{t[0]!r},{t[1]!r}]")


@st.composite
def valid_overrides(draw):
    ctrl = draw(st.sampled_from(["actor_critic", "pd", "lqr"]))
    dt = draw(st.sampled_from([0.002, 0.005, 0.01, 0.02]))
    k = draw(st.integers(1, 20))
    ov = [f"controller={ctrl}", f"sim={draw(st.sampled_from(['continuous', 'sampled']))}", f"sim.dt={dt}",
          f"sim.T={k * dt!r}", f"seed={draw(st.integers(0, 2**31))}",
          f"disturbance={draw(st.sampled_from(['paper', 'none', 'step', 'bias', 'random', 'impulse', 'fast', 'sum']))}",
          f"plant={draw(st.sampled_from(['paper', 'textbook']))}",
          f"plant.m={draw(st.floats(0.5, 20))!r}", f"plant.I={draw(st.floats(0.2, 10))!r}",
          f"plant.b={draw(st.floats(0.05, 0.5))!r}", f"plant.r={draw(st.floats(0.02, 0.2))!r}",
          f"trajectory.v_r={draw(st.floats(0.1, 2))!r}", f"trajectory.w_r={draw(st.floats(-1, 1))!r}",
          f"controller.c1={draw(st.floats(0.1, 10))!r}", f"controller.c2={draw(st.floats(0.1, 10))!r}",
          f"controller.c3={draw(st.floats(0.1, 10))!r}", f"controller.xi={draw(_pair(0.6, 50))}",
          f"controller.Q={draw(_spd(0.1, 20))}", f"controller.R={draw(_spd(0.1, 5))}"]
    if ctrl == "actor_critic":
        ov += [f"controller.kc={draw(st.floats(0.1, 50))!r}", f"controller.ka1={draw(st.floats(1, 100))!r}",
               f"controller.ka2={draw(st.floats(0.1, 50))!r}", f"controller.sigma={draw(st.floats(1e-4, 0.1))!r}",
               f"controller.kappa={draw(st.floats(1, 5000))!r}"]
    if ctrl == "pd":
        ov += [f"controller.kp={draw(_pair(0, 20))}", f"controller.kd={draw(_pair(0, 1))}"]
    return ov


def _run_cleanly(overrides, out):
    """Either a one-line ConfigError naming a key, or a finished run directory."""
    try:
        cfg = make_cfg(*overrides)
    except Exception as exc:  # compose errors are Hydra's (covered by the CLI table)
        return "compose", str(exc)
    try:
        s = app.run(cfg, out)
    except validate.ConfigError as exc:
        assert "\n" not in str(exc) and not out.exists()
        return "refused", str(exc)
    assert s["status"] in ("ok", "diverged"), s
    m = pd.read_csv(out / "metrics.csv")
    assert list(m["error"]) == list(ERRORS) and (m["status"] == s["status"]).all()
    assert json.loads((out / "summary.json").read_text())["status"] == s["status"]
    return s["status"], s["reason"]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ov=valid_overrides())
def test_random_valid_configs_run(ov, tmp_path_factory):
    kind, why = _run_cleanly(ov, tmp_path_factory.mktemp("run") / "r")
    assert kind in ("ok", "diverged"), why


NASTY = st.sampled_from([float("nan"), float("inf"), -float("inf"), -1.0, 0.0, 1e-300, 1e300, 0.3, 2.0, 7.5])
NUMERIC_KEYS = ["plant.m", "plant.I", "plant.b", "plant.r", "plant.tau_max", "plant.mismatch.r",
                "controller.c1", "controller.c3", "controller.kc", "controller.ka1", "controller.sigma",
                "controller.kappa", "controller.t_explore", "controller.forgetting", "controller.gamma_max",
                "controller.reset_below", "trajectory.v_r", "trajectory.w_r", "sim.rtol", "sim.atol", "sim.h_min",
                "sim.bound", "disturbance.paper.scale", "disturbance.step.t_on"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(picks=st.lists(st.tuples(st.sampled_from(NUMERIC_KEYS), NASTY), min_size=1, max_size=3, unique_by=lambda t: t[0]),
       T=st.sampled_from([-1.0, 0.0, 0.02, 0.05, 0.0333]), dt=st.sampled_from([-0.01, 0.0, 0.005, 0.01, 1.0]))
def test_random_values_never_crash(picks, T, dt, tmp_path_factory):
    """Any values, sensible or not: a run or a one-line refusal naming an offending key."""
    ov = [f"{k}={v!r}" for k, v in picks] + [f"sim.T={T!r}", f"sim.dt={dt!r}"]
    kind, why = _run_cleanly(ov, tmp_path_factory.mktemp("run") / "r")
    if kind == "refused":
        assert any(k in why for k, _ in picks) or "sim.T" in why or "sim.dt" in why, (ov, why)


# ---- divergence ---------------------------------------------------------------------------------------------
def test_forced_divergence_is_finalized(tmp_path):
    """A PD loop sampled far too slowly for its gain grows without bound: status diverged at the
    time the state crosses sim.bound, files complete and finite."""
    s = app.run(make_cfg("controller=pd", "sim=sampled", "sim.dt=0.1", "controller.kp=[60.0,60.0]", "sim.T=5",
                         "sim.bound=1e3"), tmp_path)
    assert s["status"] == "diverged" and "divergence bound" in s["reason"] and "t = " in s["reason"]
    assert 0 < s["t_end"] < 5
    m = pd.read_csv(tmp_path / "metrics.csv")
    assert (m["status"] == "diverged").all() and np.isfinite(m[["ISE", "ITSE", "IAE", "ITAE"]].to_numpy()).all()
    ts = pd.read_parquet(tmp_path / "timeseries.parquet")
    assert ts["t"].iloc[-1] <= s["t_end"] + 1e-12 and np.isfinite(ts.to_numpy()).all()
    assert json.loads((tmp_path / "summary.json").read_text())["reason"] == s["reason"]


def test_a_run_that_blows_up_says_so_without_numpy_warnings(tmp_path):
    """A reference of size 1e200 overflows at t = 0: the run is diverged, and computing its
    indices and learner summary (inf, NaN) prints no RuntimeWarning on stderr."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        s = app.run(make_cfg("trajectory=figure8", "trajectory.size=1e200", "sim.T=0.02"), tmp_path)
    assert s["status"] == "diverged" and "non-finite" in s["reason"]


def test_tolerance_failure_is_a_divergence(tmp_path):
    """An integrator that cannot meet its tolerance (h_min too large for the stiff loop)."""
    s = app.run(make_cfg("sim.T=0.5", "sim.h_min=1e-3"), tmp_path)
    assert s["status"] == "diverged" and "tolerance" in s["reason"]
    assert len(pd.read_csv(tmp_path / "metrics.csv")) == 5


def test_multirun_continues_past_a_divergence(tmp_path):
    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "controller=pd", "sim=sampled", "sim.dt=0.1",
                        "controller.kp=[60.0,60.0],[5.0,5.0]", "sim.bound=1e3", "sim.T=2", f"hydra.sweep.dir={sweep}"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, p.stderr
    status = sorted(json.loads(f.read_text())["status"] for f in sweep.glob("*/summary.json"))
    assert status == ["diverged", "ok"]


# ---- interrupts ------------------------------------------------------------------------------------------
LONG = ["controller=pd", "sim=sampled", "sim.T=2000", "sim.dt=0.01", "logging.timeseries=false"]


def _start_long_run(run_dir):
    p = subprocess.Popen([sys.executable, "-m", "wmr_exp", *LONG, f"hydra.run.dir={run_dir}"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=run_dir.parent,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    deadline = time.monotonic() + 240
    for line in p.stdout:  # the run logs this line just before the simulation starts
        if "simulating" in line or time.monotonic() > deadline:
            break
    time.sleep(1.5)  # well inside the simulation (2000 s take far longer)
    assert p.poll() is None, p.stderr.read()
    return p


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130),
                                      pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)])
def test_interrupt_finalizes_the_run(sig, code, tmp_path):
    run_dir = tmp_path / "run"
    p = _start_long_run(run_dir)
    t_sent = time.monotonic()
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    latency = time.monotonic() - t_sent
    assert p.returncode == code, err
    assert "interrupted by " + signal.Signals(sig).name in err and "Traceback" not in err
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["reason"].startswith(signal.Signals(sig).name)
    assert 0 < s["t_end"] < 2000
    m = pd.read_csv(run_dir / "metrics.csv")
    assert list(m["error"]) == list(ERRORS) and (m["status"] == "interrupted").all()
    assert np.isfinite(m[["ISE", "ITSE", "IAE", "ITAE"]].to_numpy()).all()
    assert not list(run_dir.glob(".*.tmp-*"))
    assert latency < 60  # generous: the machine may be loaded; the chunk itself is ~0.1 s of work


@pytest.mark.parametrize("controller", ["pd", "mlp_actor_critic"])
def test_every_run_file_is_written_atomically(controller, tmp_path, monkeypatch):
    """A killed run leaves each of its files whole or absent: every file of the run directory
    arrives by a rename of a finished temporary file (test_atomic_write_survives_sigkill kills
    such a write), but signals.mcap, which is streamed and recovers on its own (test_mcap)."""
    renamed = []
    real = os.replace

    def replace(src, dst, *a, **kw):
        renamed.append(Path(dst).name)
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(os, "replace", replace)
    out = tmp_path / "run"
    app.run(make_cfg(f"controller={controller}", "sim.T=0.1", "controller.prior_steps=5"
                     if controller != "pd" else "seed=0"), out)
    files = {f.name for f in out.iterdir() if f.is_file()} - {"signals.mcap"}
    assert {"summary.json", "metrics.csv", "timeseries.parquet"} <= files
    assert ("learner.pt" in files) == (controller == "mlp_actor_critic")
    assert files <= set(renamed), files - set(renamed)


def test_a_new_run_clears_the_temporaries_a_killed_writer_left(tmp_path):
    """A run killed while writing leaves .NAME.tmp-PID beside its files; the run that takes the
    directory again (resume) removes it with the earlier run's files."""
    run_dir = tmp_path / "run"
    app.run(make_cfg(SHORT), run_dir)
    stale = run_dir / ".timeseries.parquet.tmp-99999"
    stale.write_bytes(b"half")
    app.run(make_cfg(SHORT), run_dir)
    assert not stale.exists() and not list(run_dir.glob(".*.tmp-*"))
    assert (run_dir / "timeseries.parquet").is_file()


def test_atomic_write_survives_sigkill(tmp_path):
    """Kill a writer at many moments: the target always holds the old or the new content whole."""
    target = tmp_path / "big.csv"
    old, new = b"old\n" * 10, b"x" * 50_000_000
    rundir.atomic_write_bytes(target, old)
    mid_write = 0
    for delay in (0.002, 0.005, 0.01, 0.02, 0.04, 0.08, 0.16):
        pid = os.fork()
        if pid == 0:  # child: write, then exit
            try:
                rundir.atomic_write_bytes(target, new)
            finally:
                os._exit(0)
        time.sleep(delay)
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        assert target.read_bytes() in (old, new)
        stray = list(tmp_path.glob(".*.tmp-*"))
        mid_write += bool(stray)
        for f in stray:
            f.unlink()
        rundir.atomic_write_bytes(target, old)
    assert mid_write >= 1  # at least one kill landed inside a write


def test_parquet_round_trip_and_dictionary_only_where_values_repeat(tmp_path):
    """Signals (floats) are written as plain pages, labels dictionary-encoded; the frame reads
    back equal, NaN and ±inf included."""
    import pyarrow.parquet as pq

    rng = np.random.default_rng(0)
    frame = pd.DataFrame({"t": np.arange(5000) * 0.005, "x": rng.normal(size=5000),
                          "flag": rng.integers(0, 2, 5000).astype(bool), "status": ["ok"] * 5000})
    frame.loc[3, "x"], frame.loc[4, "x"], frame.loc[5, "x"] = np.nan, np.inf, -np.inf
    rundir.write_parquet(tmp_path / "f.parquet", frame)
    back = pd.read_parquet(tmp_path / "f.parquet")
    pd.testing.assert_frame_equal(back, frame)
    group = pq.ParquetFile(tmp_path / "f.parquet").metadata.row_group(0)
    enc = {group.column(i).path_in_schema: group.column(i).encodings for i in range(group.num_columns)}
    assert "RLE_DICTIONARY" not in enc["x"] and "RLE_DICTIONARY" not in enc["t"]
    assert "RLE_DICTIONARY" in enc["status"]
    assert list(tmp_path.iterdir()) == [tmp_path / "f.parquet"]  # no temporary left


def test_guard_raises_at_the_check_only():
    before = signal.getsignal(signal.SIGINT)
    with Guard() as g:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)  # the handler runs; nothing is raised here
        assert g.pending
        with pytest.raises(Interrupted) as exc:
            g.check(1.5)
    assert exc.value.exit_code == 130 and "SIGINT at t = 1.5 s" in str(exc.value)
    assert signal.getsignal(signal.SIGINT) is before


def test_second_signal_raises_at_once_except_while_finalizing():
    with Guard() as g:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
        with g.deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)  # recorded, not raised
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)  # a repeat within REPEAT s is the same interrupt (terminal + forwarded)
        time.sleep(REPEAT)
        with pytest.raises(Interrupted):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.5)


def test_a_forked_joblib_worker_between_runs_notes_signals_and_never_raises(monkeypatch):
    """What a forked worker does with a signal outside a run (waiting for its next chunk, or
    between the jobs of one): the jobs still to come do not start, and it never raises, however
    often the signal comes (a worker that died there would lose the chunks it was to skip)."""
    from hydra_plugins.wmr_exp_batch.joblib_launcher import _worker_init
    from wmr_exp import interrupts

    monkeypatch.setattr(interrupts, "_stopped", None)
    before = {s: signal.getsignal(s) for s in interrupts.SIGNALS}
    monkeypatch.setattr(os, "environ", dict(os.environ))  # _worker_init sets loky's thread limits
    try:
        _worker_init({"OMP_NUM_THREADS": "1"})
        assert os.environ["OMP_NUM_THREADS"] == "1"
        assert all(signal.getsignal(s) is interrupts.between_runs for s in interrupts.SIGNALS)
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGTERM):
            os.kill(os.getpid(), sig)
            time.sleep(0.01)
            time.sleep(REPEAT / 2)
        assert interrupts.stopped() == signal.SIGTERM  # the first one
    finally:
        for s, h in before.items():
            signal.signal(s, h)


def test_a_slurm_tasks_time_limit_warning_interrupts_its_run(tmp_path, monkeypatch):
    """submitit asks SLURM for USR2 two minutes before the time limit (--signal=USR2@120) and, on
    it, failed the task itself, the run's files unwritten; in a SLURM task it stops the run as
    SIGTERM does, which then records it as interrupted."""
    from wmr_exp import engine

    assert signal.SIGUSR2 not in interrupts.run_signals()  # elsewhere USR2 is not ours to take
    monkeypatch.setenv("SUBMITIT_EXECUTOR", "slurm")
    assert signal.SIGUSR2 in interrupts.run_signals()
    real = engine.simulate

    def simulate(sc, **kw):
        on = kw.pop("on_chunk")

        def on_chunk(rows):
            if rows[-1, 0] > 0.1:
                os.kill(os.getpid(), signal.SIGUSR2)
            on(rows)

        return real(sc, on_chunk=on_chunk, **kw)

    monkeypatch.setattr(engine, "simulate", simulate)
    before = signal.getsignal(signal.SIGUSR2)
    with pytest.raises(Interrupted):
        app.run(make_cfg("controller=pd", "sim.T=2"), tmp_path)
    assert signal.getsignal(signal.SIGUSR2) == before  # the task's own handler back after the run
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["reason"].startswith("SIGUSR2 at t = ")
    assert (tmp_path / "metrics.csv").is_file()


@pytest.mark.parametrize("controller", ["pd", "mlp_actor_critic"])
def test_interrupted_in_process_run_writes_partial_results(tmp_path, monkeypatch, controller):
    """The in-process path: a signal during the simulation gives status interrupted and raises;
    a torch learner's networks, as they were when it stopped, are saved (learner.pt)."""
    from wmr_exp import engine

    real = engine.simulate

    def simulate(sc, **kw):
        chunks = []

        def on_chunk(rows):
            chunks.append(len(rows))
            if len(chunks) == 3:
                os.kill(os.getpid(), signal.SIGINT)
            kw_on(rows)

        kw_on = kw.pop("on_chunk")
        return real(sc, on_chunk=on_chunk, **kw)

    monkeypatch.setattr(engine, "simulate", simulate)
    with pytest.raises(Interrupted):
        app.run(make_cfg(f"controller={controller}", "sim.T=2"), tmp_path)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["t_end"] == pytest.approx(3 * app.CHUNK)
    assert len(pd.read_parquet(tmp_path / "timeseries.parquet")) == round(3 * app.CHUNK / 0.005) + 1
    if controller == "pd":
        assert not (tmp_path / "learner.pt").exists()
        return
    import torch

    # the networks as they were at t_end: those of the same run with the horizon t_end
    monkeypatch.undo()
    app.run(make_cfg(f"controller={controller}", f"sim.T={s['t_end']}"), tmp_path / "short")
    got, want = torch.load(tmp_path / "learner.pt"), torch.load(tmp_path / "short" / "learner.pt")
    assert set(got) == {"critic", "actor"} == set(want)
    for net in got:
        assert got[net].keys() == want[net].keys()
        assert all(torch.equal(got[net][k], want[net][k]) for k in got[net])
    # its own signal columns (mlp_*) over the rows written, as the short run has them, in both files
    from wmr_exp import mcap_io

    got_ts, want_ts = (pd.read_parquet(d / "timeseries.parquet") for d in (tmp_path, tmp_path / "short"))
    assert any(c.startswith("mlp_") for c in got_ts.columns)
    pd.testing.assert_frame_equal(got_ts, want_ts)
    pd.testing.assert_frame_equal(mcap_io.read_signals(tmp_path / "signals.mcap"),
                                  mcap_io.read_signals(tmp_path / "short" / "signals.mcap"))
    first = app.run(make_cfg(f"controller={controller}", "sim.T=0.01"), tmp_path / "first")
    assert first["status"] == "ok"
    early = torch.load(tmp_path / "first" / "learner.pt")
    assert not all(torch.equal(got["actor"][k], early["actor"][k]) for k in got["actor"])  # it learned


def test_signal_after_the_run_completed_keeps_its_status_and_says_so(tmp_path, capsys, monkeypatch):
    """A signal that arrives once the simulation is done: the run is written as usual (status
    ok), the program still stops (exit 130), and its last line says what was recorded."""
    from wmr_exp import engine

    real = engine.simulate

    def simulate(sc, **kw):
        res = real(sc, **kw)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)
        return res

    monkeypatch.setattr(engine, "simulate", simulate)
    with pytest.raises(Interrupted) as info:
        app.run(make_cfg("controller=pd", SHORT), tmp_path / "a")
    assert info.value.status == "ok" and json.loads((tmp_path / "a" / "summary.json").read_text())["status"] == "ok"
    assert pickle.loads(pickle.dumps(info.value)).status == "ok"  # as a worker process reports it
    code, _, err = cli(capsys, ["controller=pd", SHORT], tmp_path / "b")
    assert code == 130 and json.loads((tmp_path / "b" / "summary.json").read_text())["status"] == "ok"
    assert err.strip().splitlines()[-1].endswith("the run had finished and is written (status ok)"), err


def test_two_signals_while_a_batched_run_writes_its_signals_leave_it_complete(tmp_path, monkeypatch):
    """A batched (precomputed) run is complete when its files are written: two signals while
    its signals.mcap is written (the second one would raise at once) leave the run written
    whole, status ok, and the program then stops.  The second one used to raise there and
    record the run as interrupted at t = 0 with an empty table beside a full signals.mcap."""
    from wmr_exp import mcap_log

    monkeypatch.setattr(interrupts, "REPEAT", 0.0)  # the second signal is a second interrupt
    cfg = make_cfg("controller=pd", SHORT)
    sc = Scenario.from_config(cfg)
    pre = (sc, engine_simulate(sc))
    real = mcap_log.SignalLog.write_all

    def write_all(self, *a, **kw):
        for _ in range(2):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
        return real(self, *a, **kw)

    monkeypatch.setattr(mcap_log.SignalLog, "write_all", write_all)
    with pytest.raises(Interrupted) as info:
        app.run(cfg, tmp_path / "a", precomputed=pre)
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert info.value.status == "ok" and summary["status"] == "ok" and summary["t_end"] == pytest.approx(sc.T)
    assert len(pd.read_parquet(tmp_path / "a" / "timeseries.parquet")) == sc.n_samples


# ---- reproducibility -------------------------------------------------------------------------------------
REPRO = ["disturbance=random", "seed=7", "sim.T=0.5"]


def test_two_processes_same_bytes(tmp_path):
    """Two runs in separate processes (different hash seeds) write identical metrics.csv."""
    outs = []
    for i, hashseed in enumerate(("1", "2")):
        run_dir = tmp_path / f"r{i}"
        p = subprocess_cli(REPRO, run_dir, env={"PYTHONHASHSEED": hashseed})
        assert p.returncode == 0, p.stderr
        outs.append(run_dir)
    a, b = ((d / "metrics.csv").read_bytes() for d in outs)
    assert a == b
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in outs)
    assert sa["config_sha256"] == sb["config_sha256"] and sa["Wc"] == sb["Wc"]


def test_in_process_run_matches_the_command_line(tmp_path):
    p = subprocess_cli(REPRO, tmp_path / "cli")
    assert p.returncode == 0, p.stderr
    app.run(make_cfg(*REPRO), tmp_path / "direct")
    assert (tmp_path / "cli" / "metrics.csv").read_bytes() == (tmp_path / "direct" / "metrics.csv").read_bytes()


@pytest.mark.slow
def test_basic_and_joblib_launchers_same_bytes(tmp_path):
    tables = {}
    for launcher in ("basic", "joblib"):
        sweep = tmp_path / launcher
        p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", f"hydra/launcher={launcher}", *REPRO[:-2],
                            "seed=0,1", "sim.T=0.5", f"hydra.sweep.dir={sweep}"],
                           capture_output=True, text=True, timeout=600, cwd=tmp_path,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert p.returncode == 0, p.stderr
        tables[launcher] = {d.name: (d / "metrics.csv").read_bytes() for d in sweep.iterdir() if d.is_dir()}
    assert len(tables["basic"]) == 2 and tables["basic"] == tables["joblib"]


def test_summary_records_how_to_reproduce(tmp_path, capsys):
    run_dir = tmp_path / "run"
    code, _, err = cli(capsys, ["controller=pd", "seed=3", SHORT], run_dir)
    assert code == 0, err
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["seed"] == 3 and s["config"]["seed"] == 3 and s["config"]["controller"]["name"] == "pd"
    assert s["invocation"]["overrides"] == ["controller=pd", "seed=3", SHORT]
    assert s["invocation"]["command"] == f"python -m wmr_exp controller=pd seed=3 {SHORT}"
    assert s["environment"]["python"] == sys.version.split()[0] and s["environment"]["platform"]
    assert {"numpy", "numba", "hydra-core"} <= set(s["packages"]) and s["packages"]["numpy"]
    assert set(s["git"]) >= {"revision", "dirty"}
    assert s["config_sha256"] == rundir.config_digest(s["config"])
    # the recorded config composes back to the same config
    again = make_cfg(*s["invocation"]["overrides"])
    from omegaconf import OmegaConf

    assert rundir.config_digest(OmegaConf.to_container(again, resolve=True, enum_to_str=True)) == s["config_sha256"]


@pytest.mark.parametrize("how", ["--config-dir", "hydra.searchpath", "relative hydra.searchpath"])
def test_the_recorded_command_finds_the_users_config_directory(how, tmp_path, capsys, monkeypatch):
    """A run of an option from the user's own config directory records a command that finds it
    again (and reruns the same config); the validator takes the same directory."""
    own = tmp_path / "myconf" / "controller"
    own.mkdir(parents=True)
    (own / "lqr_cheap.yaml").write_text("defaults:\n  - lqr\n  - _self_\nname: lqr_cheap\n"
                                        "R: [[0.2, 0.0], [0.0, 0.2]]\n")
    where = {"--config-dir": ["--config-dir", str(tmp_path / "myconf")],
             "hydra.searchpath": [f"hydra.searchpath=[file://{tmp_path / 'myconf'}]"],
             "relative hydra.searchpath": ["hydra.searchpath=[file://myconf]"]}[how]
    monkeypatch.chdir(tmp_path)
    code, _, err = cli(capsys, [*where, "controller=lqr_cheap", SHORT], tmp_path / "run")
    assert code == 0, err
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    command = shlex.split(s["invocation"]["command"])
    absolute = [w.replace("file://myconf", f"file://{tmp_path / 'myconf'}") for w in where]
    assert command[:3] == ["python", "-m", "wmr_exp"] and all(w in command for w in absolute)
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")  # the command runs from anywhere
    code, _, err = cli(capsys, command[3:], tmp_path / "again")
    assert code == 0, err
    assert json.loads((tmp_path / "again" / "summary.json").read_text())["config_sha256"] == s["config_sha256"]
    assert validate.main(["--config-dir", str(tmp_path / "myconf"), "controller=lqr_cheap"]) == 0
    assert validate.main([f"--config-dir={tmp_path / 'myconf'}", "controller=lqr_cheap", "controller.R=[[1,0],[0,-1]]"]) == 2
    assert validate.main(["-cd", str(tmp_path / "nope"), "controller=lqr_cheap"]) == 2
    assert "--config-dir: " in capsys.readouterr().err
    # an option of the user's directory is an option: another controller may not take its name
    clash = ["controller=lqr", "controller.name=lqr_cheap", SHORT]
    assert validate.main(["--config-dir", str(tmp_path / "myconf"), *clash]) == 2
    assert "'lqr_cheap' is the option controller=lqr_cheap" in capsys.readouterr().err
    code, _, err = cli(capsys, [*absolute, *clash], tmp_path / "clash")
    assert code == 2 and "'lqr_cheap' is the option controller=lqr_cheap" in err, err


@pytest.mark.parametrize("how", ["--config-dir", "hydra.searchpath"])
def test_an_option_of_the_users_named_as_the_packages_is_refused(how, tmp_path, capsys):
    """Hydra finds the package's conf/controller/lqr.yaml first: the user's own lqr.yaml (R = 0.2 I)
    ran as the package's (R = I), silently."""
    own = tmp_path / "myconf" / "controller"
    own.mkdir(parents=True)
    (own / "lqr.yaml").write_text("defaults:\n  - /schema/lqr@_here_\n  - _self_\nname: lqr\nR: [[0.2, 0.0], [0.0, 0.2]]\n")
    where = (["--config-dir", str(tmp_path / "myconf")] if how == "--config-dir"
             else [f"hydra.searchpath=[file://{tmp_path / 'myconf'}]"])
    code, _, err = cli(capsys, [*where, "controller=lqr", SHORT], tmp_path / "run")
    assert code == 2 and err.strip() == (f"wmr_exp: error: controller = lqr is not allowed; allowed: another name for "
                                         f"{own / 'lqr.yaml'} (the package's controller=lqr is found first, so yours "
                                         f"would be ignored)"), err
    assert not (tmp_path / "run").exists()
    assert validate.main([*where, "controller=lqr"]) == 2
    code, _, err = cli(capsys, [*where, "controller=pd", SHORT], tmp_path / "pd")  # another option: fine
    assert code == 0, err


def test_a_runs_saved_config_runs_again_from_python(tmp_path):
    """A plain config (a run's recorded config, no schema types) is not an option without a
    schema: it runs, to the same results."""
    from omegaconf import OmegaConf

    s = app.run(make_cfg(SHORT), tmp_path / "a")
    again = app.run(OmegaConf.create(s["config"]), tmp_path / "b")
    assert again["status"] == "ok" and again["config_sha256"] == s["config_sha256"]
    assert (tmp_path / "a" / "metrics.csv").read_bytes() == (tmp_path / "b" / "metrics.csv").read_bytes()


def test_the_trajectory_label_is_the_option_chosen_unless_that_is_a_shape(tmp_path):
    from hydra import compose, initialize_config_dir

    assert app.labels(make_cfg("trajectory=circle", "trajectory.name=figure8"),
                      {"trajectory": "circle"})["trajectory"] == "figure8"  # the shape that ran
    assert app.labels(make_cfg(), {"trajectory": "big_circle"})["trajectory"] == "big_circle"
    assert app.labels(make_cfg())["trajectory"] == "circle"  # no choices known: the shape
    own = tmp_path / "myconf" / "trajectory"
    own.mkdir(parents=True)
    (own / "big_circle.yaml").write_text("defaults:\n  - circle\n  - _self_\nv_r: 0.8\nw_r: 0.2\n")
    with initialize_config_dir(config_dir=app.CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"hydra.searchpath=[file://{tmp_path / 'myconf'}]",
                                                       "trajectory=big_circle", SHORT], return_hydra_config=True)
    assert app.run(cfg, tmp_path / "run")["trajectory"] == "big_circle"  # the choices of the composition


def test_a_controller_option_without_a_schema_is_refused_in_one_line(tmp_path, capsys):
    """An option of the user's that forgets its defaults list (no schema, no kind) is refused up
    front, by the command line and by the validator alike, and nothing is written."""
    own = tmp_path / "myconf" / "controller"
    own.mkdir(parents=True)
    (own / "nodefaults.yaml").write_text("name: nodefaults\nR: [[0.2, 0.0], [0.0, 0.2]]\n")
    args = ["--config-dir", str(tmp_path / "myconf"), "controller=nodefaults", SHORT]
    code, out, err = cli(capsys, args, tmp_path / "run")
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith("wmr_exp: error: controller = nodefaults is not allowed; allowed: an option built "
                               "on a controller schema"), lines[0]
    assert not (tmp_path / "run").exists()
    assert validate.main(args) == 2
    err = capsys.readouterr().err
    assert "controller = nodefaults" in err and "Traceback" not in err, err


@pytest.mark.slow
@pytest.mark.parametrize("group", [False, True], ids=["SIGTERM-to-parent", "SIGINT-to-group"])
def test_interrupted_joblib_sweep_finalizes_every_run(group, tmp_path):
    """Ctrl-C in a terminal (SIGINT to the process group) or SIGTERM to the launcher process:
    the runs in progress in the (forked) workers finalize as interrupted, queued jobs never
    start, and no worker dies with a traceback (one waiting for its next chunk only notes the
    signal: interrupts.between_runs)."""
    sweep = tmp_path / "sweep"
    p = subprocess.Popen([sys.executable, "-m", "wmr_exp", "-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
                          *LONG, "seed=0,1,2,3", f"hydra.sweep.dir={sweep}"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, cwd=tmp_path, start_new_session=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    started = 0
    for line in p.stdout:
        assert "backend=fork" in line or "Joblib.Parallel" not in line
        started += "simulating" in line
        if started == 2:
            break
    time.sleep(1.5)
    if group:
        os.killpg(p.pid, signal.SIGINT)
    else:
        p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=180)
    assert p.returncode == (130 if group else 143), err
    assert "Traceback" not in out + err, err
    jobs = sorted(d for d in sweep.iterdir() if d.is_dir())
    assert len(jobs) == 2  # the two queued jobs left nothing behind
    for d in jobs:
        s = json.loads((d / "summary.json").read_text())
        assert s["status"] == "interrupted" and (pd.read_csv(d / "metrics.csv")["status"] == "interrupted").all()


@pytest.mark.parametrize("body", ["sim:\n  T: 1.0\n", "defaults:\n  - override /controller: lqr\n"])
def test_an_experiment_preset_without_its_package_line_says_so(body, tmp_path, capsys):
    own = tmp_path / "myconf" / "experiment"
    own.mkdir(parents=True)
    (own / "mine.yaml").write_text(body)
    assert validate.main(["--config-dir", str(tmp_path / "myconf"), "+experiment=mine"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "experiment/mine.yaml must start with the line '# @package _global_'" in err, err


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the dropped raise, on purpose
def test_a_signal_whose_exception_python_dropped_stops_the_next_job(monkeypatch):
    """SIGTERM between the jobs of a multirun lands wherever Python is: in a weakref callback
    (Hydra's compositions make and drop many), the Interrupted it raises is printed as
    "Exception ignored" and lost, and the sweep ran on to the end with exit 0.  The signal is
    kept, and the next job (or the end of the command) raises it again."""
    import weakref

    from wmr_exp import cli

    monkeypatch.setattr(cli, "_cli_pid", os.getpid())
    monkeypatch.setattr(cli, "_forwarded", None)
    monkeypatch.setattr(cli, "_received", None)
    monkeypatch.setattr(cli, "_children", lambda: [])

    class Node:
        pass

    node = Node()
    ref = weakref.ref(node, lambda r: cli._raise_interrupted(signal.SIGTERM, None))
    del node  # the callback raises; Python reports it on stderr and goes on
    assert ref() is None
    with pytest.raises(Interrupted) as info:
        with cli.refusals():
            pass
    assert info.value.signum == signal.SIGTERM and info.value.exit_code == 143


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["pd", "mlp_actor_critic"])
def test_ctrl_c_while_the_batch_launcher_simulates_exits_130_in_one_line(controller, tmp_path):
    """Ctrl-C (SIGINT to the process group) while a batch simulates, compiled runs on threads or
    the MLP learner's parts in forked children: exit 130 with one line that says nothing was
    written, no traceback (a forked part met the signal twice, from the group and passed on by
    the command line, and its report was cut short: exit 1)."""
    # an MLP batch of 600 s would simulate for minutes: its part in the launching process
    # stops at its next tick too (it ran to the end before the command line exited)
    long = ["sim.T=3000", "sim.dt=0.05", "disturbance=random"] if controller == "pd" else ["sim.T=600"]
    sweep = tmp_path / "sweep"
    p = subprocess.Popen([sys.executable, "-m", "wmr_exp", "-m", "hydra/launcher=batch", f"controller={controller}",
                          *long, "seed=0,1,2,3", f"hydra.sweep.dir={sweep}"], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, cwd=tmp_path, start_new_session=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    for line in p.stdout:
        if "simulations started" in line or "batch of 4 simulations" in line:
            break
    time.sleep(1.0)
    os.killpg(p.pid, signal.SIGINT)
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 130, out[-3000:]
    assert "Traceback" not in out, out[-3000:]
    assert re.search(r"wmr_exp: interrupted: interrupted by SIGINT( at t = [0-9.]+ s)? while the batch launcher "
                     r"simulated 4 jobs; no run directory was written", out), out[-3000:]
    assert not sweep.exists() or not list(sweep.glob("*/summary.json"))


@pytest.mark.slow
def test_ctrl_c_while_the_batch_launcher_writes_names_the_folder_to_resume(tmp_path):
    """Ctrl-C while a batch writes its run directories: the written runs are complete (status
    ok), the line says how many and names the folder to resume in (a timestamped default would
    name a new one and run every job again), without the simulated time of whichever run was
    being written; the command it names writes the others."""
    sweep = tmp_path / "sweep"
    args = [sys.executable, "-m", "wmr_exp", "-m", "hydra/launcher=batch", "controller=pd", "sim.T=300",
            "seed=0,1,2,3", "hydra.launcher.writers=1"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([*args, f"hydra.sweep.dir={sweep}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, cwd=tmp_path, start_new_session=True, env=env)
    for line in p.stdout:
        if "simulations done" in line:
            break
    time.sleep(0.3)
    os.killpg(p.pid, signal.SIGINT)
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 130 and "Traceback" not in out, out[-3000:]
    m = re.search(r"wmr_exp: interrupted: interrupted by SIGINT while the batch launcher wrote the run "
                  r"directories: (\d) of 4 jobs are written \(each complete\), the others left no directory; the "
                  r"same command with (resume=true hydra.sweep.dir=\S+) writes them", out)
    assert m, out[-3000:]
    written = [json.loads(f.read_text()) for f in sweep.glob("*/summary.json")]
    assert len(written) == int(m.group(1)) < 4 and all(s["status"] == "ok" for s in written)
    again = subprocess.run([*args, *shlex.split(m.group(2))], capture_output=True, text=True, cwd=tmp_path,
                           env=env, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert len(list(sweep.glob("*/summary.json"))) == 4
    assert f"{m.group(1)} skipped" in again.stdout + again.stderr


def test_a_float_frame_is_written_directly_and_reads_back_as_pandas_writes_it(tmp_path):
    """All-float frames (a run's time series) skip pandas' conversion: same frame read back
    (NaN and ±inf kept, any index dropped as with index=False), plain pages, no temporary."""
    import pyarrow.parquet as pq

    rng = np.random.default_rng(1)
    frame = pd.DataFrame({"t": np.arange(3000) * 0.005, "x": rng.normal(size=3000),
                          "y": rng.normal(size=3000).astype(np.float32)}, index=np.arange(3000) + 7)
    frame.loc[10, "x"], frame.loc[11, "x"], frame.loc[12, "x"] = np.nan, np.inf, -np.inf
    rundir.write_parquet(tmp_path / "direct.parquet", frame)
    frame.to_parquet(tmp_path / "pandas.parquet", index=False)
    back = pd.read_parquet(tmp_path / "direct.parquet")
    pd.testing.assert_frame_equal(back, pd.read_parquet(tmp_path / "pandas.parquet"))
    pd.testing.assert_frame_equal(back, frame.reset_index(drop=True))
    meta = pq.ParquetFile(tmp_path / "direct.parquet")
    assert b"pandas" not in (meta.schema_arrow.metadata or {})  # it did not go through pandas
    group = meta.metadata.row_group(0)
    assert all("RLE_DICTIONARY" not in group.column(i).encodings for i in range(group.num_columns))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["direct.parquet", "pandas.parquet"]


def test_a_failed_runs_error_line_says_which_summary_records_it(tmp_path, capsys, monkeypatch):
    """An unexpected exception inside a run: the last line names the run's summary.json, which
    records it; one raised outside any run says no run recorded it."""
    from wmr_exp import compose_cache, engine

    def boom(sc, **kw):
        raise RuntimeError("boom")

    monkeypatch.setattr(engine, "simulate", boom)
    code, _, err = cli(capsys, ["controller=pd", SHORT], tmp_path / "a")
    assert code == 1  # an internal failure, not bad input (2)
    assert err.strip().splitlines()[-1] == (
        f"wmr_exp: error: run failed: RuntimeError: boom ({tmp_path / 'a' / 'summary.json'} records it)")
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["status"] == "failed" and "boom" in s["reason"] and s["t_end"] is None  # before any sample

    def later(sc, *, on_chunk, **kw):  # fails after the rows up to t = 0.1 s
        from wmr_exp import closedloop as cl

        rows = np.zeros((3, cl.N_SIG))
        rows[:, 0] = [0.0, 0.05, 0.1]
        on_chunk(rows)
        raise RuntimeError("boom")

    monkeypatch.setattr(engine, "simulate", later)
    code, _, err = cli(capsys, ["controller=pd", SHORT, "logging.mcap=false"], tmp_path / "c")
    s = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert code == 1 and s["status"] == "failed" and s["t_end"] == 0.1
    monkeypatch.undo()

    def early(self):
        raise RuntimeError("before any run")

    monkeypatch.setattr(compose_cache.ModeComposition, "__enter__", early)
    code, _, err = cli(capsys, ["controller=pd", SHORT], tmp_path / "b")
    assert code == 1 and not (tmp_path / "b").exists()
    assert err.strip().splitlines()[-1] == (
        "wmr_exp: error: run failed: RuntimeError: before any run (no run recorded it; the trace above has the details)")


def test_validation_hands_over_the_scenario_it_built():
    """validate.problems(built=[]) receives the scenario its last check builds (the batch
    launcher simulates that one instead of building it again): the same run."""
    from wmr_exp import validate
    from wmr_exp.engine import Scenario, simulate

    cfg = make_cfg("disturbance=random", "seed=4", "sim.T=0.3")
    built: list = []
    assert not any(p.error for p in validate.problems(cfg, built=built))
    assert len(built) == 1 and isinstance(built[0], Scenario)
    assert simulate(built[0]).signals.tobytes() == simulate(Scenario.from_config(cfg)).signals.tobytes()
    refused: list = []
    assert any(p.error for p in validate.problems(make_cfg("plant.m=-1"), built=refused))
    assert refused == []
    assert validate.problems(cfg) == validate.problems(cfg, built=[])  # the same problems either way


def test_torques_that_overflow_their_integrals_mark_the_run_diverged(tmp_path):
    """A plant absurd enough that the torques' integrals overflow while the state stays within
    sim.bound: the run says it blew up (it was 'ok' with effort null)."""
    s = app.run(make_cfg("plant.m=1e300", "sim.T=0.2"), tmp_path)
    assert s["status"] == "diverged" and "effort" in s["reason"] and "overflow" in s["reason"]
    assert (pd.read_csv(tmp_path / "metrics.csv")["status"] == "diverged").all()
    assert app.run(make_cfg("plant.m=9", "sim.T=0.2"), tmp_path / "fine")["status"] == "ok"


def test_a_closed_stdout_is_not_reported_as_an_unwritable_run_directory(tmp_path):
    """python -m wmr_exp --help | head: the reader goes away; the program ends quietly."""
    p = subprocess.Popen([sys.executable, "-m", "wmr_exp", "--help"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    p.stdout.close()  # before the program writes its help
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 1 and err == "", err


def test_the_step_budget_counts_only_what_a_disturbance_can_need():
    """A disturbance is refused only when its periods need more than sim.max_steps integrator
    steps over the time it acts: the allowed frequency scales with the budget and the window."""
    from wmr_exp import validate

    def errors(*ov):
        return [p.key for p in validate.problems(make_cfg("disturbance=fast", *ov)) if p.error]

    # 4 steps a period: at most 2e7 / (4 * 2 s) = 2.5e6 Hz over 2 s
    assert errors("sim.T=2", "disturbance.fast.frequency=2.4e6") == []
    assert errors("sim.T=2", "disturbance.fast.frequency=2.6e6") == ["disturbance.fast.frequency"]
    assert errors("sim.T=2", "disturbance.fast.frequency=2.6e6", "sim.max_steps=30000000") == []
    # acting for 1 s of the 2 (t_off), or not within the run at all (t_on beyond T)
    assert errors("sim.T=2", "disturbance.fast.frequency=4e6", "disturbance.fast.t_off=1") == []
    assert errors("sim.T=2", "disturbance.fast.frequency=1e12", "disturbance.fast.t_on=3") == []


def test_a_horizon_too_long_is_blamed_on_sim_T():
    """The paper disturbance's envelope alone (a frequency that cannot be lowered by its carrier)
    needs too many steps over a long horizon: sim.T is at fault, with its longest value (it was
    the carrier, 'at most -0.169 rad/s'); a horizon that cannot be held in memory is refused as
    such first, and the frequency is not blamed beside it."""
    from wmr_exp import validate

    def errors(*ov):
        return [(p.key, p.message) for p in validate.problems(make_cfg(*ov)) if p.error]

    (key, msg), = errors("sim.T=3e8", "sim.dt=100")
    assert key == "sim.T" and "at most 2.61799e+07 s with disturbance paper" in msg, msg
    (key, msg), = errors("sim.T=1e9")
    assert key == "sim.T" and "of this machine's memory" in msg, msg
    (key, msg), = errors("sim.T=3e7", "sim.dt=100")  # the carrier can still be lowered
    assert key == "disturbance.paper.carrier" and "at most 0.847 rad/s" in msg, msg


def test_runs_started_within_one_second_get_a_directory_each(capsys, tmp_path):
    """The default directory names a run by the second it starts: a shell loop of short runs
    gave two of them one directory, and the second deleted the first's files.  A timestamped
    directory that exists is taken with _2, _3, ... instead; one named without the time is
    reused as before (a run into it replaces the files there)."""
    pattern = str(tmp_path / "runs" / "${now:%Y}_run")  # one name for the whole year: always taken
    for m in (4.0, 5.0, 6.0):
        code, _, err = cli(capsys, [SHORT, f"plant.m={m}"], pattern)
        assert code == 0, err
    got = {d.name: json.loads((d / "summary.json").read_text()) for d in (tmp_path / "runs").iterdir()}
    year = time.strftime("%Y")
    assert sorted(got) == [f"{year}_run", f"{year}_run_2", f"{year}_run_3"]
    assert [got[n]["config"]["plant"]["m"] for n in sorted(got)] == [4.0, 5.0, 6.0]
    hydra_yaml = (tmp_path / "runs" / f"{year}_run_2" / ".hydra" / "hydra.yaml").read_text()
    assert f"dir: {tmp_path / 'runs' / f'{year}_run_2'}" in hydra_yaml
    # a refused run leaves no reserved directory behind
    code, _, err = cli(capsys, [SHORT, "plant.m=-1"], pattern)
    assert code == 2 and len(list((tmp_path / "runs").iterdir())) == 3
    # resume=true goes on in the directory the pattern names (here complete: nothing runs)
    code, _, err = cli(capsys, [SHORT, "plant.m=4.0", "resume=true"], pattern)
    assert code == 0 and len(list((tmp_path / "runs").iterdir())) == 3, err
    # a directory without the time is the user's: reused
    for m in (4.0, 5.0):
        assert cli(capsys, [SHORT, f"plant.m={m}"], tmp_path / "mine")[0] == 0
    assert json.loads((tmp_path / "mine" / "summary.json").read_text())["config"]["plant"]["m"] == 5.0
    assert not list(tmp_path.glob("mine_*"))


def test_a_config_file_that_is_not_yaml_is_one_line_naming_the_file_and_line(capsys, tmp_path):
    """A user's option with a bracket left open (or a tab) ended in a yaml traceback, exit 1
    ("run failed"); the validation's line dropped the file and line."""
    (tmp_path / "myconf" / "controller").mkdir(parents=True)
    broken = tmp_path / "myconf" / "controller" / "broken.yaml"
    broken.write_text("defaults:\n  - /schema/lqr@_here_\n  - _self_\nname: broken\nR: [[0.2, 0.0]\n")
    want = f"{broken}, line 6, column 1: not valid YAML: while parsing a flow sequence; expected ',' or ']'"
    code, _, err = cli(capsys, ["--config-dir", str(tmp_path / "myconf"), "controller=broken", SHORT], tmp_path / "run")
    assert code == 2 and err.strip().splitlines()[-1].startswith(f"wmr_exp: error: {want}"), err
    assert "Traceback" not in err and not (tmp_path / "run").exists()
    assert validate.main(["--config-dir", str(tmp_path / "myconf"), "controller=broken"]) == 2
    assert want in capsys.readouterr().err


def test_ctrl_c_while_the_command_line_starts_is_one_line(tmp_path):
    """SIGINT while Python and Hydra load (before the command line's handlers): an import
    traceback of 25-60 lines.  Now one line and 130 at whatever moment it comes."""
    import signal as _signal

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # a dense grid of moments: one within numpy's import made the command line's clean-up import
    # it again ("cannot load module more than once per process", a traceback and exit 1)
    for delay in [0.1 + 0.025 * k for k in range(16)]:
        p = subprocess.Popen([sys.executable, "-m", "wmr_exp", SHORT, f"hydra.run.dir={tmp_path / 'run'}"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env)
        time.sleep(delay)
        p.send_signal(_signal.SIGINT)
        out, err = p.communicate(timeout=120)
        if p.returncode == 0:  # the run finished first (a fast machine)
            continue
        assert p.returncode in (130, -_signal.SIGINT), (delay, p.returncode, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) <= 1, (delay, err)


def test_an_interrupt_that_cut_an_import_short_is_still_one_line():
    """Ctrl-C inside numpy's import (a narrow moment as the command line starts): its clean-up
    imported the module again, which numpy refuses ("cannot load module more than once per
    process"), and the one line came with a traceback and exit 1.  Here numpy cannot be
    imported at all, and the interrupt comes before anything imported it."""
    code = ("import sys; sys.modules['numpy'] = None\nfrom wmr_exp import cli\n"
            "def main():\n    raise KeyboardInterrupt\ncli.run_cli(main)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 130 and p.stderr.strip() == (
        "wmr_exp: interrupted: by SIGINT before a run started; nothing was written"), p.stderr


@pytest.mark.parametrize("args,line", [
    (["~controller"], "controller has no value (the hydra.run.dir pattern names the run by it); set it "
                      "(controller=...) or choose an option of 'controller': actor_critic,"),
    (["~seed"], "seed has no value (the hydra.run.dir pattern names the run by it); a value (seed=...)"),
])
def test_a_value_the_run_directory_is_named_by_is_named_when_missing(capsys, tmp_path, args, line):
    """~controller was reported as 'hydra.run.dir: MissingMandatoryValue ...': the directory's
    pattern is only where the missing value shows first."""
    argv = ["wmr_exp", *args, SHORT]  # the default run directory, whose pattern names both
    with mock.patch.object(sys, "argv", argv), pytest.raises(SystemExit) as exc:
        app.main()
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.strip().splitlines()[-1].startswith(f"wmr_exp: error: {line}"), err


def test_a_refused_command_leaves_no_reserved_directory(tmp_path):
    """The timestamped directory reserved for a command is removed when the command is refused
    before anything is written in it (here a launcher's setting, refused after the composition)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for args in (["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=0"], ["seed=range(0)"]):
        p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", SHORT, *args,
                            f"hydra.sweep.dir={tmp_path / 'sw' / '${now:%Y}' / 'x'}"],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
        assert p.returncode == 2, p.stderr
        assert [p.name for p in (tmp_path / "sw").iterdir()] == [], p.stderr  # the dated part too


def test_a_key_removed_from_a_sweep_is_named_as_missing_not_as_a_typo(tmp_path):
    # '-m ~seed' said "seed: unknown key (did you mean seed?)"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "~seed", SHORT, f"hydra.sweep.dir={tmp_path / 's'}"],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2 and p.stderr.strip().splitlines()[-1] == "wmr_exp: error: seed has no value; a value (seed=...)", p.stderr

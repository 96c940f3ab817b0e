"""Multirun sweeps: launchers, the sweep table, resume, failure isolation, presets, tuning."""

from __future__ import annotations

import io
import json
import logging
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.override_parser.overrides_parser import OverridesParser

from conftest import ROOT, make_cfg
from wmr_exp import aggregate, sweep
from wmr_exp.app import CONF_DIR, run
from wmr_exp.metrics import ERROR_INDICES, ERRORS, INDICES, RUN_INDICES

ALL = list(ERROR_INDICES + RUN_INDICES)
from wmr_exp.progress import RunProgress, SweepProgress

TINY = ["sim.T=0.3", "logging.timeseries=false"]
SWEEP = ["controller=pd,lqr", "seed=0,1"]
PRESETS = sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml"))


def multirun(sweep_dir: Path, *args: str, timeout: float = 600, env: dict | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), **(env or {})}
    return subprocess.run([sys.executable, "-m", "wmr_exp", "-m", *args, f"hydra.sweep.dir={sweep_dir}"],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


def table(sweep_dir: Path) -> pd.DataFrame:
    t = pd.read_parquet(sweep_dir / "sweep_metrics.parquet")
    assert t.shape == pd.read_csv(sweep_dir / "sweep_metrics.csv").shape
    return t


def summaries(sweep_dir: Path) -> dict[str, tuple[float, dict]]:
    return {p.parent.name: (p.stat().st_mtime_ns, json.loads(p.read_text()))
            for p in sweep_dir.glob("*/summary.json")}


@pytest.fixture(scope="module")
def basic_sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("basic")
    p = multirun(d, *SWEEP, *TINY)
    assert p.returncode == 0, p.stderr
    return d, p


def test_basic_launcher_sweep_and_table(basic_sweep):
    d, p = basic_sweep
    t = table(d)
    assert t.shape[0] == 4 * len(ERRORS)
    for col in ("run", "job", "sim.T", "logging.timeseries", "plant", "disturbance", "trajectory", "controller",
                "seed", "error", *ALL, "status", "reason", "t_end", "wall_time"):
        assert col in t.columns, col
    assert "resume" not in t.columns
    runs = t.drop_duplicates("run")
    assert sorted(zip(runs["controller"], runs["seed"])) == [("lqr", 0), ("lqr", 1), ("pd", 0), ("pd", 1)]
    assert (t["status"] == "ok").all() and (t["sim.T"] == 0.3).all()
    assert np.isfinite(t["J"]).all() and (t["J"] > 0).all()
    # the table holds each run's own metrics and summary
    for run_name, rows in t.groupby("run"):
        m = pd.read_csv(d / run_name / "metrics.csv")
        assert list(rows["error"]) == list(m["error"])
        np.testing.assert_array_equal(rows[ALL].to_numpy(), m[ALL].to_numpy())
        s = json.loads((d / run_name / "summary.json").read_text())
        assert (rows["J"] == s["indices"]["J"]).all()
        # each job's log says how its run ended (a multirun's job logged only its start)
        assert "run ok in " in (d / run_name / "app.log").read_text()
    assert "4 runs: 4 ok, 0 diverged, 0 failed" in p.stderr + p.stdout


def test_the_table_reads_metrics_as_pandas_does(basic_sweep):
    """aggregate reads each metrics.csv with the csv module: the same table, values and dtypes,
    as through pd.read_csv (how it read them before)."""
    from wmr_exp import aggregate

    d, _ = basic_sweep
    frame = aggregate.collect(d)
    for run_name, rows in frame.groupby("run", sort=False):
        m = pd.read_csv(d / run_name / "metrics.csv")
        cols = [c for c in m.columns if c not in (*aggregate.LABELS, "error", "status")]
        expected = m[cols].reset_index(drop=True)
        got = rows[cols].reset_index(drop=True).astype(expected.dtypes.to_dict())
        pd.testing.assert_frame_equal(got, expected)
    assert frame["ISE"].dtype == np.float64 and frame["job"].dtype == np.int64
    assert aggregate._value("") != aggregate._value("")  # NaN
    assert [aggregate._value(v) for v in ("0", "-3", "1e-05", "2.5", "inf", "abc")] == [0, -3, 1e-05, 2.5,
                                                                                     math.inf, "abc"]


def _same_results(a: Path, b: Path) -> None:
    ta, tb = table(a).set_index(["run", "error"]), table(b).set_index(["run", "error"])
    assert sorted(ta.index) == sorted(tb.index)
    tb = tb.loc[ta.index]
    np.testing.assert_array_equal(ta[ALL].to_numpy(), tb[ALL].to_numpy())
    for run_dir in {b / r for r, _ in tb.index}:  # each job's log says how its run ended, with any launcher
        assert "run ok in " in (run_dir / "app.log").read_text(), run_dir


def test_joblib_two_workers_gives_the_same_table(basic_sweep, tmp_path):
    p = multirun(tmp_path, *SWEEP, *TINY, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert p.returncode == 0, p.stderr
    assert "Joblib.Parallel(n_jobs=2" in p.stderr + p.stdout
    assert "launching 4 jobs in 4 chunks" in p.stderr + p.stdout  # the project's chunked launcher
    _same_results(basic_sweep[0], tmp_path)
    for a in sorted(basic_sweep[0].glob("*/.hydra/config.yaml")):  # the same job configs, in order
        assert a.read_text() == (tmp_path / a.parent.parent.name / ".hydra" / "config.yaml").read_text()


def test_joblib_forks_its_workers_and_loky_gives_the_same_table(basic_sweep, tmp_path):
    """Default (Linux): workers forked from the launcher once it has loaded the jobs' modules and
    kernels; hydra.launcher.backend=loky: loky's fresh workers.  The same runs either way."""
    p = multirun(tmp_path / "fork", *SWEEP, *TINY, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert p.returncode == 0, p.stderr
    assert "backend=fork" in p.stdout and "forking 2 workers" in p.stdout
    q = multirun(tmp_path / "loky", *SWEEP, *TINY, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
                 "hydra.launcher.backend=loky")
    assert q.returncode == 0, q.stderr
    assert "backend=loky" in q.stdout and "forking" not in q.stdout
    for d in ("fork", "loky"):
        _same_results(basic_sweep[0], tmp_path / d)
        assert (sorted(x.name for x in (tmp_path / d).iterdir() if x.is_dir())
                == sorted(x.name for x in basic_sweep[0].iterdir() if x.is_dir()))


def test_joblib_forks_only_without_backend_or_timeout():
    """loky for an explicit backend and for a timeout (loky enforces it); no jobs, no workers."""
    from hydra_plugins.wmr_exp_batch.joblib_launcher import ChunkedJoblibLauncher

    assert ChunkedJoblibLauncher(n_jobs=2).fork is (sys.platform == "linux")
    assert not ChunkedJoblibLauncher(n_jobs=2, backend="loky").fork
    assert not ChunkedJoblibLauncher(n_jobs=2, timeout=60).fork
    assert ChunkedJoblibLauncher(n_jobs=2)._forked([], 2) == []


def test_joblib_forked_workers_take_one_job_at_a_time(tmp_path):
    """Forked: each job its own chunk, to whichever worker is free (loky: ~2 chunks a worker)."""
    p = multirun(tmp_path, "controller=pd", "seed=range(5)", *TINY, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert p.returncode == 0, p.stderr
    assert "launching 5 jobs in 5 chunks" in p.stdout
    assert len(table(tmp_path).drop_duplicates("run")) == 5


@pytest.mark.slow
def test_joblib_forked_workers_run_the_mlp_learner_as_the_basic_launcher(tmp_path):
    """torch is loaded in each forked worker, never before the fork: the same bytes as in one
    process."""
    runs = {}
    for launcher in ("basic", "joblib"):
        workers = ["hydra.launcher.n_jobs=2"] if launcher == "joblib" else []
        p = multirun(tmp_path / launcher, "controller=mlp_actor_critic", "seed=0,1", *TINY, f"hydra/launcher={launcher}",
                     *workers)
        assert p.returncode == 0, p.stderr
        runs[launcher] = {d.name: (d / "metrics.csv").read_bytes() for d in (tmp_path / launcher).iterdir() if d.is_dir()}
    assert len(runs["basic"]) == 2 and runs["basic"] == runs["joblib"]


@pytest.mark.parametrize("controller", ["actor_critic", "mlp_actor_critic"])
def test_joblib_warm_up_loads_the_kernels_but_never_torch(controller, tmp_path):
    """What the forked workers inherit: a compiled controller's kernels are loaded (the engine's
    run kernel has its compiled signature); an external one's torch is not (a forked torch
    thread pool hangs the child)."""
    code = ("from hydra import compose, initialize_config_dir\n"
            "import sys\n"
            "from wmr_exp.app import CONF_DIR\n"
            "from hydra_plugins.wmr_exp_batch.joblib_launcher import warm\n"
            "with initialize_config_dir(config_dir=CONF_DIR, version_base='1.3'):\n"
            f"    c = compose(config_name='config', overrides=['controller={controller}', 'sim.T=0.2'],"
            " return_hydra_config=True)\n"
            "warm(c)\n"
            "from wmr_exp import engine\n"
            "print(len(engine._run.signatures), 'torch' in sys.modules, 'pyarrow.parquet' in sys.modules)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == (["1", "False", "True"] if controller == "actor_critic" else ["0", "False", "True"])


def test_joblib_chunks_cover_every_job_once_in_order():
    from hydra_plugins.wmr_exp_batch.joblib_launcher import CHUNKS_PER_WORKER, chunks

    for n, workers in [(20, 2), (5, 2), (1, 8), (7, 1), (64, 3), (3, 16)]:
        parts = chunks(n, workers)
        assert [i for p in parts for i in p] == list(range(n))
        assert all(len(p) for p in parts) and len(parts) <= workers * CHUNKS_PER_WORKER
        assert max(map(len, parts)) - min(map(len, parts)) <= max(map(len, parts)) // 2 + 1
    assert chunks(0, 2) == []
    assert len(chunks(20, 2)) == 4


def test_joblib_launcher_is_the_chunked_one_whatever_the_plugin_path_order(tmp_path):
    """Hydra's plugin scan re-executes plugin modules in path order; with this project's plugins
    first on the path (PYTHONPATH=ROOT) or last (installed), hydra/launcher=joblib is ours."""
    code = ("from hydra import compose, initialize_config_dir\n"
            "from wmr_exp.app import CONF_DIR\n"
            "with initialize_config_dir(config_dir=CONF_DIR, version_base='1.3'):\n"
            "    c = compose(config_name='config', overrides=['hydra/launcher=joblib', 'hydra.launcher.n_jobs=3'],"
            " return_hydra_config=True)\n"
            "print(c.hydra.launcher._target_, c.hydra.launcher.n_jobs)\n")
    for env in ({**os.environ, "PYTHONPATH": str(ROOT)}, {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}):
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env)
        assert p.returncode == 0, p.stderr
        assert p.stdout.split() == ["hydra_plugins.wmr_exp_batch.joblib_launcher.ChunkedJoblibLauncher", "3"]


def test_submitit_local_gives_the_same_table(basic_sweep, tmp_path):
    p = multirun(tmp_path, "controller=pd", "seed=0,1", *TINY, "hydra/launcher=submitit_local",
                 "hydra.launcher.timeout_min=10")
    assert p.returncode == 0, p.stderr
    assert (tmp_path / ".submitit").is_dir()
    t = table(tmp_path)
    assert len(t) == 2 * len(ERRORS) and (t["status"] == "ok").all()
    ref = table(basic_sweep[0])
    for seed in (0, 1):
        a = t[t["seed"] == seed][ALL].to_numpy()
        b = ref[(ref["seed"] == seed) & (ref["controller"] == "pd")][ALL].to_numpy()
        np.testing.assert_array_equal(a, b)


def test_submitit_tasks_of_several_jobs_run_them_as_batches(basic_sweep, tmp_path):
    """hydra.launcher.jobs_per_task=2: 3 jobs in an array of 2 tasks (SLURM's stand-in), each
    task a batch of consecutive jobs, with the same run directories and results as one job a
    task; a bad value is one line."""
    from fake_slurm import environment, scripts

    slurm = tmp_path / "slurm"
    p = multirun(tmp_path / "sweep", "controller=pd", "seed=0,1,2", *TINY, "hydra/launcher=slurm_cpu",
                 "hydra.launcher.jobs_per_task=2", env=environment(slurm), timeout=300)
    assert p.returncode == 0, p.stderr
    assert "3 jobs in 2 tasks of at most 2 (hydra.launcher.jobs_per_task), each a batch" in p.stderr + p.stdout
    (script,) = scripts(slurm)
    assert "#SBATCH --array=0-1%2" in script.splitlines(), script
    t = table(tmp_path / "sweep")
    assert sorted(t.drop_duplicates("run")["seed"]) == [0, 1, 2] and (t["status"] == "ok").all()
    ref = table(basic_sweep[0])
    for seed in (0, 1):
        np.testing.assert_array_equal(t[t["seed"] == seed][ALL].to_numpy(),
                                      ref[(ref["seed"] == seed) & (ref["controller"] == "pd")][ALL].to_numpy())
    assert sorted(p.name for p in (tmp_path / "sweep").iterdir() if (p / "summary.json").exists()) == \
        [f"{i}_controller=pd,logging.timeseries=False,seed={i},sim.T=0.3" for i in range(3)]

    for bad in ("0", "1.5", "true"):
        p = multirun(tmp_path / f"bad{bad}", "controller=pd", "seed=0,1", *TINY, "hydra/launcher=submitit_local",
                     f"hydra.launcher.jobs_per_task={bad}")
        errors = [ln for ln in p.stderr.splitlines() if "error" in ln.lower()]
        assert p.returncode == 2 and len(errors) == 1 and "jobs_per_task" in errors[0], p.stderr[-2000:]
        assert "Traceback" not in p.stderr and not (tmp_path / f"bad{bad}").exists()


def test_settle_spreads_a_tasks_returns_over_its_jobs_and_names_a_failed_tasks_error(caplog):
    import submitit
    from hydra.core.utils import JobReturn

    from hydra_plugins.wmr_exp_batch.submitit_launchers import settle

    class Task:
        def __init__(self, result=None, error=None):
            self.result, self.error = result, error

        def results(self):
            if self.error:
                raise submitit.core.utils.UncompletedJobError(self.error)
            return [self.result]

    ok = [JobReturn(overrides=[f"seed={i}"]) for i in range(2)]
    trace = "Job (task=0) failed during processing with trace:\n----\nTraceback (most recent call last):\n" \
            "  File \"x.py\", line 1\nRuntimeError: batch launcher: writing jobs 1..1 failed\n"
    overrides = [[f"seed={i}"] for i in range(5)]
    with caplog.at_level(logging.ERROR):
        out = settle([Task(ok), Task(error=trace), Task(ok[:1])], 10, overrides, [range(0, 2), range(2, 4), range(4, 5)])
    assert out[:2] == ok and out[4] is ok[0] and len(out) == 5
    assert [r.return_value for r in out[2:4]] == [None, None] and out[2].overrides == ["seed=2"]
    (line,) = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert line == ("the task of jobs #12..#13 ended without its result (killed?): Job (task=0) failed during "
                    "processing with trace: RuntimeError: batch launcher: writing jobs 1..1 failed"), line
    # a task that left no result: submitit's second line says the state it ended in
    caplog.clear()
    gone = ("Job 1008_0 (task: 0) with path /s/.submitit/1008_0/1008_0_0_result.pkl\nhas not produced any output "
            "(state: OUT_OF_MEMORY)\nError stream produced:\n----------------------------------------\n")
    with caplog.at_level(logging.ERROR):
        settle([Task(error=gone)], 3, overrides, [range(0, 1)])
    (line,) = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert line.endswith("ended without its result (killed?): Job 1008_0 (task: 0) with path "
                         "/s/.submitit/1008_0/1008_0_0_result.pkl has not produced any output (state: OUT_OF_MEMORY)"), line


@pytest.mark.slow
@pytest.mark.parametrize("per_task", [1, 2])
def test_a_submitit_job_that_dies_without_its_result_leaves_the_sweep_its_table(tmp_path, per_task):
    """A task killed without a chance to write anything (SIGKILL, the out-of-memory killer, a lost
    node): the launcher logs it and waits for the others, and the end of the sweep writes the
    table and exits 1 (it was submitit's UncompletedJobError traceback, and no table).  A task of
    two jobs (jobs_per_task) takes both with it."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(  # the first submitit worker to start kills itself
        "import os, signal, sys\n"
        "if sys.argv[:1] == ['-m'] and '.submitit' in ' '.join(sys.argv[1:]):\n"
        "    try:\n"
        "        os.close(os.open(os.environ['KILL_ONCE'], os.O_CREAT | os.O_EXCL))\n"
        "    except FileExistsError:\n"
        "        pass\n"
        "    else:\n"
        "        os.kill(os.getpid(), signal.SIGKILL)\n")
    sweep = tmp_path / "sweep"
    seeds = "0,1" if per_task == 1 else "0,1,2,3"
    p = multirun(sweep, "controller=pd", f"seed={seeds}", *TINY, "hydra/launcher=submitit_local",
                 f"hydra.launcher.jobs_per_task={per_task}",
                 env={"PYTHONPATH": f"{hook}{os.pathsep}{ROOT}", "KILL_ONCE": str(tmp_path / "killed")})
    assert (tmp_path / "killed").exists()
    assert p.returncode == 1, p.stderr[-3000:]
    logs = p.stdout + p.stderr
    assert "ended without its result (killed?)" in logs and "Traceback" not in logs, logs[-3000:]
    n = 2 * per_task
    assert f"{per_task} of {n} jobs left no run directory" in p.stderr, p.stderr[-3000:]
    t = table(sweep)
    assert len(t) == per_task * len(ERRORS) and (t["status"] == "ok").all()


def test_submitit_slurm_runs_the_sweep_as_an_array_job(basic_sweep, tmp_path):
    """hydra/launcher=slurm_cpu (the README's example) end to end, on a stand-in for SLURM's
    commands (tests/fake_slurm.py): one array job whose script carries the launcher's settings and
    setup lines, each task a run of its own, the sweep table written by the launching process."""
    from fake_slurm import environment, scripts

    slurm = tmp_path / "slurm"
    p = multirun(tmp_path / "sweep", "controller=pd", "seed=0,1", *TINY, "hydra/launcher=slurm_cpu",
                 "hydra.launcher.setup=['export WMR_EXP_SLURM_SETUP=ran']", env=environment(slurm), timeout=300)
    assert p.returncode == 0, p.stderr
    (script,) = scripts(slurm)  # the sweep is one array job
    for line in ("#SBATCH --job-name=wmr_exp", "#SBATCH --partition=cpu", "#SBATCH --cpus-per-task=1", "#SBATCH --mem=2GB",
                 "#SBATCH --time=30", "#SBATCH --array=0-1%2", "export WMR_EXP_SLURM_SETUP=ran"):
        assert line in script.splitlines(), line
    t = table(tmp_path / "sweep")
    assert len(t) == 2 * len(ERRORS) and (t["status"] == "ok").all()
    ref = table(basic_sweep[0])
    for seed in (0, 1):
        np.testing.assert_array_equal(t[t["seed"] == seed][ALL].to_numpy(),
                                      ref[(ref["seed"] == seed) & (ref["controller"] == "pd")][ALL].to_numpy())
    for _, s in summaries(tmp_path / "sweep").values():  # each run in the job's environment
        assert s["environment"]["env"].get("WMR_EXP_SLURM_SETUP") == "ran", s["environment"]


@pytest.mark.parametrize("per_task", [1, 2])
def test_resume_under_slurm_submits_only_the_tasks_whose_runs_are_incomplete(tmp_path, per_task):
    """resume=true under submitit_slurm submitted every task, each to wait in the queue and start
    Python only to find its run complete: the launcher finds the complete runs itself and
    submits nothing when all are, and only the tasks that hold an incomplete run otherwise."""
    from fake_slurm import environment, scripts

    slurm, sweep = tmp_path / "slurm", tmp_path / "sweep"
    args = ["controller=pd", "seed=0,1,2", *TINY, "hydra/launcher=slurm_cpu", f"hydra.launcher.jobs_per_task={per_task}"]
    assert multirun(sweep, *args, env=environment(slurm), timeout=300).returncode == 0
    before = summaries(sweep)
    assert len(before) == 3 and len(scripts(slurm)) == 1

    p = multirun(sweep, *args, "resume=true", env=environment(slurm), timeout=300)
    assert p.returncode == 0, p.stderr
    log = p.stderr + p.stdout
    assert len(scripts(slurm)) == 1, log  # nothing submitted
    assert "resume: 3 of 3 jobs complete; 0 tasks submitted" in log and "3/3 runs done" in log, log
    assert log.count("not submitted") == 3 and summaries(sweep) == before

    victim = sorted(before)[1]  # job 1: with two jobs a task, it shares the first task with job 0
    (sweep / victim / "metrics.csv").unlink()
    p = multirun(sweep, *args, "resume=true", env=environment(slurm), timeout=300)
    assert p.returncode == 0, p.stderr
    log = p.stderr + p.stdout
    assert "resume: 2 of 3 jobs complete; 1 task submitted" in log, log
    # with two jobs a task, job 0 goes with job 1's task, which skips it; job 2's task is not submitted
    assert log.count("not submitted") == (2 if per_task == 1 else 1), log
    assert per_task == 1 or "2 jobs in 1 tasks of at most 2" in log, log
    assert len(scripts(slurm)) == 2 and "#SBATCH --array" not in scripts(slurm)[1], scripts(slurm)[1]  # one task
    again = summaries(sweep)
    assert [k for k in again if again[k][0] != before[k][0]] == [victim]
    assert len(table(sweep)) == 3 * len(ERRORS) and (table(sweep)["status"] == "ok").all()


def test_resume_under_submitit_with_a_directory_only_the_task_can_name(tmp_path):
    """hydra.sweep.subdir=${hydra.job.id}: the launching process cannot name a job's directory
    before its task runs; such a job is submitted and skips itself (the launcher's check ended
    the sweep with MissingMandatoryValue)."""
    args = ["controller=pd", "seed=0,1", *TINY, "hydra/launcher=submitit_local", "hydra.sweep.subdir=${hydra.job.id}"]
    assert multirun(tmp_path, *args).returncode == 0
    p = multirun(tmp_path, *args, "resume=true")
    assert p.returncode == 0, p.stderr
    assert "2/2 runs done (0 failed, 0 diverged, 2 skipped)" in p.stderr + p.stdout, p.stderr


@pytest.mark.slow  # waits for the fake array's tasks to end
def test_ctrl_c_of_a_slurm_sweep_says_how_to_stop_the_array_that_goes_on(tmp_path):
    """The array job does not stop with the launching process: Ctrl-C said only "interrupted",
    and a resubmission meanwhile would start the same jobs twice."""
    from fake_slurm import environment

    slurm = tmp_path / "slurm"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), **environment(slurm)}
    p = subprocess.Popen([sys.executable, "-m", "wmr_exp", "-m", "controller=pd", "seed=0,1", "sim.T=300",
                          "logging.timeseries=false", "hydra/launcher=slurm_cpu", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT, env=env)
    deadline = time.monotonic() + 120
    while not list((slurm / "state").glob("*.sbatch")) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # waiting for the tasks' results
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=120)
    assert p.returncode == 130, out
    assert "the array job 1000 goes on in SLURM: scancel 1000 stops it; once it is done, python -m wmr_exp.aggregate " \
           f"{tmp_path / 'sweep'} makes the table" in out, out
    while any(f.read_text() in ("PENDING", "RUNNING") for f in (slurm / "state").glob("*.state")) \
            and time.monotonic() < deadline + 120:  # the tasks end on their own
        time.sleep(0.2)


def test_a_key_of_the_swept_options_set_with_plus_plus_reaches_every_job(tmp_path):
    """-m controller=pd,pd_tuned controller.kp=... is refused (Hydra composes the default
    controller first), and the line says to write ++controller.kp=...: that runs, every job with
    the value, and a swept option without the key is refused by its own job."""
    p = multirun(tmp_path / "plain", "controller=pd,pd_tuned", "controller.kp=[1.5,2.5]", *TINY)
    assert p.returncode == 2 and "; ++controller.kp=[1.5,2.5] sets it in every job" in p.stderr, p.stderr
    p = multirun(tmp_path / "pp", "controller=pd,pd_tuned,lqr", "++controller.kp=[1.5,2.5]", *TINY)
    assert p.returncode == 1, p.stderr
    got = {s["controller"]: s for _, s in summaries(tmp_path / "pp").values()}
    assert [got[c]["config"]["controller"]["kp"] for c in ("pd", "pd_tuned")] == [[1.5, 2.5]] * 2
    assert got["lqr"]["status"] == "failed" and got["lqr"]["reason"].startswith("ConfigError: controller.kp: unknown key")


@pytest.mark.parametrize("launcher", [[], ["hydra/launcher=batch"]], ids=["basic", "batch"])
def test_a_job_named_after_another_option_is_refused_and_the_others_run(tmp_path, launcher):
    p = multirun(tmp_path, "controller=pd", "controller.name=lqr,pd_mine,pd", *TINY, *launcher)
    assert p.returncode == 1, p.stderr
    status = {s["controller"]: s["status"] for _, s in summaries(tmp_path).values()}
    assert status == {"lqr": "failed", "pd_mine": "ok", "pd": "ok"}
    refused = [s for _, s in summaries(tmp_path).values() if s["status"] == "failed"][0]
    assert "controller.name = lqr is not allowed" in refused["reason"]


@pytest.mark.parametrize("launcher", [[], ["hydra/launcher=batch"]], ids=["basic", "batch"])
def test_options_of_the_users_label_their_runs(tmp_path, launcher):
    """A trajectory option of the user's (a larger circle: its name is the shape) is labelled by the
    option chosen; a disturbance option that extends step under a name of its own by that name,
    and one that keeps step's name is refused (it would be tabulated as step)."""
    own = tmp_path / "myconf"
    (own / "trajectory").mkdir(parents=True)
    (own / "disturbance").mkdir()
    (own / "trajectory" / "big_circle.yaml").write_text("defaults:\n  - circle\n  - _self_\nv_r: 0.8\nw_r: 0.2\n")
    (own / "disturbance" / "bigstep.yaml").write_text(
        "defaults:\n  - step\n  - _self_\nname: bigstep\nstep:\n  amplitude: [1.0, 1.0]\n")
    (own / "disturbance" / "nameless.yaml").write_text("defaults:\n  - step\n  - _self_\n")
    sweep = tmp_path / "sweep"
    p = multirun(sweep, "--config-dir", str(own), "controller=lqr", "trajectory=circle,big_circle",
                 "disturbance=bigstep,nameless", *TINY, *launcher)
    assert p.returncode == 1, p.stderr
    t = table(sweep)
    t = t[t.error == "e_x"]
    got = sorted(zip(t.trajectory, t.disturbance, t.status))
    assert got == [("big_circle", "bigstep", "ok"), ("big_circle", "step", "failed"),
                   ("circle", "bigstep", "ok"), ("circle", "step", "failed")], got
    assert t[t.status == "failed"].reason.str.contains(
        "disturbance.name = step is not allowed; allowed: a name of this disturbance's own").all()
    from wmr_exp.report import loading

    _, conds = loading.load([sweep], log=io.StringIO())
    named = sorted(c.label for c in conds if c.n)  # the refused runs are conditions without values
    assert named == ["lqr · trajectory=big_circle", "lqr · trajectory=circle"], named


@pytest.mark.parametrize("launcher", [[], ["hydra/launcher=batch"]], ids=["basic", "batch"])
def test_resume_skips_complete_runs(tmp_path, launcher):
    args = ["controller=pd", "seed=0,1,2", *TINY, *launcher]
    assert multirun(tmp_path, *args).returncode == 0
    before = summaries(tmp_path)
    assert len(before) == 3

    # everything complete: nothing runs (nor with another progress period, which resume ignores)
    p = multirun(tmp_path, *args, "resume=true", "logging.progress=30")
    assert p.returncode == 0, p.stderr
    after = summaries(tmp_path)
    assert after == before
    log = p.stderr + p.stdout
    assert log.count("skipped") >= 3 and "3/3 runs done" in log
    assert "simulations started" not in log  # the batch launcher simulates none of them

    # other values in the same directories: every job runs again, none counts as skipped (the
    # progress once counted every complete directory found at the start: "6/3 runs done")
    other = tmp_path.with_name(tmp_path.name + "_other")
    shutil.copytree(tmp_path, other)
    p = multirun(other, "controller=pd", "seed=3,4,5", *TINY, *launcher, "resume=true")
    assert p.returncode == 0, p.stderr
    log = p.stderr + p.stdout
    assert "3/3 runs done (0 failed, 0 diverged)," in log and "skipped)" not in log, log

    victim = sorted(before)[1]
    (tmp_path / victim / "metrics.csv").unlink()  # incomplete now
    p = multirun(tmp_path, *args, "resume=true")
    assert p.returncode == 0, p.stderr
    again = summaries(tmp_path)
    executed = [k for k in again if again[k][0] != before[k][0]]
    assert executed == [victim]
    assert (tmp_path / victim / "metrics.csv").is_file()
    assert len(table(tmp_path)) == 3 * len(ERRORS)


@pytest.mark.parametrize("launcher", ["basic", "batch", "joblib"])
def test_resume_of_a_grown_sweep_finds_its_runs_under_their_old_numbers(tmp_path, launcher):
    """A job's directory is named after its number, which changes when a sweep's list grows
    (controller=pd,lqr seed=0,1 -> seed=0,1,2: lqr seed=0 is job 3, not 2): the resumed sweep
    finds those runs under their old names, runs only the new ones and leaves no duplicate (it
    ran lqr again as 3_... and 4_..., and the table had 8 runs)."""
    assert multirun(tmp_path, "controller=pd,lqr", "seed=0,1", *TINY).returncode == 0
    before = summaries(tmp_path)
    p = multirun(tmp_path, "controller=pd,lqr", "seed=0,1,2", *TINY, "resume=true", f"hydra/launcher={launcher}")
    assert p.returncode == 0, p.stderr
    after = summaries(tmp_path)
    assert {k: v for k, v in after.items() if k in before} == before  # none of them ran again
    assert sorted(set(after) - set(before)) == ["2_controller=pd,logging.timeseries=False,seed=2,sim.T=0.3",
                                                "5_controller=lqr,logging.timeseries=False,seed=2,sim.T=0.3"]
    assert sorted(p.name for p in tmp_path.iterdir() if p.is_dir()) == sorted(after)  # no bare job directory
    t = table(tmp_path).drop_duplicates("run")
    assert sorted(zip(t.controller, t.seed)) == [(c, s) for c in ("lqr", "pd") for s in (0, 1, 2)]
    log = p.stderr + p.stdout
    assert log.count("is complete in") == 2 and "6/6 runs done (0 failed, 0 diverged, 4 skipped)" in log, log[-3000:]


def test_completed_checks_status_metrics_and_config(tmp_path):
    cfg = make_cfg("controller=pd", *TINY)
    run(cfg, tmp_path)
    assert sweep.completed(tmp_path, cfg)["status"] == "ok"
    assert sweep.completed(tmp_path, make_cfg("controller=pd", *TINY, "resume=true", "logging.progress=0")) is not None
    assert sweep.completed(tmp_path, make_cfg("controller=pd", *TINY, "seed=1")) is None  # another config
    metrics = (tmp_path / "metrics.csv").read_text()
    lines = metrics.splitlines(keepends=True)
    # metrics.csv empty, without its error column, not text, cut at a line's end, cut in a row
    for cut in ("", "ISE\n", "\udcff", lines[0], "".join(lines[:3]), metrics[:-40]):
        (tmp_path / "metrics.csv").write_text(cut, errors="surrogateescape")
        assert sweep.completed(tmp_path, cfg) is None, repr(cut)
    (tmp_path / "metrics.csv").write_text(metrics)
    assert sweep.completed(tmp_path, cfg) is not None
    s = json.loads((tmp_path / "summary.json").read_text())
    for other in ([s], "ok"):  # valid JSON, but no summary (an AttributeError ended the sweep)
        (tmp_path / "summary.json").write_text(json.dumps(other))
        assert sweep.completed(tmp_path, cfg) is None
    (tmp_path / "summary.json").write_text(json.dumps({**s, "status": "failed"}))
    assert sweep.completed(tmp_path, cfg) is None


@pytest.mark.parametrize("name", ["timeseries.parquet", "signals.mcap"])
def test_a_run_whose_signal_file_was_removed_or_cut_is_not_complete(name, tmp_path):
    both = ("sim.T=0.3", "logging.timeseries=true", "logging.mcap=true")
    cfg = make_cfg("controller=pd", *both)
    run(cfg, tmp_path)
    whole = (tmp_path / name).read_bytes()
    for spoiled in (b"", whole[:1000], whole[:-1], b"x" + whole[1:]):
        (tmp_path / name).write_bytes(spoiled)
        assert sweep.completed(tmp_path, cfg) is None, len(spoiled)
        # nor is it counted by the sweep's opening line ("N complete run directories found")
        assert sweep.count_complete(tmp_path) == 0, len(spoiled)
    (tmp_path / name).unlink()
    assert sweep.completed(tmp_path, cfg) is None
    (tmp_path / name).write_bytes(whole)
    assert sweep.completed(tmp_path, cfg) is not None and sweep.count_complete(tmp_path) == 1
    # a run that was told not to write the file is complete without it
    off = "logging.timeseries=false" if name == "timeseries.parquet" else "logging.mcap=false"
    other = tmp_path / "off"
    run(make_cfg("controller=pd", *both, off), other)
    assert not (other / name).exists() and sweep.completed(other, make_cfg("controller=pd", *both, off)) is not None


def test_the_config_digest_leaves_out_the_keys_that_change_no_result(tmp_path):
    # a run re-made by resume=true (or with another progress period) has its first run's digest
    run(make_cfg("controller=pd", *TINY), tmp_path / "a")
    run(make_cfg("controller=pd", *TINY, "resume=true", "logging.progress=5"), tmp_path / "b")
    run(make_cfg("controller=pd", *TINY, "seed=1"), tmp_path / "c")
    sha = [json.loads((tmp_path / d / "summary.json").read_text())["config_sha256"] for d in "abc"]
    assert sha[0] == sha[1] != sha[2]


def test_aggregate_reports_corrupt_run_files_as_failed_runs(tmp_path):
    good = tmp_path / "0_seed=0"
    run(make_cfg("controller=pd", *TINY), good)
    (good / ".hydra").mkdir()
    (good / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["controller=pd", "seed=0"]))
    cases = {  # run -> (what is done to its files, the reason the table gives)
        "1_seed=1": (lambda d: (d / "metrics.csv").write_text("ISE\n"), "corrupt metrics.csv (ValueError: no 'error' column)"),
        "2_seed=2": (lambda d: (d / "metrics.csv").write_text(""), "corrupt metrics.csv (ValueError: empty)"),
        "3_seed=3": (lambda d: (d / "metrics.csv").write_bytes(b"\xff\xfe\x00"), "corrupt metrics.csv (UnicodeDecodeError"),
        "4_seed=4": (lambda d: (d / "metrics.csv").unlink(), "no metrics.csv; summary.json says ok"),
        "5_seed=5": (lambda d: (d / "summary.json").write_text("{}"), "corrupt summary.json (status None"),
        "6_seed=6": (lambda d: (d / "summary.json").write_text('{"status": "weird"}'), "corrupt summary.json (status 'weird'"),
        "7_seed=7": (lambda d: (d / "metrics.csv").write_text((d / "metrics.csv").read_text().splitlines(True)[0]),
                     "corrupt metrics.csv (ValueError: lacks row(s) e_x, e_y, e_theta, e_v, e_w)"),
        "8_seed=8": (lambda d: (d / "metrics.csv").write_text((d / "metrics.csv").read_text()[:-40]),
                     "corrupt metrics.csv (ValueError: a row of"),
    }
    for name, (spoil, _) in cases.items():
        shutil.copytree(good, tmp_path / name)
        spoil(tmp_path / name)
    assert aggregate.main([str(tmp_path)]) == 1  # failed runs, and a table nonetheless
    t = table(tmp_path)
    assert len(t) == (len(cases) + 1) * len(ERRORS)
    reasons = t.drop_duplicates("run").set_index("run")
    assert reasons.loc["0_seed=0", "status"] == "ok"
    for name, (_, reason) in cases.items():
        assert reasons.loc[name, "status"] == "failed" and reasons.loc[name, "reason"].startswith(reason), \
            (name, reasons.loc[name, "reason"])


@pytest.mark.parametrize("launcher", ["basic", "joblib"])
def test_failures_are_isolated_and_reported(launcher, tmp_path):
    # q0 of the wrong length is refused when the job starts (failed); a PD loop sampled far too
    # slowly for a high gain grows past sim.bound (diverged: a result, not a failure).  The
    # first job is a refused one (the joblib launcher's warm-up before the fork meets it).
    p = multirun(tmp_path, "controller=pd", "sim=sampled", "sim.dt=0.1", "sim.T=2", "sim.bound=1e3",
                 "logging.timeseries=false", "controller.kp=[5.0,5.0],[60.0,60.0]", "sim.q0=[1.0,1.0],[1.0,1.0,0.5]",
                 f"hydra/launcher={launcher}")
    assert p.returncode == 1
    assert "2 of 4 runs failed" in p.stderr
    assert (f"the same command with resume=true hydra.sweep.dir={tmp_path} runs them again; a refused config is "
            f"refused again until it is corrected)") in p.stderr
    # a refused config is logged as its one line, without a traceback (the run is not a bug)
    logs = p.stdout + p.stderr
    assert logs.count("refused (recorded in its summary.json)") == 2 and "Traceback" not in logs, logs[-3000:]
    t = table(tmp_path)
    assert len(t) == 4 * len(ERRORS)
    runs = t.drop_duplicates("run").set_index(["sim.q0", "controller.kp"])
    assert runs.loc[("[1.0,1.0,0.5]", "[5.0,5.0]"), "status"] == "ok"
    assert runs.loc[("[1.0,1.0,0.5]", "[60.0,60.0]"), "status"] == "diverged"
    failed = runs[runs["status"] == "failed"]
    assert len(failed) == 2 and all(q == "[1.0,1.0]" for q, _ in failed.index)
    assert all("sim.q0" in r for r in failed["reason"])
    assert t[t["status"] == "failed"][ALL].isna().all().all()
    refused = [s for _, s in summaries(tmp_path).values() if s["status"] == "failed"]
    assert len(refused) == 2 and all("t_end" in s and s["t_end"] is None for s in refused), refused  # README's contract
    _same_files_as_pandas(tmp_path)
    assert aggregate.main([str(tmp_path)]) == 1


@pytest.mark.parametrize("launcher,bad", [("basic", ["seed=0,1", "plant.m=-1"]),
                                          ("batch", ["plant.m=-1,-2"]),
                                          ("joblib", ["controller=pd,lqr", "sim.q0=[1.0,1.0]"])])
def test_a_sweep_whose_every_job_is_refused_is_refused_before_it_runs(launcher, bad, tmp_path):
    """Bad input common to every job (not swept, or swept to bad values only) is one line and
    exit 2 before anything runs; it was a failed run directory a job and exit 1."""
    sweep = tmp_path / "sweep"
    p = multirun(sweep, *bad, *TINY, f"hydra/launcher={launcher}")
    assert p.returncode == 2, p.stderr
    errors = [ln for ln in p.stderr.splitlines() if "error" in ln.lower()]
    key = "plant.m" if "plant.m" in " ".join(bad) else "sim.q0"
    assert len(errors) == 1 and errors[0].startswith(f"wmr_exp: error: {key} = ") and "Traceback" not in p.stderr, p.stderr
    assert "is refused, so none was run" in errors[0], errors[0]
    assert not sweep.exists()


def test_a_sweep_is_judged_by_its_own_jobs_not_by_older_failures_in_its_folder(tmp_path):
    """A preset's folder is fixed: a failed run of an earlier sweep that none of this sweep's jobs
    runs again stays in the table, but this sweep ends ok (it exited 1, saying resume would help)."""
    assert multirun(tmp_path, "controller=pd", "controller.name=lqr,pd_mine", "seed=0", *TINY).returncode == 1
    p = multirun(tmp_path, "controller=pd", "seed=0", *TINY, "resume=true")
    assert p.returncode == 0, p.stderr
    assert "the folder also holds 1 failed or interrupted run from before this sweep" in p.stdout + p.stderr
    assert "failed run " not in p.stdout + p.stderr
    assert (table(tmp_path).drop_duplicates("run")["status"] == "failed").sum() == 1  # still in the table
    # the failing job itself, again: refused again, and counted
    p = multirun(tmp_path, "controller=pd", "controller.name=lqr,pd_mine", "seed=0", *TINY, "resume=true")
    assert p.returncode == 1 and "1 of 3 runs failed" in p.stdout + p.stderr, p.stderr


def test_a_refused_sweep_in_the_default_directory_leaves_no_dated_folder(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1", "plant.m=-1", *TINY], capture_output=True,
                       text=True, timeout=300, cwd=tmp_path, env=env)
    assert p.returncode == 2, p.stderr
    assert [q.relative_to(tmp_path).as_posix() for q in tmp_path.rglob("*")] in ([], ["runs"], ["runs", "runs/multirun"])


import contextlib as _contextlib


@_contextlib.contextmanager
def caplog_at(name: str):
    """The messages logged to ``name`` meanwhile (its level INFO)."""
    records: list = []

    class _Keep(logging.Handler):
        def emit(self, record):
            records.append(record.getMessage())

    logger, handler = logging.getLogger(name), _Keep()
    level = logger.level
    logger.setLevel(logging.INFO)
    logger.addHandler(handler)
    try:
        yield records
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def test_a_sweep_with_an_interrupted_run_or_a_missing_job_exits_nonzero(tmp_path, monkeypatch):
    """A worker stopped by a signal of its own (a SLURM task's preemption or time limit, a kill
    of one joblib worker) finalizes its run as interrupted and starts none of its queued jobs,
    while the launching process ends normally: the end of the sweep says so and exits 1."""
    from omegaconf import OmegaConf

    from wmr_exp.sweep import SweepCallback, SweepFailed

    p = multirun(tmp_path, "controller=pd", "seed=0,1,2", *TINY)
    assert p.returncode == 0, p.stderr
    config = OmegaConf.load(tmp_path / "multirun.yaml")
    runs = sorted(d for d in tmp_path.iterdir() if (d / "summary.json").is_file())
    s = json.loads((runs[0] / "summary.json").read_text())
    (runs[0] / "summary.json").write_text(json.dumps({**s, "status": "interrupted", "reason": "SIGTERM at t = 0.1 s"}))
    with pytest.raises(SweepFailed, match=r"1 of 3 runs were interrupted \(column 'reason'"):
        SweepCallback().on_multirun_end(config)
    assert aggregate.main([str(tmp_path)]) == 1
    shutil.rmtree(runs[2])  # a job its worker never started
    with pytest.raises(SweepFailed, match=r": 1 of 2 runs were interrupted, 1 of 3 jobs left no run directory"):
        SweepCallback().on_multirun_end(config)
    # no job left a run directory (every task died): no table is written, and none is named
    empty = tmp_path / "empty"
    empty.mkdir()
    config.hydra.sweep.dir = str(empty)
    with caplog_at("wmr_exp.sweep") as records, pytest.raises(SweepFailed, match=r"3 of 3 jobs left no run directory"):
        SweepCallback().on_multirun_end(config)
    assert any("0 runs" in m and "no table (no run directory to gather)" in m for m in records), records
    assert list(empty.iterdir()) == []
    config.hydra.sweep.dir = str(tmp_path)
    # the launching process itself was signalled: the table is written and the command line
    # exits with the signal's status (130/143), not 1
    from wmr_exp import cli

    monkeypatch.setattr(cli, "signalled", lambda: 15)
    (tmp_path / "sweep_metrics.csv").unlink()
    SweepCallback().on_multirun_end(config)
    assert (tmp_path / "sweep_metrics.csv").is_file()


def _same_files_as_pandas(sweep_dir: Path) -> None:
    """The sweep table's files are the ones pandas writes of its DataFrame (aggregate writes
    them without pandas): the CSV byte for byte, the parquet file's schema and values."""
    import pyarrow.parquet as pq

    frame = aggregate.collect(sweep_dir)
    assert (sweep_dir / "sweep_metrics.csv").read_text() == frame.to_csv(index=False, float_format="%.17g")
    frame.to_parquet(sweep_dir / "by_pandas.parquet", index=False)
    ours, theirs = (pq.read_table(sweep_dir / f).replace_schema_metadata(None)
                    for f in ("sweep_metrics.parquet", "by_pandas.parquet"))
    assert ours.schema == theirs.schema and ours.equals(theirs)
    pd.testing.assert_frame_equal(pd.read_parquet(sweep_dir / "sweep_metrics.parquet"), frame)
    (sweep_dir / "by_pandas.parquet").unlink()


def test_a_sweep_and_its_table_never_import_pandas(tmp_path):
    """The end of a sweep (its table, counts and failures) and ``python -m wmr_exp.aggregate``
    run without pandas (~0.3 s of import)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    probe = "import atexit, sys\natexit.register(lambda: print('PANDAS', 'pandas' in sys.modules))\n"
    sweep_run = probe + (f"sys.argv = ['wmr_exp', '-m', 'controller=pd', 'seed=0,1', 'sim.q0=[1.0,1.0],[0.0,0.0,0.0]', "
                         f"{', '.join(repr(a) for a in TINY)}, 'hydra.sweep.dir={tmp_path}']\n"
                         "import runpy\nrunpy.run_module('wmr_exp', run_name='__main__')\n")
    p = subprocess.run([sys.executable, "-c", sweep_run], capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert p.returncode == 1 and "2 of 4 runs failed" in p.stderr, p.stderr[-2000:]  # (a refused sim.q0)
    assert "PANDAS False" in p.stdout
    (tmp_path / "sweep_metrics.csv").unlink()
    again = probe + f"from wmr_exp import aggregate\nrc = aggregate.main([{str(tmp_path)!r}])\n"
    p = subprocess.run([sys.executable, "-c", again], capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert "4 runs: 2 ok, 0 diverged, 2 failed" in p.stdout and "PANDAS False" in p.stdout, p.stdout + p.stderr
    _same_files_as_pandas(tmp_path)


def test_single_refused_run_exits_nonzero(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "sim.q0=[1.0,1.0]", *TINY, f"hydra.run.dir={tmp_path}"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert p.returncode == 2 and "sim.q0" in p.stderr  # outside a multirun a bad job still stops it


def test_aggregate_takes_runs_made_from_python(tmp_path):
    """run(cfg, dir) writes no .hydra/: the table has such runs too, with their labels and no
    overridden parameters (aggregate said 'no run directory' and collect() gave an empty table)."""
    for c in ("pd", "lqr"):
        run(make_cfg(f"controller={c}", *TINY), tmp_path / c)
    assert aggregate.main([str(tmp_path)]) == 0
    t = table(tmp_path)
    assert sorted(t.drop_duplicates("run")["controller"]) == ["lqr", "pd"] and len(t) == 2 * len(ERRORS)
    assert (t["status"] == "ok").all()


def test_aggregate_counts_the_jobs_that_left_no_run_directory(tmp_path, capsys):
    """On demand as at a sweep's end: jobs of the sweep (its multirun.yaml) that left no run
    directory (a killed task, a sweep still running) make the exit status 1 and are named, with
    the command that runs them; the aggregate said all was well."""
    sweep = tmp_path / "sweep"
    p = multirun(sweep, "controller=pd", "seed=0,1,2", *TINY)
    assert p.returncode == 0, p.stderr
    assert aggregate.main([str(sweep)]) == 0
    # a sweep refused before any job left its own multirun.yaml, whose jobs then all counted as lost
    before = (sweep / "multirun.yaml").read_bytes()
    p = multirun(sweep, "controller=pd", "seed=0,1", "plant.m=-1", *TINY)
    assert p.returncode == 2 and (sweep / "multirun.yaml").read_bytes() == before, p.stderr
    assert aggregate.main([str(sweep)]) == 0
    shutil.rmtree(next(sweep.glob("1_*")))
    capsys.readouterr()
    assert aggregate.main([str(sweep)]) == 1
    out = capsys.readouterr().out
    assert (f"{sweep}: 1 of 3 jobs of the sweep its multirun.yaml describes left no run directory (still running, "
            f"or stopped before they started); the same command with resume=true hydra.sweep.dir={sweep} runs them") in out


def test_a_sweep_folder_is_held_by_one_sweep_at_a_time(tmp_path):
    """The folder's lock: held by this process, another one is refused with one line naming the
    key; released, the folder is free again (and a new folder is made for the lock)."""
    from wmr_exp import sweep as sw

    folder = tmp_path / "new" / "sweep"
    sw.lock_sweep_dir(folder)
    try:
        assert folder.is_dir() and not any(folder.iterdir())  # no lock file in it
        probe = ("import sys; from pathlib import Path; from wmr_exp import sweep, validate\n"
                 "try:\n    sweep.lock_sweep_dir(Path(sys.argv[1]))\nexcept validate.ConfigError as e:\n"
                 "    print(e); sys.exit(2)\n")
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        p = subprocess.run([sys.executable, "-c", probe, str(folder)], capture_output=True, text=True, env=env)
        assert p.returncode == 2 and p.stdout.startswith(
            f"hydra.sweep.dir {folder}: another sweep is running in this folder"), p.stdout + p.stderr
        # forked parts and workers close their copies: the lock goes with the launching process
        from wmr_exp.parallel import run_parts

        (fd,) = sw._HELD.values()

        def copy_open() -> bool:
            try:
                os.fstat(fd)
                return True
            except OSError:
                return False

        assert run_parts([copy_open, copy_open]) == [True, False]
    finally:
        sw.release_sweep_dir(folder)
    p = subprocess.run([sys.executable, "-c", probe, str(folder)], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stdout + p.stderr


@pytest.mark.slow
def test_a_second_sweep_into_a_running_sweeps_folder_is_refused(tmp_path):
    """Two sweeps into one folder at once replaced each other's run files and counted each
    other's runs; the second is refused (exit 2, one line), the first ends as alone."""
    sweep = tmp_path / "sweep"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    first = subprocess.Popen([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1", "sim.T=3000", "sim.dt=0.05",
                              "logging.progress=0", f"hydra.sweep.dir={sweep}"], stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, cwd=tmp_path, env=env)
    for line in first.stdout:
        if "Launching" in line:
            break
    p = multirun(sweep, "seed=5", *TINY)
    out, _ = first.communicate(timeout=300)
    assert p.returncode == 2 and p.stderr.strip().splitlines()[-1] == (
        f"wmr_exp: error: hydra.sweep.dir {sweep}: another sweep is running in this folder (their runs and tables "
        f"would mix); allowed: wait until it ends, or another hydra.sweep.dir"), p.stderr[-2000:]
    assert first.returncode == 0, out[-2000:]
    assert "2 runs: 2 ok" in out and sorted(d.name[0] for d in sweep.iterdir() if d.is_dir()) == ["0", "1"]
    assert multirun(sweep, "seed=5", *TINY).returncode == 0  # free again


def test_aggregate_reports_runs_without_summary(tmp_path):
    good = tmp_path / "0_seed=0"
    run(make_cfg("controller=pd", *TINY), good)
    (good / ".hydra").mkdir()
    (good / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["controller=pd", "seed=0"]))
    killed = tmp_path / "1_seed=1"
    (killed / ".hydra").mkdir(parents=True)
    (killed / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(["controller=pd", "seed=1"]))
    (killed / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"controller": {"name": "pd"}, "seed": 1}))
    cut = tmp_path / "2_seed=2"  # killed while Hydra wrote .hydra/ (in place, not atomically)
    (cut / ".hydra").mkdir(parents=True)
    (cut / ".hydra" / "overrides.yaml").write_text("- controller=pd\n- 'seed")
    (cut / ".hydra" / "config.yaml").write_text("")
    mid_char = tmp_path / "3_seed=3"  # ... even inside a character
    (mid_char / ".hydra").mkdir(parents=True)
    (mid_char / ".hydra" / "overrides.yaml").write_bytes(b"- seed=3\n- +note=\xce")
    (mid_char / ".hydra" / "config.yaml").write_bytes(b"seed: 3\nnote: \xce")
    corrupt = tmp_path / "4_seed=4"  # a summary.json that is not one (cut, or overwritten)
    shutil.copytree(good, corrupt)
    (corrupt / "summary.json").write_text('{"status": "ok", "seed": ')
    written = aggregate.write(tmp_path)
    assert len(written) == 5 * len(ERRORS)
    assert aggregate.status_counts(written) == {"ok": 1, "diverged": 0, "failed": 4}
    reasons = {r["run"]: r["reason"] for r in written.rows}
    assert reasons["4_seed=4"].startswith("corrupt summary.json (JSONDecodeError: "), reasons["4_seed=4"]
    t = written.to_frame()
    k = t[t["run"] == "1_seed=1"]
    assert (k["status"] == "failed").all() and k["reason"].str.contains("no summary.json").all()
    assert (k["controller"] == "pd").all() and (k["seed"] == 1).all()
    _same_files_as_pandas(tmp_path)
    assert (tmp_path / "sweep_metrics.parquet").is_file()
    assert k[list(aggregate.Q0_COLUMNS)].isna().all().all()  # no summary: no initial pose


def test_the_table_has_each_runs_initial_pose(tmp_path):
    """q0_x, q0_y, q0_theta: the pose each run started from (summary.json's q0), drawn per seed
    in ±sim.q0_spread around sim.q0."""
    p = multirun(tmp_path, "controller=pd", "seed=0,1,2", "sim.q0=[0.5,-0.5,0.2]", "sim.q0_spread=[0.3,0.2,0.0]", *TINY)
    assert p.returncode == 0, p.stderr
    t = table(tmp_path)
    runs = t.drop_duplicates("run").set_index("run")
    for run_name, row in runs.iterrows():
        q0 = json.loads((tmp_path / run_name / "summary.json").read_text())["q0"]
        assert [row["q0_x"], row["q0_y"], row["q0_theta"]] == q0
    assert (abs(runs["q0_x"] - 0.5) <= 0.3).all() and (abs(runs["q0_y"] + 0.5) <= 0.2).all()
    assert (runs["q0_theta"] == 0.2).all()  # no spread: exactly sim.q0
    assert runs["q0_x"].nunique() == 3 and runs["q0_y"].nunique() == 3  # one draw per seed
    assert list(t.columns[-7:]) == ["q0_x", "q0_y", "q0_theta", "status", "reason", "t_end", "wall_time"]


# ---- presets -------------------------------------------------------------------------------------
def _jobs(name: str) -> tuple[list[list[str]], object]:
    """The first and the last job of a preset's sweep (intervals: their ends), and its hydra config."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        hc = compose(config_name="config", overrides=[f"+experiment={name}"], return_hydra_config=True).hydra
        parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
        first, last = [f"+experiment={name}"], [f"+experiment={name}"]
        for o in parser.parse_overrides([f"{k}={v}" for k, v in hc.sweeper.params.items()]):
            key = o.get_key_element()
            if o.is_interval_sweep():
                values = [o.value().start, o.value().end]
            elif not o.is_sweep_override():
                values = [o.get_value_element_as_str()]
            else:
                values = list(o.sweep_string_iterator())
            first.append(f"{key}={values[0]}")
            last.append(f"{key}={values[-1]}")
    return [first, last], hc


@pytest.mark.parametrize("name", PRESETS)
def test_preset_composes_and_runs(name, tmp_path):
    text = (ROOT / "conf" / "experiment" / f"{name}.yaml").read_text()
    assert "# Question:" in text  # each preset says what it answers
    jobs, hc = _jobs(name)
    assert hc.sweep.dir == f"runs/sweeps/{name}"  # deterministic: resume finds its runs
    for i, job in enumerate(jobs):
        s = run(make_cfg(*job, "sim.T=0.05", "logging.timeseries=false"), tmp_path / str(i))
        assert s["status"] == "ok", (job, s["reason"])
        assert not [w for w in s["warnings"] if "has no effect" in w], (job, s["warnings"])


def test_a_sweep_preset_without_multirun_says_it_is_one_run(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "+experiment=ablation", "sim.T=0.05",
                        f"hydra.run.dir={tmp_path / 'one'}"], capture_output=True, text=True, timeout=600, cwd=ROOT,
                       env=env)
    assert p.returncode == 0, p.stderr
    assert ("this config sweeps controller, +ablation (hydra.sweeper.params) only as a multirun: without -m it "
            "is one run of its defaults; add -m to run the sweep") in p.stdout + p.stderr
    p = multirun(tmp_path / "sweep", "+experiment=ablation", "sim.T=0.05", "logging.mcap=false")
    assert p.returncode == 0 and "only as a multirun" not in p.stdout + p.stderr, p.stderr
    # a job's run record's command that reruns it alone sets every swept key: no warning (it said
    # the run was one of its defaults, which it is not)
    rec = json.loads(next((tmp_path / "sweep").glob("*/summary.json")).read_text())["invocation"]
    cmd = rec["command"].split()
    assert cmd[:3] == ["python", "-m", "wmr_exp"] and any(a.startswith("+ablation=") for a in cmd), cmd
    p = subprocess.run([sys.executable, *cmd[1:], f"hydra.run.dir={tmp_path / 'alone'}"], capture_output=True,
                       text=True, timeout=600, cwd=ROOT, env=env)
    assert p.returncode == 0 and "only as a multirun" not in p.stdout + p.stderr, p.stderr
    # one swept key given, the other left at its default: that one is named
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "+experiment=ablation", "controller=actor_critic",
                        "sim.T=0.05", f"hydra.run.dir={tmp_path / 'half'}"], capture_output=True, text=True,
                       timeout=600, cwd=ROOT, env=env)
    assert p.returncode == 0 and "this config sweeps +ablation (hydra.sweeper.params)" in p.stdout + p.stderr, p.stderr


def test_comparison_presets_take_every_controller():
    options = sorted(p.stem for p in (ROOT / "conf" / "controller").glob("*.yaml"))
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for name in ("paper_comparison", "robustness"):
            hc = compose(config_name="config", overrides=[f"+experiment={name}"], return_hydra_config=True).hydra
            o = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader()).parse_overrides(
                [f"controller={hc.sweeper.params.controller}"])[0]
            assert sorted(o.sweep_string_iterator()) == options


def test_slurm_example_launcher_composes():
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        hc = compose(config_name="config", overrides=["hydra/launcher=slurm_cpu"], return_hydra_config=True).hydra
    # the submitit plugin's SLURM launcher, whose jobs that die without a result do not end the sweep
    assert hc.launcher._target_ == "hydra_plugins.wmr_exp_batch.submitit_launchers.SettledSlurmLauncher"
    assert hc.launcher.partition == "cpu" and hc.launcher.cpus_per_task == 1 and hc.launcher.timeout_min == 30


# ---- tuning, progress ------------------------------------------------------------------------------
def test_a_failed_trial_stops_the_study_as_max_failure_rate_says(tmp_path):
    """A refused trial is recorded by its job, which returns no objective: Optuna's sweeper took
    that for a success until a value failed to convert, and never stopped (max_failure_rate =
    0.0 in the preset); a study whose every trial failed ended with Optuna's traceback ("No
    trials are completed yet") and no table.  Now the first failure stops the study (one line
    with the run's reason, the table of the trials so far, exit 1), and with failures allowed a
    study of failures ends the same way."""
    bad = ["+experiment=tune_pd", *TINY, "vars.kd_v=interval(-2.0,-1.0)", "hydra.sweeper.n_trials=3",
           "logging.progress=0"]
    p = multirun(tmp_path / "stop", *bad)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr[-3000:]
    logs = p.stdout + p.stderr
    assert "the study stopped at a failed trial (hydra.sweeper.max_failure_rate = 0.0): trial " in logs
    assert "ConfigError: controller.kd = [-" in logs
    assert table(tmp_path / "stop")["run"].nunique() == 1  # the other two trials never ran
    assert "left no run directory" not in logs  # trials never asked are no jobs lost
    p = multirun(tmp_path / "all", *bad, "hydra.sweeper.max_failure_rate=1")
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr[-3000:]
    assert "every trial of the study failed, so it has no best trial" in p.stdout + p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith(f"sweep {tmp_path / 'all'}: 3 of 3 runs failed")
    t = table(tmp_path / "all")
    assert t["run"].nunique() == 3 and set(t["status"]) == {"failed"}


def test_exporting_a_study_whose_every_trial_diverged_says_so(tmp_path):
    """A diverged trial scores +inf; a best value of inf means every trial diverged: said so,
    not that the best trial's run is missing."""
    from wmr_exp.tuned import best_run

    with pytest.raises(SystemExit) as info:
        best_run(tmp_path, {"best_params": {"vars.kp_v": 1.0}, "best_value": math.inf})
    assert str(info.value).startswith(f"wmr_exp.tuned: error: every trial of the study under {tmp_path} diverged")
    with pytest.raises(SystemExit) as info:
        best_run(tmp_path, {"best_params": {"vars.kp_v": 1.0}, "best_value": 3.0})
    assert "is the study's best trial" in str(info.value)


def test_tune_pd_with_optuna_and_export(tmp_path):
    d = tmp_path / "tune"
    p = multirun(d, "+experiment=tune_pd", *TINY, "hydra.sweeper.n_trials=3", "hydra.sweeper.sampler.n_startup_trials=2")
    assert p.returncode == 0, p.stderr
    assert "alembic" not in p.stderr + p.stdout  # the database library optuna imports logs nothing
    results = yaml.safe_load((d / "optimization_results.yaml").read_text())
    t = table(d)
    assert t["run"].nunique() == 3
    assert math.isclose(results["best_value"], t["J"].min(), rel_tol=1e-12)
    # the batch launcher's jobs return the objective too (trials of a batch simulated together)
    b = tmp_path / "tune_batch"
    p = multirun(b, "+experiment=tune_pd", *TINY, "hydra.sweeper.n_trials=4", "hydra.sweeper.n_jobs=2",
                 "hydra.sweeper.sampler.n_startup_trials=2", "hydra/launcher=batch")
    assert p.returncode == 0, p.stderr
    rb = yaml.safe_load((b / "optimization_results.yaml").read_text())
    assert math.isclose(rb["best_value"], table(b)["J"].min(), rel_tol=1e-12) and table(b)["run"].nunique() == 4
    from wmr_exp.tuned import main as tuned_main

    conf = tmp_path / "conf"
    assert tuned_main([str(d), "--conf-dir", str(conf)]) == 2  # no such directory: one line
    assert tuned_main([str(d), "--conf-dir", str(tmp_path), "--name", "../pd"]) == 2
    conf.mkdir()  # without controller/ yet: made
    # the package's pd_tuned is found before one of that name in the user's directory
    assert tuned_main([str(d), "--conf-dir", str(conf)]) == 2 and not (conf / "controller").exists()
    assert tuned_main([str(d), "--conf-dir", str(conf), "--name", "pd_mine"]) == 0
    out = conf / "controller" / "pd_mine.yaml"
    assert f"`python -m wmr_exp.tuned {d} --name pd_mine --conf-dir {conf}`" in out.read_text()
    tuned = yaml.safe_load(out.read_text())
    assert tuned["defaults"] == ["pd", "_self_"] and tuned["name"] == "pd_mine"
    best = results["best_params"]
    assert tuned["kp"] == [best["vars.kp_v"], best["vars.kp_w"]]
    assert tuned["kd"] == [best["vars.kd_v"], best["vars.kd_w"]]
    assert "untuned `pd`: J = " in out.read_text()
    # a second study into the same folder (a preset's is fixed), over a longer horizon, whose costs
    # are all higher than the first's: its own best trial is exported, not the folder's best run
    p = multirun(d, "+experiment=tune_pd", "sim.T=0.6", "logging.timeseries=false", "hydra.sweeper.n_trials=2",
                 "hydra.sweeper.sampler.n_startup_trials=2", "hydra.sweeper.sampler.seed=5")
    assert p.returncode == 0, p.stderr
    second = yaml.safe_load((d / "optimization_results.yaml").read_text())
    assert second["best_value"] > results["best_value"]
    assert tuned_main([str(d), "--conf-dir", str(conf), "--name", "pd_second"]) == 0
    text = (conf / "controller" / "pd_second.yaml").read_text()
    assert yaml.safe_load(text)["kp"] == [second["best_params"]["vars.kp_v"], second["best_params"]["vars.kp_w"]]
    assert "T = 0.6 s" in text
    # a study's results without its runs (moved, or deleted): refused
    (tmp_path / "moved").mkdir()
    shutil.copy(d / "optimization_results.yaml", tmp_path / "moved")
    assert tuned_main([str(tmp_path / "moved"), "--conf-dir", str(conf), "--name", "pd_moved"]) == 2
    # a sweep that tuned nothing (a grid, seeds) is refused: it wrote a "tuned" option of its best run
    grid = tmp_path / "grid"
    assert multirun(grid, "controller=pd,lqr", "seed=0", *TINY).returncode == 0
    assert tuned_main([str(grid), "--conf-dir", str(conf), "--name", "pd_grid"]) == 2
    assert not (conf / "controller" / "pd_grid.yaml").exists()


def test_tuning_an_option_of_the_users_exports_from_the_sweeps_config_directory(tmp_path, capsys):
    """A tuning sweep of a controller option in the user's --config-dir: the export composes the
    option from that directory too (it looked in the package's conf/ only)."""
    own = tmp_path / "myconf"
    (own / "controller").mkdir(parents=True)
    (own / "controller" / "pd_mine.yaml").write_text("defaults:\n  - pd\n  - _self_\nname: pd_mine\nkd: [0.2, 0.2]\n")
    d = tmp_path / "tune"
    p = multirun(d, "--config-dir", str(own), "+experiment=tune_pd", "controller=pd_mine", *TINY,
                 "hydra.sweeper.n_trials=2", "hydra.sweeper.sampler.n_startup_trials=2")
    assert p.returncode == 0, p.stderr
    from wmr_exp.tuned import main as tuned_main

    # not into the package's conf/, whose presets would then name an option it does not have
    assert tuned_main([str(d), "--name", "pd_mine_tuned"]) == 2
    assert re.search(r"the tuned option extends controller=pd_mine of .*myconf; allowed: that", capsys.readouterr().err)
    assert tuned_main([str(d), "--conf-dir", str(own), "--name", "pd_mine_tuned"]) == 0
    text = (own / "controller" / "pd_mine_tuned.yaml").read_text()
    tuned = yaml.safe_load(text)
    assert tuned["defaults"] == ["pd_mine", "_self_"] and "kp" in tuned and "kd" in tuned, tuned
    assert f"# Obtained by `python -m wmr_exp -m --config-dir {own} " in text, text


def test_committed_pd_tuned_composes_and_achieves_what_its_header_says(tmp_path):
    """The tuned gains give the J their file's header (and the README) quote, on the scenario
    the header names, and the untuned pd the J quoted for it."""
    import re

    from wmr_exp.app import run

    cfg = make_cfg("controller=pd_tuned")
    assert cfg.controller.name == "pd_tuned" and str(cfg.controller.kind.value) == "pd"
    assert list(cfg.controller.kp) != [5.0, 5.0]
    header = (ROOT / "conf" / "controller" / "pd_tuned.yaml").read_text()
    tuned, untuned = (float(v) for v in re.search(r"# J = ([0-9.]+) \(untuned `pd`: J = ([0-9.]+)\)", header).groups())
    for name, quoted in (("pd_tuned", tuned), ("pd", untuned)):
        s = run(make_cfg(f"controller={name}", "disturbance=paper", "sim.T=20", "seed=0"), tmp_path / name)
        assert s["indices"]["J"] == pytest.approx(quoted, rel=1e-5), name


def test_run_progress_eta_leaves_out_the_set_up(caplog, monkeypatch):
    """The ETA is the simulation's rate since its first chunk: 10 s of set-up (an MLP learner's
    prior fit, torch's import) before 0.1 of 2 simulated seconds must not predict 190 s more."""
    from wmr_exp import progress

    clock = iter([0.0, 10.0, 10.5, 11.0])
    monkeypatch.setattr(progress.time, "perf_counter", lambda: next(clock))
    caplog.set_level(logging.INFO, logger="wmr_exp.progress")
    p = RunProgress("r", T=2.0, period=0.1)  # constructed at 0 s
    p(np.array([[0.1]]))  # 10 s: the first chunk, after the set-up
    p(np.array([[0.2]]))  # 10.5 s: 0.1 simulated s in 0.5 s, 1.8 s to go
    p(np.array([[2.0]]))
    lines = [r.getMessage() for r in caplog.records]
    assert lines[0].endswith("10 s elapsed, ETA -")
    assert lines[1].endswith("10 s elapsed, ETA 9 s")  # 10.5 s elapsed, shown rounded
    assert lines[2].endswith("ETA 0 s") and "(100%)" in lines[2]


def test_progress_lines(caplog, tmp_path):
    caplog.set_level(logging.INFO, logger="wmr_exp.progress")
    p = RunProgress("r", T=2.0, period=1e-9)
    p(np.array([[0.5]]))
    p(np.array([[1.0]]))
    assert "t = 1 of 2 s (50%)" in caplog.text and "ETA" in caplog.text
    run(make_cfg("controller=pd", "sim.T=2", "logging.timeseries=false", "logging.progress=1e-9"), tmp_path / "r")
    assert "of 2 s (100%)" in caplog.text

    time.sleep(0.1)  # the run's summary.json predates the sweep
    sp = SweepProgress(tmp_path, total=4, period=0)
    assert "0/4 runs done" in sp.line()
    time.sleep(0.1)
    (tmp_path / "r" / "summary.json").touch()
    assert "1/4 runs done (0 failed, 0 diverged)" in sp.line() and "ETA" in sp.line()
    # run directories nested by hydra.sweep.subdir count, and so does an interrupted run
    nested = tmp_path / "pd" / "1_s1"
    nested.mkdir(parents=True)
    (nested / "summary.json").write_text(json.dumps({"status": "interrupted"}))
    assert "2/4 runs done (0 failed, 0 diverged, 1 interrupted)" in sp.line(), sp.line()


def test_sweep_eta_uses_the_rate_since_the_first_finished_run(tmp_path, monkeypatch):
    """A batched sweep writes its runs in a burst after simulating them all: the ETA comes from
    the rate since the first run finished, not from the whole elapsed time."""
    from wmr_exp import progress

    sp = SweepProgress(tmp_path, total=10, period=0)
    for k in range(5):  # finished 100..104 s after the sweep started
        d = tmp_path / f"{k}_seed={k}"
        d.mkdir()
        (d / "summary.json").write_text(json.dumps({"status": "ok"}))
        os.utime(d / "summary.json", (sp.t0 + 100 + k, sp.t0 + 100 + k))
    monkeypatch.setattr(progress.time, "time", lambda: sp.t0 + 105)
    line = sp.line()
    assert "5/10 runs done" in line and "1 min 45 s elapsed" in line
    assert line.endswith("ETA 6 s"), line  # 5 runs left at (105 - 100) / 4 s a run; not 105 s
    # the sweep's last line, with jobs that will not be done (stopped, killed): no ETA
    assert sp.line(final=True) == line.rsplit(", ETA", 1)[0]


def test_sweep_progress_counts_as_skipped_only_complete_runs_a_job_has_reached(tmp_path):
    """resume: a run complete before the sweep is skipped once a job of the sweep has started in
    its directory (written its .hydra/); without .hydra/ files the count found at the start is
    used, capped by the jobs not finished."""
    old = time.time() - 100
    for k, status in enumerate(["ok", "diverged", "failed", "ok"]):
        d = tmp_path / str(k)
        (d / ".hydra").mkdir(parents=True)
        (d / ".hydra" / "overrides.yaml").write_text("[]\n")
        (d / "summary.json").write_text(json.dumps({"status": status}))
        for f in (d / "summary.json", d / ".hydra" / "overrides.yaml", d / ".hydra"):
            os.utime(f, (old, old))
    sp = SweepProgress(tmp_path, total=3, period=0, skipped=3)
    assert sp.line().startswith(f"sweep {tmp_path}: 0/3 runs done (0 failed, 0 diverged), ")
    (tmp_path / "0" / ".hydra" / "overrides.yaml").write_text("[]\n")  # a job reached 0 (rewrites the file)
    (tmp_path / "2" / ".hydra" / "overrides.yaml").write_text("[]\n")  # failed before: not skipped
    (tmp_path / "1" / ".hydra" / "config.yaml").write_text("{}\n")  # a new file in 1's .hydra/
    assert "2/3 runs done (0 failed, 0 diverged, 2 skipped)" in sp.line(), sp.line()

    blind = SweepProgress(tmp_path, total=3, period=0, skipped=3, marker=None)
    assert "3/3 runs done (0 failed, 0 diverged, 3 skipped)" in blind.line(), blind.line()
    (tmp_path / "2" / "summary.json").write_text(json.dumps({"status": "ok"}))  # 2 runs again
    assert "3/3 runs done (0 failed, 0 diverged, 2 skipped)" in blind.line(), blind.line()


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork")
def test_a_fork_waits_for_the_progress_thread_to_finish_its_line(tmp_path):
    """Workers are forked while the sweep's progress thread runs: a fork must not catch it in
    the middle of writing a line (the child would inherit the stream's lock held)."""
    import threading

    from wmr_exp import progress

    writing, events = threading.Event(), []

    class SlowHandler(logging.Handler):
        def emit(self, record):
            writing.set()
            events.append("write start")
            time.sleep(0.3)
            events.append("write end")

    handler, level = SlowHandler(), progress.log.level
    progress.log.addHandler(handler)
    progress.log.setLevel(logging.INFO)
    sp = SweepProgress(tmp_path, total=1, period=0.01)
    try:
        sp.start()
        assert writing.wait(10)
        pid = os.fork()
        if pid == 0:
            os._exit(0)
        events.append("forked")
        os.waitpid(pid, 0)
    finally:
        sp.stop()
        progress.log.removeHandler(handler)
        progress.log.setLevel(level)
    assert events.index("write end") < events.index("forked"), events


@pytest.mark.parametrize("setting,message", [
    ("n_jobs=0", "hydra.launcher.n_jobs must be a number of workers (> 0), a negative one "
                 "(-1: every core, -2: all but one) or null, got 0"),
    # joblib took these too, and every job then failed with an empty TimeoutError
    ("timeout=0", "hydra.launcher.timeout must be the seconds a chunk of jobs may take (> 0) or null (no limit), got 0.0"),
    ("timeout=-1", "hydra.launcher.timeout must be the seconds a chunk of jobs may take (> 0) or null (no limit), got -1.0")])
def test_joblib_without_workers_is_one_line_naming_the_key(tmp_path, setting, message):
    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1", "sim.T=0.1", "hydra/launcher=joblib",
                        f"hydra.launcher.{setting}", f"hydra.sweep.dir={sweep}"], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines()[-1] == f"wmr_exp: error: {message}"
    assert not any(sweep.rglob("summary.json"))


def test_a_joblib_timeout_stops_the_sweep_in_one_line(tmp_path):
    # joblib's TimeoutError has no message: the sweep ended with a trace and "TimeoutError: "
    p = multirun(tmp_path / "sweep", "seed=0,1", "sim.T=300", "logging.mcap=false", "hydra/launcher=joblib",
                 "hydra.launcher.timeout=0.2")
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines()[-1] == (
        "wmr_exp: error: hydra.launcher.timeout: a chunk of jobs took longer than 0.2 s and was stopped; the jobs "
        f"not finished left their run directories incomplete (the same command with resume=true "
        f"hydra.sweep.dir={tmp_path / 'sweep'} runs them again)")


def test_joblib_resume_of_a_finished_sweep_loads_nothing_before_the_fork(tmp_path):
    """The forked workers' head start (the jobs' modules and numba's kernels) is for jobs that
    run: a resumed sweep loads it for the first incomplete job, and not at all when every run
    directory is complete (the workers then only skip)."""
    args = ["controller=pd", "seed=0,1,2", *TINY, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]
    assert multirun(tmp_path, *args).returncode == 0
    before = summaries(tmp_path)
    p = multirun(tmp_path, *args, "resume=true")
    assert p.returncode == 0, p.stderr
    log = p.stderr + p.stdout
    assert "Every job's run directory is complete (resume): nothing loaded" in log
    assert "Loaded the jobs' modules" not in log
    assert summaries(tmp_path) == before

    victim = sorted(before, key=lambda d: int(d.split("_")[0]))[1]  # job 1
    (tmp_path / victim / "metrics.csv").unlink()
    p = multirun(tmp_path, *args, "resume=true")
    assert p.returncode == 0, p.stderr
    assert "Loaded the jobs' modules" in p.stderr + p.stdout
    again = summaries(tmp_path)
    assert [k for k in again if again[k][0] != before[k][0]] == [victim]


def test_first_to_run_looks_at_a_bounded_number_of_jobs(monkeypatch):
    """Resuming a large finished sweep: the launcher checks at most RESUME_SCAN run directories
    before its workers check each one again, then takes the next job's config."""
    from omegaconf import OmegaConf

    from hydra_plugins.wmr_exp_batch.joblib_launcher import RESUME_SCAN, first_to_run

    asked = []

    class Loader:
        def load_sweep_config(self, master, overrides):
            asked.append(overrides)
            return OmegaConf.create({"resume": True, "seed": int(overrides[0].split("=")[1]),
                                     "hydra": {"sweep": {"dir": "/sweep", "subdir": "${hydra.job.num}"},
                                               "job": {"id": 0, "num": 0}}})

    monkeypatch.setattr(sweep, "completed", lambda run_dir, cfg: {"status": "ok"})  # every one done
    jobs = [(i, [f"seed={i}"]) for i in range(3 * RESUME_SCAN)]
    assert first_to_run(Loader(), None, jobs).seed == RESUME_SCAN  # the next job after the scan
    assert len(asked) == RESUME_SCAN + 1
    asked.clear()
    assert first_to_run(Loader(), None, jobs[:5]) is None and len(asked) == 5
    monkeypatch.setattr(sweep, "completed", lambda run_dir, cfg: None if str(run_dir).endswith("/3") else {})
    assert first_to_run(Loader(), None, jobs).seed == 3  # the first incomplete one


def test_a_failed_job_is_logged_with_its_traceback_a_refused_one_without(caplog, tmp_path):
    from wmr_exp.app import log_failure
    from wmr_exp.validate import ConfigError

    def raised(exc):
        try:
            raise exc
        except Exception as e:  # noqa: BLE001
            return e

    with caplog.at_level(logging.ERROR, logger="wmr_exp"):
        log_failure(tmp_path / "a", raised(ConfigError("sim.q0", [1.0], "a list of 3 entries")))
        log_failure(tmp_path / "b", raised(RuntimeError("boom")))
    refused, failed = caplog.records[-2:]
    assert "refused" in refused.getMessage() and "sim.q0 = [1.0]" in refused.getMessage() and not refused.exc_info
    assert "failed" in failed.getMessage() and failed.exc_info and failed.exc_info[0] is RuntimeError
    assert "Traceback" in caplog.text and "boom" in caplog.text


def test_counts_of_one_run_are_singular():
    assert aggregate.describe({"ok": 1, "diverged": 0, "failed": 0}) == "1 run: 1 ok, 0 diverged, 0 failed"
    assert aggregate.describe({"ok": 2, "diverged": 0, "failed": 1}) == "3 runs: 2 ok, 0 diverged, 1 failed"


def test_submitit_slurm_without_slurm_is_one_line(tmp_path):
    path = os.pathsep.join([os.path.dirname(sys.executable), "/usr/bin", "/bin"])
    if shutil.which("sbatch", path=path) or shutil.which("srun", path=path):
        pytest.skip("SLURM is installed here")
    p = multirun(tmp_path / "sweep", "controller=pd", "seed=0", *TINY, "hydra/launcher=submitit_slurm",
                 env={"PATH": path})
    errors = [ln for ln in p.stderr.splitlines() if "error" in ln.lower()]
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(errors) == 1, p.stderr[-2000:]
    assert "needs SLURM's sbatch and srun on PATH" in errors[0] and "submitit_local" in errors[0], errors
    assert not (tmp_path / "sweep").exists()


def test_sweeps_started_within_one_second_get_a_directory_each(tmp_path):
    """Two sweeps on one timestamped directory (the default's, within one second; here a
    pattern of the year, always taken): the second wrote its jobs into the first's directory,
    and its table mixed both sweeps.  Each now gets its own, started one after the other
    (basic, joblib and batch launchers) or at the same time; each table holds its own runs."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    pattern = f"hydra.sweep.dir={tmp_path / 'sw' / '${now:%Y}'}"

    def start(*args):
        return subprocess.Popen([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1", "sim.T=0.05", pattern, *args],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT, env=env)

    for launcher in ("basic", "joblib", "batch"):
        p = start(f"hydra/launcher={launcher}", "controller=pd")
        assert p.wait(timeout=300) == 0, p.stdout.read()
    a, b = start("controller=lqr"), start("controller=pd_tuned")  # at the same time
    assert a.wait(timeout=300) == 0 and b.wait(timeout=300) == 0, a.stdout.read() + b.stdout.read()
    year = time.strftime("%Y")
    dirs = sorted((tmp_path / "sw").iterdir())
    assert [d.name for d in dirs] == [year, *(f"{year}_{k}" for k in range(2, 6))]
    controllers = []
    for d in dirs:
        t = table(d)
        assert len(t) == 2 * 5 and t["seed"].nunique() == 2 and t["controller"].nunique() == 1, (d, t)
        assert len(list(d.glob("*/summary.json"))) == 2
        controllers.append(t["controller"].iloc[0])
    assert controllers[:3] == ["pd"] * 3 and sorted(controllers[3:]) == ["lqr", "pd_tuned"]


@pytest.mark.slow  # six runs of 100 s: ~15 s
def test_a_joblib_worker_killed_on_its_job_fails_that_job_and_the_sweep_goes_on(tmp_path):
    """SIGKILL to one forked joblib worker (the out-of-memory killer) ended the sweep with a
    traceback, no table and the jobs still to come never run.  Its job now counts as failed
    (one line says why), a new worker runs the rest, the table is written and the exit is 1."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    sweep = tmp_path / "sweep"
    p = subprocess.Popen([sys.executable, "-m", "wmr_exp", "-m", "seed=range(6)", "sim=sampled", "sim.T=100",
                          "logging.mcap=false", "logging.progress=0", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
                          f"hydra.sweep.dir={sweep}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         cwd=ROOT, env=env)
    lines = []
    for line in p.stdout:
        lines.append(line)
        if "forking 2 workers" in line:
            break
    deadline = time.time() + 60
    while time.time() < deadline and len(list(sweep.glob("*/app.log"))) < 2:
        time.sleep(0.05)  # both workers are in their first job
    time.sleep(0.5)
    children = Path(f"/proc/{p.pid}/task/{p.pid}/children").read_text().split()
    os.kill(int(children[0]), signal.SIGKILL)
    out = "".join(lines) + p.stdout.read()
    assert p.wait(timeout=300) == 1, out
    assert "its worker process ended without its result (killed?)" in out and "Traceback" not in out, out
    t = table(sweep)
    assert t["run"].nunique() == 6 and (t.drop_duplicates("run")["status"] == "ok").sum() == 5, t
    assert "1 of 6 runs failed" in out


@pytest.mark.parametrize("launcher", ["basic", "batch"])
def test_a_job_refused_where_an_earlier_run_was_written_is_failed_not_the_old_run(tmp_path, launcher):
    """A sweep run again into its directory with a value now refused: the job was logged as
    refused, but the earlier run's summary (ok) stayed, the table showed its numbers under the
    refused value and the sweep exited 0."""
    sweep = tmp_path / "sweep"
    common = ["sim.T=0.05", "controller=lqr", "hydra.sweep.subdir=${hydra.job.num}", f"hydra/launcher={launcher}"]
    assert multirun(sweep, "plant.m=4.5,5.0", *common).returncode == 0
    p = multirun(sweep, "plant.m=4.5,-1", *common)
    assert p.returncode == 1, p.stderr
    s = json.loads((sweep / "1" / "summary.json").read_text())
    assert s["status"] == "failed" and "plant.m = -1.0 is not allowed" in s["reason"]
    assert not (sweep / "1" / "metrics.csv").exists() and not (sweep / "1" / "signals.mcap").exists()
    t = table(sweep)
    assert sorted(t.drop_duplicates("run")["status"]) == ["failed", "ok"]


def test_jobs_that_left_no_directory_are_counted_against_this_sweeps_runs(tmp_path):
    """Jobs that left no run directory were counted as total minus the runs in the table, old
    ones included: in a folder holding an earlier sweep's runs, a sweep whose tasks all died
    ended ok.  Only the runs this sweep's jobs wrote or reached count."""
    sweep = tmp_path / "sweep"
    assert multirun(sweep, "seed=0,1", "sim.T=0.05", "controller=lqr").returncode == 0
    # two jobs, one directory: one job's run is overwritten by the other's, as if it never ran
    # (jobs 1 and 2: a pattern that gives the first two jobs one directory is refused)
    p = multirun(sweep, "seed=2,3,3", "sim.T=0.05", "controller=lqr", "hydra.sweep.subdir=s${seed}")
    assert p.returncode == 1 and "1 of 3 jobs left no run directory" in p.stderr, p.stderr
    # a resumed sweep that finds every run complete (one under another name) lacks none
    p = multirun(sweep, "seed=0,1,3", "sim.T=0.05", "controller=lqr", "resume=true")
    assert p.returncode == 0 and "left no run directory" not in p.stderr, p.stderr


def test_a_tuned_options_command_keeps_the_users_timestamped_directory(tmp_path):
    """The second of two tuning sweeps on one timestamped directory runs in a numbered one; the
    command in the exported option gave that numbered directory too, so running it again wrote
    into that sweep's folder."""
    from wmr_exp.tuned import main as tuned_main

    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    pattern = f"hydra.sweep.dir={tmp_path / 'tune' / '${now:%Y}'}"
    for _ in range(2):
        p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "+experiment=tune_pd", *TINY, pattern,
                            "hydra.sweeper.n_trials=2", "hydra.sweeper.sampler.n_startup_trials=2"],
                           capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
        assert p.returncode == 0, p.stderr
    second = tmp_path / "tune" / f"{time.strftime('%Y')}_2"
    conf = tmp_path / "conf"
    (conf / "controller").mkdir(parents=True)
    assert tuned_main([str(second), "--conf-dir", str(conf), "--name", "pd_again"]) == 0
    command = next(line for line in (conf / "controller" / "pd_again.yaml").read_text().splitlines()
                   if line.startswith("# Obtained by"))
    assert pattern in command and "_2" not in command.split(pattern, 1)[1].split("`")[0], command

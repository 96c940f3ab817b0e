"""Batched simulation: each member equals the same run done alone; failures stay isolated."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from conftest import ROOT, make_cfg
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


def batch(sweep, *args: str) -> subprocess.CompletedProcess:
    """``python -m wmr_exp -m ARGS hydra/launcher=batch`` into ``sweep``."""
    return subprocess.run([sys.executable, "-m", "wmr_exp", "-m", *args, "hydra/launcher=batch",
                           f"hydra.sweep.dir={sweep}"], capture_output=True, text=True, timeout=600)


def test_batch_launcher_writes_the_same_run_directories(tmp_path):
    sweep = tmp_path / "sweep"
    p = batch(sweep, "seed=0,1", "disturbance=random", "sim.T=1")
    assert p.returncode == 0, p.stderr
    for seed in (0, 1):
        job = next(sweep.glob(f"*seed={seed},*"))
        assert (job / ".hydra" / "config.yaml").exists()
        solo = tmp_path / f"solo{seed}"
        run(make_cfg(f"seed={seed}", "disturbance=random", "sim.T=1"), solo)
        a, b = pd.read_csv(job / "metrics.csv"), pd.read_csv(solo / "metrics.csv")
        np.testing.assert_array_equal(a.select_dtypes("number").to_numpy(), b.select_dtypes("number").to_numpy())
        # its wall time counts its simulation (done before its files, in the batch) as alone
        s = json.loads((job / "summary.json").read_text())
        assert s["wall_time"] > s["integrator"]["sim_wall_time"] > 0


def test_batch_launcher_writes_a_directory_for_each_of_equal_jobs(tmp_path):
    # seed=0,1,0 are three jobs (as with the basic launcher); the two seed=0 ones shared one
    # config and so one run directory, and the sweep exited 1 with a job missing
    sweep = tmp_path / "sweep"
    p = batch(sweep, "seed=0,1,0", "sim.T=0.2", "logging.mcap=false")
    assert p.returncode == 0, p.stderr
    assert sorted(d.name for d in sweep.iterdir() if d.is_dir()) == [
        "0_logging.mcap=False,seed=0,sim.T=0.2", "1_logging.mcap=False,seed=1,sim.T=0.2",
        "2_logging.mcap=False,seed=0,sim.T=0.2"]
    a, b = (pd.read_csv(next(sweep.glob(f"{i}_*")) / "metrics.csv") for i in (0, 2))
    pd.testing.assert_frame_equal(a, b)


def test_batch_launcher_keeps_each_jobs_warnings(tmp_path):
    """The launcher's validation stands for the run's own: its warnings reach summary.json."""
    sweep = tmp_path / "sweep"
    p = batch(sweep, "controller.xi=[0.3,0.3],[5.0,5.0]", "sim.T=0.5")
    assert p.returncode == 0, p.stderr
    weak = json.loads(next(sweep.glob("*0.3*")).joinpath("summary.json").read_text())
    strong = json.loads(next(sweep.glob("*5.0*")).joinpath("summary.json").read_text())
    solo = run(make_cfg("controller.xi=[0.3,0.3]", "sim.T=0.5"), tmp_path / "solo")
    assert weak["warnings"] == solo["warnings"] and any("Theorem 2" in w or "0.5" in w for w in weak["warnings"])
    assert strong["warnings"] == []


def test_writer_processes_keep_job_order_and_report_a_broken_writer():
    """The write phase's split over forked processes: every job once, returns in job order,
    written by more than one process; a writer process that fails names its jobs."""
    import os

    from hydra.core.utils import JobReturn, JobStatus

    from hydra_plugins.wmr_exp_batch.batch_launcher import _write_all

    def write(i):
        ret = JobReturn()
        ret.status, ret._return_value = JobStatus.COMPLETED, (i, os.getpid())
        return ret

    rets = _write_all(write, 7, 3)
    assert [r.return_value[0] for r in rets] == list(range(7))
    assert len({r.return_value[1] for r in rets}) == 3 and rets[0].return_value[1] == os.getpid()

    def broken(i, error=ValueError("bad value")):
        if i == 6:
            raise error
        return write(i)

    with pytest.raises(RuntimeError, match=r"jobs 4\.\.6 failed: ValueError: bad value"):
        _write_all(broken, 7, 2)
    # a directory the file system refuses: raised as it is, as by the launching process's writer
    with pytest.raises(OSError, match="disk full") as info:
        _write_all(lambda i: broken(i, OSError(28, "disk full")), 7, 2)
    assert info.value.errno == 28

    # Ctrl-C reaches every writer: an interrupt in a forked writer is raised here as such
    import signal

    from wmr_exp.interrupts import Interrupted

    def interrupted_at(k):
        def w(i):
            if i == k:
                raise Interrupted(signal.SIGINT, 20.0)
            return write(i)
        return w

    for k in (5, 1):  # in the forked writer; in this process
        with pytest.raises(Interrupted) as info:
            _write_all(interrupted_at(k), 7, 2)
        assert info.value.signum == signal.SIGINT


def test_batch_launcher_writers_write_the_same_run_directories(tmp_path):
    """hydra.launcher.writers=1 (all in the launching process) and =2 (forked writers) give
    the same run directories; a job refused by validation in a forked writer is reported."""
    tables = {}
    for writers in (1, 2):
        sweep = tmp_path / f"w{writers}"
        p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1,2", "plant.m=4.5,-1", "sim.T=0.5",
                            "disturbance=random", "hydra/launcher=batch", f"hydra.launcher.writers={writers}",
                            f"hydra.sweep.dir={sweep}", "logging.progress=0"], capture_output=True, text=True,
                           timeout=600)
        assert p.returncode == 1 and "3 of 6 runs failed" in p.stderr, p.stderr[-2000:]
        jobs = sorted(d for d in sweep.iterdir() if d.is_dir())
        assert len(jobs) == 6 and all((d / ".hydra" / "overrides.yaml").is_file() for d in jobs)
        statuses = [json.loads((d / "summary.json").read_text())["status"] for d in jobs]
        assert statuses.count("ok") == 3 and statuses.count("failed") == 3
        t = pd.read_parquet(sweep / "sweep_metrics.parquet")
        tables[writers] = t.sort_values(["run", "error"]).reset_index(drop=True)
    cols = ["run", "error", "status", "ISE", "IAE", "J"]
    pd.testing.assert_frame_equal(tables[1][cols], tables[2][cols])


@pytest.mark.parametrize("override,message", [
    ("hydra.launcher.writers=0", "hydra.launcher.writers must be >= 1 or null, got 0"),
    ("hydra.launcher.threads=0", "hydra.launcher.threads must be null or 1..{n} (the cores this process may use), "
                                 "got 0"),
    ("hydra.launcher.threads=999", "hydra.launcher.threads must be null or 1..{n} (the cores this process may "
                                   "use), got 999"),
])
def test_bad_writer_or_thread_count_is_one_line_naming_the_key(tmp_path, override, message):
    sweep = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1", "sim.T=0.2", "hydra/launcher=batch",
                        override, f"hydra.sweep.dir={sweep}"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines()[-1] == "wmr_exp: error: " + message.format(n=len(os.sched_getaffinity(0)))
    assert not any(sweep.rglob("summary.json"))


def test_a_batch_reports_its_progress(caplog):
    """simulate_batch(progress=...): a line per period with the members simulated so far, and
    none without it; results do not depend on it."""
    import logging

    scs = scenarios(*[("controller=pd", "sim.T=1", f"seed={s}", "disturbance=random") for s in range(3)])
    caplog.set_level(logging.INFO, logger="wmr_exp.progress")
    quiet = simulate_batch(scs)
    assert "members simulated" not in caplog.text
    loud = simulate_batch(scs, progress=1e-9)
    lines = [r.getMessage() for r in caplog.records if "members simulated" in r.getMessage()]
    assert lines and all(m.startswith("batch of 3: ") and "/3 members simulated" in m and "ETA" in m for m in lines)
    assert any("3/3 members simulated" in m for m in lines)
    for a, b in zip(quiet, loud):
        assert a.signals.tobytes() == b.signals.tobytes()


def test_member_pool_runs_each_handed_run_as_the_solo_run():
    """MemberPool (the batch launcher's): runs start when handed over, each equal to the run
    done alone; an external controller is refused (it batches in simulate_batch)."""
    from wmr_exp.batch import MemberPool

    scs = scenarios(*[("sim.T=1", f"seed={s}", "disturbance=random") for s in range(3)],
                    ("sim=sampled", "controller=pd", "sim.T=0.5"))
    with MemberPool(total=len(scs), threads=2) as pool:
        futures = [pool.submit(sc) for sc in scs]
        got = [f.result() for f in futures]
    for sc, r in zip(scs, got):
        solo = simulate(sc)
        assert r.status == solo.status and r.signals.tobytes() == solo.signals.tobytes()
    mlp = Scenario.from_config(make_cfg("controller=mlp_actor_critic", "sim.T=0.02"))
    with MemberPool() as pool, pytest.raises(ValueError, match="external"):
        pool.submit(mlp)


class _Policy:
    """A Python-side controller of the external tick loop, outside the package: τ_o = −e_η, with
    member 1 returning NaN from t = 0.05 s, or every τ_o of a wrong shape."""

    COLUMNS = ("mine",)  # without the MLP learner's mlp_delta, mlp_V_hat

    def __init__(self, shape=None):
        self.shape, self.ids = shape, None

    def tick(self, t, E):
        if self.shape is not None:
            return np.zeros(self.shape), np.zeros((len(E), 1))
        tau = -np.asarray(E, dtype=float)
        if self.ids is None:
            self.ids = list(range(len(E)))
        if t >= 0.05 - 1e-12 and 1 in self.ids:
            tau[self.ids.index(1)] = np.nan
        return tau, np.full((len(E), 1), t)

    def member(self, j):
        return None

    def keep(self, idx):
        self.ids = [self.ids[j] for j in idx]


def test_a_controller_whose_learner_is_not_the_mlp_runs_to_its_files(monkeypatch, tmp_path):
    """member(j) may return anything (here the law's own state, a dict): the run ends ok, with
    no convergence metrics, instead of failing on the MLP learner's methods."""
    from wmr_exp import controllers
    from wmr_exp.app import run

    class Own(_Policy):
        def member(self, j):
            return {"gain": 1.0}

    monkeypatch.setattr(controllers.MLPActorCritic, "start_batch", staticmethod(lambda c, s, workers=1: Own()))
    s = run(make_cfg("controller=mlp_actor_critic", "sim.T=0.1", "seed=0", "logging.mcap=false"), tmp_path)
    assert s["status"] == "ok", s["reason"]
    assert set(s["convergence"].values()) == {None} and not (tmp_path / "learner.pt").exists()


def test_the_external_loop_checks_what_a_controller_returns(monkeypatch):
    """A controller's non-finite τ_o stops its run there, saying so (the others go on); a τ_o of
    the wrong shape is a one-line error naming the controller, not an IndexError."""
    from wmr_exp import controllers, external

    scs = [Scenario.from_config(make_cfg("controller=mlp_actor_critic", "sim.T=0.1", f"seed={s}")) for s in (0, 1)]
    monkeypatch.setattr(controllers.MLPActorCritic, "start_batch", staticmethod(lambda c, s, workers=1: _Policy()))
    ok, bad = external.run_external(scs)
    assert ok.status == "ok" and np.isfinite(ok.signals).all() and ok.extra["mine"][-1] > 0.09
    assert bad.status == "diverged" and bad.reason == "the controller returned a non-finite τ_o at t = 0.05 s", bad.reason
    assert np.isfinite(bad.signals).all() and bad.signals[-1, 0] < 0.05
    for shape in ((1, 1), (1, 3), (2,)):
        monkeypatch.setattr(controllers.MLPActorCritic, "start_batch",
                            staticmethod(lambda c, s, workers=1, shape=shape: _Policy(shape)))
        with pytest.raises(ValueError) as e:
            external.run_external(scs[:1])
        assert str(e.value) == f"_Policy.tick: returned τ_o of shape {shape}; allowed: (1, 2), one (τ_o1, τ_o2) per run"


@pytest.mark.parametrize("columns,message", [
    (("e_v", "mine"), "['e_v'] are names of the run's own signals"),
    (("t",), "['t'] are names of the run's own signals"),
    (("tau-norm", "x2"), "['tau-norm'] are not message field names"),
    (("mine", "Mine"), "repeat a name (letter case aside)"),
    ("mine", "allowed: a sequence of column names"),
])
def test_a_controllers_columns_are_checked_before_its_first_tick(monkeypatch, columns, message):
    """A column named like one of the run's signals replaced it in timeseries.parquet and the
    metrics (not in signals.mcap); one that is no message field name failed the run only when
    its signals were written, after the whole simulation.  Both are refused before the first
    tick, naming the controller's COLUMNS."""
    from wmr_exp import controllers, external

    class Named(_Policy):
        COLUMNS = columns

        def tick(self, t, E):
            raise AssertionError("ticked")

    sc = Scenario.from_config(make_cfg("controller=mlp_actor_critic", "sim.T=0.1"))
    monkeypatch.setattr(controllers.MLPActorCritic, "start_batch", staticmethod(lambda c, s, workers=1: Named()))
    with pytest.raises(ValueError) as e:
        external.run_external([sc])
    assert str(e.value).startswith("Named.COLUMNS: ") and message in str(e.value), str(e.value)


@pytest.mark.slow
def test_a_sigterm_to_the_batch_launcher_while_it_writes_stops_its_writers_too(tmp_path):
    """SIGTERM to the launching process alone while it wrote a run of its own part reached none
    of its forked writers, which went on writing all their jobs (20 of 40 here)."""
    import signal

    sweep = tmp_path / "sweep"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.Popen([sys.executable, "-m", "wmr_exp", "-m", "seed=range(40)", "sim.T=20", "hydra/launcher=batch",
                          "hydra.launcher.writers=2", f"hydra.sweep.dir={sweep}"], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, cwd=ROOT, env=env)
    for line in p.stdout:
        if "writing the run directories" in line:
            time.sleep(0.4)  # the writers are inside their first runs
            p.send_signal(signal.SIGTERM)
            break
    out = p.stdout.read()
    assert p.wait(timeout=120) == 143, out
    written = list(sweep.glob("*/summary.json"))
    assert 1 <= len(written) < 20, (len(written), out[-2000:])  # each writer stopped after its run


@pytest.mark.parametrize("blocked", [0, 3])
def test_a_run_directory_the_file_system_refuses_is_one_line_from_any_writer(blocked, tmp_path):
    """A file where a job's directory goes: the same one line (exit 1) whichever writer process
    has the job; from a forked writer it was a trace naming its whole part as failed."""
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / f"{blocked}_seed={blocked},sim.T=0.1").write_text("")
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "seed=range(4)", "sim.T=0.1", "hydra/launcher=batch",
                        "hydra.launcher.writers=2", f"hydra.sweep.dir={sweep}"], capture_output=True, text=True,
                       cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr[-3000:]
    assert p.stderr.strip().splitlines()[-1] == (
        f"wmr_exp: error: [Errno 17] File exists: '{sweep}/{blocked}_seed={blocked},sim.T=0.1' (the run directory "
        f"could not be written)"), p.stderr[-2000:]


def test_a_batch_whose_signals_would_not_fit_in_memory_is_refused_before_writing(tmp_path, monkeypatch, capsys):
    """Each run's memory is checked alone, but the batch holds every member's signals until it
    writes them: a batch past the machine's share is refused in one line (exit 2), nothing
    written (a machine of 7 runs' signals here: one run's check, 3 copies, passes; 4 held do not)."""
    from unittest import mock

    from wmr_exp import app, validate
    from wmr_exp.closedloop import N_SIG

    monkeypatch.setattr(validate, "_physical_memory", lambda: 7 * N_SIG * 8 * 2001)
    sweep = tmp_path / "sweep"
    argv = ["wmr_exp", "-m", "seed=range(4)", "sim.T=10", "hydra/launcher=batch", "logging.progress=0",
            f"hydra.sweep.dir={sweep}"]
    with mock.patch.object(sys, "argv", argv), pytest.raises(SystemExit) as exc:
        app.main()
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.strip().splitlines()[-1].startswith(
        "wmr_exp: error: hydra/launcher=batch holds every run's signals until it writes them, and those of these "
        "4 jobs take more than 50% of this machine's memory ("), err
    assert not sweep.exists()
    # the same jobs one at a time (each run's own check passes)
    argv[argv.index("hydra/launcher=batch")] = "hydra/launcher=basic"
    with mock.patch.object(sys, "argv", argv), pytest.raises(SystemExit) as exc:
        app.main()
    assert exc.value.code == 0 and len(list(sweep.glob("*/summary.json"))) == 4

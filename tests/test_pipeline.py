"""The paper run and the PD run complete and write the documented run directory."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

from conftest import make_cfg
from wmr_exp.app import run
from wmr_exp.metrics import ERRORS, INDICES

LABELS = ["plant", "disturbance", "trajectory", "controller", "seed"]


@pytest.mark.parametrize("controller", ["actor_critic", "pd", "lqr"])
def test_run_writes_the_run_directory(controller, tmp_path):
    summary = run(make_cfg(f"controller={controller}", "sim.T=1"), tmp_path)
    assert summary["status"] == "ok"
    m = pd.read_csv(tmp_path / "metrics.csv")
    assert list(m["error"]) == list(ERRORS)
    assert set(INDICES + tuple(LABELS)) <= set(m.columns)
    assert (m[list(INDICES)] >= 0).all().all()
    assert (m["controller"] == controller).all()
    s = json.loads((tmp_path / "summary.json").read_text())
    for key in ("status", "reason", "W_star", "Wc", "Wa", "seed", "wall_time", "packages", "git", "config"):
        assert key in s
    if controller == "actor_critic":
        assert len(s["Wc"]) == 3 and len(s["Wa"]) == 3
    ts = pd.read_parquet(tmp_path / "timeseries.parquet")
    assert len(ts) == 201 and {"t", "e_x", "tau_1", "d_hat_1", "Wc_0"} <= set(ts.columns)


def test_a_run_into_an_earlier_runs_directory_leaves_none_of_its_files(tmp_path):
    """A run that writes fewer files than the run before it in the same directory (no signal
    files, no torch learner) removes the earlier run's copies: a reader (the report prefers
    timeseries.parquet) would take them for this run's.  Other files stay."""
    run(make_cfg("controller=mlp_actor_critic", "sim.T=0.1"), tmp_path)
    assert {p.name for p in tmp_path.iterdir()} >= {"timeseries.parquet", "signals.mcap", "learner.pt"}
    (tmp_path / "notes.txt").write_text("mine")
    s = run(make_cfg("controller=pd", "sim.T=0.2", "logging.timeseries=false", "logging.mcap=false"), tmp_path)
    assert s["status"] == "ok"
    assert {p.name for p in tmp_path.iterdir()} == {"summary.json", "metrics.csv", "notes.txt"}


def test_cli_main_job(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "controller=actor_critic", "disturbance=paper",
                        "sim.T=0.5", f"hydra.run.dir={out}"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert (out / ".hydra" / "config.yaml").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok"
    m = pd.read_csv(out / "metrics.csv")
    assert len(m) == 5
    # the run ends with one line: its ISEs (as in metrics.csv) and the critic's distance to W*
    last = [ln for ln in (p.stdout + p.stderr).splitlines() if "run ok in" in ln]
    assert len(last) == 1 and str(out) in last[0], p.stdout + p.stderr
    assert f"e_x {m.loc[m.error == 'e_x', 'ISE'].item():.3g}," in last[0]
    assert f"critic weights {100 * summary['convergence']['W_err']:.1f} % from W*" in last[0]


def test_same_seed_same_metrics(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run(make_cfg("sim.T=1", "disturbance=random", "seed=3"), a)
    run(make_cfg("sim.T=1", "disturbance=random", "seed=3"), b)
    assert (a / "metrics.csv").read_bytes() == (b / "metrics.csv").read_bytes()


def test_runs_without_learning_import_neither_torch_nor_matplotlib(tmp_path):
    """Nor pandas: a run's tables are written without it (wmr_exp.columns), all its files
    included (signals.mcap, timeseries.parquet, metrics.csv)."""
    code = (
        "import sys, runpy\n"
        f"sys.argv = ['wmr_exp', 'sim.T=0.2', 'hydra.run.dir={tmp_path}/r']\n"
        "runpy.run_module('wmr_exp', run_name='__main__')\n"
    )
    wrapper = (
        "import atexit, sys\n"
        "atexit.register(lambda: print('LOADED', 'torch' in sys.modules, 'matplotlib' in sys.modules,"
        " 'pandas' in sys.modules))\n"
        + code
    )
    p = subprocess.run([sys.executable, "-c", wrapper], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "LOADED False False False" in p.stdout
    assert {f.name for f in (tmp_path / "r").iterdir()} >= {"signals.mcap", "timeseries.parquet", "metrics.csv"}
    h = subprocess.run([sys.executable, "-c", "import atexit, sys, runpy\n"
                        "atexit.register(lambda: print('LOADED', 'torch' in sys.modules))\n"
                        "sys.argv=['wmr_exp','--help']\nrunpy.run_module('wmr_exp', run_name='__main__')"],
                       capture_output=True, text=True, timeout=300)
    assert "LOADED False" in h.stdout
    # the help says what the program does and how to run its four modes, then Hydra's groups
    assert h.stdout.startswith("== wmr_exp: robust optimal trajectory tracking")
    for line in ("python -m wmr_exp -m +experiment=NAME", "python -m wmr_exp.report DIR", "python -m wmr_exp.aot",
                 "controller: actor_critic, actor_critic_plus", "experiment: ablation, gains_cost"):
        assert line in h.stdout, line
    # the launchers, as Hydra lists them (--hydra-help): the help's line is written out in conf/config.yaml
    hh = subprocess.run([sys.executable, "-m", "wmr_exp", "--hydra-help"], capture_output=True, text=True, timeout=300)
    (hydra_line,) = [ln for ln in hh.stdout.splitlines() if ln.startswith("hydra/launcher: ")]
    (ours,) = [ln for ln in h.stdout.splitlines() if ln.startswith("hydra/launcher: ")]
    assert ours.replace(" (the default)", "") == hydra_line, (ours, hydra_line)


def test_command_line_process_collector_settings(tmp_path):
    """`python -m wmr_exp` (and the wmr-exp script) set a command-line process's collector: the
    larger first generation, and the heap frozen at exit (after the run's files are written)."""
    import tomllib

    from conftest import ROOT

    code = ("import atexit, gc, runpy, sys\n"
            "atexit.register(lambda: print('AT_EXIT', gc.get_threshold(), gc.get_freeze_count() > 0))\n"
            f"sys.argv = ['wmr_exp', 'sim.T=0.05', 'logging.mcap=false', 'hydra.run.dir={tmp_path}/r']\n"
            "runpy.run_module('wmr_exp', run_name='__main__')\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    # atexit handlers run last-registered first: this one (registered before the run) runs
    # after the run's gc.freeze
    from wmr_exp.cli import GC_GEN0

    assert f"AT_EXIT ({GC_GEN0}, 20, 20) True" in p.stdout
    assert (tmp_path / "r" / "summary.json").is_file()
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["wmr-exp"] == "wmr_exp.app:console"
    q = subprocess.run([sys.executable, "-c", "import gc, atexit\nfrom wmr_exp import app\n"
                        "atexit.register(lambda: print('FROZEN', gc.get_freeze_count() > 0))\n"
                        "import sys; sys.argv = ['wmr-exp', '--help']\napp.console()"],
                       capture_output=True, text=True, timeout=300)
    assert q.returncode == 0 and "FROZEN True" in q.stdout, q.stderr


def test_package_versions_are_importlib_metadatas():
    """The run record reads versions from the dist-info directory names (fast path): the same
    as importlib.metadata for the recorded packages and for every installed distribution."""
    from importlib import metadata

    from wmr_exp import rundir

    recorded = rundir.package_versions()
    for name, version in recorded.items():
        try:
            expected = metadata.version(name)
        except metadata.PackageNotFoundError:
            expected = None
        assert version == expected, name
    assert recorded["wmr_exp"] and recorded["numpy"]
    scanned = rundir._dist_info_versions()
    names = {rundir._normalized(d.metadata["Name"]) for d in metadata.distributions() if d.metadata["Name"]}
    checked = [n for n in names if n in scanned]
    assert len(checked) > 20
    for n in checked:
        assert scanned[n] == metadata.version(n), n


def test_run_from_python_needs_a_directory_and_takes_a_config_with_hydras_node(tmp_path):
    """The notebook use of the README: outside the command line a run needs its directory (one
    line saying so, nothing written); a config composed with Hydra's node runs as the job's
    config and its group choices check the labels."""
    from hydra import compose, initialize_config_dir

    from wmr_exp.app import CONF_DIR
    from wmr_exp.validate import ConfigError

    with pytest.raises(ValueError, match=r"^run\(cfg\): out_dir is needed outside the command line"):
        run(make_cfg("controller=pd", "sim.T=0.5"))
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        full = compose(config_name="config", overrides=["controller=pd", "sim.T=0.5"], return_hydra_config=True)
        mislabelled = compose(config_name="config", overrides=["controller=pd", "controller.name=lqr", "sim.T=0.5"],
                              return_hydra_config=True)
    a, b = run(full, tmp_path / "a"), run(make_cfg("controller=pd", "sim.T=0.5"), tmp_path / "b")
    assert a["status"] == "ok" and "hydra" not in a["config"] and a["config_sha256"] == b["config_sha256"]
    assert "hydra" in full  # the caller's config is left as it was
    with pytest.raises(ConfigError, match=r"^controller\.name = lqr is not allowed"):
        run(mislabelled, tmp_path / "c")
    assert not (tmp_path / "c").exists()

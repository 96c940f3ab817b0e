"""The engine compiled ahead of time (wmr_exp.aot) and the kernels' switch to numba's JIT."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import pytest

from wmr_exp import _jit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _env(cache_home, aot: str) -> dict:
    # numba's JIT cache stays where it is (warm); the ahead-of-time module goes to cache_home
    return {**os.environ, "PYTHONPATH": ROOT, "XDG_CACHE_HOME": str(cache_home), "WMR_EXP_AOT": aot,
            "NUMBA_CACHE_DIR": os.environ["NUMBA_CACHE_DIR"]}


def _py(code: str, env: dict, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=cwd)


def test_importing_the_kernel_modules_does_not_import_numba(tmp_path):
    p = _py("import sys\nfrom wmr_exp import app, engine, plant, validate, controllers\n"
            "print('numba' in sys.modules, type(engine._run).__name__, type(plant.input_gain).__name__)",
            _env(tmp_path, "1"), tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["False", "Kernel", "Kernel"]


def test_the_switch_to_the_jit_leaves_no_kernel_in_the_package():
    from wmr_exp import engine, integrator, jacobian

    table = _jit.dispatchers()
    assert set(table) == set(_jit.kernels()) and len(table) > 40
    for mod in [m for n, m in sys.modules.items() if n.startswith("wmr_exp.") and m is not None]:
        left = [k for k, v in vars(mod).items() if isinstance(v, _jit.Kernel)]
        assert not left, (mod.__name__, left)
    assert engine._run is table[next(k for k in table if k.__name__ == "_run")]
    assert integrator.closed_loop is jacobian.cl.closed_loop  # a name imported across modules
    assert type(engine._run).__name__ == "CPUDispatcher"


def test_entry_points_have_signatures_and_distinct_export_names():
    from wmr_exp import aot

    entries = aot.entry_points()
    names = [_jit.export_name(k) for k in entries]
    assert sorted(names) == ["engine___record", "engine___run", "engine___signals", "integrator__advance",
                             "integrator__make_work", "plant__input_gain"]
    assert len(set(names)) == len(names) and all(k.aot for k in entries)


def test_check_says_not_built_and_exits_1(tmp_path):
    p = subprocess.run([sys.executable, "-m", "wmr_exp.aot", "--check"], capture_output=True, text=True,
                       env=_env(tmp_path, "1"), cwd=tmp_path)
    assert p.returncode == 1 and "not built" in p.stdout and str(tmp_path) in p.stdout


def test_a_failed_build_says_so_in_one_line_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    from wmr_exp import aot

    CC = aot._pycc()[0]

    def broken(self):
        raise OSError("no C compiler")

    monkeypatch.setattr(CC, "compile", broken)
    monkeypatch.setattr(_jit, "CACHE_ROOT", tmp_path)
    assert aot.main([]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no C compiler" in err[0] and "JIT" in err[0]
    assert not _jit.aot_path().exists()
    assert [p.name for p in _jit.aot_path().parent.iterdir()] == []  # the build directory is gone


_SCENARIOS = ([], ["sim=sampled", "sim.T=3"], ["controller=pd", "disturbance=sum"], ["plant=lagrangian", "sim.T=5"],
              ["disturbance=random", "seed=3"], ["controller=lqr", "plant=mismatch", "trajectory=figure8"])

_DIGESTS = """
import hashlib, sys
from hydra import compose, initialize_config_dir
from wmr_exp.app import CONF_DIR
from wmr_exp.engine import Scenario, simulate
for ov in {scenarios!r}:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        c = compose(config_name="config", overrides=ov)
    r = simulate(Scenario.from_config(c), chunk=0.7)
    print(r.status, r.steps, hashlib.sha1(r.signals.tobytes()).hexdigest())
print("numba" in sys.modules)
"""


_THREADS = """
import hashlib
from concurrent.futures import ThreadPoolExecutor
from hydra import compose, initialize_config_dir
from wmr_exp.app import CONF_DIR
from wmr_exp.engine import Scenario, simulate
scs = []
for ov in {scenarios!r}:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        scs.append(Scenario.from_config(compose(config_name="config", overrides=ov + ["sim.T=1"])))
digest = lambda sc: hashlib.sha1(simulate(sc, chunk=0.3).signals.tobytes()).hexdigest()
alone = [digest(sc) for sc in scs]
# the same Scenario objects (the same arrays) simulated on four threads at once, many times
with ThreadPoolExecutor(4) as pool:
    for _ in range(5):
        assert list(pool.map(digest, scs * 4)) == alone * 4
print("threads ok")
"""


def test_the_built_modules_reference_counts_are_plain_and_numbas_stay_atomic():
    """The ahead-of-time module's NRT counts references with plain loads and stores (see
    aot._PlainRefcounts); numba's own runtime, which the JIT uses, keeps its atomic ones."""
    from numba.core.registry import cpu_target
    from numba.core.runtime import nrtdynmod

    from wmr_exp import aot

    ctx = cpu_target.target_context
    view = aot._nrt_for_pycc(nrtdynmod)
    assert isinstance(view, aot._PlainRefcounts) and view.incref_decref_ty is nrtdynmod.incref_decref_ty

    def counting(mod):
        ir_mod, _ = mod.create_nrt_module(ctx)
        return {op: str(ir_mod.get_global(f"nrt_atomic_{op}")) for op in ("add", "sub")}

    plain, atomic = counting(view), counting(nrtdynmod)
    for op in ("add", "sub"):
        assert "atomicrmw" not in plain[op] and "load" in plain[op] and "store" in plain[op], plain[op]
        assert f"atomicrmw {op}" in atomic[op], atomic[op]
    assert nrtdynmod._define_atomic_inc_dec is not None and "atomicrmw" in counting(nrtdynmod)["add"]


def test_a_numba_without_the_replaced_pieces_keeps_its_atomic_counts():
    """Where numba's private NRT pieces are missing or changed, the build keeps numba's own
    (atomic) module: slower, equally correct."""
    import types

    from numba.core.runtime import nrtdynmod

    from wmr_exp import aot

    bare = types.SimpleNamespace(create_nrt_module=nrtdynmod.create_nrt_module)
    assert aot._nrt_for_pycc(bare) is bare
    changed = types.SimpleNamespace(create_nrt_module=nrtdynmod.create_nrt_module,
                                    _define_atomic_inc_dec=nrtdynmod._define_atomic_inc_dec, _word_type=None)
    assert aot._nrt_for_pycc(changed) is changed  # llvmlite refuses a None word type


@pytest.mark.slow
def test_the_ahead_of_time_engine_gives_the_jits_results_bit_for_bit_without_numba(tmp_path):
    env = _env(tmp_path, "1")
    # the command line: the first run builds the module, then both runs write the same files,
    # and neither the built run nor the next imports numba
    runs = {}
    for name, mode in (("first", "1"), ("aot", "1"), ("jit", "0")):
        run_dir = tmp_path / name
        p = subprocess.run([sys.executable, "-X", "importtime", "-m", "wmr_exp", "sim.T=2",
                            f"hydra.run.dir={run_dir}"], capture_output=True, text=True,
                           env=_env(tmp_path, mode), cwd=tmp_path)
        assert p.returncode == 0, p.stderr[-2000:]
        log = (run_dir / "app.log").read_text()
        assert ("compiling the engine ahead of time" in log) == (name == "first"), log
        assert (" numba\n" in p.stderr) == (name == "jit")
        if mode == "1":  # nor scipy: the paper's Riccati equation has a closed form (numba imports it)
            assert " scipy\n" not in p.stderr
        runs[name] = hashlib.sha1((run_dir / "timeseries.parquet").read_bytes()).hexdigest()
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["integrator"]["kernels"] == ("jit" if name == "jit" else "aot")
    assert runs["first"] == runs["aot"] == runs["jit"]
    assert subprocess.run([sys.executable, "-m", "wmr_exp.aot", "--check"], env=env, cwd=tmp_path,
                          capture_output=True).returncode == 0

    # the MLP learner's tick loop calls the engine's entry points too (record, advance)
    code = _DIGESTS.format(scenarios=[*_SCENARIOS, ["controller=mlp_actor_critic", "sim.T=0.3",
                                                    "controller.prior_steps=20"]])
    aot, jit = _py(code, env, tmp_path), _py(code, _env(tmp_path, "0"), tmp_path)
    assert aot.returncode == 0 and jit.returncode == 0, aot.stderr + jit.stderr
    assert aot.stdout.split("\n")[-2:] == ["False", ""] and jit.stdout.split("\n")[-2:] == ["True", ""]
    assert aot.stdout.splitlines()[:-1] == jit.stdout.splitlines()[:-1]
    assert all(line.startswith("ok ") for line in aot.stdout.splitlines()[:-1])

    # its plain reference counts under threads: the same Scenario objects on four threads at once
    p = _py(_THREADS.format(scenarios=list(_SCENARIOS)), env, tmp_path)
    assert p.returncode == 0 and p.stdout.strip() == "threads ok", p.stderr[-2000:]

    # the batch launcher's threads run it too (it releases the GIL): the same tables
    tables = {}
    for mode in ("1", "0"):
        sweep = tmp_path / f"sweep{mode}"
        p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1,2", "disturbance=random", "sim.T=1",
                            "hydra/launcher=batch", f"hydra.sweep.dir={sweep}"], capture_output=True, text=True,
                           env=_env(tmp_path, mode), cwd=tmp_path)
        assert p.returncode == 0, p.stderr[-2000:]
        tables[mode] = [hashlib.sha1(f.read_bytes()).hexdigest() for f in sorted(sweep.glob("*/timeseries.parquet"))]
    assert len(tables["1"]) == 3 and tables["1"] == tables["0"]
    # a sweep of compiled and MLP runs never needs numba's JIT: every run says aot
    sweep = tmp_path / "mixed"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "controller=pd,mlp_actor_critic", "seed=0,1",
                        "sim.T=0.2", "hydra/launcher=batch", f"hydra.sweep.dir={sweep}"], capture_output=True,
                       text=True, env=env, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    kernels = sorted((s["controller"], s["integrator"]["kernels"])
                     for s in (json.loads(f.read_text()) for f in sweep.glob("*/summary.json")))
    assert kernels == [("mlp_actor_critic", "aot")] * 2 + [("pd", "aot")] * 2
    # each result records the engine that simulated it, also when the process switched to
    # numba's JIT afterwards (which replaces the entry points)
    p = _py("from hydra import compose, initialize_config_dir\nfrom wmr_exp import _jit\n"
            "from wmr_exp.app import CONF_DIR\nfrom wmr_exp.engine import Scenario, simulate\n"
            "with initialize_config_dir(config_dir=CONF_DIR, version_base='1.3'):\n"
            "    sc = Scenario.from_config(compose(config_name='config', overrides=['sim.T=0.5']))\n"
            "a = simulate(sc)\n_jit.dispatchers()\nb = simulate(sc)\n"
            "print(a.kernels, b.kernels, a.signals.tobytes() == b.signals.tobytes())", env, tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.split() == ["aot", "jit", "True"]

    # an edit to a kernel module changes the key: that module is not loaded
    p = _py("import sys\nfrom wmr_exp import _jit\n_jit.SOURCE_HASH = 'edited'\n"
            "print(_jit.aot_path().is_file())", env, tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["False"]


@pytest.mark.slow
def test_runs_started_together_build_the_module_once(tmp_path):
    """Two runs that find the module missing at the same moment (a sweep's workers, SLURM jobs):
    one builds it under the cache directory's lock, the other waits and loads it."""
    env = _env(tmp_path, "1")
    procs = [subprocess.Popen([sys.executable, "-m", "wmr_exp", "sim.T=0.5", f"hydra.run.dir={tmp_path / f'r{i}'}"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
             for i in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
    logs = [(tmp_path / f"r{i}" / "app.log").read_text() for i in range(2)]
    assert sum("compiling the engine ahead of time" in log for log in logs) == 1, logs
    for i in range(2):
        assert json.loads((tmp_path / f"r{i}" / "summary.json").read_text())["integrator"]["kernels"] == "aot"
    built = tmp_path / "wmr_exp" / "aot"
    assert [p.name for p in built.iterdir()] == [_jit.SOURCE_HASH]
    left = sorted(p.name for p in (built / _jit.SOURCE_HASH).iterdir())
    assert left == [".lock", _jit.aot_path().name]  # no build directory left behind


def test_a_failed_automatic_build_is_said_once_and_runs_go_on_with_the_jit(tmp_path, monkeypatch, caplog):
    import logging

    from wmr_exp import aot

    calls = []

    def failing(cmd, **kwargs):
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 1, "", "error: the ahead-of-time build failed (OSError: no C "
                                                       "compiler); runs use numba's JIT\n")

    monkeypatch.setattr(_jit, "CACHE_ROOT", tmp_path / "wmr_exp")  # where XDG_CACHE_HOME=tmp_path puts it
    monkeypatch.setattr(subprocess, "run", failing)
    with caplog.at_level(logging.INFO, logger="wmr_exp"):
        assert aot.build_for_run() is None
        assert aot.build_for_run() is None  # the failure is remembered: no second attempt
    assert len(calls) == 1 and calls[0][1:] == ["-m", "wmr_exp.aot"]
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "failed (OSError: no C compiler): this run" in warned[0] and "--force" in warned[0]
    assert "no C compiler" in aot._failure_marker().read_text()
    monkeypatch.undo()
    out = subprocess.run([sys.executable, "-m", "wmr_exp.aot", "--check"], capture_output=True, text=True,
                         env=_env(tmp_path, "1"), cwd=tmp_path)
    assert out.returncode == 1 and "last build failed" in out.stdout and "no C compiler" in out.stdout


def test_an_unwritable_cache_directory_leaves_the_run_on_the_jit(tmp_path, monkeypatch, caplog):
    import logging

    from wmr_exp import aot

    (tmp_path / "file").write_text("")
    monkeypatch.setattr(_jit, "CACHE_ROOT", tmp_path / "file" / "wmr_exp")  # mkdir fails under a file
    with caplog.at_level(logging.WARNING, logger="wmr_exp"):
        assert aot.build_for_run() is None
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1 and "cannot be built" in warned[0] and "JIT" in warned[0]


def test_the_run_record_names_the_engine_that_ran(tmp_path):
    from conftest import make_cfg

    from wmr_exp.app import run

    summary = run(make_cfg("sim.T=0.1"), tmp_path / "r")  # the tests run numba's JIT
    assert summary["integrator"]["kernels"] == "jit"
    assert _jit.backend(object()) == "jit"


def test_aot_can_be_turned_off(monkeypatch):
    monkeypatch.setenv("WMR_EXP_AOT", "0")
    assert not _jit.aot_enabled()
    monkeypatch.setenv("WMR_EXP_AOT", "1")
    assert _jit.aot_enabled()

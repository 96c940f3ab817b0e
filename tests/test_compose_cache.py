"""The batch launcher's compose cache gives exactly the configs Hydra composes itself."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.errors import ConfigCompositionException
from hydra.types import RunMode
from omegaconf import OmegaConf

import wmr_exp.schema  # noqa: F401
from conftest import same_nodes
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


def _same_as_hydra(cache, loader, master, jobs) -> None:
    """Each job through the cache equals Hydra's composition node for node, or is refused with
    Hydra's error."""
    for job in jobs:
        try:
            want = real(loader, master, job)
        except ConfigCompositionException as exc:
            with pytest.raises(ConfigCompositionException, match=str(exc)[:40]):
                cache.load_sweep_config(master, job)
            continue
        got = cache.load_sweep_config(master, job)
        assert OmegaConf.to_yaml(got) == OmegaConf.to_yaml(want), job
        same_nodes(got, want)


def test_derived_configs_equal_hydras_own_composition(loader):
    loader, master = loader
    cache = SweepConfigCache(loader)
    _same_as_hydra(cache, loader, master, JOBS)
    # one composition per shape and group choice; the rest derived
    assert (cache.composed, cache.derived) == (8, 7)


MULTIRUNS = [  # (the command line's overrides, jobs expected from the master config)
    (["seed=range(4)", "sim.T=2"], 4),
    (["controller=pd", "controller.kp=[1.0,2.0],[3,4]", "seed=0,1", "logging.mcap=false"], 4),
    (["controller.kc=3,2.5", "+extra_key=1", "trajectory=figure8"], 2),  # an int into a float field
    (["sim.T=1", "+experiment=gains_cost"], 0),  # the preset sweeps a group (controller)
    (["controller=pd,lqr", "seed=0,1"], 0),  # a group sweep: the master has neither choice
    (["+extra_key=1,2", "seed=3"], 0),  # a sweep of additions
    (["controller.kp=[1.0,2.0]", "seed=1,2", "controller=pd"], 2),  # the sweeper rewrites a list's text
]


@pytest.mark.parametrize("command,from_master", MULTIRUNS, ids=[" ".join(c) for c, _ in MULTIRUNS])
def test_jobs_derived_from_the_multiruns_composition_equal_hydras(command, from_master):
    """A sweep over plain values needs no composition at all: each job is the multirun's own
    composition (made as Hydra makes it) with its values; equal to Hydra's composition of the
    job as the basic sweeper writes it, node for node.  Any other sweep goes on as before."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("config", overrides=[*command, "hydra.mode=MULTIRUN"],
                                           run_mode=RunMode.MULTIRUN)
        params = [f"{k}={v}" for k, v in (OmegaConf.select(master, "hydra.sweeper.params") or {}).items()]
        parser = OverridesParser.create(config_loader=loader)
        jobs = BasicSweeper.split_arguments(parser.parse_overrides([*params, *command]), None)[0]
        cache = SweepConfigCache(loader)
        for job in jobs:
            want = real(loader, master, job)
            got = cache.load_sweep_config(master, job)
            assert OmegaConf.to_yaml(got) == OmegaConf.to_yaml(want), job
            same_nodes(got, want)
        assert cache.from_master == from_master
        assert cache.composed == (0 if from_master == len(jobs) else cache.composed)


CHECKED = [  # (a multirun's overrides, of its jobs those the check passes on a scratch copy)
    (["seed=0,abc,2", "controller.kc=1.5,x,3"], 4),  # refused values among accepted ones
    (["seed=1", "controller.kc=null,2.0", "sim.T=1,-1"], 2),  # null into a float field; -1 passes here
    (["controller.nope=1,2"], 0),  # no such key: composed, refused as Hydra refuses it
    (["controller=pd,lqr", "seed=0,1", "controller.observer=true,x"], 2),  # a group sweep: the first job of
    # each controller is composed (the base of the others), one of each pair refused
    (["controller=pd", "controller.kp=[1.0,2.0],[3,4]", "seed=0,1"], 0),  # lists: derived as before
]


@pytest.mark.parametrize("command,checked", CHECKED, ids=[" ".join(c) for c, _ in CHECKED])
def test_the_legality_check_refuses_what_hydra_refuses(command, checked):
    """The sweeper's check (``check``, keep=False) applies each job's values to one scratch copy:
    it refuses exactly the jobs Hydra's own composition refuses, with Hydra's message, whatever
    the jobs before it left there, and makes no config to keep."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        master = loader.load_configuration("config", overrides=[*command, "hydra.mode=MULTIRUN"],
                                           run_mode=RunMode.MULTIRUN)
        parser = OverridesParser.create(config_loader=loader)
        jobs = BasicSweeper.split_arguments(parser.parse_overrides(command), None)[0]
        cache = SweepConfigCache(loader, keep=False)
        refused = 0
        for job in jobs:
            try:
                real(loader, master, job)
            except ConfigCompositionException as exc:
                refused += 1
                with pytest.raises(ConfigCompositionException) as mine:
                    cache.check(master, job)
                assert str(mine.value) == str(exc), job
                continue
            cache.check(master, job)
        assert refused > 0 or "nope" not in " ".join(command)
        assert cache.checked == checked
        assert cache._pending == {}
        # the check leaves the configs it derives later as they were
        for job in jobs:
            try:
                want = real(loader, master, job)
            except ConfigCompositionException:
                continue
            same_nodes(cache.load_sweep_config(master, job), want)


def test_a_check_that_keeps_its_configs_makes_them(loader):
    loader, master = loader
    cache = SweepConfigCache(loader)  # keep=True: the batch launcher's
    for i in range(3):
        cache.check(master, [f"seed={i}"])
    assert cache.checked == 0 and len(cache._pending) == 3
    kept = cache._pending[(id(master), ("seed=2",))][0]
    with cache.launching():
        assert cache.load_sweep_config(master, ["seed=2"]) is kept and int(kept.seed) == 2


def test_jobs_with_equal_overrides_get_a_config_each(loader):
    # seed=0,1,0: the batch launcher sets each job's number in its config; one config shared
    # by the two seed=0 jobs gave both the last number (one run directory for two jobs)
    loader, master = loader
    cache = SweepConfigCache(loader).install()
    jobs = [["seed=0"], ["seed=1"], ["seed=0"]]
    for job in jobs:
        cache.check(master, job)
    with cache.launching():
        cfgs = [cache.load_sweep_config(master, job) for job in jobs]
        assert len({id(c) for c in cfgs}) == 3 and not cache._pending
        same_nodes(cfgs[0], cfgs[2])
        # a config the launcher asks for again is a new one too
        assert cache.load_sweep_config(master, ["seed=0"]) is not cache.load_sweep_config(master, ["seed=0"])
    # another sweeper's check goes through the loader itself: the same, one config a request
    for job in jobs:
        loader.load_sweep_config(master, job)
    with cache.launching():
        again = [loader.load_sweep_config(master, job) for job in jobs]
    assert len({id(c) for c in again}) == 3 and [int(c.seed) for c in again] == [0, 1, 0]


CROSSES = [  # (a multirun's overrides, (composed, assembled) jobs)
    (["controller=pd,lqr,actor_critic,pd_tuned", "disturbance=paper,step,random,sum", "seed=0,1"], (7, 9)),
    (["controller=pd,lqr", "plant=paper,mismatch,lagrangian", "trajectory=circle,figure8",
      "controller.observer=true"], (5, 7)),
    (["+experiment=gains_observer", "sim.T=1"], (4, 2)),  # the preset writes into the controller
    (["controller=actor_critic,actor_critic_plus", "+ablation=full,frozen"], (4, 0)),  # an added group: composed
]


def _check_sweep(loader, command) -> SweepConfigCache:
    """Every job of a multirun through the cache equals Hydra's composition, node for node."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    master = loader.load_configuration("config", overrides=[*command, "hydra.mode=MULTIRUN"],
                                       run_mode=RunMode.MULTIRUN)
    params = [f"{k}={v}" for k, v in (OmegaConf.select(master, "hydra.sweeper.params") or {}).items()]
    parser = OverridesParser.create(config_loader=loader)
    jobs = BasicSweeper.split_arguments(parser.parse_overrides([*params, *command]), None)[0]
    cache = SweepConfigCache(loader, keep=False)
    _same_as_hydra(cache, loader, master, jobs)
    return cache


@pytest.mark.parametrize("command,counts", CROSSES, ids=[" ".join(c) for c, _ in CROSSES])
def test_crossed_group_choices_are_assembled_as_hydra_composes_them(command, counts):
    """A sweep over several config groups composes each choice once, not each combination:
    a combination is a composed job's config with the other choices' subtrees taken from the
    composed jobs that have them, equal to Hydra's composition node for node."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cache = _check_sweep(GlobalHydra.instance().config_loader(), command)
    assert (cache.composed, cache.assembled) == counts


def test_options_that_reach_outside_their_group_are_composed(tmp_path):
    """An option that writes outside its package (``@package _global_``) or overrides another
    group's choice is never a donor or a background for another group: its combinations are
    composed (and every job still equals Hydra's)."""
    for g in ("a", "b"):
        (tmp_path / g).mkdir()
    (tmp_path / "config.yaml").write_text("defaults:\n  - a: x\n  - b: p\n  - _self_\ntop: 0\n")
    (tmp_path / "a" / "x.yaml").write_text("u: 1\n")
    (tmp_path / "a" / "y.yaml").write_text("# @package _global_\na:\n  u: 2\nb:\n  extra: 1\ntop: 3\n")
    (tmp_path / "a" / "z.yaml").write_text("defaults:\n  - override /b@_global_.b: q\n  - _self_\nu: 4\n")
    (tmp_path / "b" / "p.yaml").write_text("k: 5\n")
    (tmp_path / "b" / "q.yaml").write_text("k: 6\n")
    with initialize_config_dir(config_dir=str(tmp_path), version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        for command in (["a=x,y,z", "b=p,q"], ["b=p,q", "a=x,y,z"]):
            cache = _check_sweep(loader, command)
            assert (cache.composed, cache.assembled) == (6, 0), command
        # self-contained options cross: (w, q) is (w, p) with the b subtree of (x, q)
        (tmp_path / "a" / "w.yaml").write_text("u: 7\n")
        cache = _check_sweep(loader, ["a=x,w", "b=p,q"])
        assert (cache.composed, cache.assembled) == (3, 1)


def test_no_defaults_list_interpolates_a_choice():
    """The cache re-applies values and keeps the defaults tree (module docstring): no config's
    defaults list may pick an option from a value."""
    from pathlib import Path

    for f in Path(CONF_DIR).rglob("*.yaml"):
        defaults = (OmegaConf.load(f) or {}).get("defaults") or []
        for entry in OmegaConf.to_container(OmegaConf.create({"d": defaults}))["d"]:
            assert "${" not in str(entry), (f, entry)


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
    with cache.launching():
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
real, tally = ConfigLoaderImpl.load_sweep_config, sys.argv[1] + ".compositions"
def counted(self, *a, **k):
    with open(tally, "a") as f:  # a line per composition, from any (forked) process
        f.write("1\\n")
    return real(self, *a, **k)
ConfigLoaderImpl.load_sweep_config = counted
from wmr_exp import app
sys.argv = ["wmr_exp", "-m", *(sys.argv[2:] or ["seed=0,1,2,3"]), "sim.T=0.05", "logging.timeseries=false",
            "logging.mcap=false", "hydra.sweep.dir=" + sys.argv[1]]
app.main()
"""


def _count_compositions(sweep_dir, *sweep) -> int:
    import os
    import subprocess
    import sys

    from conftest import ROOT

    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = subprocess.run([sys.executable, "-c", COUNT_COMPOSITIONS, str(sweep_dir), *sweep], capture_output=True,
                       text=True, cwd=ROOT, env=env, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    tally = Path(f"{sweep_dir}.compositions")
    return len(tally.read_text().split()) if tally.exists() else 0


def test_basic_launcher_sweep_of_values_composes_no_job(tmp_path):
    """Hydra's serial launcher composes every job again before running it, and the sweeper's
    check once before; with the cache, a 4-seed sweep composes none (each job is the multirun's
    own composition with its seed), with the same run directories as always."""
    assert _count_compositions(tmp_path / "sweep") == 0
    seeds = sorted(int(OmegaConf.load(f).seed) for f in (tmp_path / "sweep").glob("*/.hydra/config.yaml"))
    assert seeds == [0, 1, 2, 3]
    assert len(list((tmp_path / "sweep").glob("*/summary.json"))) == 4


def test_a_joblib_sweep_across_groups_composes_each_choice_once(tmp_path):
    """2 controllers x 3 disturbances on forked joblib workers: the sweeper's check composes
    the 4 jobs that bring a new choice and assembles the other 2; the workers compose nothing
    (they inherit the check's configs), and each run's config is the one Hydra composes."""
    from hydra import compose

    n = _count_compositions(tmp_path / "sweep", "controller=pd,lqr", "disturbance=paper,step,none",
                            "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    assert n == 4
    runs = sorted((tmp_path / "sweep").glob("*/.hydra/config.yaml"))
    assert len(runs) == 6 and len(list((tmp_path / "sweep").glob("*/summary.json"))) == 6
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for f in runs:
            want = compose(config_name="config", overrides=list(OmegaConf.load(f.parent / "overrides.yaml")))
            assert f.read_text() == OmegaConf.to_yaml(want), f


# ---- Hydra's mode check and the run share one composition (ModeComposition) ----------------
MODE_CASES = [
    ([], RunMode.RUN, True),
    (["controller=pd", "sim.T=1", "+extra_key=2"], RunMode.RUN, True),
    (["seed=range(3)", "sim.T=1", "hydra/launcher=batch"], RunMode.MULTIRUN, True),
    (["hydra.mode=MULTIRUN", "seed=0,1"], RunMode.MULTIRUN, False),  # the config sets the mode: nothing appended
]


@pytest.mark.parametrize("overrides, mode, appended", MODE_CASES)
def test_mode_check_and_run_share_one_composition(overrides, mode, appended):
    from wmr_exp.compose_cache import ModeComposition

    second = overrides + ([f"hydra.mode={mode.name}"] if appended else [])
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        want = OmegaConf.to_yaml(loader.load_configuration("config", second, run_mode=mode))
        with ModeComposition() as shared:
            # Hydra.get_mode, then Hydra.run / Hydra.multirun
            loader.load_configuration("config", list(overrides), run_mode=RunMode.MULTIRUN,
                                      validate_sweep_overrides=False)
            got = loader.load_configuration("config", second, run_mode=mode)
        assert shared.reused == 1
        assert OmegaConf.to_yaml(got) == want
        assert type(loader).load_configuration.__name__ == "load_configuration"  # restored on exit
        assert "hydra.mode" not in str(got.hydra.overrides.task)


def _both(loader, overrides_first, overrides_second, mode):
    """(Hydra's own error, the error through ModeComposition) of the second composition."""
    from wmr_exp.compose_cache import ModeComposition

    with pytest.raises(Exception) as own:
        loader.load_configuration("config", overrides_second, run_mode=mode)
    with ModeComposition():
        loader.load_configuration("config", overrides_first, run_mode=RunMode.MULTIRUN, validate_sweep_overrides=False)
        with pytest.raises(Exception) as mine:
            loader.load_configuration("config", overrides_second, run_mode=mode)
    return (type(own.value), str(own.value)), (type(mine.value), str(mine.value))


def test_a_sweep_override_without_multirun_is_refused_as_hydra_refuses_it():
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        own, mine = _both(loader, ["seed=0,1"], ["seed=0,1", "hydra.mode=RUN"], RunMode.RUN)
    assert own == mine and "Ambiguous value for argument 'seed=0,1'" in own[1]


def test_a_missing_group_default_is_reported_as_hydra_reports_it(tmp_path):
    (tmp_path / "db").mkdir()
    (tmp_path / "config.yaml").write_text("defaults:\n  - db: ???\n  - _self_\nx: 1\n")
    (tmp_path / "db" / "a.yaml").write_text("port: 1\n")
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(tmp_path), version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()
        own, mine = _both(loader, [], ["hydra.mode=RUN"], RunMode.RUN)
    assert own == mine and "db" in own[1]


WRITE_RUN = """
import sys
from wmr_exp import app, compose_cache
if sys.argv[2] == "off":
    compose_cache.ModeComposition._reuse = staticmethod(lambda *a: None)
sys.argv = ["wmr_exp", "sim.T=0.05", "logging.timeseries=false", "logging.mcap=false", "seed=4",
            "hydra.run.dir=" + sys.argv[1]]
app.main()
"""


def test_a_run_writes_the_same_hydra_files_with_one_composition(tmp_path):
    import os
    import subprocess
    import sys

    from conftest import ROOT

    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    files = {}
    for how in ("on", "off"):
        run_dir = tmp_path / "run"
        p = subprocess.run([sys.executable, "-c", WRITE_RUN, str(run_dir), how], capture_output=True, text=True,
                           cwd=ROOT, env=env, timeout=300)
        assert p.returncode == 0, p.stderr
        files[how] = {f.name: f.read_text() for f in sorted((run_dir / ".hydra").iterdir())}
        run_dir.rename(tmp_path / how)
    assert set(files["on"]) == {"config.yaml", "hydra.yaml", "overrides.yaml"}
    assert files["on"] == files["off"]


def test_copy_config_is_a_node_for_node_copy_also_where_pickle_refuses():
    import dataclasses
    import pickle

    from wmr_exp.compose_cache import copy_config

    @dataclasses.dataclass
    class Local:  # not reachable by its name: pickle refuses it
        kc: float = 2.0
        xi: list = dataclasses.field(default_factory=lambda: [1.0, 3.0])

    for cfg in (OmegaConf.create({"a": {"b": [1, 2.5, "x"], "c": None}, "d": True}),
                OmegaConf.structured(Local)):
        OmegaConf.set_struct(cfg, True)
        copied = copy_config(cfg)
        assert copied is not cfg
        same_nodes(copied, cfg)
    with pytest.raises(Exception):
        pickle.dumps(cfg)  # the second case took the deep copy


_DEFERRED = """
import sys
deferred = sys.argv[1] in ("1", "2")
if deferred:
    from wmr_exp.compose_cache import defer_structured_configs
    defer_structured_configs()
memo = None
if sys.argv[1] == "2":  # and each YAML file parsed once, as on the command line
    from wmr_exp.compose_cache import ConfigFileMemo
    memo = ConfigFileMemo().install()
from hydra import compose, initialize_config_dir
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf
from wmr_exp.app import CONF_DIR

def nodes(d):
    for v in d.values():
        yield from (nodes(v) if isinstance(v, dict) else [v])

made_now = []
structured = OmegaConf.structured
def counted(*a, **k):
    made_now.append(1)
    return structured(*a, **k)
OmegaConf.structured = counted

with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
    for ov in {cases!r}:
        c = compose(config_name="config", overrides=ov, return_hydra_config=True)
        print(OmegaConf.to_yaml(c, resolve=False).replace(str(CONF_DIR), "CONF"))
    first, parsed = len(made_now), memo.parsed if memo else 0
    for ov in {cases!r}:  # composed again: every schema it loads was converted already
        again = compose(config_name="config", overrides=ov, return_hydra_config=True)
        print(OmegaConf.to_yaml(again, resolve=False).replace(str(CONF_DIR), "CONF"))
    print("conversions", first, len(made_now) - first, file=sys.stderr)
    print("parsed", parsed, (memo.parsed if memo else 0) - parsed, file=sys.stderr)
    try:
        compose(config_name="config", overrides=["controller.kc=abc"])
    except Exception as exc:
        print(type(exc).__name__, str(exc).splitlines()[0])
all_ = list(nodes(ConfigStore.instance().repo))
made = [n for n in all_ if type(n).__name__ != "DeferredNode" or n._made[0] is not None]
print("made", len(made), "of", len(all_))
"""


def test_deferred_schemas_compose_the_same_configs_and_errors(tmp_path):
    """cli.own_process defers the structured configs' conversion to their first load: every
    composed config (with its Hydra node) and a bad value's error are the same as with Hydra's
    eager store, and a run converts only the schemas it loads, each once.  With the command
    line's ConfigFileMemo too, each YAML file is parsed once, with the same configs."""
    import os
    import subprocess
    import sys

    from conftest import ROOT

    cases = [[], ["controller=pd", "plant=lagrangian"], ["controller=mlp_actor_critic"],
             ["hydra/launcher=joblib"], ["hydra/launcher=submitit_local"], ["hydra/launcher=batch"],
             ["+experiment=tune_pd", "hydra/sweeper=optuna"]]
    code = _DEFERRED.format(cases=cases)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = {}
    for mode in ("0", "1", "2"):
        p = subprocess.run([sys.executable, "-c", code, mode], capture_output=True, text=True, env=env, cwd=tmp_path)
        assert p.returncode == 0, p.stderr[-3000:]
        out[mode] = p.stdout
        conversions = [int(x) for x in p.stderr.split("conversions")[1].split()[:2]]
        # deferred: each schema converted once in the process, not again at each composition
        # (Hydra deep-copies the store at each one)
        assert conversions[1] == 0, (mode, conversions)
        parsed = [int(x) for x in p.stderr.split("parsed")[1].split()[:2]]
        assert parsed == [0, 0] if mode != "2" else parsed[0] > 10 and parsed[1] == 0, (mode, parsed)
    eager, deferred, memo = (out[m].rsplit("made", 1) for m in ("0", "1", "2"))
    assert deferred[0] == eager[0] == memo[0] and "ConfigCompositionException" in eager[0]
    made, total = map(int, deferred[1].split()[0::2])
    assert int(eager[1].split()[0]) == int(eager[1].split()[2]) == total
    assert 0 < made < total


def test_config_file_memo_reads_an_edited_file_again(tmp_path):
    import os

    from hydra import compose

    from wmr_exp.compose_cache import ConfigFileMemo

    (tmp_path / "g").mkdir()
    (tmp_path / "config.yaml").write_text("defaults:\n  - g: a\n  - _self_\nx: 1\n")
    (tmp_path / "g" / "a.yaml").write_text("y: 2\n")
    from hydra._internal.config_repository import ConfigRepository

    real = ConfigRepository.initialize_sources
    memo = ConfigFileMemo().install()
    try:
        with initialize_config_dir(config_dir=str(tmp_path), version_base="1.3"):
            assert OmegaConf.to_container(compose(config_name="config")) == {"g": {"y": 2}, "x": 1}
            parsed = memo.parsed
            assert OmegaConf.to_container(compose(config_name="config", overrides=["x=5"])) == {"g": {"y": 2}, "x": 5}
            assert memo.parsed == parsed  # nothing read again
            st = os.stat(tmp_path / "g" / "a.yaml")
            (tmp_path / "g" / "a.yaml").write_text("y: 3\n")
            os.utime(tmp_path / "g" / "a.yaml", ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
            assert OmegaConf.to_container(compose(config_name="config")) == {"g": {"y": 3}, "x": 1}
            assert memo.parsed == parsed + 1
            with pytest.raises(Exception, match="g/b"):
                compose(config_name="config", overrides=["g=b"])  # Hydra's own error
            sources = {type(s) for s in GlobalHydra.instance().config_loader().repository.get_sources()}
    finally:
        memo.uninstall()
    assert ConfigRepository.initialize_sources is real  # uninstalled: Hydra's own again
    assert not any("ConfigFileMemo" in c.load_config.__qualname__ for c in sources)

"""Config composition: every group option composes; bad overrides fail at compose time."""

from __future__ import annotations

import os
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


def test_every_config_directory_goes_with_a_wheel():
    """pyproject's data-files list every folder of conf/ that holds options (a regular install
    has no clone to read them from: wmr_exp.app.CONF_DIR looks under <prefix>/share)."""
    import tomllib

    listed = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["data-files"]
    folders = {p.parent.relative_to(ROOT).as_posix() for p in (ROOT / "conf").rglob("*.yaml")}
    want = {("share/wmr_exp/" + f): [f"{f}/*.yaml"] for f in folders}
    assert listed == want


@pytest.mark.slow
def test_a_wheel_install_finds_its_configs(tmp_path):
    """Build the wheel, install it into a fresh environment (its dependencies from this one) and
    compose and validate there."""
    import shutil
    import sysconfig

    src = tmp_path / "src"  # a copy: the build writes build/ beside its sources
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE", "conf", "wmr_exp", "hydra_plugins"):
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        elif (ROOT / name).exists():
            shutil.copy2(ROOT / name, src / name)
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "-w", str(tmp_path / "dist"), str(src)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    env_dir = tmp_path / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True, timeout=300)
    py = env_dir / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                             capture_output=True, text=True, check=True).stdout.strip()
    # this environment's packages are importable there, but not its editable wmr_exp (a .pth
    # file's directory is added without running the .pth files inside it)
    (Path(purelib) / "zz_outer.pth").write_text(sysconfig.get_path("purelib") + "\n")
    wheel = next((tmp_path / "dist").glob("wmr_exp-*.whl"))
    p = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", str(wheel)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    clean = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    p = subprocess.run([str(py), "-c", "import wmr_exp.app as a; print(a.__file__); print(a.CONF_DIR)"],
                       capture_output=True, text=True, cwd=tmp_path, env=clean)
    where, conf = p.stdout.split()
    assert where.startswith(str(env_dir)) and conf == str(env_dir / "share" / "wmr_exp" / "conf"), p.stdout + p.stderr
    p = subprocess.run([str(py), "-m", "wmr_exp.validate", "controller=mlp_actor_critic", "disturbance=random"],
                       capture_output=True, text=True, cwd=tmp_path, env=clean)
    assert p.returncode == 0 and p.stdout.strip() == "config ok", p.stdout + p.stderr
    assert sorted(q.name for q in (Path(conf) / "experiment").glob("*.yaml")) == sorted(
        q.name for q in (ROOT / "conf" / "experiment").glob("*.yaml"))


def test_every_readme_table_row_is_whole():
    """Each row of every README table has its header's cells and no row runs on to a line of
    its own (a wrapped row renders as broken text)."""
    import re

    lines = (ROOT / "README.md").read_text().split("\n")
    cells = lambda line: len(re.split(r"(?<!\\)\|", line.strip())) - 2  # noqa: E731
    bad, i = [], 0
    while i < len(lines) - 1:
        if lines[i].startswith("|") and re.fullmatch(r"\|(\s*:?-{3,}:?\s*\|)+", lines[i + 1].strip()):
            n, j = cells(lines[i]), i + 2
            while j < len(lines) and lines[j].startswith("|"):
                if cells(lines[j]) != n:
                    bad.append((j + 1, lines[j][:40]))
                j += 1
            if j < len(lines) and lines[j].strip():
                bad.append((j + 1, lines[j][:40]))
            i = j
        else:
            i += 1
    assert not bad, bad


def test_the_readme_group_table_lists_every_option():
    """The README's table of groups names every option each group has under conf/ (and the
    launchers: Hydra's, the project's plugins and conf/hydra/launcher/), so it cannot go stale
    when an option is added."""
    import re

    text = (ROOT / "README.md").read_text()
    table = text.split("| group | options | what it selects |")[1].split("\n\n")[0]
    listed = {}
    for line in table.strip().split("\n")[1:]:
        group, options = (c.strip() for c in line.strip("|").split("|")[:2])
        listed[group.strip("`")] = set(re.findall(r"`([^`]+)`", options))
    for group in ("plant", "disturbance", "trajectory", "controller", "sim", "logging", "experiment", "ablation"):
        files = {p.stem for p in (ROOT / "conf" / group).glob("*.yaml")}
        assert files <= listed[group], (group, files - listed[group])
    launchers = {p.stem for p in (ROOT / "conf" / "hydra" / "launcher").glob("*.yaml")}
    assert launchers | {"basic", "batch", "joblib", "submitit_local", "submitit_slurm"} <= listed["hydra/launcher"]


def _readme_commands() -> list[str]:
    """Every ``python -m wmr_exp ...`` command of the README (inline or in a code block, with
    its continuation lines, without comments)."""
    import re

    text = (ROOT / "README.md").read_text()
    found = [m.group(1) for m in re.finditer(r"`(python -m wmr_exp [^`]*)`", text)]
    lines = text.split("\n")
    for i, line in enumerate(lines):
        line = line.removeprefix("$ ")  # a shell session's prompt
        if line.startswith("python -m wmr_exp "):
            cmd = line
            while cmd.rstrip().endswith("\\"):
                i += 1
                cmd = cmd.rstrip()[:-1] + " " + lines[i].strip()
            found.append(cmd.split("  #")[0].strip())
    return sorted(set(found))


# examples of bad input (the README shows their error lines)
README_REFUSED = {"python -m wmr_exp plant.m=-1", "python -m wmr_exp controller.kc2=1"}


def test_every_readme_command_composes_and_validates():
    """Each concrete command the README shows composes with Hydra and passes the run's
    validation, for its first and last job if it sweeps (a renamed key or option in the code
    fails here, not in a user's shell); its examples of bad input are refused."""
    import shlex

    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    from hydra_plugins.wmr_exp_batch.job import task_config
    from wmr_exp import validate
    from wmr_exp.app import CONF_DIR

    commands = [c for c in _readme_commands()
                if not any(p in c for p in ("...", "NAME", "[group", "--help", "--config-dir"))]
    assert len(commands) >= 10, commands  # the extraction finds them
    checked = refused = 0
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for cmd in commands:
            args = shlex.split(cmd)[3:]
            if args[:1] == ["-m"]:
                parsed = OverridesParser.create().parse_overrides(args[1:])
                jobs = [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]
                jobs = [jobs[0], jobs[-1]] if len(jobs) > 1 else jobs
            else:
                jobs = [args]
            for job in jobs:
                job = [a for a in job if not a.startswith("hydra.sweep.dir=")]
                try:
                    cfg = compose(config_name="config", overrides=list(job), return_hydra_config=True)
                    errors = [p.message for p in validate.problems(
                        task_config(cfg), choices=OmegaConf.to_container(cfg.hydra.runtime.choices)) if p.error]
                except Exception as exc:  # noqa: BLE001  (Hydra's refusal)
                    errors = [f"{type(exc).__name__}: {exc}"]
                if cmd in README_REFUSED:
                    assert errors, cmd
                    refused += 1
                else:
                    assert not errors, (cmd, job, errors)
                    checked += 1
    assert refused == len(README_REFUSED) and checked >= len(commands) - len(README_REFUSED)

"""Save the best run of a tuning sweep as a named controller config.

    python -m wmr_exp.tuned runs/sweeps/tune_pd [--name pd_tuned] [--conf-dir conf]

Takes the run of SWEEP_DIR with status ok and the smallest objective (index J of its summary,
the cost (27) over the run; the same run Optuna reports in optimization_results.yaml) and
writes ``<conf-dir>/controller/<name>.yaml``: the controller option the sweep started from
(e.g. ``pd``) as its default, plus every controller field whose tuned value differs from it.
The header says how the gains were obtained, and compares their cost with the untuned option's
on the same scenario (one extra run, in a temporary directory).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import re
import sys
import tempfile
from pathlib import Path

import yaml
from omegaconf import OmegaConf

from . import aggregate
from .sweep import objective


def best_run(sweep_dir: Path, results: dict) -> tuple[Path, dict]:
    """The run of the study's best trial (``optimization_results.yaml``: its ``best_params`` and
    ``best_value``).  Not the best run in the folder: a preset's fixed folder also holds the runs of
    earlier studies, and a shorter smoke-test study's cost is lower for the horizon alone."""
    params = results.get("best_params") or {}
    best: tuple[Path, dict] | None = None
    for d in aggregate.run_dirs(sweep_dir):
        try:
            s = json.loads((d / "summary.json").read_text())
            given = dict(str(o).split("=", 1) for o in yaml.safe_load((d / ".hydra" / "overrides.yaml").read_text()))
        except (OSError, ValueError, TypeError, yaml.YAMLError):
            continue
        if s.get("status") != "ok" or not math.isfinite(objective(s)):
            continue
        if all(_same(given.get(k), v) for k, v in params.items()) and \
                math.isclose(objective(s), float(results["best_value"]), rel_tol=1e-9):
            if best is None or d.stat().st_mtime > best[0].stat().st_mtime:  # the same trial run again: the last
                best = (d, s)
    if best is None:
        shown = ", ".join(f"{k}={v}" for k, v in params.items())
        try:
            value = float(results.get("best_value"))
        except (TypeError, ValueError):
            value = math.nan
        if value == math.inf:  # a diverged trial scores +inf: it was the best, so every trial diverged
            raise SystemExit(f"wmr_exp.tuned: error: every trial of the study under {sweep_dir} diverged (its best "
                             f"cost is inf; optimization_results.yaml), so no gains were tuned; allowed: a study "
                             f"with a trial that ran to its end (narrow the search space or raise sim.bound)")
        raise SystemExit(f"wmr_exp.tuned: error: no run under {sweep_dir} is the study's best trial ({shown}, cost "
                         f"{results.get('best_value')}; optimization_results.yaml); allowed: the directory of the "
                         f"study that wrote it, with its runs")
    return best


def _same(text, value) -> bool:
    """Is an override's value text the trial's parameter value?"""
    if text is None:
        return False
    try:
        return float(text) == float(value)
    except (TypeError, ValueError):
        return str(text) == str(value)


def _compose(overrides: list[str], dirs: list[str] = ()):
    """The config of `overrides`, with the options of the user's config directories `dirs` (the
    sweep's --config-dir or hydra.searchpath: a tuned option of the user's starts from there)."""
    from hydra import compose, initialize_config_dir

    from .app import CONF_DIR

    extra = [f"hydra.searchpath=[{','.join('file://' + d for d in dirs)}]"] if dirs else []
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=[*extra, *overrides])


def _user_dirs(hydra_cfg: dict) -> list[str]:
    """The directories of configs a job was given besides the package's (its config sources)."""
    from .app import CONF_DIR

    return [str(src["path"]) for src in hydra_cfg.get("runtime", {}).get("config_sources", [])
            if src.get("schema") == "file" and Path(str(src["path"])).resolve() != Path(CONF_DIR).resolve()]


def _plain(node) -> dict:
    return json.loads(json.dumps(OmegaConf.to_container(node, resolve=True, enum_to_str=True)))


def reference_cost(overrides: list[str], dirs: list[str] = ()) -> float | None:
    """Cost of the untuned option on the sweep's scenario (the run's overrides less the tuned ones)."""
    from .app import run

    cfg = _compose([*overrides, "logging.timeseries=false", "logging.progress=0"], dirs)
    with tempfile.TemporaryDirectory() as tmp:
        s = run(cfg, tmp)
    return objective(s) if s.get("status") == "ok" else None


def export(sweep_dir: Path, name: str, conf_dir: Path) -> Path:
    results = yaml.safe_load((sweep_dir / "optimization_results.yaml").read_text()) or {}
    run_dir, summary = best_run(sweep_dir, results)
    hydra_cfg = yaml.safe_load((run_dir / ".hydra" / "hydra.yaml").read_text())["hydra"]
    source = hydra_cfg["runtime"]["choices"]["controller"]
    overrides = [str(o) for o in yaml.safe_load((run_dir / ".hydra" / "overrides.yaml").read_text())]
    searched = set(results.get("best_params", {}))

    tuned = summary["config"]["controller"]
    dirs = _user_dirs(hydra_cfg)
    from .app import CONF_DIR

    own = [d for d in dirs if (Path(d) / "controller" / f"{source}.yaml").is_file()]
    if own and not (Path(CONF_DIR) / "controller" / f"{source}.yaml").is_file() and \
            not any(Path(conf_dir).resolve() == Path(d).resolve() for d in dirs):
        # the new option extends one that only the user's directory has: it belongs there
        raise SystemExit(f"wmr_exp.tuned: error: --conf-dir {conf_dir}: the tuned option extends controller={source} "
                         f"of {own[0]}; allowed: that directory (--conf-dir {own[0]}), where controller={source} is")
    base = _plain(_compose([f"controller={source}"], dirs).controller)
    changed = {k: v for k, v in tuned.items() if k != "name" and base.get(k) != v}
    # as typed: a timestamped sweep directory that was taken is given again, numbered, at the
    # end of the list (rundir.reserve_timestamped); the command keeps the user's pattern
    hydra_args, seen = [], set()
    for o in hydra_cfg["overrides"]["hydra"]:
        key = o.split("=", 1)[0]
        if o.startswith("hydra.mode=") or (key in ("hydra.sweep.dir", "hydra.run.dir") and key in seen):
            continue
        seen.add(key)
        hydra_args.append(o)
    untuned = [o for o in overrides if o.split("=", 1)[0].lstrip("+~") not in searched]
    ref = reference_cost(untuned, dirs) if searched else None

    cfg = summary["config"]
    n_trials = hydra_cfg.get("sweeper", {}).get("n_trials")
    seed = (hydra_cfg.get("sweeper", {}).get("sampler") or {}).get("seed")
    git = summary.get("git") or {}
    lines = [
        f"# `{source}` with gains tuned for the cost (27), J = ∫ (e_ηᵀ Q e_η + τ_oᵀ R τ_o) dt over the",
        f"# run (signal cost_rate), on plant={cfg['plant']['name']}, disturbance={cfg['disturbance']['name']},",
        f"# trajectory={summary.get('trajectory') or cfg['trajectory']['name']}, T = {cfg['sim']['T']:g} s, "
        f"mode {cfg['sim']['mode']}, seed {cfg['seed']}.",
        f"# Obtained by `python -m wmr_exp -m {' '.join([f'--config-dir {d}' for d in dirs] + untuned + hydra_args)}`"
        + (f" ({n_trials} trials, sampler seed {seed})" if n_trials else ""),
        f"# and `{_command(sweep_dir, name, conf_dir)}` from run {run_dir.name}",
        f"# on {dt.date.today().isoformat()}, code revision {str(git.get('revision'))[:12]}"
        + (" (dirty)" if git.get("dirty") else "") + ".",
        f"# J = {objective(summary):.6g}" + (f" (untuned `{source}`: J = {ref:.6g})." if ref is not None else "."),
        "defaults:",
        f"  - {source}",
        "  - _self_",
        "",
        f"name: {name}",
    ]
    body = yaml.safe_dump(changed, sort_keys=False, default_flow_style=None).strip()
    text = "\n".join(lines) + "\n" + (body + "\n" if changed else "")
    out = conf_dir / "controller" / f"{name}.yaml"
    from .rundir import atomic_write_text

    out.parent.mkdir(exist_ok=True)  # a config directory without controllers yet
    atomic_write_text(out, text)
    return out


def _command(sweep_dir: Path, name: str, conf_dir: Path) -> str:
    """The command that wrote the file (the options that differ from their defaults)."""
    from .app import CONF_DIR

    return " ".join(["python -m wmr_exp.tuned", str(sweep_dir)] + ([f"--name {name}"] if name != "pd_tuned" else [])
                    + ([f"--conf-dir {conf_dir}"] if Path(conf_dir).resolve() != Path(CONF_DIR).resolve() else []))


def main(argv: list[str] | None = None) -> int:
    from .app import CONF_DIR

    ap = argparse.ArgumentParser(prog="python -m wmr_exp.tuned", description=__doc__.strip().split("\n\n")[0])
    ap.add_argument("sweep_dir", type=Path, help="the tuning sweep's directory (e.g. runs/sweeps/tune_pd)")
    ap.add_argument("--name", default="pd_tuned", help="name of the controller option to write (default pd_tuned)")
    ap.add_argument("--conf-dir", type=Path, default=Path(CONF_DIR), help="config directory (default: the package's conf/)")
    args = ap.parse_args(argv)
    if not args.sweep_dir.is_dir():
        print(f"wmr_exp.tuned: error: sweep_dir {args.sweep_dir} is not a directory", file=sys.stderr)
        return 2
    if not args.conf_dir.is_dir():
        print(f"wmr_exp.tuned: error: --conf-dir {args.conf_dir} is not a directory", file=sys.stderr)
        return 2
    if not (args.sweep_dir / "optimization_results.yaml").is_file():
        # any sweep has a best run, but only a study's is a tuning: a grid or seed sweep would
        # write a "tuned" option (over the package's own, by default) that nothing tuned
        print(f"wmr_exp.tuned: error: sweep_dir {args.sweep_dir} holds no optimization_results.yaml, which the "
              f"Optuna sweeper writes when its study ends; allowed: the directory of a finished tuning sweep "
              f"(python -m wmr_exp -m +experiment=tune_pd)", file=sys.stderr)
        return 2
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_-]*", args.name):
        print(f"wmr_exp.tuned: error: --name {args.name!r} must be an option name (letters, digits, _ and -), as in "
              f"controller={args.name}", file=sys.stderr)
        return 2
    if args.conf_dir.resolve() != Path(CONF_DIR).resolve() and (Path(CONF_DIR) / "controller" / f"{args.name}.yaml").is_file():
        # Hydra finds the package's option of that name first: the file written would never run
        print(f"wmr_exp.tuned: error: --name {args.name}: the package has controller={args.name}, which is found before "
              f"an option of that name in --conf-dir {args.conf_dir}; allowed: another --name", file=sys.stderr)
        return 2
    try:
        out = export(args.sweep_dir, args.name, args.conf_dir)
    except SystemExit as exc:  # the export's refusals: one line, exit 2
        if not isinstance(exc.code, str):
            raise
        print(exc.code, file=sys.stderr)
        return 2
    print(f"wrote {out}")
    print(out.read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())

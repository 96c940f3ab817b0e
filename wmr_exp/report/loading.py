"""Finding and reading run directories for a report.

A run directory is any directory holding ``summary.json`` (the run-directory contract in the
README), or one that looks like an interrupted run (``.hydra/``, ``metrics.csv`` or a signal file
but no summary).  Sweep directories are walked; their runs are found wherever they sit.

Every directory found becomes a :class:`Run`.  Runs that cannot be read (no summary, invalid
JSON, an unsupported ``schema_version``, unreadable metrics or signals) are kept with
``status = "skipped"`` and a one-line reason, so the report's run table lists them and nothing
disappears silently; each is announced on stderr once.

Replicates: runs whose resolved configs are equal except for ``seed`` (and the keys in
``NOT_A_FACTOR``) form one *condition*; means and spreads are taken over a condition's seeds.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from ..metrics import ERRORS, INDICES
from ..rundir import NEUTRAL, SCHEMA_VERSION

# The oldest run-directory schema this report reads (every key it uses exists since then).
MIN_SCHEMA_VERSION = 1

# Keys that never change a run's trajectory: divergence guards (they only decide when a run is
# declared diverged), the logging group (which files a run writes, and how) and resume (a run
# re-made by a resumed sweep is a run of its sweep's condition).  Runs differing
# only in these (and the seed) are replicates of one condition, so a run that a guard stopped is
# counted against its condition.
NOT_A_FACTOR = frozenset({"seed", "sim.h_min", "sim.max_steps", "sim.bound", *NEUTRAL})  # NEUTRAL: resume
NOT_A_FACTOR_PREFIXES = ("logging.",)


def is_factor(key: str) -> bool:
    return key not in NOT_A_FACTOR and not key.startswith(NOT_A_FACTOR_PREFIXES)

MARKERS = ("summary.json", ".hydra", "metrics.csv", "timeseries.parquet", "signals.mcap")

# Signals the figures need; a run whose signals lack one of them is skipped.
NEEDED_SIGNALS = (
    "t", "x", "y", "theta", "x_d", "y_d", "theta_d", "e_x", "e_y", "e_theta", "v", "w",
    "v_d", "w_d", "e_v", "e_w", "tau_1", "tau_2", "d_1", "d_2", "d_hat_1", "d_hat_2",
    "Wc_0", "Wc_1", "Wc_2", "Wa_0", "Wa_1", "Wa_2",
)
# What is kept in memory per run for the cross-run curves (the rest is re-read per figure).
KEPT_SIGNALS = ("t", *ERRORS, "x", "y", "x_d", "y_d", "Wc_0", "Wc_1", "Wc_2", "Wa_0", "Wa_1", "Wa_2",
                "Gamma_00", "Gamma_11", "Gamma_22", "d_1", "d_2", "d_hat_1", "d_hat_2", "mlp_V_err")


class ReportInputError(ValueError):
    """A path given to the report cannot be used (missing, or holds no runs)."""


@dataclass
class Run:
    path: Path
    run_id: str = ""
    status: str = "skipped"  # ok, diverged, failed, interrupted (summary.json), or skipped (unreadable)
    reason: str = ""
    summary: dict = field(default_factory=dict)
    metrics: pd.DataFrame | None = None  # index = error, columns = INDICES (+ rms_ss, if the run has it)
    run_indices: dict = field(default_factory=dict)  # run-level indices of metrics.csv (J, effort, ...), if any
    signals: pd.DataFrame | None = None  # KEPT_SIGNALS only
    signal_source: str = ""  # "mcap" or "parquet"
    overrides: list[str] = field(default_factory=list)
    flat: dict = field(default_factory=dict)  # flattened resolved config
    controller: str = ""
    seed: int | None = None
    condition: str = ""  # label of the condition (filled by group())
    included: bool = False  # counted in means and spreads
    note: str = ""  # why an ok run is not included (duplicate), or other remarks
    duplicate: bool = False  # another run of its condition has its seed (not counted, not its status)
    frame: pd.DataFrame | None = field(default=None, repr=False)  # all signals, kept when asked (read once)

    @property
    def readable(self) -> bool:
        # an interrupted run's files cover the samples it reached: a page of its own, no means
        return self.status in ("ok", "diverged", "interrupted") and self.signals is not None

    @property
    def learner_signals_missing(self) -> bool:
        """An MLP run without its learner's own signals (mlp_*), which Fig. 9 and the value
        overlay draw: read from a signals.mcap written before they went into it (with
        logging.timeseries=false)."""
        return (self.flat.get("controller.kind") == "mlp" and self.signals is not None
                and "mlp_V_err" not in self.signals.columns)

    @property
    def is_learner(self) -> bool:
        """A polynomial actor-critic: three critic/actor weights comparable with W*."""
        wc, ws = self.summary.get("Wc"), self.summary.get("W_star")
        return isinstance(wc, list) and isinstance(ws, list) and len(wc) == len(ws) == 3


# ---- signals --------------------------------------------------------------------------------
def _mcap_reader():
    """``wmr_exp.mcap_io.read_signals`` when that module is installed, else None."""
    try:
        from .. import mcap_io
    except ImportError as exc:
        if getattr(exc, "name", None) in ("wmr_exp.mcap_io", "mcap_io"):
            return None
        raise
    return getattr(mcap_io, "read_signals", None)


def load_signals(run_dir: str | Path, *, columns=None) -> tuple[pd.DataFrame, str]:
    """Every signal of a run as a wide frame (columns named like ``closedloop.SIGNALS``) and
    where it came from: ``timeseries.parquet`` when it exists (every sample; columnar: a paper
    run's file read in ~6 ms against ~130 ms for its signals.mcap, best of 5, which matters for
    reports of hundreds of runs),
    else ``signals.mcap`` through ``wmr_exp.mcap_io.read_signals`` (runs with
    ``logging.timeseries=false``).  ``columns`` selects a subset.
    """
    run_dir = Path(run_dir)
    mcap_file = run_dir / "signals.mcap"
    parquet = run_dir / "timeseries.parquet"
    columns = None if columns is None else [str(c) for c in ([columns] if isinstance(columns, str) else columns)]
    if parquet.exists():
        if columns is not None:  # the file's own names: read only those asked for, if it has them all
            import pyarrow.parquet as pq

            _check_columns(columns, pq.read_schema(parquet).names, parquet)
        frame, source = pd.read_parquet(parquet, columns=columns), "parquet"
    elif mcap_file.exists() and (reader := _mcap_reader()) is not None:
        frame, source = reader(mcap_file), "mcap"
    else:
        raise FileNotFoundError("no timeseries.parquet or signals.mcap (readable)")
    frame = pd.DataFrame(frame)
    if columns is not None:
        _check_columns(columns, list(frame.columns), mcap_file if source == "mcap" else parquet)
        frame = frame[columns]
    return frame.reset_index(drop=True), source


def _check_columns(columns: list, names: list, path: Path) -> None:
    # the same answer whichever file the run has (the MCAP file's frame dropped them silently)
    missing = [c for c in columns if c not in set(names)]
    if missing:
        raise ValueError(f"load_signals: columns {missing} are not signals of {path}; allowed: "
                         f"{', '.join(names[:12])}{f' … ({len(names)} in all)' if len(names) > 12 else ''}")


def _reason(exc: BaseException, run_dir: Path, limit: int = 240) -> str:
    """A reader's error in one line, its files named within the run directory (the run is named
    beside it): a sweep's long directory names took the whole line, leaving neither the file
    nor the cause."""
    text = (str(exc).splitlines() or [""])[0]
    for d in {str(run_dir), str(Path(run_dir).resolve())}:
        text = text.replace(d + os.sep, "").replace(d, ".")
    return text if len(text) <= limit else text[:limit - 1] + "…"


def _check_signals(frame: pd.DataFrame) -> None:
    missing = [c for c in NEEDED_SIGNALS if c not in frame.columns]
    if missing:
        raise ValueError(f"signals lack {', '.join(missing[:6])}{' …' if len(missing) > 6 else ''}")
    t = frame["t"].to_numpy(dtype=float)
    if len(t) < 2:
        raise ValueError(f"signals hold {len(t)} sample(s)")
    if not np.all(np.diff(t) > 0):
        raise ValueError("signal time stamps are not increasing")


# ---- discovery ------------------------------------------------------------------------------
def _looks_like_run(d: Path) -> bool:
    return any((d / m).exists() for m in MARKERS)


def discover(paths, *, exclude: Path | None = None) -> list[Path]:
    """Run directories under the given run or sweep directories, sorted, without duplicates.

    A directory that looks like a run is not searched further.  Hidden directories (``.hydra``)
    and ``exclude`` (the report's own output folder) are never entered.
    """
    found: list[Path] = []
    seen: set[Path] = set()
    exclude = exclude.resolve() if exclude is not None else None
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise ReportInputError(f"{p}: no such file or directory")
        if p.is_file():
            if p.name == "summary.json":
                p = p.parent
            else:
                raise ReportInputError(f"{p}: not a directory (give run or sweep directories)")
        hits = []
        for root, dirs, _files in os.walk(p):
            d = Path(root)
            if exclude is not None and d.resolve() == exclude:
                dirs[:] = []
                continue
            if _looks_like_run(d):
                hits.append(d)
                dirs[:] = []
                continue
            dirs[:] = sorted(x for x in dirs if not x.startswith("."))
        if not hits:
            raise ReportInputError(f"{p}: holds no run directory (no summary.json found below it)")
        for d in hits:
            r = d.resolve()
            if r not in seen:
                seen.add(r)
                found.append(d)
    return sorted(found, key=lambda d: _natural_key(str(d)))


def _natural_key(s: str):
    return [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", s)]


# ---- one run --------------------------------------------------------------------------------
def _freeze(v):
    if isinstance(v, list):
        return tuple(_freeze(x) for x in v)
    if isinstance(v, float) and math.isfinite(v) and v == int(v) and abs(v) < 1e15:
        return float(v)
    return v


def flatten(cfg: dict, prefix: str = "") -> dict:
    """Nested config dict to dotted keys; lists become tuples (hashable values)."""
    out = {}
    for k, v in cfg.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = _freeze(v)
    return out


# Run-level indices (same value in every row of metrics.csv) that newer runs carry.
RUN_LEVEL = ("J", "J_applied", "effort", "chattering", "peak_tau", "saturated_fraction")


def _read_metrics(path: Path) -> tuple[pd.DataFrame, dict]:
    m = pd.read_csv(path)
    missing = [c for c in ("error", *INDICES) if c not in m.columns]
    if missing:
        raise ValueError(f"metrics.csv lacks column(s) {', '.join(missing)}")
    m = m.set_index("error")
    absent = [e for e in ERRORS if e not in m.index]
    if absent:
        raise ValueError(f"metrics.csv lacks row(s) {', '.join(absent)}")
    run_level = {k: float(m[k].iloc[0]) for k in RUN_LEVEL if k in m.columns}
    # the steady-state RMS error too, where the run has it (the steady-state table)
    cols = list(INDICES) + (["rms_ss"] if "rms_ss" in m.columns else [])
    return m.loc[list(ERRORS), cols].astype(float), run_level


def read_run(path: Path, *, keep_frame: bool = False) -> Run:
    """Read one run directory; never raises for a bad run (it comes back skipped, with a reason).
    keep_frame: keep every signal in ``run.frame`` (else only KEPT_SIGNALS, in ``run.signals``)."""
    run = Run(path=Path(path))
    sj = run.path / "summary.json"
    if not sj.exists():
        run.reason = "incomplete: no summary.json"
        return run
    try:
        summary = json.loads(sj.read_text())
        if not isinstance(summary, dict):
            raise ValueError("not a JSON object")
    except (ValueError, OSError) as exc:
        run.reason = f"corrupt summary.json ({type(exc).__name__}: {str(exc).splitlines()[0][:80]})"
        return run
    run.summary = summary
    version = summary.get("schema_version")
    if not isinstance(version, int) or isinstance(version, bool):
        run.reason = "summary.json has no schema_version (older than the run-directory contract)"
        return run
    if not MIN_SCHEMA_VERSION <= version <= SCHEMA_VERSION:
        run.reason = (f"schema_version {version}; this report reads {MIN_SCHEMA_VERSION}"
                      f"{'' if MIN_SCHEMA_VERSION == SCHEMA_VERSION else f'..{SCHEMA_VERSION}'}")
        return run
    cfg = summary.get("config")
    status = summary.get("status")
    if not isinstance(cfg, dict) or not isinstance(status, str) or not status or status == "skipped":
        run.reason = "summary.json lacks a config or a status"
        return run
    run.flat = flatten(cfg)
    if summary.get("mode") in ("continuous", "sampled") and "sim.mode" in run.flat:
        # the mode that ran: an external controller (the MLP learner) runs sampled whatever
        # sim.mode says, and two such runs differing only there are one condition
        run.flat["sim.mode"] = summary["mode"]
    label = summary.get("trajectory")
    if isinstance(label, str) and label and "trajectory.name" in run.flat:
        # the trajectory option that ran (app.labels): options of one shape, whose name is the
        # shape, are conditions of their own, named as on the command line (trajectory=big_circle)
        run.flat["trajectory.name"] = label
    run.controller = str(summary.get("controller") or run.flat.get("controller.name", "?"))
    seed = summary.get("seed", run.flat.get("seed"))
    run.seed = int(seed) if seed is not None else None
    ov = run.path / ".hydra" / "overrides.yaml"
    if ov.exists():
        try:
            run.overrides = [str(x) for x in (yaml.safe_load(ov.read_text()) or [])]
        except yaml.YAMLError:
            run.overrides = []
    run.reason = str(summary.get("reason") or "")
    if status not in ("ok", "diverged", "interrupted"):  # failed, ...: listed, never read further
        run.status = status
        return run
    def unusable(why: str) -> Run:
        # a diverged or interrupted run keeps its status (one that diverged at t = 0 has no
        # samples to read); an ok run whose files cannot be read is skipped
        if status in ("diverged", "interrupted"):
            run.status = status
            run.reason = f"{run.reason}; {why}" if run.reason else why
        else:
            run.reason = why
        return run

    try:
        run.metrics, run.run_indices = _read_metrics(run.path / "metrics.csv")
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        return unusable(f"unreadable metrics.csv ({type(exc).__name__}: {_reason(exc, run.path)})")
    try:
        frame, run.signal_source = load_signals(run.path)
    except Exception as exc:  # any reader error means the signals are unusable
        return unusable(f"unreadable signals ({type(exc).__name__}: {_reason(exc, run.path)})")
    try:
        _check_signals(frame)
    except ValueError as exc:
        if status in ("diverged", "interrupted") and len(frame) < 2:  # stopped at its first sample
            return unusable(f"no signals to draw (it {'diverged' if status == 'diverged' else 'stopped'} "
                            "at its first sample)")
        return unusable(f"unusable signals ({exc})")
    run.signals = frame[[c for c in KEPT_SIGNALS if c in frame.columns]].copy()
    run.frame = frame if keep_frame else None
    run.status = status
    return run


# ---- a set of runs --------------------------------------------------------------------------
def _run_ids(runs: list[Run]) -> None:
    """Short unique ids from the run paths relative to their common parent."""
    paths = [r.path.resolve() for r in runs]
    common = Path(os.path.commonpath([str(p) for p in paths])) if paths else Path("/")
    if len(paths) == 1:
        common = paths[0].parent
    used: set[str] = set()
    for r, p in zip(runs, paths):
        rel = p.relative_to(common) if p != common else Path(p.name)
        base = re.sub(r"[^A-Za-z0-9._-]+", "-", "__".join(rel.parts)).strip("-") or "run"
        rid, k = base, 2
        while rid in used:
            rid, k = f"{base}-{k}", k + 1
        used.add(rid)
        r.run_id = rid


def _fmt_value(v) -> str:
    if isinstance(v, tuple):
        return "[" + ",".join(_fmt_value(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


@dataclass
class Condition:
    """Runs that differ only in their seed."""

    label: str
    controller: str
    factors: dict  # the keys that set this condition apart from others of its controller
    runs: list[Run]
    flat: dict

    @property
    def included(self) -> list[Run]:
        return [r for r in self.runs if r.included]

    @property
    def n(self) -> int:
        return len(self.included)

    @property
    def excluded(self) -> list[Run]:
        return [r for r in self.runs if not r.included]

    @property
    def left_out(self) -> str:
        """The condition's runs that are not counted, by why: "1 diverged, 1 duplicate" ("" if
        none), so a count of seeds never hides the runs that did not make it."""
        counts: dict[str, int] = {}
        for r in self.excluded:
            why = "duplicate" if r.duplicate or r.status == "ok" else r.status
            counts[why] = counts.get(why, 0) + 1
        return ", ".join(f"{n} {why}" for why, n in counts.items())

    @property
    def counted(self) -> str:
        """"n=3", or "n=3; 1 diverged" when some of the condition's runs are not counted."""
        return f"n={self.n}" + (f"; {self.left_out}" if self.left_out else "")


CONTROLLER_ORDER = ("actor_critic", "actor_critic_plus", "mlp_actor_critic", "lqr", "pd")


def _controller_rank(name: str):
    return (CONTROLLER_ORDER.index(name), "") if name in CONTROLLER_ORDER else (len(CONTROLLER_ORDER), name)


def _sortable(v):
    # numbers as numbers, vectors entry by entry (as text, [1,1,-3.1] came before [1,1,-3])
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (0, float(v), (), "")
    if isinstance(v, tuple) and v and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return (0, float(v[0]), tuple(float(x) for x in v), "")
    return (1, 0.0, (), _fmt_value(v))


def _current_defaults(controller: str) -> dict | None:
    """The flattened default config of today's code for a controller option (None if unknown)."""
    try:
        from hydra import compose, initialize_config_dir
        from omegaconf import OmegaConf

        from ..app import CONF_DIR

        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose(config_name="config", overrides=[f"controller={controller}"])
        return flatten(OmegaConf.to_container(cfg, resolve=True, enum_to_str=True))
    except Exception:  # an option today's code does not have: nothing to fill from
        return None


def fill_missing_keys(runs: list[Run]) -> None:
    """Runs written before a config key existed lack it; schema additions are made with defaults
    that keep the old behaviour, so such a run gets today's default for the key (noted in the
    run table) instead of looking like a different condition."""
    cfg_runs = [r for r in runs if r.flat]
    keys_of: dict[str, set] = {}  # per controller: controllers have different keys by design
    for r in cfg_runs:
        keys_of.setdefault(r.controller, set()).update(r.flat)
    cache: dict[str, dict | None] = {}
    for r in cfg_runs:
        missing = keys_of[r.controller] - set(r.flat)
        if not missing:
            continue
        if r.controller not in cache:
            cache[r.controller] = _current_defaults(r.controller)
        defaults = cache[r.controller] or {}
        filled = sorted(k for k in missing if k in defaults)
        for k in filled:
            r.flat[k] = defaults[k]
        if filled:
            extra = f"{len(filled)} config key(s) newer than this run taken at today's defaults"
            r.note = f"{r.note}; {extra}" if r.note else extra


def label_key(k: str) -> str:
    """A factor's name in a label: controller keys without the prefix, a group's option
    (``disturbance.name``) as the group, as on the command line (``disturbance=random``)."""
    if k.startswith("controller."):
        return k.split(".", 1)[1]
    if k == "sim.mode":  # the sim group's options are its modes: sim=sampled, as on the command line
        return "sim"
    return k[:-len(".name")] if k.endswith(".name") and k.count(".") == 1 else k


def label_keys(varying: list[str], dicts: list[dict]) -> list[str]:
    """The varying factors a name needs: a factor that the ones already taken determine says
    nothing more (``disturbance.profiles`` follows from ``disturbance.name``, the plant keys a
    plant option sets from ``plant.name``, ``controller.Q`` from a preset's ``vars.q``).  Group
    options (``X.name``) come first, then the factors with the shortest values, so those are
    the ones taken.  The taken factors still tell the conditions apart."""
    def rank(k):
        return (not _is_option(k), max(len(_fmt_value(d.get(k))) for d in dicts), k)

    cols = {k: [_fmt_value(d.get(k)) for d in dicts] for k in varying}
    kept: list[str] = []
    for k in sorted(varying, key=rank):
        if not determined(cols[k], [cols[j] for j in kept if _linked(j, k)]):
            kept.append(k)
    return [k for k in varying if k in kept]


def _linked(a: str, b: str) -> bool:
    """Can one of two factors set the other?  A group option sets its keys and a preset's
    variable (``vars.*``) the key it is written into; two other keys are independent even when
    the runs at hand pair their values (a gain sweep at T = 5 s beside the paper's gain at
    T = 10 s must not name the horizon after the gain, nor join its points in one line).  A
    group option sets only its own group's keys: ``disturbance=step`` does not set the plant
    or the horizon, though two runs may pair their values."""
    if a.startswith("vars.") or b.startswith("vars."):
        return True
    group = a.split(".", 1)[0] == b.split(".", 1)[0]
    return group and (_is_option(a) or _is_option(b))


def _usual_values(keys: list[str], dicts: list[dict]) -> dict[str, str]:
    """Per factor, the value more than half of the conditions share, if one does: names leave
    it out, so an ablation's conditions read as what each changes (``actor_critic ·
    observer=False``, the full controller plain ``actor_critic``).  Names stay distinct: two
    conditions differ in some factor, and at most one of them has its usual value there."""
    out = {}
    for k in keys:
        vals = [_fmt_value(d.get(k)) for d in dicts]
        top = max(set(vals), key=vals.count)
        if 2 * vals.count(top) > len(vals):
            out[k] = top
    return out


def _is_option(k: str) -> bool:
    return k.endswith(".name") and k.count(".") == 1


def determined(col: list, by: list[list]) -> bool:
    """Is each value of ``col`` fixed by the values of the columns ``by`` in its row?"""
    seen: dict = {}
    for i, v in enumerate(col):
        if seen.setdefault(tuple(c[i] for c in by), v) != v:
            return False
    return True


def _merge_unset_variables(by_key: dict[tuple, list]) -> dict[tuple, list]:
    """Join conditions whose configs differ only in preset variables (``vars.*``) that some of
    them leave unset: a variable acts only through the keys it is written into, so runs of a
    preset with ``vars.q=5`` and plain runs with the Q that sets are one experiment (they were
    two conditions, ``lqr · vars.q=5`` and ``lqr · vars.q=None``, with identical results).  The
    joined condition keeps the value that is set.  Conditions that set a variable to different
    values stay apart."""
    groups: dict[tuple, list[tuple]] = {}
    for key in by_key:
        groups.setdefault(tuple(kv for kv in key if not kv[0].startswith("vars.")), []).append(key)
    out: dict[tuple, list] = {}
    for real, keys in groups.items():
        merged: dict[str, object] = {}
        ok = len(keys) > 1
        for key in keys:
            for k, v in key:
                if k.startswith("vars.") and v is not None:
                    if merged.setdefault(k, v) != v:
                        ok = False
        if not ok:
            for key in keys:
                out[key] = by_key[key]
            continue
        joined = tuple(sorted((*real, *((k, merged.get(k)) for k in
                                        {k for key in keys for k, _ in key if k.startswith("vars.")}))))
        out[joined] = [r for key in keys for r in by_key[key]]
    return out


def group(runs: list[Run]) -> list[Condition]:
    """Conditions of the readable (ok or diverged) runs, labelled and ordered; marks which
    runs are included in means (status ok, first of its seed in its condition)."""
    fill_missing_keys([r for r in runs if r.status != "skipped"])
    by_key: dict[tuple, list[Run]] = {}
    for r in runs:
        if r.status == "skipped":
            continue
        key = tuple(sorted((k, v) for k, v in r.flat.items() if is_factor(k)))
        by_key.setdefault(key, []).append(r)
    by_key = _merge_unset_variables(by_key)
    per_ctrl: dict[str, list[tuple]] = {}
    for key, rs in by_key.items():
        per_ctrl.setdefault(rs[0].controller, []).append(key)
    conds: list[Condition] = []
    order: dict[str, list] = {}
    for ctrl, keys in per_ctrl.items():
        dicts = [dict(k) for k in keys]
        all_keys = set().union(*dicts)
        varying = sorted(k for k in all_keys if len({_fmt_value(d.get(k)) for d in dicts}) > 1)
        named = label_keys(varying, dicts)
        # the usual values from the conditions with an ok run: a failed job's setting must not
        # rename the conditions that ran (one pd run refused for sim.rtol=2 made every other
        # pd condition "pd · sim.rtol=1e-07")
        ran = [d for k, d in zip(keys, dicts) if any(r.status == "ok" for r in by_key[k])]
        usual = _usual_values(named, ran or dicts)
        for key, d in zip(keys, dicts):
            factors = {k: d.get(k) for k in varying}
            label = ctrl + "".join(f" · {label_key(k)}={_fmt_value(factors[k])}" for k in named
                                   if _fmt_value(factors[k]) != usual.get(k))
            rs = sorted(by_key[key], key=lambda r: (r.seed if r.seed is not None else -1, str(r.path)))
            conds.append(Condition(label=label, controller=ctrl, factors=factors, runs=rs, flat=d))
            # in the order of the names: fewest changes from the usual values first (an
            # ablation's full controller), then by the named factors (numbers as numbers), then the rest
            changed = sum(_fmt_value(factors[k]) != v for k, v in usual.items())
            order[label] = [changed] + [_sortable(factors[k]) for k in named] + [
                _sortable(factors[k]) for k in varying if k not in named]
    conds.sort(key=lambda c: (_controller_rank(c.controller), order[c.label]))
    for c in conds:
        # one run counts per seed: its first ok run, or else its first run that did not end ok.
        # The others are duplicates: a run of that seed that a tighter guard (sim.bound, ...)
        # declared diverged is not a seed that diverged when the same seed also ran ok
        first: dict[int | None, Run] = {}
        for r in sorted(c.runs, key=lambda r: r.status != "ok"):  # stable: ok runs first, in seed order
            r.condition = c.label
            if r.seed not in first:
                first[r.seed] = r
                r.included = r.status == "ok"
                continue
            r.duplicate = True
            other = first[r.seed]
            differ = sorted(k for k in set(r.flat) | set(other.flat)
                            if k != "seed" and _fmt_value(r.flat.get(k)) != _fmt_value(other.flat.get(k)))
            shown = ", ".join(f"{k} ({_fmt_value(r.flat.get(k))} here, {_fmt_value(other.flat.get(k))} there)"
                              for k in differ[:3]) + (f" and {len(differ) - 3} more keys" if len(differ) > 3 else "")
            ref = other.run_id or other.path
            how = f"differs only in {shown}" if differ else "same config and seed"
            dup = (f"duplicate of {ref} ({how}); not counted" if r.status == "ok" else
                   f"not counted: its seed {'ran ok' if other.status == 'ok' else 'also ran'} in {ref} ({how})")
            r.note = f"{dup}; {r.note}" if r.note else dup
    return conds


def load(paths, *, exclude: Path | None = None, log=None, keep_frames: int = 0,
         jobs: int = 1) -> tuple[list[Run], list[Condition]]:
    """Discover, read and group the runs under ``paths``; skipped runs announced on ``log``.
    keep_frames: keep every signal of each run in memory when there are at most this many runs.
    jobs: processes reading the runs (:mod:`wmr_exp.parallel`)."""
    from ..parallel import run_all

    log = log or sys.stderr
    dirs = discover(paths, exclude=exclude)
    keep = len(dirs) <= keep_frames
    runs = run_all([lambda d=d: read_run(d, keep_frame=keep) for d in dirs], jobs)
    _run_ids(runs)
    for r in runs:
        if r.status == "skipped":
            print(f"wmr_exp.report: skipped {r.path}: {r.reason}", file=log)
    return runs, group(runs)


def numeric(v) -> float | None:
    """A factor's value as one number (a list of equal numbers counts), else None."""
    if isinstance(v, bool):
        return None
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, tuple) and v and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        if len(set(v)) == 1:
            return float(v[0])
    return None


def swept_parameters(conds: list[Condition]) -> list[str]:
    """Factors taking at least two distinct numeric values across the conditions, but not those
    that the conditions' group options fix (a plant option's ``plant.mismatch.I``) or that an
    earlier one fixes (a preset's ``vars.xi`` and the ``controller.xi`` it sets: only the
    first)."""
    keys = sorted({k for c in conds for k in c.factors})
    col = {k: [_fmt_value(c.factors.get(k)) for c in conds] for k in keys}
    options = [col[k] for k in keys if _is_option(k)]
    out: list[str] = []
    for k in keys:
        vals = {numeric(c.factors.get(k)) for c in conds if k in c.factors}
        if None in vals or len(vals) < 2 or _is_option(k):
            continue
        if not (options and determined(col[k], options)) and not any(
                _linked(j, k) and determined(col[k], [col[j]]) for j in out):
            out.append(k)
    return out


def series_label(cond: Condition, param: str, conds: list[Condition]) -> str:
    """A condition's name without the swept ``param`` and the factors it fixes: the name of its
    line in a sweep figure."""
    # named as the conditions are, among the drawn conditions of its controller (lines of other
    # controllers differ by name): only keys that vary among them (a factor another condition
    # gave the controller, e.g. a failed job's sim.rtol, may not), not those the parameter sets,
    # and without the value most of them share
    mine = [c for c in conds if c.controller == cond.controller] or [cond]
    keys = sorted({k for c in mine for k in c.factors} - {param})
    p = [_fmt_value(c.factors.get(param)) for c in mine]
    keys = [k for k in keys if len({_fmt_value(c.factors.get(k)) for c in mine}) > 1
            and not (_linked(k, param) and determined([_fmt_value(c.factors.get(k)) for c in mine], [p]))]
    keys = label_keys(keys, [c.factors for c in mine])
    usual = _usual_values(keys, [c.factors for c in mine])
    return cond.controller + "".join(f" · {label_key(k)}={_fmt_value(cond.factors.get(k))}"
                                     for k in keys if k in cond.factors
                                     and _fmt_value(cond.factors.get(k)) != usual.get(k))


__all__ = ["Run", "Condition", "ReportInputError", "load", "load_signals", "discover", "read_run",
           "group", "swept_parameters", "series_label", "numeric", "flatten", "label_key", "label_keys",
           "determined"]

"""One table per sweep: ``python -m wmr_exp.aggregate SWEEP_DIR``.

Gathers every run directory under SWEEP_DIR (any directory holding ``.hydra/overrides.yaml``,
or a summary.json without ``.hydra/``: a run made from Python)
into ``sweep_metrics.parquet`` and ``sweep_metrics.csv`` in SWEEP_DIR: one row per run and
error signal, with

* ``run`` (the run directory, relative to SWEEP_DIR) and ``job`` (Hydra's job number);
* one column per overridden parameter, read from the run's ``.hydra/overrides.yaml``
  (``+experiment=x`` gives the column ``experiment``; group choices that are already run labels,
  e.g. ``controller``, keep the label column);
* the run labels ``plant, disturbance, trajectory, controller, seed``;
* ``error`` and every index column of metrics.csv (per error: ``ISE, ITSE, IAE, ITAE,
  settling_time, rms_ss``; per run: ``J`` (the cost (27), ∫ cost_rate dt), ``effort``, ...);
* ``q0_x, q0_y, q0_theta``: the pose the run started from (summary.json's ``q0``: ``sim.q0``, moved
  by the seeded draw of ``sim.q0_spread``), so a study of initial conditions can be read off the
  table;
* ``status`` (ok / diverged / failed / interrupted), ``reason``, ``t_end``, ``wall_time`` from summary.json.

A run that failed before writing metrics still has its rows (indices empty, status failed and
the reason); a run directory without summary.json (killed, out of memory, still running), or
with a corrupt summary.json or metrics.csv, is reported as failed with that reason.  The command prints the counts per status and exits 1 if
any run failed or was interrupted (like the sweep itself), 2 if SWEEP_DIR holds no run directory.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

from .metrics import ERROR_INDICES, ERRORS, RUN_INDICES
from .rundir import NEUTRAL

TABLE_NAME = "sweep_metrics"
LABELS = ("plant", "disturbance", "trajectory", "controller", "seed")
SUMMARY_COLUMNS = ("status", "reason", "t_end", "wall_time")
Q0_COLUMNS = ("q0_x", "q0_y", "q0_theta")  # summary.json's q0, the initial pose
RUN_STATUSES = ("ok", "diverged", "failed", "interrupted")  # what a run's summary.json says
INDEX_COLUMNS = (*ERROR_INDICES, *RUN_INDICES)


def run_dirs(sweep_dir: Path) -> list[Path]:
    """Run directories under ``sweep_dir``, in job order: Hydra's jobs (``.hydra/overrides.yaml``)
    and runs made from Python (``app.run(cfg, dir)``: a summary.json without ``.hydra/``, whose
    overrides are none)."""
    root = Path(sweep_dir)
    found = {p.parent.parent for p in root.rglob(".hydra/overrides.yaml") if ".submitit" not in p.parts}
    found |= {p.parent for p in root.rglob("summary.json")
              if ".submitit" not in p.parts and not (p.parent / ".hydra").exists()}

    def key(p: Path):
        m = re.match(r"(\d+)", p.name)
        return (int(m.group(1)) if m else math.inf, str(p))

    return sorted(found, key=key)


def _parser():
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return OverridesParser.create()


_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml where PyYAML has it


def _overrides(run_dir: Path, parser=None) -> dict[str, object]:
    try:
        lines = yaml.load((run_dir / ".hydra" / "overrides.yaml").read_text(), Loader=_YAML_LOADER) or []
    except (OSError, ValueError, yaml.YAMLError):  # Hydra writes .hydra/ in place: a killed job can cut it
        return {}  # short, even inside a character (UnicodeDecodeError is a ValueError)
    parser = parser or _parser()
    out: dict[str, object] = {}
    for line in lines if isinstance(lines, list) else []:
        try:
            o = parser.parse_override(str(line))
        except Exception:  # noqa: BLE001  (a line cut short: the run's other columns still count)
            continue
        key = o.key_or_group
        if key in NEUTRAL or o.is_delete():
            continue
        value = o.value()
        out[key] = value if isinstance(value, (bool, int, float, str)) or value is None else o.get_value_element_as_str()
    return out


def _labels_from_config(run_dir: Path) -> dict[str, object]:
    try:
        cfg = yaml.safe_load((run_dir / ".hydra" / "config.yaml").read_text()) or {}
    except (OSError, ValueError, yaml.YAMLError):
        return {}
    out = {k: (cfg.get(k) or {}).get("name") for k in LABELS if k != "seed"}
    out["seed"] = cfg.get("seed")
    return out


def _read_metrics(path: Path) -> tuple[list[str], list[list[str]]]:
    """metrics.csv as its header and rows of text (the csv module: ~20x faster than a
    DataFrame per run, which was most of a 64-run sweep's table)."""
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise ValueError("empty")
        if "error" not in header:
            raise ValueError("no 'error' column")
        records = list(reader)
    # a file cut at a line's end still parses: a run writes a whole row per error signal
    for r in records:
        if len(r) != len(header):
            raise ValueError(f"a row of {len(r)} fields under a header of {len(header)}")
    at = header.index("error")
    absent = [e for e in ERRORS if e not in {r[at] for r in records}]
    if absent:
        raise ValueError(f"lacks row(s) {', '.join(absent)}")
    return header, records


_INT = re.compile(r"[+-]?\d+")


def _value(text: str):
    """An index value as ``pandas.read_csv`` types it: empty is NaN, an integer an int, else a float
    (metrics.csv writes floats with 17 digits: float() reads them back exactly)."""
    if text == "":
        return math.nan
    if _INT.fullmatch(text):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def _first_line(exc: BaseException) -> str:
    return str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""


def _run_rows(sweep_dir: Path, run_dir: Path, parser=None) -> tuple[list[dict], list[str]]:
    """The run's rows and the names of its override columns."""
    m = re.match(r"(\d+)", run_dir.name)
    head: dict[str, object] = {"run": str(run_dir.relative_to(sweep_dir)), "job": int(m.group(1)) if m else None}
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
        if not isinstance(summary, dict):
            raise ValueError(f"a JSON {type(summary).__name__}, not an object")
    except OSError:
        summary = {"status": "failed", "reason": "no summary.json: the run did not finish (killed or still running)"}
    except ValueError as exc:  # (json.JSONDecodeError is one) written by something else, or cut
        summary = {"status": "failed", "reason": f"corrupt summary.json ({type(exc).__name__}: {exc})"}
    if summary.get("status") not in RUN_STATUSES:  # {} or a status no run writes
        summary = {**summary, "status": "failed",
                   "reason": f"corrupt summary.json (status {summary.get('status')!r}; a run writes one of "
                             f"{', '.join(RUN_STATUSES)})"}
    q0 = summary.get("q0")
    q0 = q0 if isinstance(q0, list) and len(q0) == len(Q0_COLUMNS) else [math.nan] * len(Q0_COLUMNS)
    tail = {**dict(zip(Q0_COLUMNS, (float(v) for v in q0))), **{k: summary.get(k) for k in SUMMARY_COLUMNS}}
    labels = {k: summary[k] for k in LABELS if k in summary} or _labels_from_config(run_dir)
    overrides = {k: v for k, v in _overrides(run_dir, parser).items() if k not in LABELS}
    base = {**head, **overrides, **labels}
    metrics_file = run_dir / "metrics.csv"
    rows = None
    if summary.get("status") in ("ok", "diverged"):
        try:
            header, records = _read_metrics(metrics_file)
            index_columns = [(j, c) for j, c in enumerate(header) if c not in (*LABELS, "error", "status")]
            at_error = header.index("error")
            rows = [{**base, "error": r[at_error], **{c: _value(r[j]) for j, c in index_columns}, **tail}
                    for r in records]
        except (OSError, ValueError, IndexError) as exc:  # missing, empty, cut, or not text
            what = "no metrics.csv" if isinstance(exc, FileNotFoundError) else (
                f"corrupt metrics.csv ({type(exc).__name__}{': ' + _first_line(exc) if str(exc) else ''})")
            tail = {**tail, "status": "failed", "reason": f"{what}; summary.json says {summary.get('status')}"}
            rows = None
    if rows is None:
        rows = [{**base, "error": e, **{i: math.nan for i in INDEX_COLUMNS}, **tail} for e in ERRORS]
    return rows, list(overrides)


@dataclass
class SweepTable:
    """The sweep table as plain values: ``columns`` in order and ``rows``, one dict per run and
    error signal with every column in that order (a missing value is None in a text column, NaN
    in a numeric one).  The command line reads, counts and writes it without pandas (whose
    import, ~0.3 s, was most of the end of a sweep); :meth:`to_frame` is its DataFrame."""

    columns: list[str]
    rows: list[dict]

    @property
    def empty(self) -> bool:
        return not self.rows

    def __len__(self) -> int:
        return len(self.rows)

    def to_frame(self):
        import pandas as pd

        return pd.DataFrame(self.rows, columns=self.columns)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def table(sweep_dir: str | Path) -> SweepTable:
    """The sweep table (see the module doc) of every run directory under ``sweep_dir``."""
    sweep_dir = Path(sweep_dir)
    rows: list[dict] = []
    params: dict[str, None] = {}  # override columns in order of first appearance
    seen: dict[str, None] = {}  # every column, in order of first appearance
    parser = _parser()
    for d in run_dirs(sweep_dir):
        r, p = _run_rows(sweep_dir, d, parser)
        rows += r
        params.update(dict.fromkeys(p))
        for row in r:
            seen.update(dict.fromkeys(row))
    if not rows:
        return SweepTable([], [])
    head = ["run", "job", *params, *LABELS, "error"]
    tail = (*Q0_COLUMNS, *SUMMARY_COLUMNS)
    columns = [*head, *(c for c in seen if c not in head and c not in tail), *tail]
    values = {c: [r.get(c) for r in rows] for c in columns}
    for c in params:  # a parameter column is numeric only if every value is a number
        if not all(_number(v) for v in values[c] if not _missing(v)):
            values[c] = [None if _missing(v) else str(v) for v in values[c]]
    values["reason"] = ["" if _missing(v) else str(v) for v in values["reason"]]
    for c, vals in values.items():  # a missing value as its DataFrame would hold it
        numeric = all(_number(v) for v in vals if v is not None)
        values[c] = [(math.nan if numeric else None) if _missing(v) else v for v in vals]
    return SweepTable(columns, [dict(zip(columns, r)) for r in zip(*values.values())])


def collect(sweep_dir: str | Path):
    """The sweep table of ``sweep_dir`` as a pandas DataFrame."""
    return table(sweep_dir).to_frame()


def write(sweep_dir: str | Path) -> SweepTable:
    """Collect the sweep table and write ``sweep_metrics.parquet`` and ``.csv`` in ``sweep_dir``
    (the files a DataFrame of it writes, without pandas: :mod:`wmr_exp.rundir`)."""
    from .rundir import write_csv, write_parquet

    sweep_dir = Path(sweep_dir)
    t = table(sweep_dir)
    if not t.empty:
        write_parquet(sweep_dir / f"{TABLE_NAME}.parquet", t.rows)
        write_csv(sweep_dir / f"{TABLE_NAME}.csv", t.rows)
    return t


def _runs(t: SweepTable) -> list[dict]:
    """The first row of each run."""
    firsts: dict[str, dict] = {}
    for r in t.rows:
        firsts.setdefault(r["run"], r)
    return list(firsts.values())


def status_counts(t: SweepTable) -> dict[str, int]:
    """Runs per status (``ok``, ``diverged``, ``failed``)."""
    counts = {"ok": 0, "diverged": 0, "failed": 0}
    for r in _runs(t):
        if r["status"] is not None:
            counts[str(r["status"])] = counts.get(str(r["status"]), 0) + 1
    return counts


def failed_runs(t: SweepTable) -> list[tuple[str, str]]:
    return [(r["run"], r["reason"]) for r in _runs(t) if r["status"] == "failed"]


def describe(counts: dict[str, int]) -> str:
    n = sum(counts.values())
    return f"{n} run{'' if n == 1 else 's'}: " + ", ".join(f"{k} {s}" for s, k in counts.items())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wmr_exp.aggregate", description=__doc__.split("\n\n")[0])
    ap.add_argument("sweep_dir", type=Path, help="a multirun's sweep directory (hydra.sweep.dir)")
    args = ap.parse_args(argv)
    if not args.sweep_dir.is_dir():
        print(f"wmr_exp.aggregate: error: sweep_dir {args.sweep_dir} is not a directory", file=sys.stderr)
        return 2
    frame = write(args.sweep_dir)
    if frame.empty:
        print(f"wmr_exp.aggregate: error: no run directory (with .hydra/overrides.yaml or summary.json) under "
              f"{args.sweep_dir}", file=sys.stderr)
        return 2
    counts = status_counts(frame)
    print(f"{args.sweep_dir}: {describe(counts)}; {len(frame)} rows -> "
          f"{args.sweep_dir / TABLE_NAME}.parquet, .csv")
    for run, reason in failed_runs(frame):
        print(f"failed: {run}: {reason}")
    missing = _missing_jobs(args.sweep_dir, frame)
    if missing:
        print(f"{args.sweep_dir}: {missing}")
    return 1 if counts["failed"] or counts.get("interrupted") or missing else 0


def _missing_jobs(sweep_dir: Path, frame) -> str:
    """The last sweep into the folder (its multirun.yaml) against the runs written since it
    began: "2 of 4 jobs ..." if some left no run directory (still running, or stopped before
    they started: a killed worker or task), "" if none or if it cannot be told."""
    from omegaconf import OmegaConf

    from .sweep import missing_jobs, resume_hint

    path = sweep_dir / "multirun.yaml"
    try:
        config, since = OmegaConf.load(path), path.stat().st_mtime
        missing, total = missing_jobs(sweep_dir, frame, config, since)
    except Exception:  # noqa: BLE001  (no multirun.yaml, or one of another version: not counted)
        return ""
    if not missing:
        return ""
    return (f"{missing} of {total} jobs of the sweep its multirun.yaml describes left no run directory (still "
            f"running, or stopped before they started); the same command with {resume_hint(sweep_dir)} runs them")


if __name__ == "__main__":
    sys.exit(main())

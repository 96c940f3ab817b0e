"""Building a report folder from run and sweep directories.

The report is built in a temporary folder next to ``out`` and swapped in at the end, so a
rebuild into the same folder never leaves a half-written or stale mix of files.  ``out`` must be
new, empty, or a folder this function made before (it holds ``MARKER``, and no file that its
``report.json`` does not list); anything else is refused rather than overwritten.

Reading the runs and drawing the figures are most of a report's time (PDF font subsets are made
once per glyph set: :mod:`.pdf_fonts`).  Each run is read, and each figure drawn, from its own
inputs only, so both run in ``jobs`` forked processes (:mod:`wmr_exp.parallel`); the report is the
same either way.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from ..metrics import INDICES
from ..rundir import atomic_write_text
from . import claims as claims_mod
from . import figures, html, loading, tables
from ..parallel import default_jobs, run_all

MARKER = ".wmr_exp_report"
FORMATS = ("png", "pdf", "svg")
MAX_FEATURED = 6  # conditions shown with their Figs. 4-11 on the main page
AUTO_ALL_PAGES = 12  # --run-pages auto: a page for every run up to this many readable runs


@dataclass
class Context:
    title: str
    subtitle: str
    runs: list
    conds: list
    colors: dict
    rep: dict = field(default_factory=dict)  # condition label -> representative Run
    featured: list = field(default_factory=list)
    pages: dict = field(default_factory=dict)  # run_id -> relative href of its page
    run_figs: dict = field(default_factory=dict)  # run_id -> {fig key: [files]}
    cross: dict = field(default_factory=dict)
    tables: dict = field(default_factory=dict)
    representative_note: str = ""
    footer: str = ""
    root: Path | None = None  # the folder the pages are written to (links to run directories)


def representative(cond):
    """The seed whose indices are closest to the condition's median: the run minimising the sum
    over the 20 (error, index) values of |log value − median log value|; ties go to the lowest seed."""
    rs = cond.included
    if len(rs) <= 2:
        return rs[0]
    m = np.log(np.array([r.metrics[list(INDICES)].to_numpy().ravel() for r in rs]) + 1e-300)
    dist = np.abs(m - np.median(m, axis=0)).sum(axis=1)
    return rs[int(np.argmin(dist))]


def _files(root: Path) -> list[str]:
    """Every file under ``root``, as sorted relative POSIX paths."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file() or p.is_symlink())


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise loading.ReportInputError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / MARKER).exists():
        raise loading.ReportInputError(f"--out {out}: folder exists, is not empty and is not a report; "
                                       "choose another --out")
    # a rebuild replaces the folder whole: files the last build did not make (report.json lists
    # what it made) would go with it
    try:
        made = json.loads((out / "report.json").read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return  # a new folder, or a report from before the list: nothing to compare with
    extra = [f for f in _files(out) if f not in set(made) | {MARKER, "report.json"}]
    if extra:
        shown = ", ".join(extra[:5]) + (f" and {len(extra) - 5} more" if len(extra) > 5 else "")
        raise loading.ReportInputError(f"--out {out}: holds files the report did not make ({shown}), which a "
                                       "rebuild would delete; move them, or choose another --out")


def build_report(paths, out, *, formats=("png", "pdf"), run_pages: str = "auto", log=None,
                 jobs: int | None = None) -> dict:
    """Build the report for the runs under ``paths`` into ``out``; returns a small summary dict.

    formats: figure formats (png is always written: the pages show it; pdf/svg are the vector
    copies).  run_pages: "auto" (a page with figures for every readable run when there are at
    most AUTO_ALL_PAGES, else for the representative runs), "all" or "representative".  jobs:
    processes drawing the figures (default: the cores this process may use; 1: this process).
    """
    t0 = time.perf_counter()
    log = log or sys.stderr
    out = Path(out)
    formats = tuple(dict.fromkeys(("png", *formats)))
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise loading.ReportInputError(f"--formats: unknown {', '.join(bad)}; allowed: {', '.join(FORMATS)}")
    if run_pages not in ("auto", "all", "representative"):
        raise loading.ReportInputError(f"--run-pages: unknown {run_pages!r}; allowed: auto, all, representative")
    jobs = default_jobs() if jobs is None else jobs
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise loading.ReportInputError(f"--jobs: {jobs!r} is not allowed; allowed: an integer >= 1")
    _check_out(out)
    try:  # before the runs are read: a folder that cannot be written is bad input, said at once
        # (probed in the nearest folder that exists: a bad input path must not leave ./reports/)
        probe = out.parent
        while not probe.exists() and probe != probe.parent:
            probe = probe.parent
        os.rmdir(tempfile.mkdtemp(prefix=f".{out.name}.probe-", dir=probe))
    except OSError as exc:
        raise loading.ReportInputError(f"--out: the report folder {out} cannot be written there "
                                       f"({exc.strerror or exc}); allowed: a folder in a writable directory") from None
    # few runs: each run's signals are read once and kept for its figures
    runs, conds = loading.load(paths, exclude=out, log=log, keep_frames=AUTO_ALL_PAGES, jobs=jobs)

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.building-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "figures" / "runs").mkdir(parents=True)
    (tmp / "runs").mkdir()
    try:
        ctx = _build(tmp, out, paths, runs, conds, formats, run_pages, jobs)
        (tmp / MARKER).write_text("made by python -m wmr_exp.report; safe to rebuild into\n")
        elapsed = time.perf_counter() - t0
        stats = {k: sum(r.status == k for r in runs) for k in ("ok", "diverged", "failed", "interrupted", "skipped")}
        meta = {"runs": len(runs), **stats, "conditions": [c.label for c in conds], "seconds": elapsed,
                "inputs": [str(Path(p).resolve()) for p in paths], "formats": list(formats),
                "run_pages": len(ctx.pages), "built": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "files": _files(tmp)}
        atomic_write_text(tmp / "report.json", json.dumps(meta, indent=2) + "\n")
        # no stop between the two renames (where there is no signal mask, Windows, as before)
        mask = getattr(signal, "pthread_sigmask", None)
        stops = mask(signal.SIG_BLOCK, _STOPS) if mask else None
        try:
            _swap(tmp, out)
        finally:
            try:
                if mask:
                    mask(signal.SIG_SETMASK, stops)  # a stop that came meanwhile acts here
            except BaseException as exc:  # noqa: BLE001
                exc.report_built = True  # the report is whole: the command line says so
                raise
    except BaseException as exc:
        if not getattr(exc, "report_built", False):
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    meta["seconds"] = time.perf_counter() - t0
    return meta


_STOPS = {signal.SIGINT, signal.SIGTERM}


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _swap(tmp: Path, out: Path) -> None:
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


SHARED = (("plant.name", "plant={}"), ("trajectory.name", "trajectory={}"), ("disturbance.name", "disturbance={}"),
          ("sim.T", "T = {:g} s"), ("sim.mode", "{} mode"), ("sim.q0", "start q0 = {}"),
          ("sim.q0_spread", "q0_spread = {}"))


def shared_settings(conds) -> str:
    """The scenario settings every counted condition shares (names leave them out, so without
    this line a report of one scenario never said which): " Shared by every condition: ..."."""
    usable = [c for c in conds if c.n]
    parts = []
    for key, form in SHARED:
        if key == "sim.mode":
            parts.extend(_modes(conds))
            continue
        vals = {repr(c.flat.get(key)) for c in usable}
        v = usable[0].flat.get(key) if usable else None
        if len(vals) != 1 or v is None:
            continue
        if key == "sim.q0_spread" and not any(float(x) for x in v):
            continue  # no perturbation: nothing to say
        parts.append(form.format(float(v) if key == "sim.T" else
                                 loading._fmt_value(v) if key.startswith("sim.q0") else v))
    return f" Shared by every condition: {', '.join(parts)}." if parts else ""


def _modes(conds) -> list[str]:
    """The execution mode, as one shared setting or, where conditions differ (the MLP learner
    always runs as a digital controller), which ran sampled and at what tick: results of the
    two modes differ in the transient (README, "Execution modes").  Every condition the tables
    list counts here, counted in means or not."""
    listed = [c for c in conds if c.flat.get("sim.mode") is not None]
    modes = {c.flat["sim.mode"] for c in listed}
    if not modes:
        return []
    if len(modes) == 1:
        return [f"{modes.pop()} mode"]
    sampled = [c for c in listed if c.flat["sim.mode"] == "sampled"]
    ticks = {float(c.flat["sim.dt"]) for c in sampled if c.flat.get("sim.dt") is not None}
    tick = f", tick {ticks.pop() * 1e3:g} ms" if len(ticks) == 1 else ""
    return [f"continuous mode except {', '.join(c.label for c in sampled)} (sampled: a digital controller{tick})"]


def _build(root: Path, out: Path, paths, runs, conds, formats, run_pages, jobs: int = 1) -> Context:
    colors = figures.condition_colors(conds)
    n_ok = sum(r.included for r in runs)
    stats = {k: sum(r.status == k for r in runs) for k in ("ok", "diverged", "failed", "interrupted", "skipped")}
    inputs = ", ".join(str(Path(p)) for p in paths)
    ctx = Context(
        title="wmr_exp report: " + (", ".join(Path(p).resolve().name for p in paths) if len(paths) <= 3
                                    else f"{len(paths)} inputs"),
        subtitle=(f"{_count(len(runs), 'run')} from {inputs}: {stats['ok']} ok, {stats['diverged']} diverged, "
                  f"{stats['failed']} failed, "
                  + (f"{stats['interrupted']} interrupted, " if stats["interrupted"] else "")
                  + f"{stats['skipped']} skipped; {n_ok} counted in means over "
                  f"{_count(sum(c.n > 0 for c in conds), 'condition')}." + shared_settings(conds)),
        runs=runs, conds=conds, colors=colors, root=root)
    usable = [c for c in conds if c.n > 0]
    ctx.rep = {c.label: representative(c) for c in usable}
    ctx.featured = usable if len(usable) <= MAX_FEATURED else _one_per_controller(usable)
    ctx.representative_note = (
        "For each condition the representative seed is the one whose 20 indices (5 errors × 4 indices) are "
        "closest to the condition's median in log scale (ties: lowest seed). "
        + ("Every run has its own page (run table)." if run_pages == "all" or
           (run_pages == "auto" and sum(r.readable for r in runs) <= AUTO_ALL_PAGES)
           else "Other runs link to their run directories; rebuild with --run-pages all for a page each."))

    # per-run figures and pages
    readable = [r for r in runs if r.readable]
    if run_pages == "all" or (run_pages == "auto" and len(readable) <= AUTO_ALL_PAGES):
        paged = readable
    else:
        paged = list(ctx.rep.values())
    ctrl_color = {c.label: colors[c.label] for c in conds}
    reps = {id(r) for r in ctx.rep.values()}

    def run_task(r):
        def draw():
            frame = r.frame if r.frame is not None else loading.load_signals(r.path)[0]
            # vector copies for the representative runs (the ones a paper would show); PNG for the rest
            fmts = formats if id(r) in reps else ("png",)
            return figures.run_figures(root / "figures" / "runs" / r.run_id, r, frame,
                                       ctrl_color.get(r.condition, "#333333"), fmts)
        return draw

    tasks = [run_task(r) for r in paged]
    cross = []  # (key, sweep parameter or None) of each cross-run figure, in task order
    if usable:
        fig_dir = root / "figures"
        cross += [("fig12_indices", None), ("overlay_errors", None), ("overlay_weights", None),
                  ("overlay_value", None), ("overlay_paths", None)]
        tasks += [lambda: figures.fig_indices(fig_dir / "fig12_indices", conds, colors, formats),
                  lambda: figures.fig_overlay_errors(fig_dir / "overlay_errors", conds, colors, formats),
                  lambda: figures.fig_overlay_weights(fig_dir / "overlay_weights", conds, colors, formats),
                  lambda: figures.fig_overlay_value(fig_dir / "overlay_value", conds, colors, formats),
                  lambda: figures.fig_overlay_paths(fig_dir / "overlay_paths", conds, colors, formats)]
        for p in loading.swept_parameters(usable):
            cross.append(("sweeps", p))
            # every condition: the swept values without a run to draw are named in its legend
            tasks.append(lambda p=p: figures.fig_sweep(fig_dir / f"sweep_{p.replace('.', '_')}", conds, colors, p,
                                                       formats))
    done = run_all(tasks, jobs)
    for r, figs in zip(paged, done):
        r.frame = None  # drawn: free it
        ctx.run_figs[r.run_id] = figs
        ctx.pages[r.run_id] = f"runs/{r.run_id}.html"
    ctx.cross = {"fig12_indices": [], "overlay_errors": [], "sweeps": {}}
    for (key, p), files in zip(cross, done[len(paged):]):
        if p is None:
            ctx.cross[key] = files
        else:
            ctx.cross["sweeps"][p] = files

    # tables
    ctx.tables["indices"] = tables.index_table(conds)
    rl = tables.run_level_table(conds)
    if rl is not None:
        ctx.tables["run_indices"] = rl
    ss = tables.steady_state_table(conds)
    if ss is not None:
        ctx.tables["steady_state"] = ss
    conv = tables.convergence_table(conds)
    if conv is not None:
        ctx.tables["convergence"] = conv
    opt = tables.optimality_table(conds)
    if opt is not None:
        ctx.tables["optimality"] = opt
    ctx.tables["claims"] = claims_table(conds)
    ctx.tables["runs"] = tables.run_table(runs, ctx.pages, root)
    for t in ctx.tables.values():
        t.write(root / "tables")

    vector = "/".join(f.upper() for f in formats if f != "png")
    ctx.footer = (f"Built {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC by python -m wmr_exp.report. "
                  f"Figures: PNG on the page" + (f", {vector} copies beside them (links under each figure). "
                                                 if vector else ". ") +
                  "Signals read from timeseries.parquet, or from signals.mcap where a run has no parquet "
                  "file (run table, column 'signals').")
    for r in paged:
        atomic_write_text(root / "runs" / f"{r.run_id}.html", html.run_page(ctx, r))
    atomic_write_text(root / "index.html", html.index_page(ctx))
    atomic_write_text(root / "report.md", html.markdown(ctx))
    return ctx


def _one_per_controller(conds):
    seen, out = set(), []
    for c in conds:
        if c.controller not in seen:
            seen.add(c.controller)
            out.append(c)
    return out


def claims_table(conds) -> tables.Table:
    rows = claims_mod.evaluate(conds)
    cols = ["claim", "source", "criterion", "condition", "measured", "verdict"]
    return tables.Table("claims", "Paper vs reproduction: each quantitative claim and its verdict", cols,
                        [[r[c] for c in cols] for r in rows], pd.DataFrame(rows), align="l" * len(cols),
                        latex_spec="p{3.2cm}p{1.5cm}p{3.4cm}p{2.0cm}p{4.0cm}p{1.6cm}",
                        note="reproduced: the criterion holds for every seed of the condition (the comparisons "
                             "with PD: for the conditions' means over their seeds); not reproduced: it fails for at "
                             "least one; not covered: these runs cannot tell (no such run, another scenario, or too "
                             "short a horizon). On a deterministic scenario every seed is the same run: 'all n "
                             "seeds alike' says so.")

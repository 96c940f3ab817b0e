"""The report: built from a tiny sweep made here (2 controllers × 2 seeds, 1 s), plus a run that
diverges and four broken run directories; checked for links, tables, exclusions and rebuilds."""

from __future__ import annotations

import html
import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import types
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import ROOT, make_cfg
from wmr_exp.app import run
from wmr_exp.metrics import ERRORS, INDICES
from wmr_exp.report import build_report, load_signals
from wmr_exp.report import claims, figures, loading, tables

CONTROLLERS = ("actor_critic", "pd")
SEEDS = (0, 1)


@pytest.fixture(autouse=True)
def _close_figures():
    """Tests that catch figures before they are saved leave them open; close them after each."""
    yield
    import matplotlib.pyplot as plt

    plt.close("all")


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    for i, (c, s) in enumerate((c, s) for c in CONTROLLERS for s in SEEDS):
        run(make_cfg(f"controller={c}", f"seed={s}", "sim.T=1"), root / f"{i}_{c}_s{s}")
    # same condition as pd, but a step budget the integrator runs out of: diverged
    summary = run(make_cfg("controller=pd", "seed=2", "sim.T=1", "sim.max_steps=20"), root / "4_pd_s2")
    assert summary["status"] == "diverged"
    # broken directories: incomplete, corrupt JSON, old schema, unreadable signals
    (root / "5_incomplete" / ".hydra").mkdir(parents=True)
    (root / "5_incomplete" / ".hydra" / "overrides.yaml").write_text("- controller=pd\n")
    shutil.copytree(root / "0_actor_critic_s0", root / "6_corrupt")
    (root / "6_corrupt" / "summary.json").write_text('{"status": "ok", "seed": ')
    shutil.copytree(root / "0_actor_critic_s0", root / "7_old_schema")
    s = json.loads((root / "7_old_schema" / "summary.json").read_text())
    s["schema_version"] = 0
    (root / "7_old_schema" / "summary.json").write_text(json.dumps(s))
    shutil.copytree(root / "2_pd_s0", root / "8_bad_signals")
    for name in ("timeseries.parquet", "signals.mcap"):  # whichever the reader uses
        if (root / "8_bad_signals" / name).exists():
            (root / "8_bad_signals" / name).write_bytes(b"not a signal file")
    # a run that failed (the app records the exception in summary.json and writes no metrics)
    shutil.copytree(root / "2_pd_s0", root / "9_failed")
    s = json.loads((root / "9_failed" / "summary.json").read_text())
    s.update(status="failed", reason="RuntimeError: boom", seed=7)
    (root / "9_failed" / "summary.json").write_text(json.dumps(s))
    (root / "9_failed" / "metrics.csv").unlink()
    # a run stopped by SIGTERM (the app finalizes its directory with status "interrupted")
    shutil.copytree(root / "2_pd_s0", root / "91_interrupted")
    s.update(status="interrupted", reason="SIGTERM at t = 0.4 s", seed=8)
    (root / "91_interrupted" / "summary.json").write_text(json.dumps(s))
    return root


@pytest.fixture(scope="module")
def report(sweep, tmp_path_factory):
    out = tmp_path_factory.mktemp("reports") / "tiny"
    err = io.StringIO()
    meta = build_report([sweep], out, formats=("png", "svg"), log=err)
    return out, meta, err.getvalue()


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        for k, v in attrs:
            if k in ("src", "href") and v:
                self.refs.append(v)


def _local_refs(page: Path) -> list[Path]:
    p = _Refs()
    p.feed(page.read_text())
    return [(page.parent / r.split("#")[0]).resolve() for r in p.refs if not re.match(r"^[a-z]+:", r)]


def test_every_file_the_pages_reference_exists(report):
    out, _, _ = report
    pages = [out / "index.html", *sorted((out / "runs").glob("*.html"))]
    assert len(pages) >= 2
    refs = [r for p in pages for r in _local_refs(p)]
    imgs = [r for r in refs if r.suffix == ".png"]
    assert len(imgs) >= 2 * 8 + 2  # Figs. 4-11 of the representatives and the cross-run figures
    missing = [str(r) for r in refs if not r.exists()]
    assert not missing, missing
    # runs without a page of their own link to their directory, relative (the report moves with them)
    assert "file:" not in (out / "index.html").read_text()
    assert any(r.is_dir() and (r / "summary.json").is_file() for r in refs)
    md = (out / "report.md").read_text()
    md_refs = re.findall(r"\]\(([^)]+)\)", md)
    assert md_refs and all((out / r).exists() for r in md_refs if not re.match(r"^[a-z]+:", r))
    # every PNG has its vector copy
    for png in (out / "figures").glob("*.png"):
        assert png.with_suffix(".svg").exists()


def test_every_learner_has_its_value_and_policy_errors_in_a_table(report, sweep):
    out, _, _ = report
    opt = pd.read_csv(out / "tables" / "optimality.csv")
    assert set(opt["condition"]) == {"actor_critic"}  # pd has no learner
    conv = [json.loads((sweep / f"{i}_actor_critic_s{s}" / "summary.json").read_text())["convergence"]
            for i, s in enumerate(SEEDS)]
    for k in ("V_err", "K_err", "hjb_residual"):
        row = opt[opt["metric"] == k].iloc[0]
        assert row["n"] == 2 and row["mean"] == pytest.approx(np.mean([c[k] for c in conv]), rel=1e-12)
    md = (out / "tables" / "optimality.md").read_text()
    assert "‖V̂−V*‖/‖V*‖" in md and "| actor_critic | 2 |" in md


def test_the_representative_grid_has_one_fig9_row(report):
    """actor_critic's weights and pd's reason for having none share the one Fig. 9 row (a row of
    the MLP learner's value figure would only say that neither run has it)."""
    out, _, _ = report
    grid = (out / "index.html").read_text().split('<table class="figs">')[1].split("</table>")[0]
    rows = grid.split("<tr>")[2:]  # after the head
    assert len(rows) == 8  # Figs. 4-11
    (fig9,) = [r for r in rows if "fig9" in r or "Fig. 9" in r]
    assert "fig9_weights.png" in fig9 and "no Fig. 9: the controller has no learner" in fig9
    assert "not applicable" not in grid and "fig9_learning" not in grid


def test_the_page_says_what_every_condition_shares(report):
    out, _, _ = report
    line = ("Shared by every condition: plant=paper, trajectory=circle, disturbance=paper, T = 1 s, continuous mode, "
            "start q0 = [1,1,0.523599].")
    assert line in (out / "index.html").read_text() and line in (out / "report.md").read_text()
    from wmr_exp.report import build

    runs = [_run("pd", 0, **{"plant.name": "paper", "sim.T": 5.0}), _run("lqr", 0, **{"plant.name": "mismatch",
                                                                                   "sim.T": 5.0})]
    assert build.shared_settings(loading.group(runs)) == " Shared by every condition: T = 5 s."
    runs = [_run(c, 0, **{"sim.q0_spread": (0.5, 0.5, 3.0)}) for c in ("pd", "lqr")]
    assert build.shared_settings(loading.group(runs)) == " Shared by every condition: T = 20 s, q0_spread = [0.5,0.5,3]."
    # the MLP learner runs as a digital controller beside continuous ones: the line says which
    runs = [_run("pd", 0, **{"sim.mode": "continuous", "sim.dt": 0.005}),
            _run("mlp_actor_critic", 0, **{"sim.mode": "sampled", "sim.dt": 0.005})]
    assert build.shared_settings(loading.group(runs)) == (
        " Shared by every condition: T = 20 s, continuous mode except mlp_actor_critic (sampled: a digital "
        "controller, tick 5 ms).")
    # a condition listed but not counted in means (interrupted) is named too
    runs[1].status = "interrupted"
    assert "except mlp_actor_critic (sampled" in build.shared_settings(loading.group(runs))


def test_index_table_has_each_controller_with_its_seed_count(report, sweep):
    out, _, _ = report
    idx = pd.read_csv(out / "tables" / "indices.csv")
    assert set(idx["controller"]) == set(CONTROLLERS)
    assert len(idx) == len(CONTROLLERS) * len(ERRORS) * len(INDICES)
    for c in CONTROLLERS:
        sub = idx[idx["controller"] == c]
        assert (sub["n"] == len(SEEDS)).all()
        # the mean is the mean over the two ok seeds' metrics.csv
        ms = [pd.read_csv(sweep / d / "metrics.csv").set_index("error")
              for d in sorted(p.name for p in sweep.iterdir()) if d.endswith(tuple(f"{c}_s{s}" for s in SEEDS))]
        assert len(ms) == len(SEEDS)
        row = sub[(sub["error"] == "e_x") & (sub["index"] == "ITAE")].iloc[0]
        assert row["mean"] == pytest.approx(np.mean([m.loc["e_x", "ITAE"] for m in ms]), rel=1e-12)
    md = (out / "tables" / "indices.md").read_text().splitlines()
    assert sum(1 for line in md[2:] if "| pd |" in line) == len(ERRORS)


def test_diverged_run_is_listed_and_excluded_from_means(report, sweep):
    out, _, _ = report
    runs = pd.read_csv(out / "tables" / "runs.csv")
    div = runs[runs["status"] == "diverged"]
    assert len(div) == 1 and div.iloc[0]["seed"] == 2 and not div.iloc[0]["included"]
    assert div.iloc[0]["condition"] == "pd"  # a guard setting does not make a new condition
    idx = pd.read_csv(out / "tables" / "indices.csv")
    pd_rows = idx[idx["controller"] == "pd"]
    assert (pd_rows["n"] == 2).all() and (pd_rows["n_excluded"] == 3).all()  # diverged, failed, interrupted
    assert (pd_rows["seeds"] == "0 1").all()
    # its metrics exist and differ, so leaving it out is visible in the mean
    m_div = pd.read_csv(sweep / "4_pd_s2" / "metrics.csv").set_index("error")
    mean = pd_rows[(pd_rows["error"] == "e_x") & (pd_rows["index"] == "ISE")]["mean"].iloc[0]
    assert m_div.loc["e_x", "ISE"] != pytest.approx(mean)
    failed = runs[runs["status"] == "failed"]
    assert len(failed) == 1 and failed.iloc[0]["seed"] == 7 and not failed.iloc[0]["included"]
    assert "boom" in failed.iloc[0]["reason"]
    assert "7" not in pd_rows["seeds"].iloc[0].split()
    stopped = runs[runs["status"] == "interrupted"]
    assert len(stopped) == 1 and stopped.iloc[0]["seed"] == 8 and not stopped.iloc[0]["included"]
    # its files cover the samples it reached: its own page, with its status (not in any mean)
    (page_file,) = (out / "runs").glob("*91_interrupted*.html")
    assert "SIGTERM at t = 0.4 s" in page_file.read_text() and "fig10_torques" in page_file.read_text()
    page = (out / "index.html").read_text()
    assert "diverged" in page and "failed" in page
    # the count says what it leaves out, wherever a count is shown
    md = (out / "tables" / "indices.md").read_text()
    assert "| e_x | pd | 2 (+1 diverged, 1 failed, 1 interrupted) |" in md
    for name in ("run_indices", "steady_state"):
        assert "| pd | 2 (+1 diverged, 1 failed, 1 interrupted) |" in (out / "tables" / f"{name}.md").read_text()
    _, conds = loading.load([sweep], log=io.StringIO())
    (pd_cond,) = [c for c in conds if c.label == "pd"]
    assert pd_cond.counted == "n=2; 1 diverged, 1 failed, 1 interrupted"


def test_the_footer_names_the_vector_copies_the_report_has(report):
    out, _, _ = report
    assert "Figures: PNG on the page, SVG copies beside them (links under each figure)." in (out / "index.html").read_text()


def test_a_condition_whose_runs_all_diverged_stays_in_the_comparison(sweep, tmp_path):
    """Every pd run diverged: pd keeps its rows in the index table (no values, the count says
    why) and the Fig. 12 caption names it, instead of the comparison showing actor_critic alone."""
    out = tmp_path / "alldiv"
    build_report([sweep / "0_actor_critic_s0", sweep / "4_pd_s2"], out, formats=("png",), log=io.StringIO(), jobs=1)
    md = (out / "tables" / "indices.md").read_text()
    pd_rows = [ln for ln in md.splitlines() if ln.startswith("| ") and " | pd | " in ln]
    assert len(pd_rows) == len(ERRORS)
    assert all(ln.split(" | ")[2] == "0 (+1 diverged)" and ln.count("—") == len(INDICES) for ln in pd_rows)
    page = (out / "index.html").read_text()
    assert "Figures: PNG on the page. Signals" in page and "copies beside them" not in page  # --formats png
    assert "Not drawn, no run counted: pd (1 diverged)." in page
    assert "Not drawn, no run counted: pd (1 diverged)." in (out / "report.md").read_text()


def test_a_failed_runs_setting_does_not_rename_the_conditions_that_ran(sweep, tmp_path):
    """A pd job refused for its sim.rtol: its condition is named by that setting, and the pd
    runs that ran keep the plain name (they were "pd · sim.rtol=1e-07")."""
    for name in ("2_pd_s0", "3_pd_s1"):
        shutil.copytree(sweep / name, tmp_path / name)
    shutil.copytree(sweep / "2_pd_s0", tmp_path / "9_refused")
    s = json.loads((tmp_path / "9_refused" / "summary.json").read_text())
    s.update(status="failed", reason="sim.rtol: must be in (0, 1)", seed=5)
    s["config"]["sim"]["rtol"] = 2.0
    (tmp_path / "9_refused" / "summary.json").write_text(json.dumps(s))
    (tmp_path / "9_refused" / "metrics.csv").unlink()
    _, conds = loading.load([tmp_path], log=io.StringIO())
    assert [(c.label, c.n, c.left_out) for c in conds] == [("pd", 2, ""), ("pd · sim.rtol=2", 0, "1 failed")]


def test_a_sweep_panel_goes_log_over_two_decades_and_says_so_above_its_data():
    import matplotlib.pyplot as plt

    from wmr_exp.report.figures import _log_panel

    fig, (a, b) = plt.subplots(1, 2)
    a.plot([1, 2, 3], [0.3, 5.0, 9.0])  # 30x: linear (log labelled 10⁰ alone)
    b.plot([1, 2, 3], [0.03, 5.0, 30.0])  # 1000x
    _log_panel(a)
    _log_panel(b)
    assert a.get_yscale() == "linear" and not a.texts
    (mark,) = b.texts
    assert b.get_yscale() == "log" and mark.get_text() == "log" and mark.get_position()[1] > 1  # above the data
    plt.close(fig)


def test_a_sweep_panel_of_one_value_to_round_off_is_flat():
    # an index the swept parameter does not act on varies at the integrator's accuracy; an
    # offset axis (1e-9 + 1.47412455) made that a V across the panel
    import matplotlib.pyplot as plt

    from wmr_exp.report.figures import _log_panel

    fig, (a, b) = plt.subplots(1, 2)
    a.plot([1, 2, 3], 1.47412455 + np.array([2e-9, 0.0, 3e-9]))
    b.plot([1, 2, 3], [1.0, 1.001, 1.002])  # a real (if small) trend keeps its autoscale
    _log_panel(a)
    _log_panel(b)
    fig.canvas.draw()
    lo, hi = a.get_ylim()
    assert hi - lo == pytest.approx(0.1 * 1.47412455) and a.yaxis.get_offset_text().get_text() == ""
    assert b.get_ylim()[1] - b.get_ylim()[0] < 0.01
    plt.close(fig)


def test_a_sweep_panel_draws_a_change_far_below_its_values_small_and_without_an_offset():
    # e_y of a controller.xi sweep changed by 7e-6 relative: drawn across the whole panel as a
    # steep trend under "1e-6+2.4367e-1", above the column's title
    import matplotlib.pyplot as plt

    from wmr_exp.report.figures import MIN_SPAN, _log_panel

    fig, (a, b) = plt.subplots(1, 2)
    ys = np.array([0.24367394, 0.24367313, 0.24367234])
    a.plot([5, 20, 50], ys)
    b.plot([5, 20, 50], [0.6335, 0.6339, 0.6340])  # 0.08 %: at least MIN_SPAN of its values tall
    _log_panel(a)
    _log_panel(b)
    fig.canvas.draw()
    lo, hi = a.get_ylim()
    assert hi - lo == pytest.approx(MIN_SPAN * ys.max()) and lo < ys.min() < ys.max() < hi
    assert (np.ptp(ys) / (hi - lo)) < 0.01  # the change is the small part of the panel it is
    for ax in (a, b):
        assert ax.yaxis.get_offset_text().get_text() == "", ax.yaxis.get_offset_text().get_text()
    assert b.get_ylim()[1] - b.get_ylim()[0] >= MIN_SPAN * 0.6340 - 1e-12
    plt.close(fig)


def test_sweep_lines_are_named_as_the_conditions_are():
    """A failed pd job's sim.rtol is a factor of every pd condition: the lines of a c2 sweep, like
    the conditions, leave it out (they read "pd · c2=2 · sim.rtol=1e-07")."""
    runs = [_run("pd", 0, **{"controller.c2": c2, "sim.rtol": 1e-7}) for c2 in (2.0, 8.0)]
    bad = _run("pd", 0, **{"controller.c2": 4.0, "sim.rtol": 2.0})
    bad.status = "failed"
    others = [_run("lqr", 0, **{"controller.c2": c2}) for c2 in (2.0, 8.0)]  # no sim.rtol factor
    conds = loading.group(runs + [bad] + others)
    drawn = [c for c in conds if c.n]
    assert {loading.series_label(c, "controller.c2", drawn) for c in drawn} == {"pd", "lqr"}


def test_a_run_that_diverged_at_the_start_is_counted_as_diverged(tmp_path):
    """No samples to read (diverged at t = 0): the run is diverged, as its summary says and the
    sweep table counts it, not skipped as unreadable."""
    # the kinematic gain so high that no step meets the tolerance (a bound below an initial state
    # is refused before the run)
    s = run(make_cfg("controller.c1=100", "sim.T=1", "logging.mcap=false"), tmp_path / "0_pd")
    assert s["status"] == "diverged" and s["t_end"] == 0.0, s
    r = loading.read_run(tmp_path / "0_pd")
    assert r.status == "diverged" and r.reason == f"{s['reason']}; no signals to draw (it diverged at its first sample)", r.reason
    assert not r.readable and not r.included


def test_broken_run_dirs_are_skipped_with_one_line_each(report):
    out, meta, err = report
    runs = pd.read_csv(out / "tables" / "runs.csv")
    skipped = runs[runs["status"] == "skipped"].set_index("run")
    assert meta["skipped"] == 4 and len(skipped) == 4
    reasons = {k.split("_", 1)[1]: v for k, v in skipped["reason"].items()}
    assert "no summary.json" in reasons["incomplete"]
    assert "corrupt summary.json" in reasons["corrupt"]
    assert "schema_version 0" in reasons["old_schema"]
    assert "unreadable signals" in reasons["bad_signals"]
    # the file by its name in the run and the reader's cause (a long sweep directory name, quoted
    # in the reader's message, took the 100 characters it had)
    assert "'timeseries.parquet'" in reasons["bad_signals"] and "magic bytes" in reasons["bad_signals"], reasons
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 4 and all(ln.startswith("wmr_exp.report: skipped ") for ln in lines)
    assert not runs[runs["status"] == "skipped"]["included"].any()


def _md_rows(text):
    return [ln for ln in text.splitlines() if ln.startswith("|")]


@pytest.mark.parametrize("name", ["indices", "run_indices", "steady_state", "convergence", "optimality", "runs", "claims"])
def test_markdown_and_latex_tables_parse(report, name):
    out, _, _ = report
    md = _md_rows((out / "tables" / f"{name}.md").read_text())
    n = len(md[0].strip("|").split(" | "))
    assert n >= 3 and len(md) >= 3
    for line in md:  # unescaped pipes separate cells
        assert len(re.split(r"(?<!\\)\|", line.strip())[1:-1]) == n
    assert re.fullmatch(r"\|(:?-{3}:?\|)+", md[1]) and md[1].count("|") == n + 1
    tex = (out / "tables" / f"{name}.tex").read_text().splitlines()
    body = [ln for ln in tex if not ln.startswith("%")]
    assert all(ln.isascii() for ln in body), [ln for ln in body if not ln.isascii()]  # every symbol escaped
    spec = re.fullmatch(r"\\begin\{tabular\}\{(.*)\}", body[0]).group(1)
    ncols = len(re.findall(r"[lrc]|p\{[^}]*\}", spec))
    assert ncols == n
    assert body[1] == "\\toprule" and body[3] == "\\midrule" and body[-2] == "\\bottomrule"
    assert body[-1] == "\\end{tabular}"
    for line in [body[2], *body[4:-2]]:
        assert line.endswith(" \\\\")
        cells = re.split(r"(?<!\\)&", line[:-3])
        assert len(cells) == n
        assert line.count("$") % 2 == line.count("\\$") % 2  # math delimiters balanced
        assert line.count("{") - line.count("\\{") == line.count("}") - line.count("\\}")
    assert len(body) - 5 == len(md) - 1  # same rows (header + body) in both


def test_claims_are_judged_and_short_horizons_are_not_covered(report):
    out, _, _ = report
    c = pd.read_csv(out / "tables" / "claims.csv")
    assert set(c["verdict"]) <= set(claims.VERDICTS)
    assert {cl.key for cl in claims.CLAIMS} == set(c["key"])
    # 1 s runs cannot tell what happens after 5 s, nor make the paper's index comparison
    assert (c["verdict"] == "not covered").all()
    assert c[c["key"] == "itse_itae"]["measured"].str.contains("horizon 1 s").all()


def _cond(ctrl, itse, itae, ise=1.0, iae=1.0, T=20.0, **flat):
    """A condition of two seeds with given index values for every error (no simulation)."""
    runs = []
    for seed in (0, 1):
        r = loading.Run(path=Path(f"/x/{ctrl}{seed}"), status="ok", controller=ctrl, seed=seed)
        r.flat = {"controller.name": ctrl, "sim.T": T, "sim.dt": 0.005, "sim.mode": "continuous", **flat}
        r.summary = {"t_end": T, **({"Wc": [1.0, 0.0, 1.0], "W_star": [1.0, 0.0, 1.0]} if ctrl != "pd" else {})}
        r.metrics = pd.DataFrame({"ISE": ise, "ITSE": itse, "IAE": iae, "ITAE": itae}, index=list(ERRORS))
        t = np.linspace(0.0, T, 201)
        r.signals = pd.DataFrame({"t": t, **{e: 0.0 * t for e in ERRORS}, "d_1": np.sin(t), "d_2": np.cos(t),
                                  "d_hat_1": np.sin(t), "d_hat_2": np.cos(t),
                                  **{f"W{k}_{i}": t * 0 + w for k in "ca" for i, w in enumerate((1.0, 0.0, 1.0))}})
        runs.append(r)
    return runs


def test_index_claims_on_known_numbers():
    ac = _cond("actor_critic", itse=1.0, itae=np.array([1.0, 1.0, 1.0, 1.0, 3.0]), ise=1.5, iae=0.6)
    pd_ = _cond("pd", itse=2.0, itae=2.0, ise=1.0, iae=1.0)
    rows = {r["key"]: r for r in claims.evaluate(loading.group(ac + pd_)) if r["key"] in ("itse_itae", "ise_iae_comparable")}
    assert rows["itse_itae"]["verdict"] == "not reproduced"
    assert "ITSE lower in 5/5" in rows["itse_itae"]["measured"] and "ITAE lower in 4/5" in rows["itse_itae"]["measured"]
    assert rows["ise_iae_comparable"]["verdict"] == "reproduced"  # ratios 1.5 and 0.6 lie in [0.5, 2]
    ac = _cond("actor_critic", itse=1.0, itae=1.0)
    rows = {r["key"]: r for r in claims.evaluate(loading.group(ac + pd_))}
    assert rows["itse_itae"]["verdict"] == "reproduced"
    # another scenario is not the paper's: not covered
    other = _cond("actor_critic", itse=1.0, itae=1.0, **{"disturbance.profiles": ("step",)})
    pd2 = _cond("pd", itse=2.0, itae=2.0, **{"disturbance.profiles": ("step",)})
    rows = {r["key"]: r for r in claims.evaluate(loading.group(other + pd2))}
    assert rows["itse_itae"]["verdict"] == "not covered" and "profiles" in rows["itse_itae"]["measured"]


def test_report_rebuilds_into_the_same_folder(sweep, tmp_path):
    out = tmp_path / "r"
    three = [sweep / "0_actor_critic_s0", sweep / "2_pd_s0", sweep / "3_pd_s1"]
    build_report(three, out, formats=("png",), log=io.StringIO())
    first = {p.relative_to(out) for p in out.rglob("*") if p.is_file()}
    build_report(three[:2], out, formats=("png",), log=io.StringIO())
    second = {p.relative_to(out) for p in out.rglob("*") if p.is_file()}
    stale = {p for p in first - second if "3_pd_s1" in str(p)}
    assert stale and not (first - second) - stale  # rebuilt, not layered on the old one
    assert not list(tmp_path.glob(".r.*"))  # no temporary folders left behind
    # a file the report did not make is never deleted by a rebuild: refused, one line
    (out / "notes.txt").write_text("keep")
    (out / "figures" / "extra").mkdir()
    (out / "figures" / "extra" / "mine.png").write_bytes(b"")
    with pytest.raises(loading.ReportInputError, match=r"holds files the report did not make "
                                                       r"\(figures/extra/mine.png, notes.txt\)"):
        build_report(three[:2], out, formats=("png",), log=io.StringIO())
    assert (out / "notes.txt").read_text() == "keep" and (out / "figures" / "extra" / "mine.png").exists()
    # a folder that is not a report is never overwritten
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(loading.ReportInputError, match="not a report"):
        build_report([sweep / "2_pd_s0"], other, log=io.StringIO())
    assert (other / "notes.txt").read_text() == "keep"


def test_cli(sweep, tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "wmr_exp.report", str(sweep / "2_pd_s0"), str(sweep / "3_pd_s1"),
           "--out", str(out), "--formats", "png"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert "2 runs (2 ok" in p.stdout and (out / "index.html").exists()
    bad = subprocess.run([sys.executable, "-m", "wmr_exp.report", str(tmp_path / "nope"), "--out", str(out)],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "no such file or directory" in bad.stderr
    assert bad.stderr.startswith("wmr_exp.report: error: ")  # as its other lines (wmr_exp.report: skipped ...)
    # the default --out (./reports/NAME) is not made for a path that does not exist
    (tmp_path / "cwd").mkdir()
    bad = subprocess.run([sys.executable, "-m", "wmr_exp.report", str(tmp_path / "nope")], capture_output=True,
                         text=True, timeout=120, cwd=tmp_path / "cwd", env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert bad.returncode == 2 and list((tmp_path / "cwd").iterdir()) == [], bad.stderr
    # runs that all failed or diverged: the report is built (it lists them) and says it compares none
    none_ok = subprocess.run([sys.executable, "-m", "wmr_exp.report", str(sweep / "4_pd_s2"), str(sweep / "9_failed"),
                              "--out", str(tmp_path / "none_ok"), "--formats", "png"],
                             capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert none_ok.returncode == 1, none_ok.stderr
    assert "no run ended ok" in none_ok.stderr and (tmp_path / "none_ok" / "index.html").exists()
    index = (tmp_path / "none_ok" / "index.html").read_text()
    assert "No Fig. 12 and no overlaid curves: no run ended ok" in index and "more than the" not in index
    assert "runs/" in index and any((tmp_path / "none_ok" / "runs").glob("*.html"))  # the diverged run's page


def _cut(png) -> bool:
    """A label pushed off the figure leaves its remains on the border: is any border pixel dark?"""
    import matplotlib.image as mpimg

    im = mpimg.imread(png)[..., :3].mean(-1)
    return bool((np.concatenate([im[0], im[-1], im[:, 0], im[:, -1]]) < 0.6).any())


def test_the_header_counts_in_words_that_agree(sweep, report, tmp_path):
    one = tmp_path / "one"
    build_report([sweep / "2_pd_s0"], one, formats=("png",), log=io.StringIO())
    assert "1 run from " in (one / "index.html").read_text() and "counted in means over 1 condition." in (
        one / "report.md").read_text()
    out, _, _ = report  # 11 runs in two conditions
    assert "11 runs from " in (out / "index.html").read_text() and "over 2 conditions." in (out / "report.md").read_text()


def test_run_pages_name_the_errors_as_the_main_page_does(report):
    out, _, _ = report
    page = next((out / "runs").glob("*.html")).read_text()
    assert "<td>e_θ</td>" in page and "<td>e_ω</td>" in page and "e_theta" not in page


@pytest.mark.slow  # eight runs and their report: ~20 s
def test_report_md_lists_the_conditions_the_main_page_does_not_feature(tmp_path):
    # more conditions than the main page features with their figures (one per controller then):
    # the others are listed, in the HTML page and in report.md alike
    for c1 in range(1, 9):
        run(make_cfg("controller=pd", f"controller.c1={c1}", "sim.T=0.5", "logging.mcap=false"),
            tmp_path / "runs" / f"{c1}_c1={c1}")
    out = tmp_path / "rep"
    build_report([tmp_path / "runs"], out, formats=("png",), run_pages="representative", log=io.StringIO())
    md, page = (out / "report.md").read_text(), (out / "index.html").read_text()
    listed = re.findall(r"^- \[([^\]]+)\]", md.split("### Other conditions", 1)[1], flags=re.M)
    assert len(listed) == 7 and all(f">{html.escape(label)}</a>" in page for label in listed), listed


def test_no_figure_is_cut_at_its_edges(report):
    out, _, _ = report
    pngs = sorted((out / "figures").rglob("*.png"))
    assert len(pngs) > 10
    assert not [p.relative_to(out).as_posix() for p in pngs if _cut(p)]


def test_path_panels_keep_their_y_label_on_the_figure(tmp_path):
    # two panels of equal aspect whose y ticks, chosen for the panel's height before the aspect
    # shrank it, came out longer than the layout had measured ("0.0" became "0.00")
    for c in ("actor_critic", "pd"):
        run(make_cfg(f"controller={c}", "sim.T=2", "logging.mcap=false"), tmp_path / "runs" / c)
    _, conds = loading.load([tmp_path / "runs"], keep_frames=2, log=io.StringIO())
    colors = {c.label: col for c, col in zip(conds, ("#0072B2", "#D55E00"))}
    assert figures.fig_overlay_paths(tmp_path / "paths", conds, colors, ("png",)) == ["paths.png"]
    assert not _cut(tmp_path / "paths.png")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_build_says_so_in_one_line_and_leaves_the_old_report(sweep, tmp_path, sig):
    out = tmp_path / "rep"
    args = [sys.executable, "-m", "wmr_exp.report", str(sweep), "--out", str(out), "--formats", "png", "--jobs", "2"]
    assert subprocess.run(args, capture_output=True, timeout=300, cwd=ROOT).returncode in (0, 1)
    before = (out / "report.json").read_text()
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                         start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".rep.building-*")) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.02)  # figures are being drawn (by the pool's workers too)
    time.sleep(0.3)
    assert p.poll() is None, "the build ended before it could be interrupted"
    # Ctrl-C reaches the whole process group; SIGTERM (timeout, kill) this process only
    os.killpg(p.pid, sig) if sig == signal.SIGINT else p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 128 + sig, err
    lines = err.strip().splitlines()  # after the lines of the runs the report skips
    assert lines[-1] == f"wmr_exp.report: interrupted by {sig.name}: no report was built; {out} is as it was", err
    assert all(ln.startswith("wmr_exp.report: ") for ln in lines), err  # no traceback (of a pool worker either)
    assert (out / "report.json").read_text() == before
    assert sorted(q.name for q in tmp_path.iterdir()) == ["rep"]  # no half-built folder left


def test_parallel_figures_make_the_same_report(sweep, tmp_path):
    """The figure makers in 2 forked processes or in this one: the same files, byte for byte
    (the build time in the footer and in report.json aside)."""
    outs = {}
    for jobs in (1, 2):
        outs[jobs] = tmp_path / f"j{jobs}"
        build_report([sweep], outs[jobs], formats=("png", "pdf", "svg"), log=io.StringIO(), jobs=jobs)
    files = {j: sorted(p.relative_to(o) for p in o.rglob("*") if p.is_file()) for j, o in outs.items()}
    assert files[1] == files[2] and len([f for f in files[1] if f.suffix == ".pdf"]) >= 3
    for f in files[1]:
        if f.name in ("report.json", "index.html") or f.suffix in (".html", ".md"):
            continue  # they say when they were built
        assert (outs[1] / f).read_bytes() == (outs[2] / f).read_bytes(), f
    strip = (lambda t: re.sub(r"Built \d{4}-\d\d-\d\d \d\d:\d\d UTC", "", t))
    for f in files[1]:
        if f.suffix in (".html", ".md"):
            assert strip((outs[1] / f).read_text()) == strip((outs[2] / f).read_text()), f
    for bad in (0, -1, 1.5, True):
        with pytest.raises(loading.ReportInputError, match="--jobs"):
            build_report([sweep], tmp_path / "bad", log=io.StringIO(), jobs=bad)
    assert not (tmp_path / "bad").exists()
    # a report folder that cannot be made (it raised FileNotFoundError from the build's folder)
    (tmp_path / "a_file").write_text("")
    for where in (tmp_path / "a_file" / "report", Path("/proc/no_report_here")):
        with pytest.raises(loading.ReportInputError, match=r"^--out: the report folder .* cannot be written"):
            build_report([sweep], where, log=io.StringIO())
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_load_signals_prefers_parquet_and_falls_back_to_mcap(sweep, monkeypatch, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(sweep / "2_pd_s0", d)
    frame, source = load_signals(d)  # both files: the columnar copy
    assert source == "parquet" and list(frame.columns[:3]) == ["t", "x", "y"]
    assert load_signals(d, columns="e_x")[0].columns.tolist() == ["e_x"]
    with pytest.raises(ValueError, match=r"^load_signals: columns \['mlp_V_err'\] are not signals of .*timeseries\.parquet"):
        load_signals(d, columns=["t", "mlp_V_err"])
    full = pd.read_parquet(d / "timeseries.parquet")
    (d / "timeseries.parquet").unlink()
    (d / "signals.mcap").write_bytes(b"")
    calls = []

    def read_signals(path):
        calls.append(Path(path))
        return full.iloc[::2]

    monkeypatch.setitem(sys.modules, "wmr_exp.mcap_io", types.SimpleNamespace(read_signals=read_signals))
    import wmr_exp

    monkeypatch.setattr(wmr_exp, "mcap_io", sys.modules["wmr_exp.mcap_io"], raising=False)
    frame2, source2 = load_signals(d)  # no parquet (logging.timeseries=false): the MCAP file
    assert source2 == "mcap" and calls == [d / "signals.mcap"] and len(frame2) == (len(frame) + 1) // 2
    # a column the run lacks is the same error from either file (the MCAP frame dropped it)
    assert load_signals(d, columns=["t", "e_x"])[0].columns.tolist() == ["t", "e_x"]
    with pytest.raises(ValueError, match=r"^load_signals: columns \['mlp_V_err'\] are not signals of .*signals\.mcap; "
                                         r"allowed: t, x, y, "):
        load_signals(d, columns=["t", "mlp_V_err"])
    (d / "signals.mcap").unlink()
    with pytest.raises(FileNotFoundError):
        load_signals(d)


def _run(ctrl, seed, **flat):
    r = loading.Run(path=Path(f"/x/{ctrl}{seed}{flat}"), status="ok", controller=ctrl, seed=seed)
    r.flat = {"controller.name": ctrl, "seed": seed, "sim.T": 20.0, **flat}
    return r


def test_conditions_and_swept_parameters():
    runs = [_run("actor_critic", s, **{"controller.xi": (x, x)}) for x in (5.0, 10.0, 20.0) for s in (0, 1)]
    runs += [_run("pd", s) for s in (0, 1)] + [_run("pd", 0)]  # a duplicate seed
    conds = loading.group(runs)
    assert [c.label for c in conds] == ["actor_critic · xi=[5,5]", "actor_critic · xi=[10,10]",
                                        "actor_critic · xi=[20,20]", "pd"]
    assert [c.n for c in conds] == [2, 2, 2, 2]
    dup = [r for r in conds[-1].runs if not r.included]
    assert len(dup) == 1 and dup[0].seed == 0 and "duplicate" in dup[0].note
    assert loading.swept_parameters(conds) == ["controller.xi"]


def test_a_run_remade_by_a_resumed_sweep_joins_its_condition():
    """A sweep resumed with resume=true re-makes its incomplete runs with resume=True in their
    config: they were a condition "pd · resume=True" beside the sweep's "pd · resume=False"."""
    runs = [_run("pd", 0, resume=True), _run("pd", 1, resume=False), _run("pd", 2, resume=False)]
    (c,) = loading.group(runs)
    assert c.label == "pd" and c.n == 3
    assert loading.swept_parameters([c]) == []


def test_a_seed_stopped_by_a_tighter_guard_is_a_duplicate_not_a_diverged_seed():
    """pd seeds 0 and 1 ran ok; seed 0 again with sim.bound=5 diverged (the guard, not the
    controller), seed 2 only diverged: the condition counts 2 seeds, 1 diverged, 1 duplicate."""
    runs = [_run("pd", 0, **{"sim.bound": 1e6}), _run("pd", 1, **{"sim.bound": 1e6})]
    runs[0].run_id = "cmp__8"
    tight, bad = _run("pd", 0, **{"sim.bound": 5.0}), _run("pd", 2, **{"sim.bound": 1e6})
    for r in (tight, bad):
        r.status, r.reason = "diverged", "the state left sim.bound"
        r.signals = pd.DataFrame({"t": [0.0, 0.1]})
    (c,) = loading.group([tight, *runs, bad])
    assert c.n == 2 and c.counted == "n=2; 1 duplicate, 1 diverged"
    assert tight.duplicate and not bad.duplicate and not tight.included
    assert tight.note == "not counted: its seed ran ok in cmp__8 (differs only in sim.bound (5 here, 1e+06 there))"
    assert figures._diverged(c) == [bad]  # tight is not drawn as a seed that diverged
    table = tables.run_table([tight], {})
    assert table.rows[0][-1] == "the state left sim.bound; " + tight.note
    assert tables.count_cell(c) == "2 (+1 duplicate, 1 diverged)"


def test_a_condition_is_the_mode_that_ran(tmp_path):
    """The MLP learner runs sampled whatever sim.mode says: its runs with sim=continuous and
    sim=sampled are one condition (the second a duplicate of its seed); PD's two modes are two."""
    for ctrl in ("mlp_actor_critic", "pd"):
        for mode in ("continuous", "sampled"):
            run(make_cfg(f"controller={ctrl}", f"sim={mode}", "sim.T=0.1", "logging.mcap=false"),
                tmp_path / f"{ctrl}_{mode}")
    runs, conds = loading.load([tmp_path], log=io.StringIO())
    assert sorted(c.label for c in conds) == ["mlp_actor_critic", "pd · sim=continuous", "pd · sim=sampled"]
    mlp = next(c for c in conds if c.controller == "mlp_actor_critic")
    assert len(mlp.runs) == 2 and sum(r.included for r in mlp.runs) == 1


def test_an_mlp_run_without_its_learner_signals_says_why_fig9_is_missing(tmp_path, monkeypatch):
    """With logging.timeseries=false the report reads signals.mcap, whose /learner/mlp topic has
    the learner's mlp_* signals: Fig. 9 is drawn.  A file written before that topic existed
    (made here by leaving it out) has none: the run page and the index say so."""
    from wmr_exp import mcap_log

    runs = tmp_path / "runs"
    run(make_cfg("controller=mlp_actor_critic", "sim.T=0.1", "logging.timeseries=false"), runs / "mcap_only")
    run(make_cfg("controller=mlp_actor_critic", "sim.T=0.1", "seed=1"), runs / "parquet")
    monkeypatch.setattr(mcap_log.SignalLog, "write_columns", lambda self, *a, **k: None)
    run(make_cfg("controller=mlp_actor_critic", "sim.T=0.1", "seed=2", "logging.timeseries=false"), runs / "old_mcap")
    monkeypatch.undo()
    out = tmp_path / "rep"
    build_report([runs], out, formats=("png",), log=io.StringIO())
    pages = {p.stem: p.read_text() for p in (out / "runs").glob("*.html")}
    page = {name: next(t for k, t in pages.items() if name in k) for name in ("mcap_only", "parquet", "old_mcap")}
    for name in ("mcap_only", "parquet"):
        assert "fig9_learning" in page[name] and "no Fig. 9" not in page[name]
    assert "no Fig. 9 (learning)" in page["old_mcap"] and "fig9_learning" not in page["old_mcap"]
    assert "1 MLP run without the learner&#x27;s own signals" in (out / "index.html").read_text()
    assert "1 MLP run without the learner's own signals" in (out / "report.md").read_text()


def test_the_steady_state_table_names_the_worst_seed(report, sweep):
    """Median and worst seed of rms_ss per condition and error, from each run's metrics.csv; a
    condition whose seeds agree shows its value alone, one that has a bad seed names it."""
    out, _, _ = report
    got = pd.read_csv(out / "tables" / "steady_state.csv")
    runs = {}
    for d in sweep.iterdir():
        if (d / "metrics.csv").is_file() and (d / "summary.json").is_file():
            try:
                s = json.loads((d / "summary.json").read_text())
            except ValueError:  # the fixture's corrupt copy
                continue
            if s.get("status") == "ok" and s.get("schema_version") == 2:
                runs.setdefault(s["controller"], []).append((s["seed"], pd.read_csv(d / "metrics.csv").set_index("error")))
    for ctrl, rs in runs.items():
        rs = sorted({seed: m for seed, m in rs}.items())  # copies of a run (corrupt/old-schema fixtures) are one
        for e in ERRORS:
            v = np.array([m.loc[e, "rms_ss"] for _, m in rs])
            row = got[(got["condition"] == ctrl) & (got["error"] == e)].iloc[0]
            assert row["median"] == pytest.approx(np.median(v), rel=1e-12)
            assert row["max"] == pytest.approx(v.max(), rel=1e-12) and row["worst_seed"] == rs[int(v.argmax())][0]
            # the worst run's directory, as the note says (it was the report's id for it)
            worst = Path(row["worst_run"])
            assert worst.is_dir() and worst.parent == sweep.resolve() and json.loads(
                (worst / "summary.json").read_text())["seed"] == row["worst_seed"]
    assert "steady_state" in (out / "index.html").read_text()

    def cond(label, values, columns=("ISE", "rms_ss")):
        included = [types.SimpleNamespace(seed=i, run_id=f"{label}{i}", path=f"/x/{label}{i}", metrics=pd.DataFrame(
            {"ISE": 1.0, "rms_ss": v}, index=list(ERRORS))[list(columns)]) for i, v in enumerate(values)]
        return types.SimpleNamespace(label=label, controller=label, n=len(values), included=included, left_out="")

    t = tables.steady_state_table([cond("good", [0.01, 0.01, 0.01]), cond("mlp", [0.01, 2.0, 0.02])])
    assert t.rows[0][2] == "0.0100" and t.rows[1][2] == "0.0200 (max 2.00, seed 1)"
    # runs written before metrics.csv had rms_ss: no table
    assert tables.steady_state_table([cond("old", [0.1], columns=("ISE",))]) is None


def test_every_run_page_links_its_run_directory_by_relative_path(report, sweep):
    from urllib.parse import unquote

    out, _, _ = report
    pages = sorted((out / "runs").glob("*.html"))
    assert pages
    for page in pages:
        (href,) = re.findall(r'run directory</th><td><a href="([^"]+)">', page.read_text())
        assert not href.startswith(("/", "file:")), href
        target = (out / "runs" / unquote(href)).resolve()
        assert target.is_dir() and target.parent == sweep.resolve(), (page.name, href)


def test_report_md_states_each_table_note_once(report):
    out, _, _ = report
    md = (out / "report.md").read_text()
    notes = []
    for f in (out / "tables").glob("*.md"):  # a table's file ends with its note, if it has one
        text = f.read_text().strip().splitlines()
        note = text[-1] if text and not text[-1].startswith("|") else ""
        if note:
            notes.append(note)
    assert notes
    for note in set(notes):
        assert md.count(note) == 1, note


def test_latex_escaping():
    assert tables.latex_escape("a_b & 5 % ± Ŵc") == r"a\_b \& 5 \% $\pm$ $\hat W_c$"
    assert tables.latex_escape("effort ∫τᵀτ dt, Σ|Δτ|, Ŵa−Ŵ") == \
        r"effort $\int\tau^\top\tau$ dt, $\Sigma|\Delta\tau|$, $\hat W_a$-$\hat W$"
    assert tables.latex_escape("e_θ") == r"$e_\theta$"
    # a combining accent on any letter (V̂ is V and U+0302) is one symbol
    assert tables.latex_escape("‖V̂−V*‖, K̂, ω̇") == r"$\|$$\hat{V}$-V$^*$$\|$, $\hat{K}$, $\dot{\omega}$".replace("$$", "")
    assert tables.latex_escape("peak |τ| < 5, ξ ½ “q”") == r"peak $|\tau|$ $<$ 5, $\xi$ $\frac{1}{2}$ ``q''"
    assert tables.fmt(0.000123) == "1.23e-04" and tables.fmt(12.345) == "12.3" and tables.fmt(None) == "—"


def test_runs_older_than_a_config_key_join_their_condition():
    new = _run("pd", 0, **{"plant.payload.m": 1.0})
    old = _run("pd", 1)  # written before plant.payload existed
    other = _run("pd", 2, **{"plant.payload.m": 1.5})
    conds = loading.group([new, old, other])
    assert sorted((c.label, c.n) for c in conds) == [("pd · plant.payload.m=1", 2), ("pd · plant.payload.m=1.5", 1)]
    assert "today's defaults" in old.note and not new.note


def test_mcap_signals_match_the_parquet_copy(sweep):
    d = sweep / "2_pd_s0"
    if not (d / "signals.mcap").exists():
        pytest.skip("this checkout's runs write no signals.mcap")
    from wmr_exp import mcap_io

    frame = mcap_io.read_signals(d / "signals.mcap")
    ref = pd.read_parquet(d / "timeseries.parquet")
    assert len(frame) == len(ref)
    for c in ("t", "x", "e_theta", "tau_1", "d_hat_1", "Wc_0"):
        np.testing.assert_array_equal(frame[c].to_numpy(), ref[c].to_numpy())


def test_labels_name_a_group_option_once():
    """A robustness sweep varies disturbance.name and, with it, disturbance.profiles: the label
    says the option as on the command line, and not the factor that follows from it."""
    runs = [_run("pd", s, **{"disturbance.name": n, "disturbance.profiles": p})
            for n, p in [("bias", ("bias",)), ("sum", ("paper", "step")), ("none", ("none",))] for s in (0, 1)]
    runs += [_run("lqr", 0, **{"disturbance.name": "bias", "disturbance.profiles": ("bias",), "sim.rtol": r})
             for r in (1e-7, 1e-8)]
    conds = loading.group(runs)
    assert [c.label for c in conds] == ["lqr · sim.rtol=1e-08", "lqr · sim.rtol=1e-07",
                                        "pd · disturbance=bias", "pd · disturbance=none", "pd · disturbance=sum"]
    assert set(conds[2].factors) == {"disturbance.name", "disturbance.profiles"}  # the tables keep both


@pytest.mark.parametrize("n, label, columns, taller", [(6, "actor_critic_plus (n=64)", 2, False),
                                                        (48, "mlp_actor_critic · disturbance=impulse (n=3)", 1, True)])
def test_a_legend_of_many_conditions_makes_room_instead_of_squeezing_the_axes(n, label, columns, taller):
    """A robustness sweep has ~48 conditions: its legend used to take the whole figure
    (matplotlib: 'axes sizes collapsed to zero').  The paper comparison's 6 keep the layout."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.patches import Patch

    import matplotlib.pyplot as plt

    from wmr_exp.report import figures, style

    with plt.rc_context(style.RC):  # as the report draws (style.styled)
        fig, axes = style.figure(0.95 * 4 + 0.5, nrows=4)  # Fig. 12's size
        h0 = fig.get_figheight()
        figures._legend_top(fig, [Patch(label=label) for _ in range(n)], ncol=2)
        fig.canvas.draw()
        assert fig.legends[0]._ncols == columns
        assert (fig.get_figheight() > h0) == taller
        for ax in axes[:, 0]:  # every panel keeps at least ~0.6 in of height
            assert ax.get_position().height * fig.get_figheight() > 0.6
        plt.close(fig)


def test_a_preset_variable_and_the_key_it_sets_are_one_swept_parameter():
    """gains_observer sweeps vars.xi, which sets controller.xi: one sweep figure (not two), and
    its lines are per controller and disturbance, not one per value of ξ."""
    runs = [_run(ctrl, 0, **{"vars.xi": x, "controller.xi": (x, x), "disturbance.name": d,
                             "disturbance.profiles": (d,)})
            for ctrl in ("actor_critic", "lqr") for d in ("paper", "fast") for x in (1.0, 10.0, 100.0)]
    conds = loading.group(runs)
    assert loading.swept_parameters(conds) == ["controller.xi"]
    lines = {loading.series_label(c, "controller.xi", conds) for c in conds}
    assert lines == {"actor_critic · disturbance=paper", "actor_critic · disturbance=fast",
                     "lqr · disturbance=paper", "lqr · disturbance=fast"}


def test_a_horizon_is_never_named_after_a_gain_nor_its_points_joined():
    """A c2 sweep at T = 5 s beside the paper's c2 = 4 at T = 10 s: the runs pair c2 = 4 with
    T = 10, yet the gain does not set the horizon, so the names say both, the sweep's lines are
    one per horizon, and the tables say the integrals are over different horizons."""
    runs = [_run("actor_critic", 0, **{"controller.c2": c2, "sim.T": T}) for c2, T in ((2.0, 5.0), (8.0, 5.0),
                                                                                      (4.0, 10.0))]
    for r in runs:
        r.metrics = pd.DataFrame(1.0, index=list(ERRORS), columns=list(INDICES))
    conds = loading.group(runs)
    assert sorted(c.label for c in conds) == ["actor_critic · c2=2", "actor_critic · c2=4 · sim.T=10",
                                              "actor_critic · c2=8"]
    assert {loading.series_label(c, "controller.c2", conds) for c in conds} == {  # named as the conditions
        "actor_critic", "actor_critic · sim.T=10"}
    note = tables.index_table(conds).note
    assert "2 different horizons sim.T (T = 5 s: actor_critic · c2=2, actor_critic · c2=8; T = 10 s: " in note
    assert tables.horizon_note([c for c in conds if c.flat["sim.T"] == 5.0], "J") == ""


def test_a_matrix_set_by_a_preset_variable_is_named_by_the_variable():
    """gains_cost sweeps vars.q and vars.r, which set the matrices controller.Q and R."""
    runs = [_run("lqr", 0, **{"vars.q": q, "vars.r": r, "controller.Q": ((q, 0.0), (0.0, q)),
                               "controller.R": ((r, 0.0), (0.0, r))}) for q in (1.0, 25.0, 5.0) for r in (0.2, 1.0)]
    conds = loading.group(runs)
    # in numeric order (the matrices' texts would sort 25 before 5)
    assert [c.label for c in conds] == ["lqr · vars.q=1 · vars.r=0.2", "lqr · vars.q=1 · vars.r=1",
                                        "lqr · vars.q=5 · vars.r=0.2", "lqr · vars.q=5 · vars.r=1",
                                        "lqr · vars.q=25 · vars.r=0.2", "lqr · vars.q=25 · vars.r=1"]
    assert loading.swept_parameters(conds) == ["vars.q", "vars.r"]
    assert {loading.series_label(c, "vars.q", conds) for c in conds} == {"lqr · vars.r=0.2", "lqr · vars.r=1"}


def test_keys_a_group_option_sets_neither_name_a_condition_nor_make_a_sweep():
    """plant × trajectory sweeps: each plant option sets several plant keys (model, mismatch
    factors), each trajectory option its w_r; none is a swept parameter or part of a name."""
    plants = {"paper": ("reduced", 1.0), "mismatch": ("reduced", 0.8), "lagrangian": ("lagrangian", 1.0)}
    trajs = {"circle": 0.4, "line": 0.0, "figure8": 0.4}
    runs = [_run("actor_critic", 0, **{"plant.name": p, "plant.model": m, "plant.mismatch.I": i,
                                       "trajectory.name": t, "trajectory.w_r": w})
            for p, (m, i) in plants.items() for t, w in trajs.items()]
    conds = loading.group(runs)
    assert len({c.label for c in conds}) == 9
    assert "actor_critic · plant=mismatch · trajectory=line" in {c.label for c in conds}
    assert all(c.label.count(" · ") == 2 for c in conds)
    assert loading.swept_parameters(conds) == []
    assert set(conds[0].factors) == {"plant.name", "plant.model", "plant.mismatch.I", "trajectory.name",
                                     "trajectory.w_r"}  # the tables keep them


def test_a_group_option_sets_only_its_own_groups_keys():
    """Two runs that differ in plant and disturbance (and horizon): the disturbance option does
    not set the plant or the horizon, so the names say all three, though the two runs pair
    their values (the plant once vanished from every name, its change credited to the
    disturbance)."""
    runs = [_run("actor_critic", 0, **{"plant.name": "mismatch", "plant.mismatch.m": 1.4,
                                       "disturbance.name": "step", "sim.T": 5.0}),
            _run("actor_critic", 0, **{"plant.name": "paper", "plant.mismatch.m": 1.0,
                                       "disturbance.name": "paper", "sim.T": 3.0})]
    conds = loading.group(runs)
    assert sorted(c.label for c in conds) == [
        "actor_critic · disturbance=paper · plant=paper · sim.T=3",
        "actor_critic · disturbance=step · plant=mismatch · sim.T=5"]
    # its own group's keys still follow from the option
    assert loading.label_keys(["plant.name", "plant.mismatch.m"], [r.flat for r in runs]) == ["plant.name"]
    # in a sweep figure of the horizon, the line is named by both options
    assert loading.series_label(conds[0], "sim.T", conds) in {
        "actor_critic · disturbance=step · plant=mismatch", "actor_critic · disturbance=paper · plant=paper"}


def test_a_report_of_many_conditions_draws_a_grid_and_no_overlays(sweep, tmp_path, monkeypatch):
    """Above figures.MANY_CONDITIONS conditions (a cross-product sweep), Fig. 12 is one grid row
    per condition, each cell the condition's mean over seeds relative to its column's best, and
    the overlays (one curve per condition) are replaced by a note.  Here with the limit lowered
    to 1 so that the fixture's two controllers count as many."""
    from wmr_exp.report import figures

    for limit, left, note in ((1, ["overlay_weights.png"], "No overlaid error curves and paths: 2 conditions"),
                              (0, [], "No overlaid error and weight curves and paths: 2 conditions")):
        # (one learner condition: its weights overlay stays up to a limit of 1)
        monkeypatch.setattr(figures, "MANY_CONDITIONS", limit)
        out = tmp_path / f"many{limit}"
        build_report([sweep], out, formats=("png",), log=io.StringIO(), jobs=1)
        files = sorted(p.name for p in (out / "figures").glob("*.png"))
        assert files == ["fig12_indices.png", *left], files
        page = (out / "index.html").read_text()
        assert "one row per condition" in page and note in page
        assert '<div class="wide"><figure><a href="figures/fig12_indices.png">' in page  # full width
        assert note in (out / "report.md").read_text()
    # the grid's numbers, independently: seed means per condition from the runs' metrics tables
    _, conds = loading.load([sweep], log=io.StringIO())
    conds = [c for c in conds if c.n > 0]
    rows = []
    for c in conds:
        m = pd.concat([r.metrics for r in c.included]).groupby(level=0).mean()
        rows.append([m.loc[e, idx] for idx, e in figures.GRID_COLUMNS])
    M = np.array(rows)
    expected = np.log10(M / M.min(axis=0))
    assert np.allclose(figures.grid_values(conds), expected, rtol=0, atol=1e-12)
    assert (np.nanmin(figures.grid_values(conds), axis=0) == 0).all()


def test_pdf_font_subsets_are_reused_and_the_pdfs_stay_the_same(tmp_path):
    """pdf_fonts makes each font subset once per glyph set; a PDF is byte for byte the one
    matplotlib writes without it (a figure with math text: two fonts)."""
    from wmr_exp.report import pdf_fonts, style

    @style.styled  # the report's rcParams: TrueType (Type 42) fonts in PDFs
    def draw(name, label):
        fig, axes = style.figure(1.5)
        axes[0, 0].plot([0, 1], [0, 2])
        axes[0, 0].set_ylabel(label)
        return (tmp_path / style.save(fig, tmp_path / name, ("pdf",))[0]).read_bytes()

    pdf_fonts.uninstall()
    try:
        plain = [draw(f"plain{i}", lab) for i, lab in enumerate((r"$e_\theta$ [rad]", "ISE", r"$e_\theta$ [rad]"))]
    finally:
        assert pdf_fonts.install()
    pdf_fonts._CACHE.clear()
    first = draw("a", r"$e_\theta$ [rad]")
    made = len(pdf_fonts._CACHE)
    again = draw("b", r"$e_\theta$ [rad]")
    assert made >= 2 and len(pdf_fonts._CACHE) == made  # the second PDF made no subset
    other = draw("c", "ISE")  # other glyphs: new subsets
    assert len(pdf_fonts._CACHE) > made
    assert [first, other, again] == plain


def test_many_uncovered_claims_leave_the_page_for_the_table_files(sweep, tmp_path, monkeypatch):
    """A sweep away from the paper's scenario has hundreds of "not covered" checks; above
    html.PAGE_NOT_COVERED they leave the page (a note counts them) and stay in tables/claims.*."""
    from wmr_exp.report import html

    cols = ["claim", "verdict"]
    rows = [["a", "reproduced"], ["b", "not covered"], ["c", "not reproduced"], ["d", "not covered"]]
    t = tables.Table("claims", "Claims", cols, rows, pd.DataFrame(rows, columns=cols), note="(criteria)")
    monkeypatch.setattr(html, "PAGE_NOT_COVERED", 2)
    assert html.claims_on_page(t) is t
    monkeypatch.setattr(html, "PAGE_NOT_COVERED", 1)
    shown = html.claims_on_page(t)
    assert shown.rows == [["a", "reproduced"], ["c", "not reproduced"]] and t.rows == rows
    assert shown.note.startswith("2 checks that these runs do not cover") and shown.note.endswith("(criteria)")

    out = tmp_path / "r"  # the 1 s runs cover none of the claims
    monkeypatch.setattr(html, "PAGE_NOT_COVERED", 3)
    build_report([sweep], out, formats=("png",), log=io.StringIO(), jobs=1)
    full = pd.read_csv(out / "tables" / "claims.csv")
    n_left = int((full["verdict"] == "not covered").sum())
    assert n_left > 3  # the files keep them
    page, md = (out / "index.html").read_text(), (out / "report.md").read_text()
    assert ">not covered<" not in page and "| not covered |" not in md
    note = f"{n_left} checks that these runs do not cover"
    assert note in page and note in md
    # every check left out: no table header without rows on the page or in the Markdown
    section = page[page.index("Paper vs reproduction"):page.index("Performance indices")]
    assert "<table" not in section, section
    md_section = md[md.index("## Paper vs reproduction"):md.index("## Performance indices")]
    assert "| claim |" not in md_section, md_section


def test_the_torque_figure_shows_the_applied_torque_where_a_limit_clips_it(tmp_path, monkeypatch):
    from wmr_exp.report import figures, style

    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(
        [[ln.get_linestyle() for ln in ax.get_lines()] for ax in fig.axes]) or [])
    t = np.linspace(0.0, 1.0, 50)
    tau = 5.0 * np.sin(6.0 * t)
    free = pd.DataFrame({"t": t, "tau_1": tau, "tau_2": -tau, "tau_applied_1": tau, "tau_applied_2": -tau})
    figures.fig_torques(tmp_path / "free", free, "#000000", ("png",), t_explore=None)
    clipped = free.assign(tau_applied_1=np.clip(tau, -1.5, 1.5), tau_applied_2=np.clip(-tau, -1.5, 1.5))
    figures.fig_torques(tmp_path / "clipped", clipped, "#000000", ("png",), t_explore=None)
    assert drawn == [[["-"], ["-"]], [["-", "--"], ["-", "--"]]]


def test_the_torque_figure_marks_a_spike_its_clipped_axis_leaves_out(tmp_path, monkeypatch):
    """A start-up spike (the learners' first milliseconds: 57.7 N m in a run whose torque stays
    under 2 N m after) is clipped from the axis; the peak index counts it, so the figure says it."""
    from wmr_exp.report import figures, style

    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(
        [([tx.get_text() for tx in ax.texts], [ln.get_marker() for ln in ax.get_lines()]) for ax in fig.axes]) or [])
    t = np.linspace(0.0, 20.0, 4001)
    tau = np.sin(t)
    spiky = tau.copy()
    spiky[:3] = [-57.7, -20.0, -3.0]
    figures.fig_torques(tmp_path / "a", pd.DataFrame({"t": t, "tau_1": spiky, "tau_2": tau}), "#000000", ("png",),
                        t_explore=None)
    (first, second), = drawn
    assert first[0] == ["off scale: peak -57.7 N m at t = 0 s"] and "v" in first[1] and "^" not in first[1]
    assert second == ([], ["None"])  # nothing clipped there


def test_the_disturbance_figure_adds_the_lumped_disturbance_only_where_it_differs_from_d(tmp_path, monkeypatch):
    from wmr_exp.report import figures, style

    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(
        [len(ax.get_lines()) for ax in fig.axes]) or [])
    t = np.linspace(0.0, 1.0, 50)
    d = 0.3 * np.sin(3.0 * t)
    exact = pd.DataFrame({"t": t, "d_1": d, "d_2": -d, "d_hat_1": d, "d_hat_2": -d, "d_lumped_1": d, "d_lumped_2": -d})
    figures.fig_disturbance(tmp_path / "a", exact, "#000000", ("png",), observer=True)
    figures.fig_disturbance(tmp_path / "b", exact.assign(d_lumped_1=d + 0.1), "#000000", ("png",), observer=True)
    older = exact.drop(columns=["d_lumped_1", "d_lumped_2"])  # a run written before the signal
    figures.fig_disturbance(tmp_path / "c", older, "#000000", ("png",), observer=True)
    assert drawn == [[2, 2], [3, 3], [2, 2]]


def test_the_grid_colour_scale_spans_the_conditions_spread(sweep, monkeypatch):
    """Conditions within a few per cent of each other get a scale up to their largest ratio, not
    a fixed 1-1000x one on which every cell would look best; the scale ends at 10^GRID_DECADES."""
    from wmr_exp.report import figures, style

    _, conds = loading.load([sweep], log=io.StringIO())
    conds = [c for c in conds if c.n > 0]
    tops = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: tops.append(
        fig.axes[1].images[0].norm.vmax) or [])
    monkeypatch.setattr(figures, "MANY_CONDITIONS", 0)
    worst = float(np.nanmax(figures.grid_values(conds)))
    figures.fig_indices(Path("unused"), conds, figures.condition_colors(conds), ("png",))
    monkeypatch.setattr(figures, "GRID_DECADES", 0.5 * worst)
    figures.fig_indices(Path("unused"), conds, figures.condition_colors(conds), ("png",))
    assert worst > np.log10(1.05)
    assert tops == [pytest.approx(min(worst, 3.0)), pytest.approx(0.5 * worst)]


def test_fig12_says_which_panels_are_log(sweep, monkeypatch):
    """Each index's panel takes a log scale when its values span more than 30x: its label says
    so, as panels of one figure may differ in scale."""
    from wmr_exp.report import figures, style

    _, conds = loading.load([sweep], log=io.StringIO())
    conds = [c for c in conds if c.n > 0]
    seen = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: seen.append(
        [(ax.get_yscale(), ax.get_ylabel()) for ax in fig.axes]) or [])
    figures.fig_indices(Path("unused"), conds, figures.condition_colors(conds), ("png",))
    (panels,) = seen
    assert {scale for scale, _ in panels} == {"log", "linear"}  # this sweep has both
    for (scale, label), idx in zip(panels, INDICES):
        assert label == (f"{idx} (log)" if scale == "log" else idx)


def test_sweep_lines_of_one_controller_get_distinct_colours():
    """Lines of several controllers keep their controller's colour; the lines of one controller
    (a gain grid: c2 × c3 at each c1) get distinct colours instead of shades of one."""
    from wmr_exp.report import figures

    def cond(ctrl, label):
        return types.SimpleNamespace(controller=ctrl, label=label)

    one = {f"c2={v}": [cond("actor_critic", f"ac c2={v} c1={c1}") for c1 in (1, 2)] for v in (2, 4, 8)}
    colors = {c.label: "#08519c" for cs in one.values() for c in cs}
    got = figures._series_colors(one, colors)
    assert len(set(got.values())) == 3
    two = {"actor_critic": [cond("actor_critic", "ac")], "pd": [cond("pd", "pd")]}
    assert figures._series_colors(two, {"ac": "#111111", "pd": "#222222"}) == {"actor_critic": "#111111",
                                                                            "pd": "#222222"}
    many = {f"s{i}": [cond("pd", f"pd {i}")] for i in range(14)}
    assert len(set(figures._series_colors(many, {f"pd {i}": "#222222" for i in range(14)}).values())) == 14


def test_an_ablation_names_each_condition_by_what_it_changes():
    """Values more than half of a controller's conditions share stay out of the names: the
    ablation preset's conditions read as the one switch each turns off, the full controller
    first and plain; a grid (no value shared by most) names every factor."""
    switches = ("controller.observer", "controller.feedforward", "controller.exploration")
    runs = [_run("actor_critic", 0, **{k: True for k in switches})]
    runs += [_run("actor_critic", 0, **{k: k != off for k in switches}) for off in switches]
    runs += [_run("pd", 0, **{"controller.kp": kp, "controller.kd": kd}) for kp in (1, 2) for kd in (0.1, 0.2)]
    conds = loading.group(runs)
    assert [c.label for c in conds] == [
        "actor_critic", "actor_critic · exploration=False", "actor_critic · feedforward=False",
        "actor_critic · observer=False",
        "pd · kd=0.1 · kp=1", "pd · kd=0.1 · kp=2", "pd · kd=0.2 · kp=1", "pd · kd=0.2 · kp=2"]
    assert all(set(c.factors) == set(switches) for c in conds[:4])  # the tables keep every factor


def test_conditions_of_one_controller_get_distinct_colours():
    """An ablation or a gain grid (one controller) gets distinct colours; with several
    controllers each keeps its colour, shaded over its conditions."""
    from wmr_exp.report import figures, style

    one = [types.SimpleNamespace(controller="actor_critic", label=f"ac {i}") for i in range(5)]
    assert len(set(figures.condition_colors(one).values())) == 5
    two = one[:2] + [types.SimpleNamespace(controller="pd", label="pd")]
    got = figures.condition_colors(two)
    base = style.controller_colors(["actor_critic", "pd"])
    assert [got["ac 0"], got["ac 1"]] == style.shades(base["actor_critic"], 2) and got["pd"] == base["pd"]
    # one of the shades is the controller's own colour (the same in every report), the others
    # are distinct, dark to light
    import colorsys

    from matplotlib.colors import to_rgb

    for n in (2, 3, 5):
        sh = style.shades(style.FIXED["pd"], n)
        assert style.FIXED["pd"].lower() in sh
        lightness = [colorsys.rgb_to_hls(*to_rgb(c))[1] for c in sh]
        assert all(a < b for a, b in zip(lightness, lightness[1:])), lightness
    assert style.shades(style.FIXED["pd"], 3)[1] == style.FIXED["pd"].lower()  # the middle one, as in a sweep


def test_a_learner_overlay_of_one_controller_gets_distinct_colours(monkeypatch):
    """A Q/R grid of actor_critic beside LQR: the weight overlay shows only the actor_critic
    conditions, which in the report's colours are shades of one; there they get distinct
    colours.  Learners of several controllers, or a one-controller report, keep the report's."""
    import pandas as pd

    from wmr_exp.report import figures, style

    t = np.linspace(0.0, 1.0, 11)

    def cond(ctrl, label, learner=True):
        frame = pd.DataFrame({"t": t, **{f"{p}_{i}": 1.0 + t * (i + 1) for p in ("Wc", "Wa") for i in range(3)}})
        run = types.SimpleNamespace(is_learner=learner, signals=frame, summary={"W_star": [1.0, 2.0, 3.0]})
        return types.SimpleNamespace(controller=ctrl, label=label, n=1, included=[run], counted="n=1", left_out="")

    grid = [cond("actor_critic", f"ac q={q}") for q in (1, 5, 25)]
    conds = grid + [cond("lqr", "lqr", learner=False)]
    colors = figures.condition_colors(conds)
    assert len({colors[c.label] for c in grid}) == 3  # shades of one colour...
    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(
        [ln.get_color() for ln in fig.axes[0].get_lines()]) or [])
    figures.fig_overlay_weights(Path("unused"), conds, colors, ("png",))
    assert drawn[-1][:3] == figures._distinct(3)  # ...drawn in distinct ones
    two = [grid[0], cond("actor_critic_plus", "plus"), conds[-1]]
    figures.fig_overlay_weights(Path("unused"), two, figures.condition_colors(two), ("png",))
    assert drawn[-1][:2] == [figures.condition_colors(two)[c.label] for c in two[:2]]
    assert figures._drawn_colors(grid, grid, figures.condition_colors(grid)) == figures.condition_colors(grid)


def test_shaded_conditions_get_dash_patterns(monkeypatch):
    """Several controllers with several conditions each: a controller's i-th condition (or sweep
    line) gets the i-th dash pattern, the same in every figure, so the same value of the other
    factor reads alike in each controller's shades; one controller's conditions stay solid."""
    from wmr_exp.report import figures, style

    def cond(ctrl, label, **factors):
        return types.SimpleNamespace(controller=ctrl, label=label, factors=factors)

    conds = [cond(k, f"{k} d={d}") for k in ("actor_critic", "pd") for d in ("paper", "random", "step")]
    got = figures._dashes(conds, conds)
    assert [got[c.label] for c in conds] == ["-", "--", ":"] * 2
    assert figures._dashes(conds[1:3], conds) == {"actor_critic d=random": "-", "actor_critic d=step": "-"}
    assert figures._dashes([conds[2], conds[5]], conds) == {"actor_critic d=step": ":", "pd d=step": ":"}
    many = [cond("pd", f"pd {i}") for i in range(5)] + [cond("lqr", "lqr")]
    assert [figures._dashes(many, many)[c.label] for c in many] == ["-", "--", ":", "-.", "-", "-"]

    # a sweep figure: r picks the dash pattern in both controllers' lines
    import pandas as pd

    metrics = pd.DataFrame(1.0, index=list(figures.ERRORS), columns=list(figures.INDICES))
    runs = [types.SimpleNamespace(metrics=metrics)]
    grid = [types.SimpleNamespace(controller=k, label=f"{k} q={q} r={r}", n=1, included=runs, counted="n=1", left_out="",
                                  factors={"vars.q": q, "vars.r": r})
            for k in ("actor_critic", "lqr") for r in (0.2, 1.0) for q in (1.0, 5.0)]
    drawn = []

    def save(fig, stem, formats):
        leg = fig.legends[0]
        drawn.append(([(ln.get_label(), ln.get_linestyle()) for ln in leg.get_lines()], leg._ncols,
                      [t.get_text() for t in fig.axes[-1].get_xticklabels()], fig.get_supxlabel()))
        return []

    monkeypatch.setattr(style, "save", save)
    figures.fig_sweep(Path("unused"), grid, figures.condition_colors(grid), "vars.q", ("png",))
    # one legend column per controller, so that a row is one value of r (one dash pattern)
    assert drawn[0][:2] == ([("actor_critic · vars.r=0.2", "-"), ("actor_critic · vars.r=1", "--"),
                             ("lqr · vars.r=0.2", "-"), ("lqr · vars.r=1", "--")], 2)
    assert drawn[0][2] == ["1", "5"]
    # a log axis (q from 1 to 100) is labelled with the swept values, not only its decades
    for c in grid[1::2]:
        c.factors["vars.q"] = 100.0
    figures.fig_sweep(Path("unused"), grid, figures.condition_colors(grid), "vars.q", ("png",))
    assert drawn[1][2] == ["1", "100"]
    assert drawn[1][3] == "vars.q"  # no unit known
    # a parameter with a unit says it
    for c in grid:
        c.factors["sim.T"] = c.factors.pop("vars.q")
    figures.fig_sweep(Path("unused"), grid, figures.condition_colors(grid), "sim.T", ("png",))
    assert drawn[2][3] == "sim.T [s]"
    # swept values whose every run diverged are not drawn, and the legend says which: the line
    # ending early read as the sweep's end
    lost = [types.SimpleNamespace(controller="lqr", label=f"lqr q={q} r=1", n=0, included=[], counted="n=0; 1 diverged",
                                  left_out="1 diverged", factors={"sim.T": q, "vars.r": 1.0}) for q in (300.0, 200.0)]
    figures.fig_sweep(Path("unused"), grid + lost, figures.condition_colors(grid + lost), "sim.T", ("png",))
    labels = [label for label, _ in drawn[3][0]]
    assert "lqr · vars.r=1 (not drawn: sim.T=200, 300, diverged)" in labels and len(labels) == 4, labels


def test_the_paper_weights_line_needs_one_optimum(sweep, monkeypatch):
    """The weight overlay's dash-dot line (the paper's final weights as an error to W*) is drawn
    only when every run has the same W*: a Q/R sweep has one optimum per cost."""
    from wmr_exp.report import figures, style

    _, conds = loading.load([sweep], log=io.StringIO(), keep_frames=10)
    learners = [c for c in conds if c.n > 0 and c.included[0].is_learner]
    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(
        sum(ln.get_color() == style.PAPER["color"] for ax in fig.axes for ln in ax.get_lines())) or [])
    figures.fig_overlay_weights(Path("unused"), learners, figures.condition_colors(learners), ("png",))
    run = learners[0].included[-1]
    monkeypatch.setitem(run.summary, "W_star", [2.0 * w for w in run.summary["W_star"]])
    figures.fig_overlay_weights(Path("unused"), learners, figures.condition_colors(learners), ("png",))
    assert drawn == [2, 0]


def test_the_weight_overlay_says_where_it_floors_converged_errors(monkeypatch):
    """A learner at W* (error 0, which a log axis cannot draw) beside one far from it: the
    panels are log and say that values below the floor are drawn at it."""
    from wmr_exp.report import figures, style

    texts = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: texts.append(
        [(ax.get_yscale(), [t.get_text() for t in ax.texts]) for ax in fig.axes]) or [])
    runs = [_synthetic_run(w=(1.0, 0.0, 1.0)), _synthetic_run(w=(3.0, 0.0, 1.0))]
    for i, r in enumerate(runs):
        r.summary.update(Wc=[1.0, 0.0, 1.0], Wa=[1.0, 0.0, 1.0])
        r.controller, r.flat = ["actor_critic", "actor_critic_plus"][i], {"controller.name": r.controller}
    conds = loading.group(runs)
    figures.fig_overlay_weights(Path("unused"), conds, figures.condition_colors(conds), ("png",))
    (panels,) = texts
    assert [scale for scale, _ in panels] == ["log", "log"]
    assert all(t == ["values below $10^{-9}$ drawn at it"] for _, t in panels)


def test_an_mlp_run_page_has_its_learning_figure(tmp_path):
    """The MLP learner has no weights comparable with W*; its run page shows Fig. 9 as the value
    error, critic loss and HJB residual over time, and the index page its value error overlay."""
    run(make_cfg("controller=mlp_actor_critic", "sim.T=0.3", "controller.prior_steps=20"), tmp_path / "runs" / "m")
    out = tmp_path / "r"
    build_report([tmp_path / "runs"], out, formats=("png",), log=io.StringIO(), jobs=1)
    figs = sorted(p.name for p in (out / "figures" / "runs").glob("*/*.png"))
    assert "fig9_learning.png" in figs and "fig9_weights.png" not in figs
    page = next((out / "runs").glob("*.html")).read_text()
    assert "fig9_learning.png" in page and "relative error ‖V̂ − eᵀPe‖/‖eᵀPe‖" in page
    # and the cross-run counterpart of the weight overlay
    assert (out / "figures" / "overlay_value.png").is_file()
    assert not (out / "figures" / "overlay_weights.png").exists()
    index = (out / "index.html").read_text()
    assert "overlay_value.png" in index and "MLP learners: relative error of the value" in index
    # its value and policy against the optimum: the table the polynomial weights' one cannot be
    conv = json.loads((tmp_path / "runs" / "m" / "summary.json").read_text())["convergence"]
    opt = pd.read_csv(out / "tables" / "optimality.csv").set_index("metric")
    assert list(opt["condition"].unique()) == ["mlp_actor_critic"] and "convergence.csv" not in os.listdir(out / "tables")
    for k in ("V_err", "K_err", "K_greedy_err", "hjb_residual"):
        assert opt.loc[k, "mean"] == pytest.approx(conv[k], rel=1e-12) and opt.loc[k, "n"] == 1
    assert "Learned value and policy against the optimum" in index


def test_run_level_table_says_when_conditions_differ_in_the_cost_weights():
    def runs(ctrl, R):
        out = []
        for seed in (0, 1):
            r = loading.Run(path=Path(f"/x/{ctrl}{R}{seed}"), status="ok", controller=ctrl, seed=seed)
            r.flat = {"controller.name": ctrl, "controller.Q": ((5.0, 0.0), (0.0, 5.0)),
                      "controller.R": ((R, 0.0), (0.0, R))}
            r.run_indices = {"J": 10.0 * R + seed}
            out.append(r)
        return out

    same = tables.run_level_table(loading.group(runs("lqr", 1.0) + runs("pd", 1.0)))
    assert "the run's own Q, R" in same.note and "different cost weights" not in same.note
    mixed = tables.run_level_table(loading.group(runs("lqr", 1.0) + runs("lqr", 0.2) + runs("pd", 1)))
    assert "2 different cost weights (Q, R): J compares only between conditions with the same Q, R" in mixed.note
    assert "R = [[0.2,0],[0,0.2]]: lqr · R=[[0.2,0],[0,0.2]]" in mixed.note and "R = [[1,0],[0,1]]: lqr" in mixed.note
    # the note goes with the table's files (a table copied into a paper keeps it)
    assert mixed.markdown().rstrip().endswith(mixed.note) and f"% {mixed.note}" in mixed.latex()


def test_run_level_table_has_the_cost_of_the_applied_torques():
    def runs(ctrl, applied):
        out = []
        for seed in (0, 1):
            r = loading.Run(path=Path(f"/x/{ctrl}{seed}"), status="ok", controller=ctrl, seed=seed)
            r.flat = {"controller.name": ctrl}
            r.run_indices = {"J": 10.0 + seed, **({"J_applied": 12.0 + seed} if applied else {})}
            out.append(r)
        return out

    t = tables.run_level_table(loading.group(runs("actor_critic", True) + runs("pd", True)))
    assert t.columns[2:4] == ["J (27)", "J of τ applied"]
    assert [row[3] for row in t.rows] == ["12.5 ± 0.71"] * 2
    assert "compare J of τ applied" in t.note and "before the index existed" not in t.note
    # runs made before J_applied existed: their cell says so, the others' mean is unchanged
    t = tables.run_level_table(loading.group(runs("actor_critic", True) + runs("pd", False)))
    assert [row[3] for row in t.rows] == ["12.5 ± 0.71", "—"]
    assert "Runs made before the index existed have no J of τ applied (—)." in t.note


def _synthetic_run(T=20.0, w=(1.0, 0.0, 1.0), wa=None, w_star=(1.0, 0.0, 1.0), d_hat_gain=1.0, err=0.0,
                   observer=True):
    """A run whose signals are given in closed form: the weights constant, the errors `err`
    after 5 s, d = (sin t, cos t) and d̂ = d_hat_gain · d."""
    t = np.linspace(0.0, T, int(T / 0.01) + 1)
    late = np.where(t >= 5.0, err, 1.0)
    frame = {"t": t, "e_x": late, "e_y": 0.0 * t, "e_theta": 0.0 * t, "d_1": np.sin(t), "d_2": np.cos(t),
             "d_hat_1": d_hat_gain * np.sin(t), "d_hat_2": d_hat_gain * np.cos(t)}
    for k, vals in (("Wc", w), ("Wa", w if wa is None else wa)):
        frame.update({f"{k}_{i}": 0.0 * t + v for i, v in enumerate(vals)})
    r = loading.Run(path=Path("/x/run"), status="ok", controller="actor_critic", seed=0)
    r.signals, r.summary, r.flat = pd.DataFrame(frame), {"W_star": list(w_star), "t_end": T}, {
        "controller.observer": observer}
    return r


PAPER_W = claims.W_PAPER
CLAIM_CASES = [  # (claim, a run where it holds, one where it does not)
    ("weights_settle", dict(), dict(wa=(1.1, 0.0, 1.0))),
    ("weights_value", dict(w=PAPER_W), dict(w=tuple(1.1 * v for v in PAPER_W))),
    ("weights_optimal", dict(), dict(w=(1.1, 0.0, 1.0))),
    ("observer", dict(d_hat_gain=0.95), dict(d_hat_gain=0.5)),
    ("tracking_5s", dict(err=0.01), dict(err=0.1)),
    ("errors_to_zero", dict(err=0.005), dict(err=0.02)),
    ("pd_no_convergence", dict(err=0.02), dict(err=0.005)),
]


@pytest.mark.parametrize("key,holds,fails", CLAIM_CASES, ids=[c[0] for c in CLAIM_CASES])
def test_each_per_run_claim_separates_runs_where_it_holds_from_runs_where_it_does_not(key, holds, fails):
    """The criterion of every per-run claim of the paper, on runs with closed-form signals: true
    where the numbers meet it, false where they miss it, and not covered on a short horizon."""
    check = next(c for c in claims.CLAIMS if c.key == key).check
    assert check(_synthetic_run(**holds)).holds is True
    assert check(_synthetic_run(**fails)).holds is False
    with pytest.raises(claims.NotCovered):
        check(_synthetic_run(T=1.0, **holds))
    if key == "observer":
        with pytest.raises(claims.NotCovered, match="no observer"):
            check(_synthetic_run(observer=False))


@pytest.mark.parametrize("key", ["observer", "tracking_5s"])
def test_the_claims_after_5_s_need_one_period_of_the_disturbance_after_5_s(key):
    check = next(c for c in claims.CLAIMS if c.key == key).check
    with pytest.raises(claims.NotCovered, match="one period of the disturbance"):
        check(_synthetic_run(T=11.0, d_hat_gain=0.95, err=0.01))
    assert check(_synthetic_run(T=11.5, d_hat_gain=0.95, err=0.01)).holds is True


def test_weights_still_moving_are_not_where_they_converge():
    # the actor 3 % from the critic: both within 5 % of the paper's values, but not settled
    check = next(c for c in claims.CLAIMS if c.key == "weights_value").check
    c = check(_synthetic_run(w=PAPER_W, wa=tuple(1.03 * v for v in PAPER_W)))
    assert c.holds is False and "have not settled" in c.text
    # settled late (the actor joins the critic at 11.6 s, after the 2 s the paper says): their limit
    r = _synthetic_run(w=PAPER_W)
    early = r.signals["t"] < 11.6
    for i in range(3):
        r.signals.loc[early, f"Wa_{i}"] *= 1.5
    c = check(r)
    assert c.holds is True and "not settled" not in c.text, c.text
    settle = next(c for c in claims.CLAIMS if c.key == "weights_settle").check(r)
    assert settle.holds is False and "settled by t = 11.6 s" in settle.text, settle.text


def test_the_two_claims_on_the_settled_weights_need_the_same_horizon():
    # "the weights converge after 2 s ... to [2.28, -0.03, 20.84]": a run too short to see them
    # settle is too short to judge where they settle
    for key in ("weights_settle", "weights_value"):
        check = next(c for c in claims.CLAIMS if c.key == key).check
        with pytest.raises(claims.NotCovered, match="< 5 s"):
            check(_synthetic_run(T=3.0, w=PAPER_W))
        assert check(_synthetic_run(T=5.0, w=PAPER_W)).holds is True


def test_the_paper_scenario_names_every_key_that_changes_the_scenario():
    """A run with a perturbed start, another plant or reference is not the paper's scenario: its
    claims are 'not covered'.  Every plant, trajectory and initial-condition key of the config is
    either compared with the paper's value or listed here as one that leaves the scenario as it is."""
    flat = loading.flatten(_resolved(make_cfg()))
    same_scenario = {"plant.name", "plant.model", "plant.baumgarte", "plant.payload.known",  # the same physics
                     "trajectory.q_d0"}  # the paper leaves q_d(0) open (ERRATA); ours is the default
    shape_of_other_references = {k for k in flat if k.startswith("trajectory.")} - {
        "trajectory.name", "trajectory.v_r", "trajectory.w_r", "trajectory.q_d0"}
    keys = {k for k in flat if k.startswith(("plant.", "trajectory.", "sim.q0", "sim.eta0"))}
    missing = keys - set(claims.PAPER_SCENARIO) - same_scenario - shape_of_other_references
    assert not missing, missing
    assert claims.differences({"sim.q0_spread": (0.5, 0.0, 0.0)}, claims.PAPER_SCENARIO) == ["q0_spread=[0.5, 0.0, 0.0]"]
    assert claims.differences({"sim.q0_spread": (0.0, 0.0, 0.0)}, claims.PAPER_SCENARIO) == []


def _resolved(cfg):
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)


def test_a_run_directory_link_is_percent_encoded(tmp_path):
    from urllib.parse import unquote

    run_dir = tmp_path / "runs" / "run #1 %20?"
    run_dir.mkdir(parents=True)
    r = loading.Run(path=run_dir, status="ok", controller="pd", seed=0, run_id="run-1")
    t = tables.run_table([r], {}, tmp_path / "report")
    href = t.links[(0, 0)]
    assert "#" not in href and "?" not in href and " " not in href
    assert (tmp_path / "report" / unquote(href)).resolve() == run_dir.resolve()


def test_the_paths_figure_draws_every_seed_from_the_pose_it_started_at(report, tmp_path, monkeypatch):
    """overlay_paths: one panel per condition; in it the reference, and each seed's path from its
    own start (summary.json's q0, drawn in ±sim.q0_spread), on axes that hold every path."""
    from wmr_exp.report import figures, style

    out, _, _ = report
    assert "figures/overlay_paths.png" in (out / "index.html").read_text()
    assert "figures/overlay_paths.png" in (out / "report.md").read_text()
    for s in (0, 1, 2):
        run(make_cfg("controller=pd", f"seed={s}", "sim.T=1", "sim.q0_spread=[0.4,0.4,0.3]",
                     "logging.mcap=false"), tmp_path / f"{s}_pd")
    run(make_cfg("controller=lqr", "sim.T=1", "logging.mcap=false"), tmp_path / "3_lqr")
    _, conds = loading.load([tmp_path], log=io.StringIO())
    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(fig) or [])
    figures.fig_overlay_paths(Path("unused"), conds, figures.condition_colors(conds), ("png",))
    (fig,) = drawn
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.get_title()]
    assert [ax.get_title() for ax in panels] == [f"{c.label} (n={c.n})" for c in conds if c.n] == ["lqr (n=1)",
                                                                                                 "pd (n=3)"]
    for ax, c in zip(panels, [c for c in conds if c.n]):
        lines = ax.get_lines()
        assert len(lines) == 1 + 2 * c.n + 1  # reference, a path and a start per seed, reference start
        ref = c.included[0].signals
        np.testing.assert_array_equal(lines[0].get_xdata(), ref["x_d"])
        for k, r in enumerate(c.included):
            path, start = lines[1 + 2 * k], lines[2 + 2 * k]
            q0 = r.summary["q0"]
            assert path.get_xdata()[0] == start.get_xdata()[0] == q0[0]
            assert path.get_ydata()[0] == start.get_ydata()[0] == q0[1]
            x0, x1 = ax.get_xlim()
            y0, y1 = ax.get_ylim()
            assert x0 < np.min(path.get_xdata()) and np.max(path.get_xdata()) < x1
            assert y0 < np.min(path.get_ydata()) and np.max(path.get_ydata()) < y1
    pd_starts = {tuple(r.summary["q0"][:2]) for c in conds if c.controller == "pd" for r in c.included}
    assert len(pd_starts) == 3  # one draw per seed
    assert figures._wrap_label("lqr · disturbance=paper · trajectory=circle (n=6)", 34) == \
        "lqr · disturbance=paper\ntrajectory=circle (n=6)"


def test_the_weights_claim_says_why_the_weights_have_not_settled():
    """Ŵc and Ŵa each constant after 2 s but 40 % apart: the claim fails on the gap and says so
    (it said "not settled by the end", while both weights were within 2 % of their final values)."""
    import pandas as pd

    t = np.linspace(0.0, 6.0, 61)
    frame = pd.DataFrame({"t": t, **{f"Wc_{i}": np.full_like(t, 10.0) for i in range(3)},
                          **{f"Wa_{i}": np.full_like(t, 6.0) for i in range(3)}})
    run = types.SimpleNamespace(signals=frame, summary={"t_end": 6.0}, flat={"sim.T": 6.0})
    check = claims.weights_settle(run)
    assert not check.holds
    assert "Ŵc within 0.0% of its final value, Ŵa within 0.0%" in check.text
    assert check.text.endswith("not settled by the end: Ŵa and Ŵc still differ by more than 2 %")


def test_a_wrap_of_e_theta_is_a_gap_in_its_curve():
    from wmr_exp.report import figures

    y = np.array([3.0, 3.1, -3.1, -3.0, -2.0])
    got = figures._broken("e_theta", y)
    assert np.isnan(got[2]) and np.array_equal(np.delete(got, 2), np.delete(y, 2))
    assert np.array_equal(figures._broken("e_x", y), y)  # only the angle wraps


def test_paths_of_very_different_extents_get_axes_per_panel(monkeypatch):
    """Paths 2 m and 4 km across: each panel its own square box (shared axes flattened the small
    one to a dot); of similar extents: shared axes."""
    import pandas as pd

    from wmr_exp.report import figures, style

    def cond(label, scale):
        t = np.linspace(0.0, 1.0, 21)
        sig = pd.DataFrame({"t": t, "x": scale * t, "y": 0.1 * scale * t ** 2, "x_d": scale * t, "y_d": 0 * t})
        run = types.SimpleNamespace(signals=sig)
        return types.SimpleNamespace(label=label, controller="pd", n=1, included=[run], counted="n=1")

    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(fig) or [])
    for scales, shared in (((2.0, 4000.0), False), ((2.0, 3.0), True)):
        conds = [cond(f"c{s}", s) for s in scales]
        figures.fig_overlay_paths(Path("unused"), conds, {c.label: "#333333" for c in conds}, ("png",))
        a, b = [ax for ax in drawn[-1].axes if ax.get_visible() and ax.get_title()]
        assert (a.get_xlim() == b.get_xlim()) is shared
        if not shared:
            for ax, s in ((a, 2.0), (b, 4000.0)):
                (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
                assert x0 < 0 < s < x1 and x1 - x0 == pytest.approx(y1 - y0) == pytest.approx(1.1 * s)


def test_every_column_of_the_paths_grid_has_its_x_ticks_and_label(monkeypatch):
    """Four conditions in three columns: the second row has one panel, so the panels above its
    empty slots are their columns' lowest and carry the x ticks and label (they had none)."""
    import pandas as pd

    from wmr_exp.report import figures, style

    def cond(label):
        t = np.linspace(0.0, 1.0, 21)
        sig = pd.DataFrame({"t": t, "x": t, "y": 0.1 * t ** 2, "x_d": t, "y_d": 0 * t})
        return types.SimpleNamespace(label=label, controller="pd", n=1, included=[types.SimpleNamespace(signals=sig)],
                                     counted="n=1")

    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(fig) or [])
    conds = [cond(f"c{k}") for k in range(4)]
    figures.fig_overlay_paths(Path("unused"), conds, {c.label: "#333333" for c in conds}, ("png",))
    (fig,) = drawn
    fig.canvas.draw()
    panels = {ax.get_title(): ax for ax in fig.axes if ax.get_visible() and ax.get_title()}
    labelled = {t for t, ax in panels.items()
                if ax.get_xlabel() == "x [m]" and any(lb.get_visible() and lb.get_text() for lb in ax.get_xticklabels())}
    assert labelled == {"c1 (n=1)", "c2 (n=1)", "c3 (n=1)"}, labelled


def test_an_error_overlay_dominated_by_one_condition_goes_symlog(monkeypatch):
    """An ablation whose loop goes unstable (errors of hundreds of metres) flattened the other
    conditions to a line: such a panel is symmetric-log, linear within the typical peak; the
    others, and a report whose conditions are alike, stay linear."""
    import pandas as pd

    from wmr_exp.report import figures, style

    def cond(label, scale):
        t = np.linspace(0.0, 10.0, 201)
        e = np.exp(-t) * np.cos(3 * t)
        sig = pd.DataFrame({"t": t, "e_x": scale * e, "e_y": e, "e_theta": 0.5 * e, "e_v": e, "e_w": e})
        return types.SimpleNamespace(label=label, controller="actor_critic", n=1, counted="n=1",
                                     included=[types.SimpleNamespace(signals=sig)])

    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(
        [(ax.get_yscale(), [tx.get_text() for tx in ax.texts]) for ax in fig.axes]) or [])
    for scales in ((1.0, 1.5, 500.0), (1.0, 1.5, 2.0)):
        conds = [cond(f"c{k}", x) for k, x in enumerate(scales)]
        figures.fig_overlay_errors(Path("unused"), conds, {c.label: "#333333" for c in conds}, ("png",))
    (scale, note), *others = drawn[0]
    assert scale == "symlog" and note == ["symlog: linear within ±1.5"], (scale, note)
    assert all(sc == "linear" and not tx for sc, tx in others)
    assert all(sc == "linear" for sc, _ in drawn[1])


def test_runs_that_differ_only_in_an_unset_preset_variable_are_one_condition():
    """A preset's vars.q=5 (which sets Q = 5 I) beside plain runs with that Q: one condition,
    named by the variable; a variable set to two values keeps two conditions."""
    Q = ((5.0, 0.0), (0.0, 5.0))
    runs = [_run("lqr", 0, **{"vars.q": 5.0, "controller.Q": Q}), _run("lqr", 1, **{"vars.q": None, "controller.Q": Q}),
            _run("lqr", 0, **{"vars.q": 1.0, "controller.Q": ((1.0, 0.0), (0.0, 1.0))})]
    conds = loading.group(runs)
    assert [(c.label, c.n) for c in conds] == [("lqr · vars.q=1", 1), ("lqr · vars.q=5", 2)]
    two = [_run("lqr", 0, **{"vars.q": 5.0, "vars.x": 1.0}), _run("lqr", 1, **{"vars.q": 5.0, "vars.x": 2.0})]
    assert len(loading.group(two)) == 2


def test_the_paths_figure_draws_a_diverged_run_up_to_where_it_stopped(sweep, monkeypatch):
    from wmr_exp.report import figures, style

    _, conds = loading.load([sweep / "2_pd_s0", sweep / "3_pd_s1", sweep / "4_pd_s2"], log=io.StringIO())
    (c,) = conds
    (div,) = [r for r in c.runs if r.status == "diverged"]
    assert c.n == 2 and div.signals is not None and len(div.signals) > 1
    drawn = []
    monkeypatch.setattr(style, "save", lambda fig, stem, formats: drawn.append(fig) or [])
    figures.fig_overlay_paths(Path("unused"), conds, figures.condition_colors(conds), ("png",))
    ax = [a for a in drawn[0].axes if a.get_title()][0]
    lines = ax.get_lines()
    assert len(lines) == 1 + 2 * c.n + 3 + 1  # reference, the counted runs, the diverged one, reference start
    path, start, stop = lines[1 + 2 * c.n: 4 + 2 * c.n]
    np.testing.assert_array_equal(path.get_xdata(), div.signals["x"].to_numpy())
    assert path.get_linestyle() != "-" and stop.get_marker() == "x"
    assert stop.get_xdata()[0] == div.signals["x"].iloc[-1] and start.get_xdata()[0] == div.signals["x"].iloc[0]
    assert "diverged run" in [t.get_text() for t in drawn[0].legends[0].get_texts()][-1]


def test_vector_factors_order_conditions_by_value():
    runs = [_run("pd", 0, **{"sim.q0": q}) for q in ((1.0, 1.0, 10.0), (1.0, 1.0, 9.0), (1.0, 1.0, -3.1))]
    assert [c.label for c in loading.group(runs)] == ["pd · sim.q0=[1,1,-3.1]", "pd · sim.q0=[1,1,9]",
                                                      "pd · sim.q0=[1,1,10]"]  # as text, 10 came before 9


def test_path_panels_with_wrapped_titles_keep_the_x_label_on_the_figure(tmp_path):
    """Titles wrapped onto two lines ("actor_critic" over "exploration=False (n=1)", as in the
    ablation preset's report) took height the figure did not have: the bottom row's x label
    was cut at the image's edge."""
    import pandas as pd

    from wmr_exp.report import figures

    def cond(label, bend):
        t = np.linspace(0.0, 1.0, 41)
        sig = pd.DataFrame({"t": t, "x": 1.0 + 1.5 * t, "y": 1.0 + bend * np.sin(3 * t), "x_d": 1.15 * t ** 1.5,
                            "y_d": 0.8 * t ** 2})
        return types.SimpleNamespace(label=label, controller="actor_critic", n=1, counted="n=1",
                                     included=[types.SimpleNamespace(signals=sig)])

    conds = [cond("actor_critic", 0.4), *(cond(f"actor_critic · {k}=False", 0.4 + 0.2 * i)
                                           for i, k in enumerate(("exploration", "feedforward", "observer"))),
             cond("actor_critic · freeze=True", 1.1)]
    colors = figures.condition_colors(conds)
    assert figures.fig_overlay_paths(tmp_path / "paths", conds, colors, ("png",)) == ["paths.png"]
    assert not _cut(tmp_path / "paths.png")


def test_a_readers_reason_names_its_file_within_the_run(tmp_path):
    run_dir = tmp_path / ("7_controller=mlp_actor_critic,disturbance=random,seed=12,sim.T=20," + "x" * 60)
    exc = OSError(f"Could not open Parquet input source '{run_dir}/timeseries.parquet': Parquet magic bytes "
                  f"not found in footer.\nsecond line")
    got = loading._reason(exc, run_dir)
    assert got == "Could not open Parquet input source 'timeseries.parquet': Parquet magic bytes not found in footer."
    assert len(loading._reason(OSError("y" * 500), run_dir)) == 240 and loading._reason(OSError(), run_dir) == ""

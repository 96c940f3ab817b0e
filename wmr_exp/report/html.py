"""The report's pages: index.html (self-contained, offline, images by relative path), one page
per run with figures, and report.md with the same content."""

from __future__ import annotations

import dataclasses
import html
import os
from pathlib import Path

from ..metrics import ERRORS
from . import figures
from .figures import CAPTIONS
from .tables import ERROR_NAME, dir_href

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;max-width:1180px;margin:1.5em auto;
padding:0 1em;color:#222;line-height:1.4;font-size:15px}
h1{font-size:1.5em;margin-bottom:.2em} h2{font-size:1.2em;margin-top:1.8em;border-bottom:1px solid #ccc}
h3{font-size:1.05em}
table{border-collapse:collapse;margin:.6em 0;font-size:13px} th,td{padding:3px 8px;border-bottom:1px solid #e3e3e3;
text-align:left;vertical-align:top} th{border-bottom:2px solid #999;background:#fafafa} td.num{text-align:right;
font-variant-numeric:tabular-nums;white-space:nowrap}
td.v-reproduced,td.v-ok{color:#0a6b2d;font-weight:600} td.v-not-reproduced{color:#a61b1b;font-weight:600}
td.v-diverged,td.v-failed,td.v-interrupted,td.v-skipped{color:#a61b1b;font-weight:600} td.v-not-covered{color:#777;font-weight:600}
.note{color:#555;font-size:13px} .files{font-size:12px;color:#555}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(360px,1fr));gap:14px}
figure{margin:0} figure img{max-width:100%;height:auto;border:1px solid #eee} figcaption{font-size:12px;color:#444}
table.figs{table-layout:fixed;width:100%} table.figs td{border:none;padding:4px} table.figs img{width:100%;max-width:560px}
.wide{margin:.6em 0} .cross{display:grid;grid-template-columns:repeat(auto-fill,minmax(420px,1fr));gap:16px}
code{background:#f3f3f3;padding:0 3px}
"""


def esc(s) -> str:
    return html.escape(str(s))


def page(title: str, body: str) -> str:
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width,initial-scale=1">'
            f"<title>{esc(title)}</title><style>{CSS}</style></head><body>\n{body}\n</body></html>\n")


def rel(target: str, start: str) -> str:
    """Path of target relative to the folder start (both relative to the report root), '/'-separated."""
    return Path(os.path.relpath(target, start or ".")).as_posix()


def fig_html(files: list[str], folder: str, here: str, caption: str) -> str:
    png = next((f for f in files if f.endswith(".png")), None)
    if png is None:
        return ""
    vec = [f for f in files if not f.endswith(".png")]
    links = " ".join(f'<a href="{esc(rel(f"{folder}/{v}", here))}">{esc(v.rsplit(".", 1)[1].upper())}</a>' for v in vec)
    src = esc(rel(f"{folder}/{png}", here))
    return (f'<figure><a href="{src}"><img src="{src}" alt="{esc(caption)}" loading="lazy"></a>'
            f'<figcaption>{esc(caption)} {links}</figcaption></figure>')


def table_html(t, here: str) -> str:
    files = " · ".join(f'<a href="{esc(rel(f"tables/{t.name}.{x}", here))}">{x.upper()}</a>' for x in ("csv", "md", "tex"))
    note = f'<p class="note">{esc(t.note)}</p>' if t.note else ""
    body = t.html() if t.rows else ""  # e.g. every claim left out of the page: no empty header
    return f'{body}<p class="files">{esc(t.title)} — {files}</p>{note}'


def verdict_counts(t) -> str:
    v = [row[t.columns.index("verdict")] for row in t.rows]
    return ", ".join(f"{v.count(k)} {k}" for k in ("reproduced", "not reproduced", "not covered")) + f" (of {len(v)} checks)"


#: more "not covered" checks than this are left out of the page's claims table (they stay in
#: tables/claims.*): a sweep away from the paper's scenario has hundreds, which buried the page
PAGE_NOT_COVERED = 12


def claims_on_page(t):
    """The claims table as the pages show it: without its "not covered" rows when there are more
    than PAGE_NOT_COVERED of them, and a note saying so."""
    verdict = t.columns.index("verdict")
    left = [row for row in t.rows if row[verdict] == "not covered"]
    if len(left) <= PAGE_NOT_COVERED:
        return t
    note = (f"{len(left)} checks that these runs do not cover (another scenario, no such run, or too "
            f"short a horizon) are left out here; the table files list all {len(t.rows)}. ")
    return dataclasses.replace(t, rows=[row for row in t.rows if row[verdict] != "not covered"], links={},
                               note=note + t.note)


def _plain(s: str) -> str:
    return s.replace("$", "").replace("\\", "")


def fig12_caption(ctx) -> str:
    # conditions none of whose runs counts are in no figure: the caption names them
    gone = [f"{c.label} ({c.left_out})" for c in ctx.conds if c.runs and c.n == 0]
    tail = f" Not drawn, no run counted: {'; '.join(gone)}." if gone else ""
    if figures.many(ctx.conds):
        return ("ISE, ITSE, IAE, ITAE per error, one row per condition: the condition's mean over seeds "
                "divided by the best condition's mean in the same column (log colour scale; "
                f"{sum(c.n > 0 for c in ctx.conds)} conditions are too many for the paper's grouped bars)." + tail)
    return ("ISE, ITSE, IAE, ITAE per error; bars: mean over seeds, whiskers ±1 std, "
            "dots: seeds (cf. paper Fig. 12); n counts the seeds, and names the runs not counted." + tail)


VALUE_CAPTION = ("MLP learners: relative error of the value V̂ against the Riccati value eᵀPe on the "
                 "learner's box, median over seeds, band min–max.")


PATHS_CAPTION = ("Paths in the plane, one panel per condition: every seed's path and start, the reference "
                 "dashed (cf. paper Fig. 11).")


LEARNER_SIGNALS_NOTE = ("this run has no timeseries.parquet, and its signals.mcap was written before the MLP "
                        "learner's own signals (mlp_*) went into it: no Fig. 9 (learning)")


def overlay_note(ctx) -> str:
    """Why overlays are missing or incomplete ("" if none is): too many conditions for one
    figure; MLP runs without their learner's signals (read from signals.mcap)."""
    notes = []
    n = sum(c.n > 0 for c in ctx.conds)
    if n == 0:
        notes.append("No Fig. 12 and no overlaid curves: no run ended ok, so there is nothing to compare; "
                     "the run table says how each run ended, and the run pages show the curves of those that "
                     "diverged.")
    elif not ctx.cross["overlay_errors"]:
        what = ("error curves and paths" if ctx.cross.get("overlay_weights")
                else "error and weight curves and paths")
        notes.append(f"No overlaid {what}: {n} conditions, more than the {figures.MANY_CONDITIONS} one figure "
                     "can tell apart. The index tables and Fig. 12 compare them all; the run pages show each "
                     "condition's curves.")
    lost = sum(r.learner_signals_missing for c in ctx.conds for r in c.included)
    if lost:
        notes.append(f"{lost} MLP run{'s' if lost > 1 else ''} without the learner's own signals (mlp_*: no "
                     "timeseries.parquet, and a signals.mcap older than the /learner/mlp topic): not in the value "
                     "overlay, and no Fig. 9 on their pages.")
    return " ".join(notes)


#: The rows of the representative runs' grid: one figure key each, but Fig. 9, which is the
#: weights of a polynomial learner and the value error of an MLP learner (one per run at most).
FIGURE_ROWS = [keys for k in CAPTIONS if k != "fig9_learning"
               for keys in [("fig9_weights", "fig9_learning") if k == "fig9_weights" else (k,)]]


def _no_learning_figure(r) -> str:
    """Why run r has no Fig. 9 (the only figure a run can lack)."""
    if r.flat.get("controller.kind") == "mlp":
        return "no Fig. 9: the run's signals lack the MLP learner's own (mlp_*)"
    return "no Fig. 9: the controller has no learner"


def index_page(ctx) -> str:
    """ctx: the builder's context (see build.py)."""
    b = [f"<h1>{esc(ctx.title)}</h1>",
         f'<p class="note">{esc(ctx.subtitle)}</p>',
         "<h2>Paper vs reproduction</h2>",
         f"<p><b>{esc(verdict_counts(ctx.tables['claims']))}</b></p>",
         '<p class="note">Each quantitative claim of the paper, the criterion it is checked by, and what the '
         "runs in this report show. Thresholds are fixed in <code>wmr_exp/report/claims.py</code>.</p>",
         table_html(claims_on_page(ctx.tables["claims"]), ""),
         "<h2>Performance indices (Fig. 12)</h2>",
         # the heatmap of many conditions is wide (long row labels): the page's full width
         f'<div class="{"wide" if figures.many(ctx.conds) else "cross"}">'
         + fig_html(ctx.cross["fig12_indices"], "figures", "", fig12_caption(ctx)) + "</div>",
         table_html(ctx.tables["indices"], "")]
    if "run_indices" in ctx.tables:
        b.append(table_html(ctx.tables["run_indices"], ""))
    if "steady_state" in ctx.tables:
        b.append(table_html(ctx.tables["steady_state"], ""))
    b.append("<h2>Across runs</h2>")
    if overlay_note(ctx):
        b.append(f'<p class="note">{esc(overlay_note(ctx))}</p>')
    b.append('<div class="cross">')
    b.append(fig_html(ctx.cross["overlay_errors"], "figures", "",
                      "Tracking errors of every condition: median over seeds, band min–max."))
    if ctx.cross.get("overlay_weights"):
        b.append(fig_html(ctx.cross["overlay_weights"], "figures", "",
                          "Relative weight error to the Riccati optimum W* (log scale when it spans more than two decades, "
                          f"values below {figures.WEIGHT_ERROR_FLOOR:.0e} on that floor); dash-dot: where the paper's "
                          "reported final weights sit (when all conditions share one W*)."))
    if ctx.cross.get("overlay_value"):
        b.append(fig_html(ctx.cross["overlay_value"], "figures", "", VALUE_CAPTION))
    b.append("</div>")
    if ctx.cross.get("overlay_paths"):
        b.append('<div class="wide">' + fig_html(ctx.cross["overlay_paths"], "figures", "", PATHS_CAPTION) + "</div>")
    if "convergence" in ctx.tables:
        b.append("<h3>Learner convergence</h3>" + table_html(ctx.tables["convergence"], ""))
    if "optimality" in ctx.tables:
        b.append("<h3>Learned value and policy against the optimum</h3>" + table_html(ctx.tables["optimality"], ""))
    for param, files in ctx.cross.get("sweeps", {}).items():
        b.append(f"<h3>Indices against {esc(param)}</h3>")
        b.append(fig_html(files, "figures", "", f"Each index of each error against {param}; mean ± std over seeds."))
    b.append("<h2>Representative runs (Figs. 4–11)</h2>")
    b.append(f'<p class="note">{esc(ctx.representative_note)}</p>')
    feat = ctx.featured
    if feat:
        head = "".join(f"<th>{esc(c.label)}<br><span class='note'>seed {esc(ctx.rep[c.label].seed)} — "
                       f"<a href=\"{esc(ctx.pages[ctx.rep[c.label].run_id])}\">run page</a></span></th>" for c in feat)
        rows = []
        for keys in FIGURE_ROWS:
            runs = [ctx.rep[c.label] for c in feat]
            found = [next((k for k in keys if ctx.run_figs[r.run_id].get(k)), None) for r in runs]
            if not any(found):
                continue
            cells = []
            for r, key in zip(runs, found):
                cells.append("<td>" + (fig_html(ctx.run_figs[r.run_id][key], f"figures/runs/{r.run_id}", "",
                                                _plain(CAPTIONS[key])) if key else
                                       f'<span class="note">{esc(_no_learning_figure(r))}</span>') + "</td>")
            rows.append("<tr>" + "".join(cells) + "</tr>")
        b.append(f'<table class="figs"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}</tbody></table>')
    others = [c for c in ctx.conds if c.n > 0 and c not in feat]
    if others:
        b.append("<h3>Other conditions</h3><ul>" + "".join(
            f'<li><a href="{esc(ctx.pages[ctx.rep[c.label].run_id])}">{esc(c.label)}</a> (n={c.n}, representative '
            f"seed {esc(ctx.rep[c.label].seed)})</li>" for c in others) + "</ul>")
    b.append("<h2>Runs</h2>")
    b.append(table_html(ctx.tables["runs"], ""))
    b.append(f'<p class="note">{esc(ctx.footer)}</p>')
    return page(ctx.title, "\n".join(b))


def run_page(ctx, run) -> str:
    here = "runs"
    s = run.summary
    meta = [("run directory", str(Path(run.path).resolve())), ("condition", run.condition), ("seed", run.seed),
            ("status", run.status + (f" — {run.reason}" if run.reason else "")),
            ("overrides", " ".join(run.overrides) or "—"), ("signals read from", run.signal_source),
            ("t_end [s]", _num(s.get("t_end"))), ("wall time [s]", _num(s.get("wall_time")))]
    b = [f'<p><a href="../index.html">← report</a></p><h1>{esc(run.run_id)}</h1>', "<table>"]
    b += [f"<tr><th>{esc(k)}</th><td>{esc(v)}</td></tr>" if k != "run directory" else
          f'<tr><th>{esc(k)}</th><td><a href="{esc(dir_href(run.path, ctx.root and ctx.root / here))}">{esc(v)}</a></td></tr>'
          for k, v in meta]
    b.append("</table>")
    if run.metrics is not None:
        m = run.metrics
        b.append("<h2>Indices</h2><table><thead><tr><th>error</th>" + "".join(f"<th>{c}</th>" for c in m.columns)
                 + "</tr></thead><tbody>")
        b += ["<tr><td>" + esc(ERROR_NAME[e]) + "</td>" + "".join(f'<td class="num">{m.loc[e, c]:.4g}</td>' for c in m.columns)
              + "</tr>" for e in ERRORS]
        b.append("</tbody></table>")
    if run.is_learner:
        b.append(f"<p>Ŵc(T) = {esc(_vec(s.get('Wc')))}, Ŵa(T) = {esc(_vec(s.get('Wa')))}, "
                 f"W* = {esc(_vec(s.get('W_star')))}</p>")
    figs = ctx.run_figs.get(run.run_id, {})
    b.append('<h2>Figures</h2>')
    if run.learner_signals_missing:
        b.append(f'<p class="note">{esc(LEARNER_SIGNALS_NOTE[0].upper() + LEARNER_SIGNALS_NOTE[1:])}.</p>')
    b.append('<div class="grid">')
    b += [fig_html(files, f"figures/runs/{run.run_id}", here, _plain(CAPTIONS[k])) for k, files in figs.items()]
    b.append("</div>")
    return page(f"{run.run_id} — {ctx.title}", "\n".join(b))


def _num(x):
    return "—" if x is None else f"{x:.4g}"


def _vec(v):
    if v is None:
        return "—"
    big = max((abs(x) for x in v), default=0.0)
    return "[" + ", ".join(f"{(0.0 if abs(x) < 1e-12 * big else x):.4g}" for x in v) + "]"


def markdown(ctx) -> str:
    def fig(files, folder, caption):
        png = next((f for f in files if f.endswith(".png")), None)
        return f"![{caption}]({folder}/{png})\n\n*{caption}*\n" if png else ""

    def tab(t):
        # the note once, under the caption
        return (f"{t.markdown(note=False) if t.rows else ''}\n*{t.title}* — [CSV](tables/{t.name}.csv) · [MD](tables/{t.name}.md) · "
                f"[TeX](tables/{t.name}.tex)\n\n" + (f"{t.note}\n" if t.note else ""))

    out = [f"# {ctx.title}\n", f"{ctx.subtitle}\n", "## Paper vs reproduction\n", f"**{verdict_counts(ctx.tables['claims'])}**\n", tab(claims_on_page(ctx.tables["claims"])),
           "## Performance indices (Fig. 12)\n",
           fig(ctx.cross["fig12_indices"], "figures", fig12_caption(ctx)),
           tab(ctx.tables["indices"]), tab(ctx.tables["run_indices"]) if "run_indices" in ctx.tables else "",
           tab(ctx.tables["steady_state"]) if "steady_state" in ctx.tables else "",
           "## Across runs\n",
           overlay_note(ctx) + "\n" if overlay_note(ctx) else "",
           fig(ctx.cross["overlay_errors"], "figures", "Tracking errors, median over seeds, band min–max")]
    if ctx.cross.get("overlay_weights"):
        out.append(fig(ctx.cross["overlay_weights"], "figures", "Relative weight error to W*"))
    if ctx.cross.get("overlay_value"):
        out.append(fig(ctx.cross["overlay_value"], "figures", VALUE_CAPTION))
    if ctx.cross.get("overlay_paths"):
        out.append(fig(ctx.cross["overlay_paths"], "figures", PATHS_CAPTION))
    if "convergence" in ctx.tables:
        out += ["### Learner convergence\n", tab(ctx.tables["convergence"])]
    if "optimality" in ctx.tables:
        out += ["### Learned value and policy against the optimum\n", tab(ctx.tables["optimality"])]
    for param, files in ctx.cross.get("sweeps", {}).items():
        out.append(fig(files, "figures", f"Indices against {param}"))
    out += ["## Representative runs (Figs. 4–11)\n", ctx.representative_note + "\n"]
    for c in ctx.featured:
        r = ctx.rep[c.label]
        out.append(f"### {c.label} — seed {r.seed} ([run page]({ctx.pages[r.run_id]}))\n")
        for key, cap in CAPTIONS.items():
            files = ctx.run_figs[r.run_id].get(key)
            if files:
                out.append(fig(files, f"figures/runs/{r.run_id}", _plain(cap)))
    others = [c for c in ctx.conds if c.n > 0 and c not in ctx.featured]
    if others:  # as the HTML page lists them
        out += ["### Other conditions\n", "".join(
            f"- [{c.label}]({ctx.pages[ctx.rep[c.label].run_id]}) (n={c.n}, representative seed {ctx.rep[c.label].seed})\n"
            for c in others)]
    out += ["## Runs\n", tab(ctx.tables["runs"]), ctx.footer + "\n"]
    return "\n".join(out)

"""The report's tables, each written as CSV (full precision, tidy), Markdown and LaTeX (booktabs).

A :class:`Table` holds display cells (strings) for Markdown, LaTeX and HTML, and a DataFrame
with the numbers for CSV.
"""

from __future__ import annotations

import html as _html
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pandas as pd
from scipy.special import stdtrit  # Student-t quantile; lighter to import than scipy.stats

from ..metrics import ERRORS, INDICES
from ..rundir import atomic_write_text
from .claims import W_PAPER

ERROR_NAME = {"e_x": "e_x", "e_y": "e_y", "e_theta": "e_θ", "e_v": "e_v", "e_w": "e_ω"}
ERROR_TEX = {"e_x": "$e_x$", "e_y": "$e_y$", "e_θ": r"$e_\theta$", "e_v": "$e_v$", "e_ω": r"$e_\omega$"}


@dataclass
class Table:
    name: str
    title: str
    columns: list[str]
    rows: list[list[str]]
    data: pd.DataFrame
    align: str = ""  # one of l/r per column
    latex_spec: str = ""  # LaTeX column spec when it differs from align (e.g. p{} for long text)
    note: str = ""
    links: dict = field(default_factory=dict)  # (row, col) -> href, HTML only

    def __post_init__(self):
        if not self.align:
            self.align = "l" * len(self.columns)

    # ---- writers -------------------------------------------------------------------------
    def markdown(self, *, note: bool = True) -> str:
        """The table in Markdown, followed by its note (``note=False``: without it, for a page
        that places the note itself)."""
        def cell(s):
            return str(s).replace("|", "\\|").replace("\n", " ")

        out = ["| " + " | ".join(cell(c) for c in self.columns) + " |",
               "|" + "|".join("---:" if a == "r" else ":---" for a in self.align) + "|"]
        out += ["| " + " | ".join(cell(c) for c in row) + " |" for row in self.rows]
        # the note travels with the table (a copied table keeps its caveats)
        return "\n".join(out) + "\n" + (f"\n{self.note}\n" if self.note and note else "")

    def latex(self) -> str:
        lines = [f"% {self.title}", *([f"% {' '.join(self.note.split())}"] if self.note else []),
                 "% requires \\usepackage{booktabs}",
                 f"\\begin{{tabular}}{{{self.latex_spec or self.align}}}", "\\toprule",
                 " & ".join(latex_escape(c) for c in self.columns) + " \\\\", "\\midrule"]
        lines += [" & ".join(latex_escape(c) for c in row) + " \\\\" for row in self.rows]
        lines += ["\\bottomrule", "\\end{tabular}"]
        return "\n".join(lines) + "\n"

    def html(self) -> str:
        esc = _html.escape
        head = "".join(f"<th>{esc(c)}</th>" for c in self.columns)
        body = []
        for i, row in enumerate(self.rows):
            cells = []
            for j, (c, a) in enumerate(zip(row, self.align)):
                text = esc(str(c))
                href = self.links.get((i, j))
                if href:
                    text = f'<a href="{esc(href)}">{text}</a>'
                cls = ' class="num"' if a == "r" else ""
                if self.columns[j] in ("verdict", "status"):
                    cls = f' class="v-{esc(str(c).replace(" ", "-"))}"'
                cells.append(f"<td{cls}>{text}</td>")
            body.append("<tr>" + "".join(cells) + "</tr>")
        return f'<table id="t-{esc(self.name)}"><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>'

    def write(self, folder: Path) -> list[str]:
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(folder / f"{self.name}.csv", self.data.to_csv(index=False, float_format="%.17g"))
        atomic_write_text(folder / f"{self.name}.md", self.markdown())
        atomic_write_text(folder / f"{self.name}.tex", self.latex())
        return [f"{self.name}.csv", f"{self.name}.md", f"{self.name}.tex"]


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
_LATEX_UNICODE = {"±": r"$\pm$", "·": r"$\cdot$", "≤": r"$\le$", "≥": r"$\ge$", "→": r"$\to$", "−": "-",
                  "–": "--", "‖": r"$\|$", "Ŵ": r"$\hat W$", "θ": r"$\theta$", "ω": r"$\omega$",
                  "Γ": r"$\Gamma$", "λ": r"$\lambda$", "τ": r"$\tau$", "η": r"$\eta$", "Ξ": r"$\Xi$",
                  "*": r"$^*$", "…": r"\ldots{}", "²": r"$^2$", "√": r"$\surd$", "≈": r"$\approx$",
                  "×": r"$\times$", "∞": r"$\infty$", "d̂": r"$\hat d$", "π": r"$\pi$", "—": "---",
                  "δ": r"$\delta$", "σ": r"$\sigma$", "κ": r"$\kappa$", "β": r"$\beta$", "Φ": r"$\Phi$",
                  "∈": r"$\in$", "≠": r"$\ne$", "μ": r"$\mu$", "³": r"$^3$", "∫": r"$\int$", "ᵀ": r"$^\top$",
                  "Σ": r"$\Sigma$", "Δ": r"$\Delta$", "Ŵc": r"$\hat W_c$", "Ŵa": r"$\hat W_a$",
                  # text-mode | < > print as other glyphs in LaTeX's default font encoding
                  "|": r"$|$", "<": r"$<$", ">": r"$>$", "ξ": r"$\xi$", "½": r"$\frac{1}{2}$", "η̇": r"$\dot\eta$",
                  "’": "'", "‘": "`", "“": "``", "”": "''", "ρ": r"$\rho$", "ψ": r"$\psi$", "φ": r"$\varphi$",
                  "ζ": r"$\zeta$", "α": r"$\alpha$", "ε": r"$\varepsilon$", "∂": r"$\partial$", "∇": r"$\nabla$"}
_LATEX_TOKENS = ("d̂", "Ŵc", "Ŵa", "η̇")  # several characters, one symbol


_COMBINING = {"\u0302": r"\hat", "\u0307": r"\dot", "\u0303": r"\tilde", "\u0304": r"\bar"}
_ACCENTED = re.compile(f"[^\\x00][{''.join(_COMBINING)}]")  # a letter and its combining accent


def _accented(part: str) -> str:
    """A letter with a combining accent (V̂ is V and U+0302) as one math symbol."""
    base = _LATEX_UNICODE.get(part[0], part[0])
    return f"${_COMBINING[part[1]]}{{{base.strip('$')}}}$"


def latex_escape(s) -> str:
    s = str(s)
    if s in ERROR_TEX:
        return ERROR_TEX[s]
    for k in _LATEX_TOKENS:
        s = s.replace(k, "\x00" + k + "\x00")
    s = _ACCENTED.sub(lambda m: "\x00" + m.group(0) + "\x00", s)
    out = []
    for part in s.split("\x00"):
        if part in _LATEX_UNICODE:
            out.append(_LATEX_UNICODE[part])
            continue
        if len(part) == 2 and part[1] in _COMBINING:
            out.append(_accented(part))
            continue
        out.append("".join(_LATEX_SPECIAL.get(ch, _LATEX_UNICODE.get(ch, ch)) for ch in part))
    return re.sub(r"(?<!\\)\$\$", "", "".join(out))  # merge adjacent math: $a$$b$ -> $ab$


def fmt(x, digits: int = 3) -> str:
    """A number with `digits` significant figures; plain notation within 1e-3..1e5."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    x = float(x)
    if x == 0:
        return "0"
    if 1e-3 <= abs(x) < 1e5:
        d = max(digits - 1 - int(math.floor(math.log10(abs(x)))), 0)
        return f"{x:.{d}f}"
    return f"{x:.{digits - 1}e}"


def mean_spread(v: np.ndarray) -> dict:
    """Mean, sample std, 95 % t-interval, min, max of values over seeds."""
    v = np.asarray(v, float)
    n = len(v)
    m = float(v.mean()) if n else math.nan
    s = float(v.std(ddof=1)) if n > 1 else math.nan
    if n > 1 and s <= 1e-12 * max(abs(m), 1e-300):
        s = 0.0  # identical seeds: rounding noise is not spread
    half = float(stdtrit(n - 1, 0.975) * s / math.sqrt(n)) if n > 1 else math.nan
    return {"n": n, "mean": m, "std": s, "ci95_lo": m - half, "ci95_hi": m + half,
            "min": float(v.min()) if n else math.nan, "max": float(v.max()) if n else math.nan}


def pm(d: dict) -> str:
    if d["n"] == 0:
        return "—"
    if d["n"] == 1 or not math.isfinite(d["std"]):
        return fmt(d["mean"])
    return f"{fmt(d['mean'])} ± {fmt(d['std'], 2)}"


def count_cell(c) -> str:
    """A table's n: the seeds counted, and the runs of the condition that are not ("3 (+1 diverged)")."""
    return f"{c.n} (+{c.left_out})" if c.left_out else str(c.n)


# ---- the index table -------------------------------------------------------------------------
def index_table(conds) -> Table:
    """Performance indices (38)-(41): per condition and error, mean ± std over the included seeds."""
    data, rows = [], []
    for c in conds:
        if not c.runs:
            continue
        excl = len(c.runs) - c.n
        # a condition none of whose runs counts keeps its rows (no values): a comparison must
        # not lose a controller because every run of it diverged
        count = count_cell(c)
        for e in ERRORS:
            row = [ERROR_NAME[e], c.label, count]
            for idx in INDICES:
                d = mean_spread([r.metrics.loc[e, idx] for r in c.included])
                data.append({"condition": c.label, "controller": c.controller, "error": e, "index": idx,
                             **d, "n_excluded": excl, "seeds": " ".join(str(r.seed) for r in c.included)})
                row.append(pm(d))
            rows.append(row)
    order = list(ERROR_NAME.values())
    rows.sort(key=lambda r: order.index(r[0]))  # grouped by error, conditions in their order
    alike = [c.label for c in conds if c.n > 1 and
             all(np.array_equal(r.metrics[list(INDICES)].to_numpy(), c.included[0].metrics[list(INDICES)].to_numpy())
                 for r in c.included)]
    extra = (f" The seeds of {', '.join(alike)} gave identical indices (nothing in those runs draws on the "
             "seed), so their spread is 0." if alike else "")
    return Table("indices", "Performance indices (38)-(41), mean ± std over seeds (n = seeds counted)",
                 ["error", "condition", "n", *INDICES], rows, pd.DataFrame(data), align="llr" + "r" * len(INDICES),
                 note="Mean ± sample standard deviation over the seeds of each condition; diverged, failed, "
                      "interrupted and duplicate runs are not counted, and n says how many there were, e.g. "
                      "'3 (+1 diverged)'; a condition none of whose runs counts has its rows without values "
                      "(see the run table). tables/indices.csv adds the 95 % "
                      "t-interval, min and max. Units, with u the error's (e_x, e_y: m; e_θ: rad; e_v: m/s; "
                      "e_ω: rad/s): ISE u² s, ITSE u² s², IAE u s, ITAE u s²." + extra + horizon_note(conds, "ISE, ITSE, IAE and ITAE"))


# ---- steady state -------------------------------------------------------------------------------
STEADY_UNITS = {"e_x": "m", "e_y": "m", "e_theta": "rad", "e_v": "m/s", "e_w": "rad/s"}


def steady_state_table(conds) -> Table | None:
    """The steady-state RMS error (metrics.csv's rms_ss: the last quarter of each run) per condition
    and error: the median over seeds and the worst seed, by name.  Means hide a learner that fails
    on a few seeds (a robot spinning, 2 m off the reference, in a run that ends ok); the worst
    seed shows it, and says which run to look at."""
    rows, data = [], []
    for c in conds:
        if c.n == 0 or not all("rms_ss" in r.metrics.columns for r in c.included):
            continue
        row = [c.label, count_cell(c)]
        for e in ERRORS:
            v = np.array([r.metrics.loc[e, "rms_ss"] for r in c.included], float)
            k = int(np.nanargmax(v)) if np.isfinite(v).any() else 0
            worst = c.included[k]
            d = {"median": float(np.nanmedian(v)) if np.isfinite(v).any() else math.nan,
                 "max": float(v[k]), "worst_seed": worst.seed,
                 "worst_run": str(Path(worst.path).resolve()),  # its directory, as runs.csv's path
                 **mean_spread(v)}
            data.append({"condition": c.label, "controller": c.controller, "error": e, **d})
            same = c.n == 1 or d["std"] == 0.0  # identical seeds: no worst one to name
            row.append(fmt(d["median"]) if same else f"{fmt(d['median'])} (max {fmt(d['max'])}, seed {worst.seed})")
        rows.append(row)
    if not rows:
        return None
    return Table("steady_state", "Steady-state RMS error over the last quarter of each run: median over seeds "
                 "(worst seed)", ["condition", "n", *[f"{ERROR_NAME[e]} [{STEADY_UNITS[e]}]" for e in ERRORS]],
                 rows, pd.DataFrame(data), align="lr" + "r" * len(ERRORS),
                 note="rms_ss of metrics.csv, √(∫ e² dt / (T/4)) over [3T/4, T], runs with status ok. A run "
                      "ends ok when its numerics do not diverge, also when it does not track: the worst seed "
                      "shows such runs (e_θ is wrapped to [−π, π): a robot that spins shows in e_x, e_y and e_v). "
                      "tables/steady_state.csv adds the mean, std, min and the worst run's directory.")


# ---- run-level indices --------------------------------------------------------------------------
RUN_LEVEL_COLUMNS = {"J": "J (27)", "J_applied": "J of τ applied", "effort": "effort ∫τᵀτ dt [N² m² s]", "chattering": "chattering Σ|Δτ| [N m]",
                     "peak_tau": "peak |τ| [N m]", "saturated_fraction": "saturated share"}


def run_level_table(conds) -> Table | None:
    """The run-level indices of metrics.csv (cost (27), effort, chattering, peak torque) per condition."""
    keys = [k for k in RUN_LEVEL_COLUMNS if any(k in r.run_indices for c in conds for r in c.included)]
    if not keys:
        return None
    rows, data = [], []
    for c in conds:
        if c.n == 0:
            continue
        row = [c.label, count_cell(c)]
        for k in keys:
            # NaN: not available for that run (J_applied of a run from before it existed)
            d = mean_spread([r.run_indices[k] for r in c.included
                             if k in r.run_indices and not math.isnan(r.run_indices[k])])
            data.append({"condition": c.label, "controller": c.controller, "index": k, **d})
            row.append(pm(d))
        rows.append(row)
    note = ("J: the paper's cost (27) accumulated over the run, with the run's own Q, R. It prices only "
            "the optimal-control torque τ_o, which is PD's whole torque but leaves out the observer's, "
            "feedforward and probing torques of the other controllers: between controllers, compare "
            "J of τ applied, the same cost of the applied torques. Effort, chattering and peak of the applied "
            "torques over the whole run, its first instants included: a start-up spike (the learners' "
            "first milliseconds) can make most of them, and Fig. 10 marks it where its axis leaves it out; "
            "from metrics.csv.")
    weights: dict = {}
    for c in conds:
        if c.n:
            weights.setdefault((_weights(c.flat.get("controller.Q")), _weights(c.flat.get("controller.R"))),
                               []).append(c.label)
    if len(weights) > 1:  # e.g. a sweep over Q, R: a lower J may only be a cheaper cost
        note += (f" These conditions use {len(weights)} different cost weights (Q, R): J compares only between "
                 "conditions with the same Q, R.")
        if len(weights) <= 4:
            note += " " + "; ".join(f"Q = {q}, R = {r}: {', '.join(labels)}" for (q, r), labels in weights.items()) + "."
    note += horizon_note(conds, "J, effort and chattering")
    if "J_applied" in keys and any("J_applied" not in r.run_indices or math.isnan(r.run_indices["J_applied"])
                                   for c in conds for r in c.included):
        note += " Runs made before the index existed have no J of τ applied (—)."
    return Table("run_indices", "Run-level indices, mean ± std over seeds", ["condition", "n",
                 *[RUN_LEVEL_COLUMNS[k] for k in keys]], rows, pd.DataFrame(data), align="lr" + "r" * len(keys),
                 note=note)


def horizon_note(conds, what: str) -> str:
    """A caveat when the counted conditions ran for different horizons (sim.T): integrals over
    the run grow with it ("" when they share one)."""
    horizons: dict[str, list[str]] = {}
    for c in conds:
        if c.n:
            T = c.flat.get("sim.T")
            horizons.setdefault(f"{float(T):g}" if isinstance(T, (int, float)) else str(T), []).append(c.label)
    if len(horizons) < 2:
        return ""
    listed = "; ".join(f"T = {t} s: {', '.join(labels)}" for t, labels in horizons.items()) if len(conds) <= 6 else \
        ", ".join(f"{t} s" for t in horizons)
    return (f" The conditions ran for {len(horizons)} different horizons sim.T ({listed}): {what} integrate over "
            "the run, so compare them only between conditions of one horizon.")


def _weights(v) -> str:
    """A cost weight (flattened config: nested tuples) as one comparable text."""
    if isinstance(v, (tuple, list)):
        return "[" + ",".join(_weights(x) for x in v) + "]"
    return f"{float(v):.12g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)


# ---- learner convergence -----------------------------------------------------------------------
def _settle_time(t, w, tol):
    """First time after which ‖w(t) − w(T)‖ ≤ tol·‖w(T)‖ holds to the end."""
    dev = np.linalg.norm(w - w[-1], axis=1) / max(np.linalg.norm(w[-1]), 1e-12)
    bad = np.nonzero(dev > tol)[0]
    return float(t[0]) if bad.size == 0 else (float(t[bad[-1] + 1]) if bad[-1] + 1 < len(t) else math.nan)


def _reach_time(t, err, tol):
    bad = np.nonzero(err > tol)[0]
    return float(t[0]) if bad.size == 0 else (float(t[bad[-1] + 1]) if bad[-1] + 1 < len(t) else math.nan)


def convergence_rows(run) -> dict:
    """Convergence metrics of one learner run (from summary Wc/Wa/W_star, times from signals)."""
    s, f = run.summary, run.signals
    w_star = np.asarray(s["W_star"], float)
    wc = np.asarray(s.get("Wc") or f[["Wc_0", "Wc_1", "Wc_2"]].iloc[-1], float)
    wa = np.asarray(s.get("Wa") or f[["Wa_0", "Wa_1", "Wa_2"]].iloc[-1], float)
    nrm = np.linalg.norm
    t = f["t"].to_numpy()
    Wc = f[["Wc_0", "Wc_1", "Wc_2"]].to_numpy()
    Wa = f[["Wa_0", "Wa_1", "Wa_2"]].to_numpy()
    rc = nrm(Wc - w_star, axis=1) / nrm(w_star)
    gam = [f[k].iloc[-1] for k in ("Gamma_00", "Gamma_11", "Gamma_22") if k in f]
    return {
        "run": run.run_id, "condition": run.condition, "seed": run.seed,
        "Wc_T": wc.tolist(), "Wa_T": wa.tolist(), "W_star": w_star.tolist(),
        "rel_err_critic": float(nrm(wc - w_star) / nrm(w_star)),
        "rel_err_actor": float(nrm(wa - w_star) / nrm(w_star)),
        "actor_critic_gap": float(nrm(wa - wc) / max(nrm(wc), 1e-12)),
        "rel_err_critic_vs_paper": float(nrm(wc - np.asarray(W_PAPER)) / nrm(np.asarray(W_PAPER))),
        "t_settle_critic": _settle_time(t, Wc, 0.02),
        "t_settle_actor": _settle_time(t, Wa, 0.02),
        "t_within_5pct_of_W_star": _reach_time(t, rc, 0.05),
        "min_diag_Gamma_T": float(min(gam)) if gam else math.nan,
    }


def _vec(v):
    v = np.asarray(v, float)
    v = np.where(np.abs(v) < 1e-12 * max(np.abs(v).max(), 1e-300), 0.0, v)  # rounding noise of exact zeros
    return "[" + ", ".join(fmt(x) for x in v) + "]"


def convergence_table(conds) -> Table | None:
    per_run = [convergence_rows(r) for c in conds for r in c.included if r.is_learner]
    if not per_run:
        return None
    df = pd.DataFrame(per_run)
    rows = []
    for c in conds:
        sub = df[df["condition"] == c.label]
        if sub.empty:
            continue
        def col(k):
            return pm(mean_spread(sub[k].to_numpy()))

        def times(k):
            v = sub[k].to_numpy()
            never = int(np.isnan(v).sum())
            base = pm(mean_spread(v[~np.isnan(v)])) if never < len(v) else "never"
            return base + (f" ({never} never)" if 0 < never < len(v) else "")

        wc_mean = np.mean(np.array(sub["Wc_T"].tolist()), axis=0)
        count = count_cell(c) if len(sub) == c.n else str(len(sub))
        rows.append([c.label, count, _vec(wc_mean), _vec(sub["W_star"].iloc[0]),
                     col("rel_err_critic"), col("rel_err_actor"), col("actor_critic_gap"),
                     col("rel_err_critic_vs_paper"), times("t_settle_critic"), times("t_within_5pct_of_W_star"),
                     col("min_diag_Gamma_T")])
    for k in ("Wc_T", "Wa_T", "W_star"):
        for i in range(3):
            df[f"{k}_{i}"] = [v[i] for v in df[k]]
        del df[k]
    return Table("convergence", "Learner convergence at the end of each run",
                 ["condition", "n", "Ŵc(T)", "W*", "‖Ŵc−W*‖/‖W*‖", "‖Ŵa−W*‖/‖W*‖", "‖Ŵa−Ŵc‖/‖Ŵc‖",
                  "‖Ŵc−W_paper‖/‖W_paper‖", "t settle Ŵc [s]", "t to 5 % of W* [s]", "min diag Γ(T)"],
                 rows, df, align="lrll" + "r" * 7,
                 note="Ŵc(T): mean over seeds. W*: the Riccati optimum of the nominal velocity-error system "
                      "(ERRATA); W_paper = [2.28, −0.03, 20.84], the paper's reported final weights. "
                      "t settle: from then on the weights stay within 2 % of their final value; "
                      "t to 5 % of W*: from then on ‖Ŵc−W*‖ ≤ 5 % ‖W*‖ ('never' if not by the end). "
                      "min diag Γ(T): a collapsed gain matrix means the critic has stopped learning.")


#: summary.json["convergence"] keys of the value/policy table, with their column headers
OPTIMALITY_COLUMNS = {"V_err": "‖V̂−V*‖/‖V*‖", "K_err": "‖K̂−K‖/‖K‖ actor", "K_greedy_err": "‖K̂−K‖/‖K‖ greedy",
                      "hjb_residual": "HJB residual", "t_W_5pct": "t to 5 % [s]"}


def optimality_table(conds) -> Table | None:
    """How close every learner (polynomial and MLP) ends to the optimum of its nominal system,
    as value, policy gain and HJB residual (wmr_exp/convergence.py): the one comparison that
    the polynomial weights' table cannot make for the MLP learner."""
    rows, data = [], []
    for c in conds:
        per_run = [r.summary.get("convergence") or {} for r in c.included]
        if not per_run or all(p.get("V_err") is None for p in per_run):
            continue  # no learner (or runs from before these metrics)
        cells = [c.label, count_cell(c)]
        for k in OPTIMALITY_COLUMNS:
            v = np.array([math.nan if p.get(k) is None else float(p[k]) for p in per_run])
            d = mean_spread(v[~np.isnan(v)])
            never = int(np.isnan(v).sum())
            cell = pm(d) if d["n"] else "never" if k == "t_W_5pct" else "—"
            if k == "t_W_5pct" and 0 < never < len(v):
                cell += f" ({never} never)"
            cells.append(cell)
            data.append({"condition": c.label, "controller": c.controller, "metric": k, **d})
        rows.append(cells)
    if not rows:
        return None
    return Table("optimality", "Learned value and policy against the optimum, at the end of each run, mean ± std "
                 "over seeds", ["condition", "n", *OPTIMALITY_COLUMNS.values()], rows, pd.DataFrame(data),
                 align="lr" + "r" * len(OPTIMALITY_COLUMNS),
                 note="Against the Riccati optimum V* = eᵀPe, τ_o* = −K e of the run's nominal velocity-error "
                      "system, on a 21×21 grid of the (e_v, e_w) box the run visited (README, Convergence "
                      "metrics). Actor: the gain of the applied policy τ̂_o (polynomial: exact; MLP: least-squares "
                      "linear fit on the grid); greedy: the critic's greedy policy −½R⁻¹gᵀ∇V̂. HJB residual: its "
                      "RMS on the grid over the RMS running cost eᵀQe (0 at the optimum). t to 5 %: from then on "
                      "the polynomial critic's weights stay within 5 % of W*, the MLP's value error on its box "
                      "within 5 % ('never' if not by the end).")


# ---- the run table -------------------------------------------------------------------------------
def dir_href(path, where: Path | None) -> str:
    """A link to a run directory from the folder ``where`` (a page's): relative, so the report
    and its runs can move together; percent-encoded (a directory name may hold '#', '?' or '%')."""
    target = Path(path).resolve()
    if where is None:
        return target.as_uri()
    return quote(Path(os.path.relpath(target, Path(where).resolve())).as_posix() + "/")


def run_table(runs, pages: dict[str, str], root: Path | None = None) -> Table:
    """Every run, linked to its page or (without one) to its directory: relative to the report's
    folder ``root`` (where the table is shown), so the report and its runs can move together."""
    rows, data, links = [], [], {}
    for i, r in enumerate(runs):
        included = "yes" if r.included else "no"
        why = "; ".join(w for w in (r.reason if r.status != "ok" else "", r.note) if w)
        rows.append([r.run_id, r.condition or "—", "—" if r.seed is None else str(r.seed), r.status,
                     included, fmt(r.summary.get("t_end")) if r.summary.get("t_end") is not None else "—",
                     fmt(r.summary.get("wall_time"), 2) if r.summary.get("wall_time") is not None else "—",
                     r.signal_source or "—", why])
        data.append({"run": r.run_id, "path": str(Path(r.path).resolve()), "condition": r.condition,
                     "controller": r.controller, "seed": r.seed, "status": r.status, "included": r.included,
                     "t_end": r.summary.get("t_end"), "wall_time": r.summary.get("wall_time"),
                     "signals": r.signal_source, "reason": why,
                     "overrides": " ".join(r.overrides)})
        # its page (which links the directory), or the directory itself
        links[(i, 0)] = quote(pages[r.run_id]) if r.run_id in pages else dir_href(r.path, root)
    return Table("runs", "Every run found, with its status",
                 ["run", "condition", "seed", "status", "in means", "t_end [s]", "wall [s]", "signals", "reason / note"],
                 rows, pd.DataFrame(data), align="llrllrrll", links=links,
                 note="Only runs with status ok enter means and spreads; diverged, failed and interrupted runs "
                      "are listed here and excluded; skipped runs could not be read (reason given).")

"""The report's figures: per-run figures after the paper's Figs. 4-11 and cross-run figures
(Fig. 12's index comparison, overlaid error and weight curves, indices against a swept parameter).

Every function draws one figure, saves it in the requested formats and returns the file names.
"""

from __future__ import annotations

import collections
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib import colors as mcolors
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator, NullFormatter, NullLocator

from ..metrics import ERRORS, INDICES
from . import style
from .claims import W_PAPER

UNIT = {"x": "m", "y": "m", "theta": "rad", "v": "m/s", "w": "rad/s",
        "e_x": "m", "e_y": "m", "e_theta": "rad", "e_v": "m/s", "e_w": "rad/s"}
TEX = {"x": "x", "y": "y", "theta": r"\theta", "v": "v", "w": r"\omega",
       "e_x": "e_x", "e_y": "e_y", "e_theta": r"e_\theta", "e_v": "e_v", "e_w": r"e_\omega"}


def ylabel(name: str) -> str:
    return f"${TEX[name]}$ [{UNIT[name]}]"


def _t_axis(axes, t):
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].set_xlim(t[0], t[-1])


#: legend rows the figures' heights allow for; each row beyond them makes the figure taller
LEGEND_ROWS, LEGEND_ROW_IN = 3, 0.17
#: characters of a label that fit a legend column of a one-column figure, per column
LABEL_CHARS = 56


def _legend_top(fig, handles, labels=None, ncol=None):
    """The legend above the axes.  Long labels get fewer columns, and a legend of many rows (a
    sweep of many conditions) makes the figure taller instead of squeezing the axes away."""
    labels = labels if labels is not None else [h.get_label() for h in handles]
    ncol = ncol or len(handles)
    longest = max((len(str(x)) for x in labels), default=0)
    while ncol > 1 and longest * ncol > LABEL_CHARS * fig.get_figwidth() / style.COLUMN:
        ncol -= 1
    fig.legend(handles, labels, loc="outside upper center", ncol=ncol,
               columnspacing=1.2, handletextpad=0.5, borderaxespad=0.1)
    rows = -(-len(handles) // ncol)
    if rows > LEGEND_ROWS:
        fig.set_figheight(fig.get_figheight() + (rows - LEGEND_ROWS) * LEGEND_ROW_IN)


def _robust_ylim(ax, *series, q=0.5, pad=0.08):
    """Limit the y axis to the q..100-q percentile band (with padding) when a short spike would
    otherwise flatten the rest; returns True when data were clipped."""
    y = np.concatenate([np.asarray(s, float)[np.isfinite(s)] for s in series])
    if y.size == 0:
        return False
    lo_all, hi_all = y.min(), y.max()
    lo, hi = np.percentile(y, [q, 100 - q])
    span = max(hi - lo, 1e-12)
    if (hi_all - lo_all) > 3.0 * span:
        ax.set_ylim(lo - pad * span, hi + pad * span)
        return True
    return False


# ---- per-run figures (paper Figs. 4-11) ---------------------------------------------------------
def _tracking(stem, frame, color, pairs, formats, height, labels=("robot", "reference")):
    t = frame["t"].to_numpy()
    fig, axes = style.figure(height, nrows=len(pairs))
    for ax, (sig, ref) in zip(axes[:, 0], pairs):
        ax.plot(t, frame[ref], **style.REFERENCE, label=labels[1])
        ax.plot(t, frame[sig], color=color, label=labels[0])
        ax.set_ylabel(ylabel(sig))
    _t_axis(axes, t)
    h = [Line2D([], [], color=color, label=labels[0]), Line2D([], [], **style.REFERENCE, label=labels[1])]
    _legend_top(fig, h)
    return style.save(fig, stem, formats)


@style.styled
def fig_pose(stem, frame, color, formats):
    """Fig. 4: position and orientation vs the reference."""
    return _tracking(stem, frame, color, [("x", "x_d"), ("y", "y_d"), ("theta", "theta_d")], formats, 3.3)


@style.styled
def fig_velocity(stem, frame, color, formats):
    """Fig. 5: linear and angular velocity vs the desired velocities (15)."""
    return _tracking(stem, frame, color, [("v", "v_d"), ("w", "w_d")], formats, 2.4,
                     labels=("robot", "desired (15)"))


def _broken(name, y):
    """e_θ (wrapped to [−π, π)) with a gap where it wraps, so the wrap is not drawn as a stroke
    across the panel; other signals as they are."""
    y = np.asarray(y, dtype=float)
    if name != "e_theta" or len(y) < 2:
        return y
    y = y.copy()
    y[1:][np.abs(np.diff(y)) > np.pi] = np.nan
    return y


def _errors(stem, frame, color, names, formats, height):
    t = frame["t"].to_numpy()
    fig, axes = style.figure(height, nrows=len(names))
    for ax, n in zip(axes[:, 0], names):
        ax.axhline(0.0, color="0.5", linewidth=0.6)
        ax.plot(t, _broken(n, frame[n]), color=color)
        ax.set_ylabel(ylabel(n))
    _t_axis(axes, t)
    return style.save(fig, stem, formats)


@style.styled
def fig_pose_errors(stem, frame, color, formats):
    """Fig. 6: pose tracking errors (13)."""
    return _errors(stem, frame, color, ["e_x", "e_y", "e_theta"], formats, 3.1)


@style.styled
def fig_velocity_errors(stem, frame, color, formats):
    """Fig. 7: velocity tracking errors e_η = η − η_d."""
    return _errors(stem, frame, color, ["e_v", "e_w"], formats, 2.2)


@style.styled
def fig_disturbance(stem, frame, color, formats, *, observer: bool):
    """Fig. 8: the matched disturbance d = M̄⁻¹τ̄_d and the observer's estimate d̂; under a model
    mismatch also the lumped disturbance η̇ − ḡ τ that d̂ estimates (it holds the model error)."""
    t = frame["t"].to_numpy()
    fig, axes = style.figure(2.4, nrows=2)
    # runs written before the signal existed have no d_lumped; an exact model makes it d
    lumped = all(f"d_lumped_{i}" in frame for i in (1, 2)) and observer and max(
        float(np.nanmax(np.abs(frame[f"d_lumped_{i}"] - frame[f"d_{i}"]), initial=0.0))
        - 0.01 * float(np.nanmax(np.abs(frame[f"d_{i}"]), initial=0.0)) for i in (1, 2)) > 0.0
    for ax, i, unit in zip(axes[:, 0], (1, 2), ("m/s²", "rad/s²")):
        ax.plot(t, frame[f"d_{i}"], **style.REFERENCE)
        if lumped:
            ax.plot(t, frame[f"d_lumped_{i}"], **style.PAPER)
        if observer:
            ax.plot(t, frame[f"d_hat_{i}"], color=color)
        ax.set_ylabel(f"$d_{i}$ [{unit}]")
    _t_axis(axes, t)
    h = [Line2D([], [], **style.REFERENCE, label="true $d$")]
    if lumped:
        h.append(Line2D([], [], **style.PAPER, label=r"lumped $\dot\eta - \bar g\,\tau$ (what $\hat d$ estimates)"))
    if observer:
        h.append(Line2D([], [], color=color, label=r"estimate $\hat d$ (18)"))
    else:
        h.append(Line2D([], [], color="none", label="(no observer in this run)"))
    _legend_top(fig, h)
    return style.save(fig, stem, formats)


@style.styled
def fig_weights(stem, frame, color, formats, *, w_star):
    """Fig. 9: critic and actor weights, with the Riccati optimum W* and the paper's values."""
    t = frame["t"].to_numpy()
    fig, axes = style.figure(3.3, nrows=3)
    light = style.shades(color, 3)[2]
    for i, ax in enumerate(axes[:, 0]):
        if w_star is not None:
            ax.axhline(w_star[i], **style.OPTIMUM)
        ax.axhline(W_PAPER[i], **style.PAPER)
        ax.plot(t, frame[f"Wa_{i}"], color=light, linewidth=1.6)
        ax.plot(t, frame[f"Wc_{i}"], color=color, linewidth=0.9)
        ax.set_ylabel(rf"$W_{i + 1}$ [–]")
    _t_axis(axes, t)
    h = [Line2D([], [], color=color, linewidth=0.9, label=r"critic $\hat W_c$"),
         Line2D([], [], color=light, linewidth=1.6, label=r"actor $\hat W_a$"),
         Line2D([], [], **style.OPTIMUM, label=r"optimum $W^*$"),
         Line2D([], [], **style.PAPER, label="paper's final")]
    _legend_top(fig, h, ncol=2)
    return style.save(fig, stem, formats)


@style.styled
def fig_mlp_learning(stem, frame, color, formats):
    """Fig. 9 for the MLP learner (no weights comparable with W*): the value error against the
    Riccati value on the learner's box, the critic loss, and the HJB residual at the live state."""
    t = frame["t"].to_numpy()
    fig, axes = style.figure(3.3, nrows=3)
    v = frame["mlp_V_err"].to_numpy()
    m = np.isfinite(v)  # evaluated every few ticks
    axes[0, 0].plot(t[m], v[m], color=color, marker=".", markersize=2.5, linewidth=0.9)
    axes[0, 0].set_ylabel(r"$\hat V$ error [–]")
    axes[1, 0].plot(t, frame["mlp_loss_critic"], color=color, linewidth=0.8)
    axes[1, 0].set_ylabel("critic loss")
    axes[2, 0].plot(t, np.abs(frame["mlp_delta"].to_numpy()), color=color, linewidth=0.6)
    axes[2, 0].set_ylabel(r"$|\delta|$ at $e(t)$")
    for ax in axes[:, 0]:
        _log_if_wide(ax, decades=1.0)
    _t_axis(axes, t)
    return style.save(fig, stem, formats)


APPLIED = dict(color="0.15", linewidth=0.8, linestyle=(0, (3, 1.5)))


@style.styled
def fig_torques(stem, frame, color, formats, *, t_explore: float | None):
    """Fig. 10: wheel torques, with the exploration window (37) shaded; with actuator limits
    (a saturated plant) also the applied torque, where it ever differs from the command."""
    t = frame["t"].to_numpy()
    fig, axes = style.figure(2.4, nrows=2)
    clipped = False
    applied = all(f"tau_applied_{i}" in frame for i in (1, 2)) and any(
        np.nanmax(np.abs(frame[f"tau_{i}"] - frame[f"tau_applied_{i}"]), initial=0.0) > 0.0 for i in (1, 2))
    for ax, i, name in zip(axes[:, 0], (1, 2), ("r", "l")):
        if t_explore:
            ax.axvspan(t[0], min(t_explore, t[-1]), **style.EXPLORE)
        ax.plot(t, frame[f"tau_{i}"], color=color, linewidth=0.8)
        if applied:
            ax.plot(t, frame[f"tau_applied_{i}"], **APPLIED)
        ax.set_ylabel(rf"$\tau_{name}$ [N m]")
        if _robust_ylim(ax, frame[f"tau_{i}"]):
            clipped = True
            _mark_off_scale(ax, t, frame[f"tau_{i}"].to_numpy(), "N m")
    _t_axis(axes, t)
    h = [Line2D([], [], color=color, label=r"commanded wheel torque $\tau$")]
    if applied:
        h.append(Line2D([], [], **APPLIED, label="applied (actuator limit)"))
    if t_explore:
        h.append(Patch(facecolor=style.EXPLORE["color"], alpha=style.EXPLORE["alpha"], label="exploration (37)"))
    _legend_top(fig, h)
    if clipped:
        # above the axes, where the layout leaves room (at the figure's foot it overlapped "t [s]")
        axes[0, 0].set_title("y range clipped to the 0.5–99.5 % band; ▲▼ off-scale samples", loc="right",
                             fontsize=6, color="0.4", pad=2)
    return style.save(fig, stem, formats)


def _mark_off_scale(ax, t, y, unit):
    """Samples beyond a clipped y range as markers on its edge, and the extreme's value: the
    run's peak and effort indices count a start-up spike that the clipped axis would hide."""
    lo, hi = ax.get_ylim()
    ok = np.isfinite(y)
    above, below = ok & (y > hi), ok & (y < lo)
    edge = dict(clip_on=False, markersize=3, linestyle="none", color="0.25", zorder=5)
    if above.any():
        ax.plot(t[above], np.full(int(above.sum()), hi), marker="^", **edge)
    if below.any():
        ax.plot(t[below], np.full(int(below.sum()), lo), marker="v", **edge)
    k = int(np.nanargmax(np.where(ok, np.abs(y), -np.inf)))
    ax.text(0.99, 0.96, f"off scale: peak {y[k]:.3g} {unit} at t = {t[k]:.3g} s", transform=ax.transAxes,
            ha="right", va="top", fontsize=6, color="0.25",
            bbox=dict(facecolor="white", edgecolor="none", alpha=0.8, pad=1.0))


@style.styled
def fig_path(stem, frame, color, formats):
    """Fig. 11: the 2-D path with start, end and the reference."""
    fig, axes = style.figure(3.0, sharex=False)
    ax = axes[0, 0]
    ax.plot(frame["x_d"], frame["y_d"], **style.REFERENCE, label="reference")
    ax.plot(frame["x"], frame["y"], color=color, label="robot")
    ax.plot(frame["x"].iloc[0], frame["y"].iloc[0], "o", color=color, markersize=4, label="start")
    ax.plot(frame["x"].iloc[-1], frame["y"].iloc[-1], "s", color=color, markersize=4, label="end")
    ax.plot(frame["x_d"].iloc[0], frame["y_d"].iloc[0], "o", mfc="white", mec="0.15", markersize=4,
            label="reference start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    h, lab = ax.get_legend_handles_labels()
    _legend_top(fig, h, lab, ncol=3)
    return style.save(fig, stem, formats)


def run_figures(outdir: Path, run, frame, color, formats) -> dict[str, list[str]]:
    """Figs. 4-11 of one run, as {figure key: [file names]} (weights only for learners)."""
    outdir.mkdir(parents=True, exist_ok=True)
    cfg = run.flat
    t_explore = cfg.get("controller.t_explore") if cfg.get("controller.exploration") else None
    out = {
        "fig4_pose": fig_pose(outdir / "fig4_pose", frame, color, formats),
        "fig5_velocity": fig_velocity(outdir / "fig5_velocity", frame, color, formats),
        "fig6_pose_errors": fig_pose_errors(outdir / "fig6_pose_errors", frame, color, formats),
        "fig7_velocity_errors": fig_velocity_errors(outdir / "fig7_velocity_errors", frame, color, formats),
        "fig8_disturbance": fig_disturbance(outdir / "fig8_disturbance", frame, color, formats,
                                            observer=bool(cfg.get("controller.observer", True))),
    }
    if run.is_learner:
        out["fig9_weights"] = fig_weights(outdir / "fig9_weights", frame, color, formats,
                                          w_star=run.summary.get("W_star"))
    elif "mlp_V_err" in frame:
        out["fig9_learning"] = fig_mlp_learning(outdir / "fig9_learning", frame, color, formats)
    out["fig10_torques"] = fig_torques(outdir / "fig10_torques", frame, color, formats, t_explore=t_explore)
    out["fig11_path"] = fig_path(outdir / "fig11_path", frame, color, formats)
    return out


CAPTIONS = {
    "fig4_pose": "Pose $x, y, \\theta$ against the reference (cf. paper Fig. 4).",
    "fig5_velocity": "Velocities $v, \\omega$ against the desired velocities of (15) (cf. Fig. 5).",
    "fig6_pose_errors": "Pose tracking errors (13) (cf. Fig. 6).",
    "fig7_velocity_errors": "Velocity tracking errors (cf. Fig. 7).",
    "fig8_disturbance": "Matched disturbance $d$ and its estimate (cf. Fig. 8); under plant mismatch the "
                        "estimate also holds the model error $(g - \\hat g)\\tau$.",
    "fig9_weights": "Critic and actor weights; dotted: Riccati optimum W*; dash-dot: the paper's reported "
                    "final weights (cf. Fig. 9).",
    "fig9_learning": "The MLP learner: relative error ‖V̂ − eᵀPe‖/‖eᵀPe‖ of its value against the Riccati "
                     "value on its box (every 20 ticks), its critic loss mean (δ/ρ)², and the HJB residual |δ| "
                     "at the live state (cf. Fig. 9).",
    "fig10_torques": "Wheel torques (cf. Fig. 10); shaded, where the run probes: the exploration window (37).",
    "fig11_path": "Path in the plane (cf. Fig. 11).",
}


# ---- cross-run figures -----------------------------------------------------------------------------
#: above this many conditions Fig. 12 is a grid (one row per condition) instead of grouped bars,
#: and the overlays are left out: at 24 conditions Fig. 12 had 24 shaded bars per group and a
#: legend half its height, and the overlays 24 curves per panel
MANY_CONDITIONS = 12


def many(conds) -> bool:
    """Does a report of these conditions get the many-condition figures?"""
    return sum(c.n > 0 for c in conds) > MANY_CONDITIONS


def _cond_handles(conds, colors, n=True):
    return [Patch(facecolor=colors[c.label], label=f"{c.label} ({c.counted})" if n else c.label) for c in conds]


@style.styled
def fig_indices(stem, conds, colors, formats):
    """Fig. 12: the four indices per error, one bar per condition: mean over seeds, whiskers ±1 std
    (shown for n ≥ 2), seeds as dots."""
    conds = [c for c in conds if c.n > 0]
    if len(conds) > MANY_CONDITIONS:
        return _indices_grid(stem, conds, colors, formats)
    fig, axes = style.figure(0.95 * len(INDICES) + 0.5, nrows=len(INDICES), sharex=True)
    k = len(conds)
    width = 0.8 / max(k, 1)
    x = np.arange(len(ERRORS))
    for ax, idx in zip(axes[:, 0], INDICES):
        allv = []
        for j, c in enumerate(conds):
            vals = np.array([[r.metrics.loc[e, idx] for e in ERRORS] for r in c.included])
            mean = vals.mean(axis=0)
            std = vals.std(axis=0, ddof=1) if len(vals) > 1 else None
            pos = x - 0.4 + width * (j + 0.5)
            ax.bar(pos, mean, width * 0.92, color=colors[c.label], yerr=std, ecolor="0.2",
                   error_kw=dict(linewidth=0.6, capsize=1.5), zorder=2)
            if len(vals) > 1:
                ax.plot(np.repeat(pos[None, :], len(vals), 0).ravel(), vals.ravel(), ".", color="0.1",
                        markersize=1.5, zorder=3)
            allv.append(vals.ravel())
        v = np.concatenate(allv)
        v = v[v > 0]
        log = bool(v.size and v.max() / v.min() > 30)
        if log:
            _log(ax)
        # said in the label: panels of one figure may differ in scale
        ax.set_ylabel(f"{idx} (log)" if log else idx)
        ax.grid(axis="x", visible=False)
    axes[-1, 0].set_xticks(x, [f"${TEX[e]}$" for e in ERRORS])
    _legend_top(fig, _cond_handles(conds, colors), ncol=min(k, 2))
    return style.save(fig, stem, formats)


#: the grid's colour scale ends at this many times the best mean (darker cells are clipped)
GRID_DECADES = 3
#: height of a grid row [in]: the condition labels' font size plus a little air
GRID_ROW_IN = 0.115


#: the grid's columns, (index, error), grouped by index as the paper's Fig. 12
GRID_COLUMNS = [(idx, e) for idx in INDICES for e in ERRORS]


def grid_values(conds) -> np.ndarray:
    """log10(mean over seeds / smallest mean of the column), (conditions, GRID_COLUMNS): 0 for
    the best condition of each column; NaN where a ratio is undefined (a column of zeros)."""
    M = np.array([[np.mean([r.metrics.loc[e, idx] for r in c.included]) for idx, e in GRID_COLUMNS]
                  for c in conds])
    with np.errstate(invalid="ignore", divide="ignore"):
        best = np.nanmin(np.where(M > 0, M, np.nan), axis=0)
        rel = np.log10(M / best)
    rel[~np.isfinite(rel)] = np.nan
    return rel


def _indices_grid(stem, conds, colors, formats):
    """Fig. 12 for many conditions: one row per condition, one column per (index, error); a
    cell's colour is the condition's mean over seeds divided by the best (smallest) mean of its
    column, on a log scale, so a column shows which conditions win on that index and a row
    where a condition loses.  The strip left of the grid is the conditions' colours."""
    cols = GRID_COLUMNS
    rel = grid_values(conds)
    k = len(conds)
    fig, axes = style.figure(1.35 + GRID_ROW_IN * k, width=style.PAGE, ncols=2, sharex=False, sharey=True,
                             gridspec_kw={"width_ratios": [1, 4 * len(cols)]})
    key, ax = axes[0]
    key.imshow(np.array([[mcolors.to_rgb(colors[c.label])] for c in conds]), aspect="auto",
               interpolation="nearest")
    key.set_xticks([])
    key.set_yticks(range(k), [c.label + (f" ({c.counted})" if c.n > 1 or c.left_out else "") for c in conds],
                   fontsize=5.5)
    # the colour scale spans what the data span (up to GRID_DECADES): conditions within a few
    # per cent of each other would all look "best" on a fixed 1-1000x scale
    worst = float(np.nanmax(rel)) if np.isfinite(rel).any() else 0.0
    top = min(max(worst, np.log10(1.05)), GRID_DECADES)
    im = ax.imshow(np.clip(rel, 0, top), cmap="viridis_r", vmin=0, vmax=top, aspect="auto",
                   interpolation="nearest")
    ax.set_xticks(range(len(cols)), [f"${TEX[e]}$" for _, e in cols], fontsize=6)
    ax.xaxis.tick_top()
    for a in (key, ax):
        a.tick_params(length=0)
        a.grid(False)
        for side in a.spines.values():
            side.set_visible(False)
    ax.tick_params(axis="y", labelleft=False)
    for g in range(1, len(INDICES)):
        ax.axvline(g * len(ERRORS) - 0.5, color="white", linewidth=1.5)
    for g, idx in enumerate(INDICES):
        ax.annotate(idx, ((g + 0.5) * len(ERRORS) - 0.5, 1.0), xycoords=("data", "axes fraction"),
                    xytext=(0, 14), textcoords="offset points", ha="center", va="bottom", fontsize=7)
    cb = fig.colorbar(im, ax=ax, location="bottom", shrink=0.5, aspect=40, pad=0.01)
    ratios = [1.0]  # ticks at least a sixth of the bar apart
    for r in ([10.0 ** d for d in range(1, GRID_DECADES + 1)] if top >= 1.0 else
              (1.02, 1.05, 1.1, 1.2, 1.5, 2.0, 3.0, 5.0)):
        if np.log10(r) <= top + 1e-12 and np.log10(r / ratios[-1]) >= top / 6:
            ratios.append(r)
    labels = ["1× (best)"] + [f"{r:g}×" for r in ratios[1:]]
    if worst > top:  # clipped: the end of the bar stands for everything beyond
        if np.log10(ratios[-1]) < top - 1e-12:
            ratios.append(10.0 ** top)
            labels.append("")
        labels[-1] = f"≥{ratios[-1]:g}×"
    cb.set_ticks(np.log10(ratios), labels=labels)
    cb.set_label("mean over seeds / best condition's mean, per column", fontsize=6)
    cb.ax.tick_params(labelsize=6)
    return style.save(fig, stem, formats)


def _stack(cond, name):
    """Signals `name` of a condition's included runs on the first run's grid, (n_runs, n_t)."""
    runs = cond.included
    t = runs[0].signals["t"].to_numpy()
    ys = [np.interp(t, r.signals["t"].to_numpy(), r.signals[name].to_numpy()) for r in runs]
    return t, np.array(ys)


@style.styled
def fig_overlay_errors(stem, conds, colors, formats):
    """Tracking errors of every condition overlaid: median over seeds, band min..max (none for
    more than MANY_CONDITIONS conditions)."""
    shown = [c for c in conds if c.n > 0]
    if len(shown) > MANY_CONDITIONS:
        return []
    conds, dash = shown, _dashes(shown, conds)
    fig, axes = style.figure(4.6, nrows=len(ERRORS))
    for ax, e in zip(axes[:, 0], ERRORS):
        ax.axhline(0.0, color="0.5", linewidth=0.6)
        peaks = []
        for c in conds:
            t, ys = _stack(c, e)
            if len(ys) > 1:
                ax.fill_between(t, ys.min(0), ys.max(0), color=colors[c.label], alpha=0.25, linewidth=0)
            ax.plot(t, _broken(e, np.median(ys, 0)), color=colors[c.label], linestyle=dash[c.label])
            finite = np.abs(ys[np.isfinite(ys)])
            peaks.append(float(finite.max()) if finite.size else 0.0)
        ax.set_ylabel(ylabel(e))
        _symlog_if_one_dominates(ax, peaks)
    t_end = max(c.included[0].signals["t"].iloc[-1] for c in conds)
    axes[0, 0].set_xlim(0, t_end)
    axes[-1, 0].set_xlabel("t [s]")
    _legend_top(fig, [Line2D([], [], color=colors[c.label], linestyle=dash[c.label], label=f"{c.label} ({c.counted})")
                      for c in conds], ncol=min(len(conds), 2))
    return style.save(fig, stem, formats)


#: a condition whose errors peak this many times the conditions' median peak puts its panel on
#: a symmetric log scale (an ablation that destabilizes the loop flattened the others to a line)
DOMINANT_PEAK = 20.0


def _symlog_if_one_dominates(ax, peaks) -> None:
    """Symmetric log y scale, linear within ± the conditions' median peak, when one condition's
    errors peak DOMINANT_PEAK times above it; tagged above the panel as the sweep panels' log."""
    peaks = [p for p in peaks if p > 0]
    if len(peaks) < 2:
        return
    typical = float(np.median(peaks))
    if max(peaks) > DOMINANT_PEAK * typical:
        ax.set_yscale("symlog", linthresh=typical, linscale=1.0)
        # 0 and at most two decades each side, all above the linear part (Matplotlib's own
        # ticks crowded the linear part with 10⁻¹, 10⁰ and 0 on top of each other)
        lo, hi = int(np.ceil(np.log10(typical))), int(np.ceil(np.log10(max(peaks))))
        step = max(1, -(-(hi - lo + 1) // 2))
        decades = [10.0 ** d for d in range(hi, lo - 1, -step)][::-1]
        ax.set_yticks([-d for d in decades[::-1]] + [0.0] + decades)
        ax.yaxis.set_minor_locator(NullLocator())
        ax.text(0.0, 1.02, f"symlog: linear within ±{typical:.2g}", transform=ax.transAxes, ha="left",
                va="bottom", fontsize=6, color="0.4")


def _wrap_label(label: str, width: int) -> str:
    """A condition label on lines of at most ``width`` characters, broken between its factors
    (" · "); a single factor longer than that keeps its line."""
    lines: list[str] = []
    for part in label.split(" · "):
        if lines and len(lines[-1]) + 3 + len(part) <= width:
            lines[-1] += " · " + part
        else:
            lines.append(part)
    return "\n".join(lines)


def _diverged(c) -> list:
    """A condition's diverged runs that have signals to draw (not one whose seed also ran ok
    there, which a tighter guard stopped: loading.group)."""
    return [r for r in getattr(c, "runs", []) if r.status == "diverged" and not r.duplicate
            and r.signals is not None and len(r.signals)]


def _finite_span(series) -> tuple[float, float]:
    """(min, max) of the finite values of several series ((0, 1) if there are none)."""
    v = np.concatenate([np.asarray(x, dtype=float) for x in series])
    v = v[np.isfinite(v)]
    return (float(v.min()), float(v.max())) if v.size else (0.0, 1.0)


@style.styled
def fig_overlay_paths(stem, conds, colors, formats):
    """The paths in the plane, one panel per condition (up to MANY_CONDITIONS): every seed's path
    (thin), its start (dot) and the condition's reference (dashed), on shared axes, so a spread
    of initial poses (sim.q0_spread) and how the paths from each converge to the reference can
    be compared across conditions."""
    shown = [c for c in conds if c.n > 0]
    if not shown or len(shown) > MANY_CONDITIONS:
        return []
    ncols = min(len(shown), 3)
    nrows = -(-len(shown) // ncols)
    width = style.COLUMN if ncols == 1 else style.PAGE * ncols / 3
    def box(cs):
        xs = [v for c in cs for r in c.included for v in (r.signals["x"], r.signals["x_d"])]
        ys = [v for c in cs for r in c.included for v in (r.signals["y"], r.signals["y_d"])]
        return (*_finite_span(xs), *_finite_span(ys))

    # shared axes: one equal-aspect box around every panel's data (datalim would need unshared
    # axes), and a figure as tall as that box needs (the layout does not resize for the aspect);
    # each panel its own square box when the paths' extents are more than 10x apart (a 4 km line
    # beside a 2 m figure eight flattened the eight to a dot)
    sizes = [max(b[1] - b[0], b[3] - b[2], 1e-9) for b in (box([c]) for c in shown)]
    shared = max(sizes) <= 10.0 * min(sizes)
    x0, x1, y0, y1 = box(shown)
    pad = 0.05 * max(x1 - x0, y1 - y0, 1e-9)
    x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
    aspect = min(3.0, max(0.3, (y1 - y0) / (x1 - x0))) if shared else 1.0
    panel = width / ncols - (0.2 if shared else 0.45)  # in: a panel's axes box, beside its tick labels
    titles = [_wrap_label(f"{c.label} ({c.counted})", 34 if ncols > 1 else 60) for c in shown]
    # a title wrapped onto more lines takes its row that much more height (7 pt lines: ~0.12 in),
    # or the layout squeezes the bottom row's x label off the figure
    extra = sum(0.12 * (max(t.count("\n") for t in titles[r * ncols:(r + 1) * ncols])) for r in range(nrows))
    fig, axes = style.figure(0.8 + nrows * (panel * aspect + 0.3) + extra, width=width, nrows=nrows, ncols=ncols,
                             sharex=shared, sharey=shared)
    for ax in axes.flat:
        # ticks that do not depend on the panel's size: the layout measures the tick labels
        # before the equal aspect shrinks the panel, and "auto" ticks then changed ("0.0" became
        # "0.00"), pushing the y label off the figure
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10], min_n_ticks=3))
    for k, ax in enumerate(axes.flat):
        if k >= len(shown):
            ax.set_visible(False)
            continue
        c = shown[k]
        color = colors[c.label]
        ref = c.included[0].signals
        ax.plot(ref["x_d"], ref["y_d"], **style.REFERENCE)
        alpha = 0.9 if c.n == 1 else max(0.25, 0.9 / c.n ** 0.5)
        for r in c.included:
            sig = r.signals
            ax.plot(sig["x"], sig["y"], color=color, linewidth=0.6, alpha=alpha)
            ax.plot(sig["x"].iloc[0], sig["y"].iloc[0], "o", color=color, markersize=2.5)
        # the condition's diverged runs, up to where they stopped (a study of initial poses asks
        # which starts diverge); not in the axes' box, which they may leave
        for r in _diverged(c):
            x, y = r.signals["x"].to_numpy(float), r.signals["y"].to_numpy(float)
            ok = np.isfinite(x) & np.isfinite(y)
            ax.plot(x[ok], y[ok], color="0.35", linewidth=0.6, linestyle=(0, (2, 1.5)))
            ax.plot(x[ok][:1], y[ok][:1], "o", color="0.35", markersize=2.5)
            ax.plot(x[ok][-1:], y[ok][-1:], "x", color="0.35", markersize=4)
        ax.plot(ref["x_d"].iloc[0], ref["y_d"].iloc[0], "o", mfc="white", mec="0.15", markersize=3.5)
        ax.set_title(titles[k], fontsize=7, color=color)
        if not shared:
            b = box([c])
            cx, cy, half = (b[0] + b[1]) / 2, (b[2] + b[3]) / 2, 0.55 * sizes[k]
            ax.set_xlim(cx - half, cx + half)
            ax.set_ylim(cy - half, cy + half)
    if shared:
        axes[0, 0].set_xlim(x0, x1)
        axes[0, 0].set_ylim(y0, y1)
    for ax in axes.flat:
        ax.set_aspect("equal", adjustable="box")
    # shared: the lowest panel of each column carries its x ticks and label (Matplotlib labels only
    # the last row, so a column whose last slot is empty had none); unshared: every panel
    lowest = [axes[max(i for i in range(nrows) if i * ncols + j < len(shown)), j] for j in range(ncols)]
    for ax in (lowest if shared else axes.flat):
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.set_xlabel("x [m]")
    for ax in axes[:, 0]:
        ax.set_ylabel("y [m]")
    handles = [Line2D([], [], **style.REFERENCE, label="reference"),
               Line2D([], [], color="0.3", linewidth=0.6, label="robot, one line per seed"),
               Line2D([], [], marker="o", color="0.3", linestyle="none", markersize=2.5, label="start"),
               Line2D([], [], marker="o", mfc="white", mec="0.15", linestyle="none", markersize=3.5,
                      label="reference start")]
    if any(_diverged(c) for c in shown):
        handles.append(Line2D([], [], color="0.35", linewidth=0.6, linestyle=(0, (2, 1.5)),
                              label="diverged run (× where it stopped)"))
    if not shared:
        handles.append(Line2D([], [], linestyle="none", label="axes per panel: extents over 10× apart"))
    _legend_top(fig, handles, ncol=2)
    return style.save(fig, stem, formats)


def _log(ax, axis="y"):
    (ax.set_yscale if axis == "y" else ax.set_xscale)("log")
    # minor-tick labels (2×10⁻¹, 3×10⁻¹, ...) clutter a column-wide panel; majors suffice
    (ax.yaxis if axis == "y" else ax.xaxis).set_minor_formatter(NullFormatter())


def _log_if_wide(ax, decades: float = 2.0):
    """Log y scale when the plotted data span more than `decades` decades, else linear from 0."""
    ys = np.concatenate([np.asarray(ln.get_ydata(), float) for ln in ax.get_lines()] or [np.ones(1)])
    ys = ys[np.isfinite(ys) & (ys > 0)]
    if ys.size and ys.max() / ys.min() > 10 ** decades:
        _log(ax)
    else:
        ax.set_ylim(bottom=0)


#: Where the weight overlay's log axis stops: relative weight errors below it are drawn on it.
WEIGHT_ERROR_FLOOR = 1e-9


def relative_weight_error(frame, prefix, w_ref):
    w = frame[[f"{prefix}_{i}" for i in range(3)]].to_numpy()
    w_ref = np.asarray(w_ref, float)
    return np.linalg.norm(w - w_ref, axis=1) / np.linalg.norm(w_ref)


@style.styled
def fig_overlay_weights(stem, conds, colors, formats):
    """Relative weight error ‖Ŵ − W*‖/‖W*‖ of every learner condition over time (median, band)."""
    shown = [c for c in conds if c.n > 0 and c.included[0].is_learner]
    if not shown or len(shown) > MANY_CONDITIONS:
        return []
    colors = _drawn_colors(shown, conds, colors)
    conds, dash = shown, _dashes(shown, conds)
    # the paper's weights as an error to W* only when every condition has the same W* (Q, R and
    # plant): against another cost's optimum that line would mean nothing
    stars = np.array([r.summary["W_star"] for c in conds for r in c.included], float)
    w_star = stars[0]
    one_optimum = bool(np.allclose(stars, w_star, rtol=1e-9, atol=0.0))
    fig, axes = style.figure(2.6, nrows=2)
    for ax, prefix, name in zip(axes[:, 0], ("Wc", "Wa"), ("critic", "actor")):
        floored = False
        for c in conds:
            runs = c.included
            t = runs[0].signals["t"].to_numpy()
            ys = np.array([np.interp(t, r.signals["t"].to_numpy(),
                                     relative_weight_error(r.signals, prefix, r.summary["W_star"])) for r in runs])
            # a learner that reaches W* ends at rounding level (1e-15) or 0, which a log axis
            # would spread over a dozen decades or cannot draw: such values sit on a floor
            floored |= bool((ys < WEIGHT_ERROR_FLOOR).any())
            ys = np.maximum(ys, WEIGHT_ERROR_FLOOR)
            if len(ys) > 1:
                ax.fill_between(t, ys.min(0), ys.max(0), color=colors[c.label], alpha=0.25, linewidth=0)
            ax.plot(t, np.median(ys, 0), color=colors[c.label], linestyle=dash[c.label])
        if one_optimum:
            ax.axhline(np.linalg.norm(np.asarray(W_PAPER) - w_star) / np.linalg.norm(w_star), **style.PAPER)
        _log_if_wide(ax)
        if floored and ax.get_yscale() == "log":  # said on the figure, which may be shown alone
            # above the floor line, which the converged curves run along
            ax.text(0.99, 3 * WEIGHT_ERROR_FLOOR, f"values below $10^{{{round(np.log10(WEIGHT_ERROR_FLOOR))}}}$ "
                    "drawn at it", transform=ax.get_yaxis_transform(), ha="right", va="bottom", fontsize=6,
                    color="0.35")
        # the formula as the panel's title: as a two-line y label it ran into the next panel's
        ax.set_title(rf"{name}: $\|\hat W_{{{name[0]}}} - W^*\| / \|W^*\|$", loc="left", fontsize=7, pad=2)
        ax.set_ylabel("relative error")
    axes[0, 0].set_xlim(0, max(c.included[0].signals["t"].iloc[-1] for c in conds))
    axes[-1, 0].set_xlabel("t [s]")
    h = [Line2D([], [], color=colors[c.label], linestyle=dash[c.label], label=f"{c.label} ({c.counted})") for c in conds]
    if one_optimum:
        h.append(Line2D([], [], **style.PAPER, label="paper's final weights"))
    _legend_top(fig, h, ncol=2)
    return style.save(fig, stem, formats)


@style.styled
def fig_overlay_value(stem, conds, colors, formats):
    """The MLP learners' value error ‖V̂ − eᵀPe‖/‖eᵀPe‖ on their boxes over time, one curve per
    condition (median over seeds, band min..max): their counterpart of the weight overlay."""
    # runs without the learner's signals (an older signals.mcap) are left out (the index says so)
    shown = [c for c in conds if any("mlp_V_err" in r.signals for r in c.included)]
    if not shown or len(shown) > MANY_CONDITIONS:
        return []
    colors = _drawn_colors(shown, conds, colors)
    conds, dash = shown, _dashes(shown, conds)
    fig, axes = style.figure(1.9)
    ax = axes[0, 0]
    for c in conds:
        rows = [r.signals[["t", "mlp_V_err"]].dropna().to_numpy() for r in c.included if "mlp_V_err" in r.signals]
        t = rows[0][:, 0]  # evaluated every few ticks, the same ticks in every run of a condition
        ys = np.array([np.interp(t, x[:, 0], x[:, 1]) for x in rows])
        if len(ys) > 1:
            ax.fill_between(t, ys.min(0), ys.max(0), color=colors[c.label], alpha=0.25, linewidth=0)
        ax.plot(t, np.median(ys, 0), color=colors[c.label], linestyle=dash[c.label])
    _log_if_wide(ax, decades=1.0)
    ax.set_ylabel(r"$\|\hat V - e^\top P e\| / \|e^\top P e\|$")
    ax.set_xlim(0, max(c.included[0].signals["t"].iloc[-1] for c in conds))
    ax.set_xlabel("t [s]")
    _legend_top(fig, [Line2D([], [], color=colors[c.label], linestyle=dash[c.label], label=f"{c.label} ({c.counted})")
                      for c in conds], ncol=min(len(conds), 2))
    return style.save(fig, stem, formats)


@style.styled
def fig_sweep(stem, conds, colors, param, formats):
    """Each index of each error against a swept numeric parameter, one line per controller
    (and per value of any other factor): mean over seeds, whiskers ±1 std."""
    from .loading import label_key, numeric, series_label

    swept = [c for c in conds if numeric(c.factors.get(param)) is not None]
    conds = [c for c in swept if c.n > 0]
    series: dict[str, list] = {}
    for c in conds:
        series.setdefault(series_label(c, param, conds), []).append(c)
    # swept values with no run to draw (every run diverged, failed, ...): said in the legend, so
    # that a line ending early is not read as the sweep's end
    undrawn: dict[str, list] = {}

    def same_line(a, b) -> bool:
        keys = (set(a.factors) | set(b.factors)) - {param}
        return a.controller == b.controller and all(a.factors.get(k) == b.factors.get(k) for k in keys)

    for c in swept:
        if c.n == 0:  # on the drawn line of its other factors' values, if there is one
            name = next((n for n, cs in series.items() if same_line(cs[0], c)), None)
            undrawn.setdefault(name or series_label(c, param, conds + [c]), []).append(c)
    fig, axes = style.figure(0.95 * len(INDICES) + 0.5, width=style.PAGE, nrows=len(INDICES), ncols=len(ERRORS),
                             sharex=True, sharey=False)
    line_color = _series_colors(series, colors)
    # several controllers: a controller's lines are shades of its colour; the i-th of them also
    # gets the i-th dash pattern, so the same value of the other factor reads the same in each
    firsts = {name: cs[0] for name, cs in series.items()}
    dash = _dashes(list(firsts.values()), list(firsts.values()))
    line_dash = {name: dash[c.label] for name, c in firsts.items()}
    for name, cs in series.items():
        cs = sorted(cs, key=lambda c: numeric(c.factors[param]))
        xs = np.array([numeric(c.factors[param]) for c in cs])
        color = line_color[name]
        for i, idx in enumerate(INDICES):
            for j, e in enumerate(ERRORS):
                vals = [np.array([r.metrics.loc[e, idx] for r in c.included]) for c in cs]
                mean = np.array([v.mean() for v in vals])
                std = np.array([v.std(ddof=1) if len(v) > 1 else 0.0 for v in vals])
                axes[i, j].errorbar(xs, mean, yerr=std, color=color, linestyle=line_dash[name], marker="o",
                                    markersize=2.5, linewidth=0.9, elinewidth=0.6, capsize=1.5, label=name)
    for i, idx in enumerate(INDICES):
        axes[i, 0].set_ylabel(idx)
        for j, e in enumerate(ERRORS):
            if i == 0:
                axes[i, j].set_title(f"${TEX[e]}$")
            _log_panel(axes[i, j])
    xs_all = sorted({numeric(c.factors[param]) for c in conds})
    log_x = xs_all[0] > 0 and xs_all[-1] / xs_all[0] > 20
    if log_x:
        for ax in axes.ravel():
            _log(ax, "x")
    # the swept values themselves as ticks (a log axis would label only its decades), as long as
    # their labels fit a panel: on a log axis values crowd at one end
    if len(xs_all) <= (5 if log_x else 8):
        for ax in axes[-1]:
            ax.set_xticks(xs_all, [f"{x:g}" for x in xs_all])
            ax.xaxis.set_minor_locator(NullLocator())
    # one label under the row: a long key (disturbance.paper.scale) under each of five panels was
    # cut off at the figure's edge
    unit = PARAM_UNITS.get(param)
    fig.supxlabel(f"{param} [{unit}]" if unit else param, fontsize=matplotlib.rcParams["axes.labelsize"])
    # the legend fills column by column: with as many lines per controller, one column each, so
    # a row holds one value of the other factors (one dash pattern) across the controllers
    order = list(dict.fromkeys(c.controller for c in firsts.values()))
    names = sorted(series, key=lambda n: order.index(firsts[n].controller))  # stable: a controller's lines in order
    def missing(cs) -> str:
        cs = sorted(cs, key=lambda c: numeric(c.factors[param]))
        why = sorted({w.split(" ", 1)[1] for c in cs for w in c.left_out.split(", ") if " " in w})
        return (f" (not drawn: {label_key(param)}={', '.join(f'{numeric(c.factors[param]):g}' for c in cs)}, "
                f"{' or '.join(why) or 'no run'})")

    h = [Line2D([], [], color=line_color[n], linestyle=line_dash[n], marker="o", markersize=2.5,
                label=n + (missing(undrawn[n]) if n in undrawn else "")) for n in names]
    # a line whose every value has no run to draw: its entry alone, without a line
    h += [Line2D([], [], color="0.5", linestyle="none", marker="x", markersize=3, label=n + missing(cs))
          for n, cs in undrawn.items() if n not in series]
    counts = list(collections.Counter(c.controller for c in firsts.values()).values())
    ncol = len(counts) if 1 < len(counts) <= 4 and len(set(counts)) == 1 else min(len(h), 4)
    _legend_top(fig, h, ncol=ncol)
    return style.save(fig, stem, formats)


#: units of the swept parameters that have one (Table 1, README), for the sweep figures' x label
PARAM_UNITS = {"sim.T": "s", "sim.dt": "s", "controller.t_explore": "s", "controller.xi": "1/s",
               "controller.forgetting": "1/s", "plant.m": "kg", "plant.I": "kg m²", "plant.b": "m",
               "plant.r": "m", "plant.tau_max": "N m"}

#: relative spread below which a sweep panel's values count as one value (the integrator's
#: accuracy is ~1e-7 relative)
FLAT = 1e-6
#: the least relative height of a linear sweep panel's y range: a change of 7e-6 relative filled
#: the panel as a steep trend under an offset axis ("1e-6+2.4367e-1"); smaller changes are drawn
#: as the small fraction of the panel they are (the tables give the numbers)
MIN_SPAN = 1e-3


def _log_panel(ax) -> None:
    """A sweep panel whose values span over two decades goes log, and says so (the panels of one
    figure may differ in scale) above its top-left corner, where no data or tick label is.
    Below two decades a log panel may label one decade only (10⁰ alone for 0.3 ... 9), and a
    linear one reads as well."""
    lines = ax.get_lines()
    ys = np.concatenate([ln.get_ydata() for ln in lines]) if lines else np.array([1.0])
    ys = ys[np.isfinite(ys)]
    if not ys.size:
        return
    if ys.min() > 0 and ys.max() / ys.min() > 100:
        _log(ax)
        ax.text(0.0, 1.02, "log", transform=ax.transAxes, ha="left", va="bottom", fontsize=6, color="0.4")
        return
    # the values themselves on the ticks, not an offset above the panel (where the column's
    # title is)
    ax.ticklabel_format(axis="y", useOffset=False)
    mid, spread = 0.5 * (ys.max() + ys.min()), ys.max() - ys.min()
    if spread <= FLAT * np.abs(ys).max():
        # values equal to the integration's accuracy (an index the parameter does not act on):
        # a flat line, not round-off blown up to the panel's height
        half = 0.05 * abs(mid) or 1.0
        ax.set_ylim(mid - half, mid + half)
    else:
        lo, hi = ax.get_ylim()  # the autoscaled range, with any interval bands
        least = MIN_SPAN * np.abs(ys).max()
        if hi - lo < least:
            c = 0.5 * (lo + hi)
            ax.set_ylim(c - 0.5 * least, c + 0.5 * least)


def _distinct(n: int) -> list[str]:
    """n colours that are easy to tell apart: tab10 up to ten, else viridis."""
    if n <= 10:
        return [mcolors.to_hex(matplotlib.colormaps["tab10"](i)) for i in range(n)]
    return [mcolors.to_hex(matplotlib.colormaps["viridis"](i / (n - 1))) for i in range(n)]


def _series_colors(series: dict, colors: dict) -> dict[str, str]:
    """A colour per line of a sweep figure: its controller's colour (the middle condition's
    shade) when the lines are of several controllers; lines of one controller differ only in the
    other factors, and shades of one colour are hard to tell apart, so they get distinct colours."""
    if len({cs[0].controller for cs in series.values()}) > 1 or len(series) == 1:
        return {name: colors[cs[len(cs) // 2].label] for name, cs in series.items()}
    return dict(zip(series, _distinct(len(series))))


#: dash patterns for the shaded conditions (or sweep lines) of one controller, in order
DASHES = ("-", "--", ":", "-.")


def _dashes(shown, conds) -> dict[str, str]:
    """A line style per condition of ``shown`` (of the report's ``conds``): where several
    controllers are drawn, a controller's conditions are shades of its colour, and its i-th
    condition in ``conds`` also gets DASHES[i mod 4], so shades need not be told apart by colour
    alone; conditions of one controller are drawn in distinct colours and stay solid."""
    if len({c.controller for c in shown}) == 1:
        return {c.label: "-" for c in shown}
    rank: dict[str, int] = {}
    seen: dict[str, int] = {}
    for c in conds:
        rank[c.label] = seen.get(c.controller, 0)
        seen[c.controller] = rank[c.label] + 1
    return {c.label: DASHES[rank.get(c.label, 0) % len(DASHES)] for c in shown}


def _drawn_colors(shown, conds, colors: dict) -> dict[str, str]:
    """Colours of the conditions a learner overlay draws (``shown``, of the report's ``conds``):
    the report's, unless the overlay shows several conditions of one controller while the report
    has several controllers (a Q/R grid of actor_critic beside LQR): then they would be shades of
    one colour, hard to tell apart, and get distinct colours, as the lines of a sweep figure do."""
    if len(shown) > 1 and len({c.controller for c in shown}) == 1 and len({c.controller for c in conds}) > 1:
        return dict(zip([c.label for c in shown], _distinct(len(shown))))
    return colors


def condition_colors(conds) -> dict[str, str]:
    """A colour per condition: the controller's colour, shaded when a controller has several;
    when every condition is of one controller (an ablation, a gain grid), distinct colours, as
    shades of one colour are hard to tell apart."""
    if len({c.controller for c in conds}) == 1 and len(conds) > 1:
        return dict(zip([c.label for c in conds], _distinct(len(conds))))
    base = style.controller_colors([c.controller for c in conds])
    out = {}
    for ctrl in base:
        cs = [c for c in conds if c.controller == ctrl]
        for c, col in zip(cs, style.shades(base[ctrl], len(cs))):
            out[c.label] = col
    return out

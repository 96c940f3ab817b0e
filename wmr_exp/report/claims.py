"""The paper's quantitative claims, each checked against the runs of a report.

Every claim has a one-line criterion fixed here (thresholds chosen for what "converges" or
"accurate" means on the paper's plots, not fitted to any run).  A claim about the proposed
controller is checked on every learner condition of the report whose scenario is the paper's
(Table 1, Eq. (36), the circle with v_r = 0.5, w_r = 0.4, q(0) = [1, 1, π/6], η(0) = 0); a
condition whose learner differs from Table 3 / Eqs. (32)-(35) as printed is checked too and
says how it differs.  Verdicts: reproduced (holds for every seed), not reproduced, or not
covered by these runs (no such run, another scenario, or a horizon too short to tell).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..metrics import ERRORS

W_PAPER = (2.28, -0.03, 20.84)  # Section 4: Ŵc = Ŵa → [2.28, −0.03, 20.84] after 2 s

# The paper's scenario (flattened config keys).  Keys a run's config lacks are not checked.
PAPER_SCENARIO = {
    "plant.m": 4.5, "plant.I": 2.7, "plant.b": 0.1, "plant.r": 0.05, "plant.input_matrix": "paper",
    "plant.tau_max": None, "plant.mismatch.m": 1.0, "plant.mismatch.I": 1.0, "plant.mismatch.b": 1.0,
    "plant.mismatch.r": 1.0, "plant.payload.m": 1.0, "plant.payload.I": 1.0,
    "plant.noise.pose": 0.0, "plant.noise.velocity": 0.0,
    "disturbance.profiles": ("paper",), "disturbance.paper.scale": 1.0, "disturbance.paper.carrier": 1.0,
    "disturbance.paper.envelope": 0.2, "disturbance.paper.t_on": 0.0, "disturbance.paper.t_off": None,
    "trajectory.name": "circle", "trajectory.v_r": 0.5, "trajectory.w_r": 0.4,
    "sim.q0": (1.0, 1.0, math.pi / 6), "sim.q0_spread": (0.0, 0.0, 0.0), "sim.eta0": (0.0, 0.0),
}
# The proposed controller as printed: Table 3, Ŵc(0), Ŵa(0), exploration (37) for 2 s, no remedies.
PAPER_LEARNER = {
    "controller.c1": 2.0, "controller.c2": 4.0, "controller.c3": 5.0, "controller.xi": (10.0, 10.0),
    "controller.Q": ((5.0, 0.0), (0.0, 5.0)), "controller.R": ((1.0, 0.0), (0.0, 1.0)),
    "controller.kc": 10.0, "controller.ka1": 50.0, "controller.ka2": 20.0, "controller.sigma": 0.005,
    "controller.kappa": 2000.0, "controller.Wc0": (10.0, 1.0, 20.0), "controller.Wa0": (0.0, 0.0, 0.0),
    "controller.observer": True, "controller.feedforward": True, "controller.exploration": True,
    "controller.t_explore": 2.0, "controller.freeze": False, "controller.forgetting": 0.0,
    "controller.reset_below": 0.0, "controller.extrapolation.n": 0,
}
# Keys that must agree between the proposed and the PD condition for an index comparison.
SAME_EXPERIMENT = ("sim.T", "sim.dt", "sim.mode")

VERDICTS = ("reproduced", "not reproduced", "not covered")
# Shortest horizon on which the index comparison of Fig. 12 (and the asymptotic claims) are judged:
# the paper's figures run well past its 5 s marks into steady state; its T is not stated (ERRATA).
MIN_COMPARE_T = 10.0
# "After 5 s ..." is judged over at least one period of the paper's disturbance (Eq. (36), 1 rad/s):
# over a shorter window the verdict turned with the horizon (the observer's lag over [5, 6] s was
# 24 % of RMS(d), over [5, 8] and [5, 20] s 9-10 %)
AFTER_5S_T = 5.0 + 2.0 * math.pi


def _equal(a, b) -> bool:
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool) and not isinstance(b, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def differences(flat: dict, spec: dict) -> list[str]:
    """The keys of spec on which the flattened config differs, as 'key=value'."""
    out = []
    for k, v in spec.items():
        if k in flat and not _equal(flat[k], v):
            val = flat[k]
            out.append(f"{k.split('.', 1)[1]}={list(val) if isinstance(val, tuple) else val}")
    return out


@dataclass
class Check:
    holds: bool
    value: float  # the measured number the criterion compares
    text: str  # how it reads in the table


class NotCovered(Exception):
    pass


def _horizon(run) -> float:
    return float(run.signals["t"].iloc[-1])


def _need(run, t_min: float, why: str):
    T = _horizon(run)
    if T < t_min:
        raise NotCovered(f"horizon {T:g} s < {t_min:g} s needed {why}")


def _after(run, t0):
    f = run.signals
    return f[f["t"] >= t0 - 1e-9]


def _w(frame, prefix):
    return frame[[f"{prefix}_{i}" for i in range(3)]].to_numpy()


def _v(x):
    x = np.asarray(x, float)
    x = np.where(np.abs(x) < 1e-12 * max(np.abs(x).max(), 1e-300), 0.0, x)  # rounding noise of exact zeros
    return "[" + ", ".join(f"{v:.3g}" for v in x) + "]"


# ---- per-run checks -------------------------------------------------------------------------------
def _settled_at(run) -> tuple[float | None, bool]:
    """(when the weights have settled: from the last time either leaves its 2 % band around its
    final value or the two differ by more than 2 %; None if not by the end, whether Ŵa and Ŵc
    still differ by more than 2 % at the end)."""
    nrm = np.linalg.norm
    full = run.signals
    Wc, Wa, t = _w(full, "Wc"), _w(full, "Wa"), full["t"].to_numpy()
    apart = nrm(Wa - Wc, axis=1) > 0.02 * np.maximum(nrm(Wc, axis=1), 1e-12)
    bad = ((nrm(Wc - Wc[-1], axis=1) > 0.02 * nrm(Wc[-1])) | (nrm(Wa - Wa[-1], axis=1) > 0.02 * nrm(Wa[-1]))
           | apart)
    idx = np.flatnonzero(bad)
    # at the last sample only the gap can be out of its band (each weight is at its final value)
    if not idx.size:
        return float(t[0]), bool(apart[-1])
    return (float(t[idx[-1] + 1]) if idx[-1] + 1 < len(t) else None), bool(apart[-1])


def weights_settle(run) -> Check:
    _need(run, 5.0, "to see the weights after 2 s")
    f = _after(run, 2.0)
    wc, wa = _w(f, "Wc"), _w(f, "Wa")
    nrm = np.linalg.norm
    dev_c = float(np.max(nrm(wc - wc[-1], axis=1)) / max(nrm(wc[-1]), 1e-12))
    dev_a = float(np.max(nrm(wa - wa[-1], axis=1)) / max(nrm(wa[-1]), 1e-12))
    gap = float(np.max(nrm(wa - wc, axis=1) / np.maximum(nrm(wc, axis=1), 1e-12)))
    worst = max(dev_c, dev_a, gap)
    at, apart = _settled_at(run)
    settled = ("not settled by the end: Ŵa and Ŵc still differ by more than 2 %" if at is None and apart
               else "not settled by the end" if at is None
               else "settled from the start" if at <= float(run.signals["t"].iloc[0]) else f"settled by t = {at:.3g} s")
    return Check(worst <= 0.02, worst,
                 f"for t ≥ 2 s: Ŵc within {dev_c:.1%} of its final value, Ŵa within {dev_a:.1%}, "
                 f"max ‖Ŵa−Ŵc‖/‖Ŵc‖ = {gap:.1%}; {settled}")


def weights_value(run) -> Check:
    _need(run, 5.0, "to see where the weights settle after 2 s")  # as weights_settle
    wc, wa = _w(run.signals, "Wc")[-1], _w(run.signals, "Wa")[-1]
    wp = np.asarray(W_PAPER)
    rc = float(np.linalg.norm(wc - wp) / np.linalg.norm(wp))
    ra = float(np.linalg.norm(wa - wp) / np.linalg.norm(wp))
    # "converged to": weights still moving at T are not where they converge, wherever they are
    settled = _settled_at(run)[0] is not None
    return Check(max(rc, ra) <= 0.05 and settled, max(rc, ra),
                 f"Ŵc(T) = {_v(wc)}, {rc:.0%} from the paper's; Ŵa {ra:.0%}"
                 + ("" if settled else "; the weights have not settled by the end, so these are not their limit"))


def weights_optimal(run) -> Check:
    _need(run, MIN_COMPARE_T, "(the claim is asymptotic)")
    w_star = np.asarray(run.summary["W_star"], float)
    wc = _w(run.signals, "Wc")[-1]
    r = float(np.linalg.norm(wc - w_star) / np.linalg.norm(w_star))
    return Check(r <= 0.05, r, f"Ŵc(T) = {_v(wc)} vs W* = {_v(w_star)}: {r:.0%} off")


def observer_converges(run) -> Check:
    if not run.flat.get("controller.observer", True):
        raise NotCovered("this controller has no observer")
    _need(run, AFTER_5S_T, "to judge t ≥ 5 s over one period of the disturbance (2π s)")
    f = _after(run, 5.0)
    ratios = []
    for i in (1, 2):
        d, dh = f[f"d_{i}"].to_numpy(), f[f"d_hat_{i}"].to_numpy()
        ratios.append(float(np.sqrt(np.mean((d - dh) ** 2)) / max(np.sqrt(np.mean(d ** 2)), 1e-12)))
    worst = max(ratios)
    return Check(worst <= 0.20, worst, f"RMS(d−d̂)/RMS(d) after 5 s: {ratios[0]:.1%}, {ratios[1]:.1%}")


def tracking_after_5s(run) -> Check:
    _need(run, AFTER_5S_T, "to judge t ≥ 5 s over one period of the disturbance (2π s)")
    f = _after(run, 5.0)
    exy = float(np.max(np.hypot(f["e_x"], f["e_y"])))
    eth = float(np.max(np.abs(f["e_theta"])))
    return Check(exy <= 0.05 and eth <= 0.05, max(exy, eth),
                 f"max after 5 s: ‖(e_x,e_y)‖ = {exy:.3g} m, |e_θ| = {eth:.3g} rad")


def _final_errors(run):
    T = _horizon(run)
    f = _after(run, T - max(1.0, 0.1 * T))
    return float(np.mean(np.hypot(f["e_x"], f["e_y"]))), float(np.mean(np.abs(f["e_theta"])))


def errors_to_zero(run) -> Check:
    _need(run, 10.0, "to judge convergence")
    exy, eth = _final_errors(run)
    return Check(exy <= 0.01 and eth <= 0.01, max(exy, eth),
                 f"mean over the last 10 %: ‖(e_x,e_y)‖ = {exy:.3g} m, |e_θ| = {eth:.3g} rad")


def pd_not_converging(run) -> Check:
    _need(run, 10.0, "to judge convergence")
    exy, eth = _final_errors(run)
    return Check(exy > 0.01 or eth > 0.01, max(exy, eth),
                 f"mean over the last 10 %: ‖(e_x,e_y)‖ = {exy:.3g} m, |e_θ| = {eth:.3g} rad")


# ---- the claims -----------------------------------------------------------------------------------
@dataclass
class Claim:
    key: str
    source: str
    text: str
    criterion: str
    kind: str  # "learner": per-run on proposed conditions; "pd": per-run on PD; "compare": indices
    check: object = None


CLAIMS = [
    Claim("weights_settle", "Sec. 4, Fig. 9", "After 2 s the critic and actor weights have converged, Ŵc = Ŵa",
          "for t ≥ 2 s, Ŵc and Ŵa stay within 2 % of their final values and ‖Ŵa−Ŵc‖ ≤ 2 % ‖Ŵc‖",
          "learner", weights_settle),
    Claim("weights_value", "Sec. 4, Fig. 9", "… to Ŵc = Ŵa = [2.28, −0.03, 20.84]",
          "‖Ŵ(T) − [2.28, −0.03, 20.84]‖ ≤ 5 % of its norm, for critic and actor", "learner", weights_value),
    Claim("weights_optimal", "Sec. 5", "Under PE the actor-critic learns the optimal solution of the HJB",
          "‖Ŵc(T) − W*‖ ≤ 5 % ‖W*‖, W* from the Riccati equation of the nominal model (ERRATA)",
          "learner", weights_optimal),
    Claim("observer", "Sec. 4, Fig. 8", "After 5 s the estimated disturbances converge to the real values",
          "for t ≥ 5 s, RMS(d − d̂) ≤ 20 % of RMS(d) in both channels (a first-order observer with Ξ = 10 "
          "lags a 1 rad/s disturbance by ω/√(ω²+Ξ²) ≈ 10 %, so exact agreement is not possible)",
          "learner", observer_converges),
    Claim("tracking_5s", "Sec. 4, Figs. 4, 6", "After 5 s the robot tracks the reference accurately",
          "for t ≥ 5 s, ‖(e_x, e_y)‖ ≤ 0.05 m and |e_θ| ≤ 0.05 rad", "learner", tracking_after_5s),
    Claim("errors_to_zero", "Sec. 4, Figs. 6, 7", "The proposed controller's tracking errors converge to zero",
          "mean over the last 10 % of the horizon (≥ 1 s): ‖(e_x, e_y)‖ ≤ 0.01 m and |e_θ| ≤ 0.01 rad",
          "learner", errors_to_zero),
    Claim("pd_no_convergence", "Sec. 4, Figs. 6, 7", "The PD controller does not make the tracking error converge "
          "(disturbances)", "PD fails the criterion above (PD structure and gains are ours; ERRATA)",
          "pd", pd_not_converging),
    Claim("itse_itae", "Sec. 4, Fig. 12", "The proposed controller is better than PD in ITSE and ITAE",
          "mean ITSE and mean ITAE lower than PD's for all five errors", "compare"),
    Claim("ise_iae_comparable", "Sec. 4, Fig. 12", "The two controllers are nearly comparable in the other indices "
          "(text: 'IAE and ITAE'; read as ISE and IAE)", "mean ISE and IAE ratio proposed/PD within [0.5, 2] "
          "for all five errors", "compare"),
]


def _aggregate(runs, fn) -> tuple[str, str]:
    checks = []
    for r in runs:
        try:
            checks.append(fn(r))
        except NotCovered as exc:
            return "not covered", str(exc)
    k = sum(c.holds for c in checks)
    n = len(checks)
    if n == 1:
        text = checks[0].text
    else:
        vals = [c.value for c in checks]
        if max(vals) - min(vals) <= 1e-9 * max(abs(max(vals)), 1e-300):
            text = f"{checks[0].text} (all {n} seeds alike)"
        else:
            text = f"{checks[0].text} (seed {runs[0].seed}; over {n} seeds the criterion value spans {min(vals):.3g}…{max(vals):.3g})"
    if k == n:
        return "reproduced", text
    return "not reproduced", text + ("" if k == 0 else f"; holds for {k} of {n} seeds")


def _means(cond, idx):
    return np.array([np.mean([r.metrics.loc[e, idx] for r in cond.included]) for e in ERRORS])


def compare(claim, prop, pd_) -> tuple[str, str]:
    if claim.key == "itse_itae":
        parts, ok = [], True
        for idx in ("ITSE", "ITAE"):
            ratio = _means(prop, idx) / _means(pd_, idx)
            wins = int(np.sum(ratio < 1))
            ok &= wins == len(ERRORS)
            parts.append(f"{idx} lower in {wins}/5 errors (ratio {ratio.min():.2g}…{ratio.max():.2g})")
        return ("reproduced" if ok else "not reproduced"), "; ".join(parts)
    parts, ok = [], True
    for idx in ("ISE", "IAE"):
        ratio = _means(prop, idx) / _means(pd_, idx)
        inside = int(np.sum((ratio >= 0.5) & (ratio <= 2.0)))
        ok &= inside == len(ERRORS)
        parts.append(f"{idx} ratio {ratio.min():.2g}…{ratio.max():.2g} ({inside}/5 within)")
    return ("reproduced" if ok else "not reproduced"), "; ".join(parts)


def _cond_horizon(cond) -> float:
    return min(float(r.summary.get("t_end") or r.flat.get("sim.T") or 0.0) for r in cond.included)


def _scenario_note(cond) -> list[str]:
    return differences(cond.flat, PAPER_SCENARIO)


def evaluate(conds) -> list[dict]:
    """One row per (claim, condition checked): claim, source, criterion, condition, measured, verdict."""
    usable = [c for c in conds if c.n > 0]
    learners = [c for c in usable if c.included[0].is_learner]
    pds = [c for c in usable if c.controller == "pd" or c.flat.get("controller.kind") == "pd"]
    rows = []

    def row(claim, label, verdict, measured):
        rows.append({"claim": claim.text, "source": claim.source, "criterion": claim.criterion,
                     "condition": label, "measured": measured, "verdict": verdict, "key": claim.key})

    def label_of(c):
        diff = differences(c.flat, PAPER_LEARNER) if c.included[0].is_learner else []
        return c.label + (f" (not as printed: {', '.join(diff)})" if diff else "")

    for claim in CLAIMS:
        if claim.kind in ("learner", "pd"):
            targets = learners if claim.kind == "learner" else pds
            if not targets:
                row(claim, "—", "not covered", "no " + ("actor-critic" if claim.kind == "learner" else "PD")
                    + " run with status ok among these runs")
                continue
            for c in targets:
                scen = _scenario_note(c)
                if scen:
                    row(claim, label_of(c), "not covered", "scenario differs from the paper's: " + ", ".join(scen))
                    continue
                verdict, measured = _aggregate(c.included, claim.check)
                row(claim, label_of(c), verdict, measured)
            continue
        if not learners or not pds:
            row(claim, "—", "not covered", "needs both an actor-critic and a PD run with status ok")
            continue
        for c in learners:
            partners = [p for p in pds if not _scenario_note(p) and
                        all(_equal(p.flat.get(k), c.flat.get(k)) for k in SAME_EXPERIMENT)]
            scen = _scenario_note(c)
            if scen:
                row(claim, label_of(c), "not covered", "scenario differs from the paper's: " + ", ".join(scen))
                continue
            if not partners:
                row(claim, label_of(c), "not covered", "no PD run of the paper's scenario with the same sim.T, dt, mode")
                continue
            T = _cond_horizon(c)
            if T < MIN_COMPARE_T:
                row(claim, label_of(c), "not covered",
                    f"horizon {T:g} s < {MIN_COMPARE_T:g} s: indices over a shorter run are not the paper's comparison")
                continue
            for p in partners:
                verdict, measured = compare(claim, c, p)
                row(claim, f"{label_of(c)} vs {p.label} (n={c.n}, {p.n})", verdict, measured)
    return rows

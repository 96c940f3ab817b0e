"""Learners: against the Riccati solution, the faithful mode's measured non-convergence, the
converging options, the MLP learner and the generic API."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from scipy.linalg import solve_continuous_are

from conftest import ROOT, make_cfg
from wmr_exp import closedloop as cl
from wmr_exp import learners
from wmr_exp.convergence import summarize, time_within
from wmr_exp.engine import Scenario, simulate
from wmr_exp.generic import Basis, _PolyLaw, grid, learn_mlp, learn_polynomial

# A linear system with a non-diagonal input matrix and non-zero drift (not the robot's).
A = np.array([[-1.0, 1.0], [0.5, -2.0]])
B = np.array([[1.0, 0.5], [0.2, 1.0]])
Q2, R2 = np.eye(2), np.eye(2)


def f_lin(x):
    return A @ x


def g_lin(x):
    return B


def p_star():
    return solve_continuous_are(A, B, Q2, R2)


def run_sc(*overrides):
    sc = Scenario.from_config(make_cfg(*overrides))
    res = simulate(sc)
    return sc, res


def pose_norm(frame, t):
    k = int(np.argmin(np.abs(frame["t"].to_numpy() - t)))
    return float(np.sqrt(frame.e_x[k] ** 2 + frame.e_y[k] ** 2 + frame.e_theta[k] ** 2))


# ---- generic polynomial learner ---------------------------------------------------------------
def test_generic_polynomial_learner_reaches_the_riccati_solution():
    b = Basis.polynomial(2, 2)
    W_star = b.quadratic_weights(p_star())
    res = learn_polynomial(f_lin, g_lin, [1.0, -1.0], Q=Q2, R=R2, T=5.0, dt=0.01, basis=b,
                           Wc0=[1.0, 0.0, 1.0], kc=10.0, sigma=1.0, kappa=100.0, forgetting=1.0,
                           extrapolation=grid(5, 1.0, 2), extrapolation_gain=20.0)
    assert res.Wc.shape == (501, 3) and res.Wa.shape == (501, 3)
    assert np.linalg.norm(res.Wc[0] - W_star) / np.linalg.norm(W_star) > 1.0
    np.testing.assert_allclose(res.Wc_final, W_star, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(res.Wa_final, W_star, rtol=1e-4, atol=1e-5)
    # the learned policy is the LQR gain
    Pa = np.array([[res.Wa_final[0], res.Wa_final[1] / 2], [res.Wa_final[1] / 2, res.Wa_final[2]]])
    np.testing.assert_allclose(np.linalg.solve(R2, B.T @ Pa), np.linalg.solve(R2, B.T @ p_star()), atol=1e-4)


def test_generic_negative_control_no_exploration_no_extrapolation_does_not_learn():
    b = Basis.polynomial(2, 2)
    W_star = b.quadratic_weights(p_star())
    res = learn_polynomial(f_lin, g_lin, [1.0, -1.0], Q=Q2, R=R2, T=5.0, dt=0.01, basis=b,
                           Wc0=[1.0, 0.0, 1.0], kc=10.0, sigma=1.0, kappa=100.0, forgetting=1.0)
    assert np.all(np.isfinite(res.Wc_final))
    assert np.linalg.norm(res.Wc_final - W_star) / np.linalg.norm(W_star) > 0.2


def test_generic_law_equals_the_compiled_law_on_the_robot():
    """The numpy law and the compiled kernel give the same rates (robot: f = 0, constant g)."""
    sc = Scenario.from_config(make_cfg("controller=actor_critic_plus"))
    lp = sc.p[cl.P_LEARN:cl.P_LEARN + learners.N_LEARN]
    c = sc.controller.cfg
    g = sc.controller.g
    pts = learners.extrapolation_grid(c.extrapolation.n, c.extrapolation.extent)
    law = _PolyLaw(lambda x: np.zeros(2), lambda x: g, Basis.polynomial(2, 2), sc.controller.Q,
                   sc.controller.R, c.kc, c.ka1, c.ka2, c.sigma, c.forgetting, c.gamma_max, pts,
                   c.extrapolation.gain, lambda t: np.zeros(2), 2, 2)
    rng = np.random.default_rng(1)
    for _ in range(5):
        e = rng.normal(size=2)
        wc, wa = rng.normal(size=3) * 5, rng.normal(size=3) * 5
        M = rng.normal(size=(3, 3))
        gam = M @ M.T + 0.5 * np.eye(3)
        d = np.empty(15)
        learners.rates(e[0], e[1], wc, wa, gam.ravel(), g.ravel(), lp, d)
        dwc, dwa, dgam = d[0:3], d[3:6], d[6:]
        dz = law(0.0, np.concatenate([e, wc, wa, gam.ravel()]))
        np.testing.assert_allclose(dz[2:5], dwc, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(dz[5:8], dwa, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(dz[8:], dgam, rtol=1e-10, atol=1e-10)


def test_generic_rejects_unknown_keywords_and_bad_shapes():
    with pytest.raises(TypeError):
        learn_polynomial(f_lin, g_lin, [1.0, 0.0], Q=Q2, R=R2, T=1.0, dt=0.01, gain=3)
    with pytest.raises(TypeError):
        learn_mlp(f_lin, g_lin, [1.0, 0.0], Q=Q2, R=R2, T=1.0, dt=0.01, width=3)
    with pytest.raises(ValueError, match="R must be 2×2"):
        learn_polynomial(f_lin, g_lin, [1.0, 0.0], Q=Q2, R=np.eye(3), T=1.0, dt=0.01)
    with pytest.raises(ValueError, match="activation"):
        learn_mlp(f_lin, g_lin, [1.0, 0.0], Q=Q2, R=R2, T=0.1, dt=0.01, activation="sigmoidish")
    # what the user's callables return is named as they returned it
    with pytest.raises(ValueError, match=r"g\(x0\) must have shape \(2, m\), one row per state; got shape \(2,\)"):
        learn_polynomial(f_lin, lambda x: np.array([0.0, 1.0]), [1.0, 0.0], Q=Q2, R=np.eye(1), T=1.0, dt=0.01)
    with pytest.raises(ValueError, match=r"f\(x0\) is not finite at x0 = \[1.0, 0.0\]"):
        learn_polynomial(lambda x: np.array([np.nan, 0.0]), g_lin, [1.0, 0.0], Q=Q2, R=R2, T=1.0, dt=0.01)
    with pytest.raises(FloatingPointError, match=r"f\(x\) returned a non-finite value at x = "):
        learn_polynomial(lambda x: np.array([-x[0], 0.0 if x[0] > 0.99 else np.nan]), g_lin, [1.0, 0.0],
                         Q=Q2, R=R2, T=1.0, dt=0.01)
    with pytest.raises(ValueError, match=r"T must be a whole number of steps dt; got T=0.505, dt=0.01"):
        learn_mlp(f_lin, g_lin, [1.0, 0.0], Q=Q2, R=R2, T=0.505, dt=0.01)


@pytest.mark.parametrize("learn,kw,message", [
    ("poly", {"R": np.zeros((2, 2))}, "R must be symmetric positive definite; its smallest eigenvalue is 0"),
    ("poly", {"Q": -np.eye(2)}, "Q must be symmetric positive semi-definite; its smallest eigenvalue is -1"),
    ("poly", {"Q": [[1.0, 0.5], [0.0, 1.0]]}, "Q must be a finite symmetric positive semi-definite matrix"),
    ("poly", {"Q": np.full((2, 2), np.nan)}, "Q must be a finite symmetric positive semi-definite matrix"),
    ("poly", {"Wc0": [np.nan, 0.0, 0.0]}, "Wc0 and Wa0 must be finite"),
    ("poly", {"extrapolation": [[1.0, 2.0, 3.0]]}, "extrapolation states must be finite, with 2 columns"),
    ("mlp", {"prior": np.eye(3)}, r"prior must be None or a matrix P0 (V ≈ xᵀP0x) of shape (2, 2); got shape (3, 3)"),
    ("mlp", {"extent": [1.0, 1.0, 1.0]}, "extent must be a positive number or 2 positive numbers"),
    ("mlp", {"extent": 0.0}, "extent must be a positive number or 2 positive numbers"),
    ("mlp", {"n_points": -1}, "n_points must be a whole number >= 0"),
])
def test_generic_names_the_bad_argument(learn, kw, message):
    """Bad cost matrices, initial weights, extrapolation states, prior, box or sample count are
    named up front (they gave "RK4 step dt too large", LinAlgError or a numpy broadcast error)."""
    fn = learn_polynomial if learn == "poly" else learn_mlp
    args = {"Q": Q2, "R": R2, "T": 0.02, "dt": 0.01, **kw}
    with pytest.raises(ValueError) as e:
        fn(f_lin, g_lin, [1.0, 0.0], **args)
    assert message in str(e.value), str(e.value)


def test_generic_takes_an_empty_extrapolation_as_none():
    kw = dict(Q=Q2, R=R2, T=0.2, dt=0.01, Wc0=[1.0, 0.0, 1.0], kc=10.0, sigma=1.0, kappa=100.0)
    a = learn_polynomial(f_lin, g_lin, [1.0, 0.0], **kw, extrapolation=[])
    b = learn_polynomial(f_lin, g_lin, [1.0, 0.0], **kw)
    assert np.array_equal(a.Wc, b.Wc)


def test_basis_exponents_and_quadratic_weights():
    b = Basis.polynomial(2, 2)
    assert b.exponents.tolist() == [[2, 0], [1, 1], [0, 2]]  # the robot's [e_v², e_v e_w, e_w²]
    assert Basis.polynomial(3, 4).n == 6 + 10 + 15
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    x = np.array([0.7, -1.3])
    assert b(x) @ b.quadratic_weights(P) == pytest.approx(x @ P @ x)
    num = np.array([(b(x + h) - b(x - h)) / 2e-6 for h in np.eye(2) * 1e-6]).T
    np.testing.assert_allclose(b.jacobian(x), num, atol=1e-8)
    # an asymmetric P: xᵀPx is that of its symmetric part; a basis of another order or degree
    A = np.array([[2.0, 0.5], [0.1, 1.0]])
    assert b(x) @ b.quadratic_weights(A) == pytest.approx(x @ A @ x)
    b4 = Basis([[0, 2], [3, 1], [1, 1], [2, 0]])
    assert b4(x) @ b4.quadratic_weights(P) == pytest.approx(x @ P @ x)
    # a basis without the cross term fits only a P without one; a repeated monomial is refused
    assert Basis([[2, 0], [0, 2]]).quadratic_weights(np.diag([2.0, 1.0])).tolist() == [2.0, 1.0]
    with pytest.raises(ValueError, match=r"^quadratic_weights: xᵀPx has the monomials \[\[1, 1\]\] \(exponents\)"):
        Basis([[2, 0], [0, 2]]).quadratic_weights(P)
    with pytest.raises(ValueError, match=r"^quadratic_weights: P of shape \(3, 3\); allowed: \(2, 2\)"):
        b.quadratic_weights(np.eye(3))
    with pytest.raises(ValueError, match=r"^basis: monomials \[\[1, 1\]\] appear more than once"):
        Basis([[2, 0], [1, 1], [0, 2], [1, 1]])


# ---- the robot: the paper's law and the converging options --------------------------------------
def test_faithful_mode_reproduces_its_measured_non_convergence():
    sc, res = run_sc("controller=actor_critic")
    assert res.ok
    conv = summarize(res.frame(), sc.controller)
    wc = res.signals[-1, cl.S_WC:cl.S_WC + 3]
    # ERRATA ("facts measured independently"): Ŵc stays near [10.1, 0.66, 20.15] over 20 s
    np.testing.assert_allclose(wc, [10.085, 0.657, 20.151], atol=0.01)
    assert conv["W_err"] > 1.0 and conv["t_W_5pct"] is None
    assert conv["K_err"] > 0.5


def test_actor_critic_plus_reaches_the_optimum_and_tracks_faster_than_the_paper():
    sc, res = run_sc("controller=actor_critic_plus")
    assert res.ok
    f = res.frame()
    conv = summarize(f, sc.controller)
    assert conv["W_err"] <= 0.01 and conv["Wa_Wc_err"] <= 0.01
    assert conv["V_err"] <= 0.01 and conv["K_err"] <= 0.01 and conv["hjb_residual"] <= 0.01
    assert conv["t_W_5pct"] is not None and conv["t_W_5pct"] < 10.0
    _, paper = run_sc("controller=actor_critic")
    fp = paper.frame()
    for t in (2.0, 5.0, 10.0):
        assert pose_norm(f, t) < pose_norm(fp, t)
    from wmr_exp.metrics import indices

    for e in ("e_x", "e_y", "e_theta"):
        assert indices(f.t.to_numpy(), f[e].to_numpy())["IAE"] < indices(fp.t.to_numpy(), fp[e].to_numpy())["IAE"]


def test_actor_critic_plus_fast_check():
    sc, res = run_sc("controller=actor_critic_plus", "sim.T=6")
    conv = summarize(res.frame(), sc.controller)
    assert conv["W_err"] < 0.05


def test_extrapolation_alone_is_not_enough():
    """ERRATA: extrapolation without forgetting was still 70% off at 20 s."""
    sc, res = run_sc("controller=actor_critic", "controller.extrapolation.n=5")
    assert res.ok
    # 0.698 here; half or twice the extrapolation gain gives 0.86 or 0.55
    assert 0.65 < summarize(res.frame(), sc.controller)["W_err"] < 0.75


def test_the_errata_remedy_reproduces_its_independent_measurement():
    """ERRATA's independent check: extrapolation on a 5x5 grid (gain 1) with forgetting 1 1/s on Γ
    took Ŵc within 1.4% of W* by 10 s and to W* by 20 s, pose error 0.08 at 5 s."""
    sc, res = run_sc("controller=actor_critic", "controller.extrapolation.n=5", "controller.forgetting=1.0")
    assert res.ok
    f = res.frame()
    wc = f[["Wc_0", "Wc_1", "Wc_2"]].to_numpy()
    err = np.linalg.norm(wc - sc.controller.W_star, axis=1) / np.linalg.norm(sc.controller.W_star)
    k10 = int(np.argmin(np.abs(f.t.to_numpy() - 10.0)))
    assert 0.010 < err[k10] < 0.018, err[k10]  # 1.35% here
    assert err[-1] < 1e-3, err[-1]
    assert 0.07 < pose_norm(f, 5.0) < 0.09  # 0.083 here


def test_negative_control_forgetting_without_excitation_does_not_reach_w_star():
    """No probing, no extrapolation: the regressor dies out, forgetting winds Γ up and the
    critic drifts (measured at forgetting 1 1/s: Ŵc indefinite from 10.9 s, diverged at 19.2 s)."""
    sc, res = run_sc("controller=actor_critic", "controller.forgetting=1.0", "controller.exploration=false",
                     "sim.max_steps=100000")
    conv = summarize(res.frame(), sc.controller)
    assert conv["W_err"] > 0.5 and conv["t_W_5pct"] is None


@pytest.mark.parametrize("args, low, high", [
    (["controller=actor_critic_plus", "controller.forgetting=0"], 0.15, 0.18),  # 0.163
    (["controller=actor_critic", "controller.extrapolation.n=5", "controller.extrapolation.gain=5"], 0.39, 0.43),  # 0.410
    (["controller=actor_critic_plus", "controller.extrapolation.n=0", "controller.exploration=false"], 0.72, 0.76),  # 0.739
])
def test_each_remedy_alone_falls_short_as_the_readme_says(args, low, high):
    """README, review of actor_critic_plus's options: the figures of each remedy alone."""
    sc, res = run_sc(*args)
    assert res.ok
    assert low < summarize(res.frame(), sc.controller)["W_err"] < high


def test_forgetting_without_excitation_from_the_papers_actor_diverges_as_the_readme_says():
    """README: from Ŵa(0) = 0, forgetting 2 1/s without probing or extrapolation drives Ŵc
    indefinite from 10.5 s and the run diverges at 18.1 s, Γ at its bound by 10 s."""
    sc, res = run_sc("controller=actor_critic", "controller.forgetting=2", "controller.exploration=false",
                     "sim.max_steps=1000000")
    assert res.status == "diverged" and 17.8 < res.t_end < 18.4, (res.status, res.t_end)
    f = res.frame()
    indefinite = (4 * f.Wc_0 * f.Wc_2 < f.Wc_1 ** 2).to_numpy()
    t = f.t.to_numpy()
    assert 10.3 < t[indefinite.argmax()] < 10.6 and indefinite[indefinite.argmax():].all()
    gamma = np.sqrt(sum(f[c] ** 2 for c in f.columns if c.startswith("Gamma_"))).to_numpy()
    assert gamma[int(np.argmin(np.abs(t - 10.0)))] > 0.95e4


def test_gamma_stays_positive_definite_with_forgetting():
    """Regression: the antisymmetric part of Γ is never fed back (it grew as e^{βt})."""
    sc, res = run_sc("controller=actor_critic_plus", "controller.forgetting=2.0", "controller.Wa0=null")
    assert res.ok
    G = res.signals[:, cl.S_GAM:cl.S_GAM + 9].reshape(-1, 3, 3)
    assert np.abs(G - G.transpose(0, 2, 1)).max() < 1e-9 * np.abs(G).max()
    assert np.linalg.eigvalsh(G[-1]).min() > 0


def test_covariance_resetting_resets():
    sc, res = run_sc("controller=actor_critic", "controller.reset_below=1.0", "sim.T=2")
    assert res.ok
    G = res.signals[:, cl.S_GAM:cl.S_GAM + 9].reshape(-1, 3, 3)
    lam = np.linalg.eigvalsh(G).min(axis=1)
    # without resetting λ_min collapses far below 1 in the first second; with it, Γ jumps
    # back to Γ(0) = κ I = 2000 I: at the sample of each jump Γ is (nearly, one output period
    # of the law after the reset) that matrix again
    assert (np.diff(lam) > 100).any()
    kappa = float(sc.gamma0[0])
    assert kappa == 2000.0 and np.array_equal(sc.gamma0.reshape(3, 3), kappa * np.eye(3))
    # the reset happens between output samples and Γ contracts again at once, but a sample soon
    # after a reset sees most of κ (a reset to less would stay far below)
    assert lam[len(lam) // 2:].max() > 0.5 * kappa
    # the reset itself (engine._maybe_reset, called after every step): Γ ← Γ(0) exactly when
    # λ_min(Γ) < reset_below, untouched otherwise
    from wmr_exp.engine import _maybe_reset

    x = sc.x0.copy()
    low = np.diag([0.5, 30.0, 900.0])
    x[cl.X_GAM:cl.X_GAM + 9] = low.ravel()
    _maybe_reset(x, sc.gamma0, 1.0)
    assert np.array_equal(x[cl.X_GAM:cl.X_GAM + 9], sc.gamma0)
    x[cl.X_GAM:cl.X_GAM + 9] = low.ravel()
    _maybe_reset(x, sc.gamma0, 0.4)
    assert np.array_equal(x[cl.X_GAM:cl.X_GAM + 9], low.ravel())


# ---- the MLP learner ---------------------------------------------------------------------------
def test_mlp_value_and_policy_vanish_at_zero_error_and_the_value_is_never_negative():
    """V̂(0) = 0, V̂ ≥ 0 and τ̂_o(0) = 0 by construction (README): exactly, for the trained networks
    of any seed, while elsewhere they are not zero."""
    rng = np.random.default_rng(0)
    E = rng.uniform(-2.0, 2.0, size=(200, 2))
    for seed in (0, 5):
        _, res = run_sc("controller=mlp_actor_critic", "sim.T=0.1", "controller.prior_steps=20", f"seed={seed}")
        lr = res.learner
        assert lr.value(np.zeros((1, 2))).tolist() == [0.0]
        assert lr.policy(np.zeros((1, 2))).tolist() == [[0.0, 0.0]]
        V, U = lr.value(E), lr.policy(E)
        assert V.min() >= 0.0 and V.max() > 0.0 and np.abs(U).max() > 0.0


def test_mlp_is_deterministic_for_a_seed_and_differs_across_seeds():
    _, a = run_sc("controller=mlp_actor_critic", "sim.T=0.25", "controller.prior_steps=50")
    _, b = run_sc("controller=mlp_actor_critic", "sim.T=0.25", "controller.prior_steps=50")
    _, c = run_sc("controller=mlp_actor_critic", "sim.T=0.25", "controller.prior_steps=50", "seed=1")
    assert a.ok and a.signals.tobytes() == b.signals.tobytes()
    sa, sb, sc_ = a.learner.state_dict(), b.learner.state_dict(), c.learner.state_dict()
    for part in ("critic", "actor"):
        for k in sa[part]:
            assert sa[part][k].numpy().tobytes() == sb[part][k].numpy().tobytes()
    assert any(not np.array_equal(sa["critic"][k].numpy(), sc_["critic"][k].numpy()) for k in sa["critic"])
    for name in ("mlp_loss_critic", "mlp_loss_actor", "mlp_delta", "mlp_V_hat", "mlp_norm_critic"):
        assert np.array_equal(a.extra[name], b.extra[name], equal_nan=True)
    assert len(a.extra["mlp_delta"]) == len(a.signals) == 51


def test_mlp_learning_lowers_the_hjb_residual_on_a_short_horizon():
    common = ("controller=mlp_actor_critic", "sim.T=1.5")
    sc, learned = run_sc(*common)
    _, frozen = run_sc(*common, "controller.freeze=true")  # same warm start, no learning
    c_l = summarize(learned.frame(), sc.controller, learned.learner)
    c_f = summarize(frozen.frame(), sc.controller, frozen.learner)
    assert c_l["hjb_residual"] < 0.5 * c_f["hjb_residual"]
    assert c_l["V_err"] < c_f["V_err"]


def test_external_path_keeps_the_chunk_contract():
    sc = Scenario.from_config(make_cfg("controller=mlp_actor_critic", "sim.T=0.2"))
    seen = []
    a = simulate(sc, chunk=0.07, on_chunk=lambda rows: seen.append(rows.copy()))
    assert sc.sampled
    assert np.concatenate(seen).tobytes() == a.signals.tobytes()
    b = simulate(sc, chunk=5.0)
    assert a.signals.tobytes() == b.signals.tobytes()
    f = a.frame()
    assert list(f.columns[:cl.N_SIG]) == list(cl.SIGNALS) and "mlp_loss_critic" in f
    assert (f["Wc_0"] == 0).all() and np.isfinite(f[list(cl.SIGNALS)].to_numpy()).all()
    assert np.isfinite(f["delta"]).all() and (f["delta"] != 0).any()


def test_mlp_run_directory(tmp_path):
    from wmr_exp.app import run

    s = run(make_cfg("controller=mlp_actor_critic", "sim.T=0.3"), tmp_path)
    assert s["status"] == "ok" and s["mode"] == "sampled"
    assert s["Wc"] is None and set(s["convergence"]) >= {"V_err", "K_err", "hjb_residual"}
    assert (tmp_path / "learner.pt").exists()
    ts = pd.read_parquet(tmp_path / "timeseries.parquet")
    assert {"mlp_loss_critic", "mlp_norm_actor", "mlp_V_err"} <= set(ts.columns)
    m = pd.read_csv(tmp_path / "metrics.csv")
    assert {"V_err", "K_err", "K_greedy_err", "hjb_residual", "t_W_5pct", "W_err"} <= set(m.columns)


def test_torch_is_not_imported_by_the_other_controllers(tmp_path):
    code = ("import sys; from conftest import make_cfg; from wmr_exp.app import run; "
            f"run(make_cfg('controller=actor_critic_plus', 'sim.T=0.2'), {str(tmp_path)!r}); "
            "assert 'torch' not in sys.modules, 'torch imported'")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT / "tests", capture_output=True, text=True,
                       timeout=300, env={**__import__("os").environ, "PYTHONPATH": f"{ROOT}:{ROOT / 'tests'}"})
    assert p.returncode == 0, p.stderr


def test_generic_mlp_lowers_its_hjb_residual_and_is_deterministic():
    P = p_star()
    kw = dict(Q=Q2, R=R2, T=1.0, dt=0.01, critic=(2, 16, 4), actor=(1, 16), n_points=32, extent=1.5,
              prior=2 * np.eye(2), prior_steps=100, seed=3)
    a = learn_mlp(f_lin, g_lin, [1.0, -1.0], **kw)
    b = learn_mlp(f_lin, g_lin, [1.0, -1.0], **kw)
    assert np.array_equal(a.losses, b.losses, equal_nan=True) and np.array_equal(a.x, b.x)
    E = grid(7, 1.5, 2)
    Gs = np.broadcast_to(B, (len(E), 2, 2))
    F = E @ A.T
    from wmr_exp.mlp import MLPActorCritic

    L0 = MLPActorCritic(n_x=2, n_u=2, Q=Q2, R=R2, critic_depth=2, critic_width=16, critic_features=4,
                        actor_depth=1, actor_width=16, n_points=32, extent=1.5, seed=3)
    L0.fit_prior(2 * np.eye(2), lambda X: np.broadcast_to(B, (len(X), 2, 2)), steps=100)
    before = np.sqrt(np.mean(L0.residual(E, F, Gs) ** 2))
    after = np.sqrt(np.mean(a.learner.residual(E, F, Gs) ** 2))
    assert after < 0.5 * before
    Vs = np.einsum("bi,ij,bj->b", E, P, E)
    V0 = np.einsum("bi,ij,bj->b", E, 2 * np.eye(2), E)
    assert np.linalg.norm(a.learner.value(E) - Vs) < np.linalg.norm(V0 - Vs)


def test_generic_mlp_takes_the_step_size_warm_up():
    """learn_mlp(lr_warmup=k): the first k learning steps ramp up as for the robot's learner;
    the default 0 leaves the steps as they were."""
    kw = dict(Q=Q2, R=R2, T=0.3, dt=0.01, critic=(1, 8, 4), actor=(1, 8), n_points=8, extent=1.5,
              prior=2 * np.eye(2), prior_steps=20, seed=1)
    plain, off = (learn_mlp(f_lin, g_lin, [1.0, -1.0], **kw, **extra) for extra in ({}, {"lr_warmup": 0.0}))
    warm = learn_mlp(f_lin, g_lin, [1.0, -1.0], **kw, lr_warmup=100.0)
    assert np.array_equal(plain.losses, off.losses, equal_nan=True)
    assert not np.array_equal(plain.losses, warm.losses, equal_nan=True)  # smaller first steps
    assert np.array_equal(warm.losses, learn_mlp(f_lin, g_lin, [1.0, -1.0], **kw, lr_warmup=100.0).losses,
                          equal_nan=True)


def test_time_within():
    t = np.arange(6.0)
    assert time_within(t, np.array([1, 0.01, 1, 0.04, 0.03, 0.02])) == 3.0
    assert time_within(t, np.array([0.01] * 6)) == 0.0
    assert time_within(t, np.array([0.01] * 5 + [0.2])) is None


@pytest.mark.slow
def test_mlp_reaches_the_optimum_on_the_paper_scenario(tmp_path):
    """The learner's spread, not one seed (README): over seeds 0-7 of the paper scenario (20 s)
    the value, greedy-policy gain and actor gain errors against the Riccati optimum are within
    5% in the median and 15% on every seed (no seed stuck).  Without the step-size warm-up two
    of these seeds stayed 64-85% off."""
    from wmr_exp.app import run
    from wmr_exp.batch import simulate_batch

    s = run(make_cfg("controller=mlp_actor_critic", "disturbance=paper"), tmp_path)
    assert s["status"] == "ok" and s["convergence"]["V_err"] <= 0.05, s["convergence"]
    json.dumps(s["convergence"])
    scs = [Scenario.from_config(make_cfg("controller=mlp_actor_critic", f"seed={k}")) for k in range(8)]
    runs = simulate_batch(scs)
    assert [r.status for r in runs] == ["ok"] * 8
    conv = [summarize(r.frame(), sc.controller, r.learner) for sc, r in zip(scs, runs)]
    for key in ("V_err", "K_greedy_err", "K_err"):
        v = np.array([c[key] for c in conv])
        assert np.median(v) <= 0.05 and v.max() <= 0.15, (key, v.round(3))


def test_convergence_metrics_of_known_weights():
    """summarize() on weights given in closed form, with a coupled cost (W*'s cross weight ≠ 0):
    at W* every error is 0; an actor at 2W* has twice the gain (K_err = 1) while the critic's
    greedy gain stays exact; a critic at 2W* has twice the value (V_err = 1, K_greedy_err = 1)."""
    import types

    import pandas as pd

    from wmr_exp.convergence import summarize
    from wmr_exp.optimal import riccati
    from wmr_exp.plant import PlantParams

    g = PlantParams(4.5, 2.7, 0.1, 0.05, "paper").g()
    Q, R = np.array([[5.0, 2.0], [2.0, 3.0]]), np.array([[1.0, 0.3], [0.3, 2.0]])
    P, K, Ws = riccati(g, Q, R)
    assert abs(Ws[1]) > 0.03 * abs(Ws).max()
    ctrl = types.SimpleNamespace(P=P, K=K, W_star=Ws, g=g, Q=Q, R=R, initial_weights=None)
    t = np.linspace(0.0, 1.0, 11)

    def conv(wc, wa):
        frame = pd.DataFrame({"t": t, "e_v": np.linspace(-1, 2, 11), "e_w": np.linspace(1, -0.5, 11),
                              **{f"Wc_{i}": 0 * t + wc[i] for i in range(3)},
                              **{f"Wa_{i}": 0 * t + wa[i] for i in range(3)}})
        return summarize(frame, ctrl)

    at = conv(Ws, Ws)
    for k in ("W_err", "Wa_Wc_err", "V_err", "K_err", "K_greedy_err", "hjb_residual"):
        assert at[k] == pytest.approx(0.0, abs=1e-12), k
    assert at["t_W_5pct"] == 0.0
    actor = conv(Ws, 2 * Ws)
    assert actor["K_err"] == pytest.approx(1.0, rel=1e-12) and actor["K_greedy_err"] == pytest.approx(0.0, abs=1e-12)
    assert actor["V_err"] == pytest.approx(0.0, abs=1e-12) and actor["Wa_Wc_err"] == pytest.approx(1.0, rel=1e-12)
    # δ = eᵀQe + τᵀRτ + ∇Vᵀgτ with τ = −2Ke, ∇V = 2Pe: eᵀ(Q + 4KᵀRK − 4PgK)e = eᵀ(Q + 4PSP − 4PSP)e = eᵀQe
    assert actor["hjb_residual"] == pytest.approx(1.0, rel=1e-9)
    critic = conv(2 * Ws, Ws)
    assert critic["V_err"] == pytest.approx(1.0, rel=1e-12) and critic["K_greedy_err"] == pytest.approx(1.0, rel=1e-12)
    assert critic["K_err"] == pytest.approx(0.0, abs=1e-12) and critic["W_err"] == pytest.approx(1.0, rel=1e-12)

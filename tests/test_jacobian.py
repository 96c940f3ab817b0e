"""The chain-rule Jacobian of the closed loop (∂f/∂x and ∂f/∂t) equals central differences of
the whole loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import make_cfg

from wmr_exp import closedloop as cl
from wmr_exp import integrator, jacobian, learners
from wmr_exp.engine import Scenario, simulate

CASES = [
    (),
    ("controller=actor_critic_plus",),
    ("controller=actor_critic_plus", "controller.forgetting=2.0"),
    ("controller=actor_critic", "controller.freeze=true"),
    ("controller=lqr", "trajectory=figure8"),
    ("controller=pd", "trajectory=varying"),
    ("controller=pd", "sim=sampled"),
    ("controller=actor_critic", "sim=sampled", "disturbance=random"),
    ("controller=actor_critic", "controller.observer=false", "plant=mismatch"),
    ("controller=actor_critic", "controller.feedforward=false", "plant=textbook", "trajectory=sinusoid"),
    ("controller=lqr", "plant=saturated"),
    ("controller=actor_critic", "plant=payload", "trajectory=line", "disturbance=sum"),
    ("controller=actor_critic_plus", "trajectory=figure8", "disturbance=fast"),
    ("controller=pd", "trajectory=sinusoid", "disturbance=random"),
    ("controller=lqr", "disturbance=impulse", "disturbance.impulse.t_on=0.3", "disturbance.impulse.width=0.2"),
    ("controller=actor_critic", "sim=sampled", "trajectory=varying", "plant=saturated"),
]


def jacobians(sc, x, t, hold, with_t=False):
    n = x.shape[0]
    sig, f0 = np.zeros(cl.N_SIG), np.zeros(n)
    cl.closed_loop(t, x, sc.p, sc.table, hold, sig, f0)
    ja, fta = np.zeros((n, n)), np.zeros(n)
    covered = jacobian.analytic(t, x, sc.p, sc.table, hold, sc.active, sig, ja, fta, jacobian.make_work(n))
    jf, ftf = np.zeros((n, n)), np.zeros(n)
    integrator.fd_jacobian(t, x, sc.p, sc.table, hold, sc.active, np.zeros(cl.N_SIG), jf,
                           np.zeros(n), np.zeros(n), np.zeros(n))
    integrator._time_derivative(t, x, sc.p, sc.table, hold, np.zeros(cl.N_SIG), ftf, np.zeros(n), np.zeros(n))
    if with_t:
        return covered, ja, jf, sig, fta, ftf
    return covered, ja, jf, sig


def random_states(sc, rng, k):
    """States around the initial one: every active state moved, the learner's too."""
    for _ in range(k):
        x = sc.x0.copy()
        a = sc.active
        x[a] += rng.normal(scale=0.5, size=a.sum()) * np.maximum(1.0, np.abs(x[a]) * 0.2)
        yield x


@pytest.mark.parametrize("overrides", CASES, ids=lambda o: " ".join(o) or "paper")
def test_chain_rule_jacobian_equals_central_differences(overrides):
    sc = Scenario.from_config(make_cfg(*overrides))
    rng = np.random.default_rng(7)
    hold = np.zeros(cl.N_HOLD)
    if sc.sampled:  # held torque and measurements of a tick
        hold[cl.H_USE] = 1.0
        hold[[cl.H_TAU1, cl.H_TAU2, cl.H_EV, cl.H_EW, cl.H_V, cl.H_W]] = rng.normal(size=6)
    saturated_seen = False
    # inside and after the probing window (t < 2 s), and while the impulse is on (0.3..0.5 s)
    for i, x in enumerate(random_states(sc, rng, 8)):
        t = (0.05, 0.42, 0.79, 1.16, 1.53, 2.61, 7.3, 13.9)[i]
        covered, ja, jf, sig, fta, ftf = jacobians(sc, x, t, hold, with_t=True)
        assert covered
        scale = np.abs(jf).max(axis=1, keepdims=True) + 1.0
        err = np.abs(ja - jf) / scale
        assert err.max() < 1e-6, (overrides, np.unravel_index(err.argmax(), err.shape), err.max())
        assert np.abs(ja).max() > 0
        # ∂f/∂t: the same chain rule with t as an input, against the loop differenced in t
        err_t = np.abs(fta - ftf) / (np.abs(ftf).max() + 1.0)
        assert err_t.max() < 1e-6, (overrides, t, int(err_t.argmax()), err_t.max(), fta, ftf)
        saturated_seen |= bool(np.any(np.abs(sig[cl.S_TAU:cl.S_TAU + 2]) > sc.true_plant.tau_max))
    if "plant=saturated" in overrides:
        assert saturated_seen  # the clipped channel's zero gradient was exercised


ACTIVE_CASES = CASES + [("plant=lagrangian",), ("plant=lagrangian", "controller=pd"),
                        ("controller=actor_critic", "controller.observer=false")]


@pytest.mark.parametrize("overrides", ACTIVE_CASES, ids=lambda o: " ".join(o) or "paper")
def test_the_step_over_the_active_states_is_the_full_step(overrides):
    """integrator._step works on the active states only: every other state's derivative must be
    identically zero, and then the step equals, to the bit, the same step over all states (its
    error norm is the RMS over the states each advances: the same sum over m or over n)."""
    sc = Scenario.from_config(make_cfg(*overrides))
    rng = np.random.default_rng(3)
    n = sc.x0.shape[0]
    hold = np.zeros(cl.N_HOLD)
    if sc.sampled:
        hold[cl.H_USE] = 1.0
        hold[[cl.H_TAU1, cl.H_TAU2, cl.H_EV, cl.H_EW, cl.H_V, cl.H_W]] = rng.normal(size=6)
    wk = integrator.make_work(n)
    sig, jac, w, piv, ft, f0, fa, u, xn, k, _, dense, jw, nz, act = wk
    m = integrator.active_indices(sc.active, act)
    assert 0 < m < n and list(act[:m]) == list(np.flatnonzero(sc.active))
    for i, x in enumerate(random_states(sc, rng, 4)):
        t = (0.05, 0.79, 2.61, 7.3)[i]
        cl.closed_loop(t, x, sc.p, sc.table, hold, sig, f0)
        assert np.all(f0[~sc.active] == 0.0), (overrides, np.flatnonzero(f0[~sc.active]))
        integrator._jacobian(t, x, f0, sc.p, sc.table, hold, sc.active, sig, jac, ft, fa, u, xn, jw)
        out = []
        for idx in (act[:m].copy(), np.arange(n)):
            r = integrator._step(t, x, 1e-4, sc.p, sc.table, hold, sig, jac, ft, f0, w, piv, u, fa, k, xn,
                                 dense, sc.rtol, sc.atol, nz, idx, idx.shape[0])
            out.append((r, xn.copy(), dense.copy()))
        (r1, x1, d1), (r2, x2, d2) = out
        assert r1[:2] == r2[:2] and r1[0] and r1[1]
        assert r1[2] == pytest.approx(r2[2] * math.sqrt(n / m), rel=1e-12)
        assert x1.tobytes() == x2.tobytes() and d1.tobytes() == d2.tobytes()
        assert np.abs(x1 - x).max() > 0


def test_uncovered_plants_fall_back_to_differences():
    sc = Scenario.from_config(make_cfg("plant=lagrangian"))
    covered, _, _, _ = jacobians(sc, sc.x0.copy(), 0.1, np.zeros(cl.N_HOLD))
    assert not covered


def test_the_steps_use_the_chain_rule_jacobian_and_the_run_matches_the_errata_value():
    """What the integrator's step factors (``integrator._jacobian``, as Rodas4 calls it) is the
    whole loop differenced, ∂f/∂x and ∂f/∂t, along states of the paper run; and the run with it
    gives the independently computed weights at t = 0.3 s."""
    sc = Scenario.from_config(make_cfg("sim.T=2"))
    n, hold = sc.x0.shape[0], np.zeros(cl.N_HOLD)
    for x, t in zip(random_states(sc, np.random.default_rng(3), 4), (0.02, 0.3, 1.1, 1.9)):
        sig, f0 = np.zeros(cl.N_SIG), np.zeros(n)
        cl.closed_loop(t, x, sc.p, sc.table, hold, sig, f0)
        jac, ft = np.zeros((n, n)), np.zeros(n)
        integrator._jacobian(t, x, f0, sc.p, sc.table, hold, sc.active, sig, jac, ft, np.zeros(n), np.zeros(n),
                             np.zeros(n), jacobian.make_work(n))
        _, _, jf, _, _, ftf = jacobians(sc, x, t, hold, with_t=True)
        assert (np.abs(jac - jf) / (np.abs(jf).max(axis=1, keepdims=True) + 1.0)).max() < 1e-6
        assert (np.abs(ft - ftf) / (np.abs(ftf).max() + 1.0)).max() < 1e-6
    res = simulate(sc)
    last = res.signals[-1]
    errata = np.array([10.1359, 0.5926, 20.2208, 0.4592, -1.9055, 20.1549])  # ERRATA, t = 0.3 s
    at = res.signals[int(round(0.3 / sc.dt))]
    np.testing.assert_allclose(np.r_[at[cl.S_WC:cl.S_WC + 3], at[cl.S_WA:cl.S_WA + 3]], errata, atol=1e-4)
    assert res.ok and np.isfinite(last).all()


def rates_fd(u, g, lp):
    """Central differences of learners.rates over u = (e_v, e_w, Ŵc, Ŵa, Γ)."""
    def f(v):
        out = np.zeros(15)
        learners.rates(v[0], v[1], v[2:5].copy(), v[5:8].copy(), v[8:17].copy(), g, lp, out)
        return out

    L = np.zeros((15, 17))
    for k in range(17):
        d = 6e-6 * max(1.0, abs(u[k]))
        a, b = u.copy(), u.copy()
        a[k] += d
        b[k] -= d
        L[:, k] = (f(a) - f(b)) / (2 * d)
    return L


@pytest.mark.parametrize("overrides", [
    ("controller=actor_critic",),
    ("controller=actor_critic_plus",),  # extrapolation points
    ("controller=actor_critic_plus", "controller.forgetting=2.0", "controller.gamma_max=1e6"),
    ("controller=actor_critic", "controller.sigma=0.3", "plant=textbook"),
], ids=" ".join)
def test_learner_laws_jacobian_equals_central_differences(overrides):
    sc = Scenario.from_config(make_cfg(*overrides))
    lp = sc.p[cl.P_LEARN:]
    g = np.array(sc.nominal_plant.g()).ravel()
    rng = np.random.default_rng(3)
    for _ in range(5):
        u = np.r_[rng.normal(scale=0.5, size=2), sc.x0[cl.X_WC:cl.X_WC + 15] + rng.normal(size=15)]
        gam = u[8:17].reshape(3, 3)
        u[8:17] = (gam + gam.T + 50 * np.eye(3)).ravel() + rng.normal(scale=1e-3, size=9)  # not exactly symmetric
        L = np.zeros((15, 17))
        learners.rates_jacobian(u[0], u[1], u[2:5].copy(), u[5:8].copy(), u[8:17].copy(), g, lp, L,
                                learners.make_tangent_work())
        F = rates_fd(u, g, lp)
        scale = np.abs(F).max(axis=1, keepdims=True) + 1.0
        assert (np.abs(L - F) / scale).max() < 1e-7
        assert np.abs(L).max() > 0

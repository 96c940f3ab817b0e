"""Numerics of the engine, each against an independent truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import solve_continuous_are

from conftest import make_cfg
from wmr_exp import closedloop as cl
from wmr_exp import kinematics
from wmr_exp.engine import Scenario, simulate
from wmr_exp.optimal import riccati
from wmr_exp.plant import PlantParams
from wmr_exp.reference import ReferenceLoop

ERRATA_T03_WC = [10.1359, 0.5926, 20.2208]
ERRATA_T03_WA = [0.4592, -1.9055, 20.1549]


def sim(*overrides, fixed_h=0.0):
    sc = Scenario.from_config(make_cfg(*overrides))
    return sc, simulate(sc, fixed_h=fixed_h)


def test_reference_generator_matches_the_analytic_circle():
    sc, r = sim("sim.T=5", "sim.rtol=1e-10", "sim.atol=1e-12")
    assert r.ok
    t = r.column("t")
    v, w = 0.5, 0.4
    np.testing.assert_allclose(r.column("x_d"), v / w * np.sin(w * t), atol=1e-8)
    np.testing.assert_allclose(r.column("y_d"), v / w * (1 - np.cos(w * t)), atol=1e-8)
    np.testing.assert_allclose(r.column("theta_d"), w * t, atol=1e-8)


@pytest.mark.parametrize("option", ["figure8", "varying", "sinusoid", "circle"])
def test_reference_accelerations_match_differences_of_the_rates(option):
    """(v̈_r, ẅ_r), which ∂f/∂t of the loop uses, against a Richardson-extrapolated central
    difference of the rates (v̇_r, ẇ_r) (error O(h⁴)), early and late in a run (a relative step
    grows with t: a difference taken that way was off by 1e-6 at t = 34 s)."""
    from wmr_exp import trajectory

    sc = Scenario.from_config(make_cfg(f"trajectory={option}"))
    p, o = sc.p, cl.P_TRAJ

    def rates(t):
        return np.array(trajectory.velocity(p, t, o)[2:])

    def difference(t, h):
        return (rates(t + h) - rates(t - h)) / (2 * h)

    for t in (0.0, 0.7, 5.3, 34.35, 1000.0):
        h = 1e-3
        ref = (4 * difference(t, h / 2) - difference(t, h)) / 3
        got = np.array(trajectory.acceleration(p, t, o))
        scale = max(1.0, float(np.abs(ref).max()))
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9 * scale, err_msg=f"t = {t}")
    if option == "figure8":  # not constant: the check above compares something
        assert np.abs(trajectory.acceleration(p, 5.3, o)).max() > 1e-3


def test_heading_error_is_reported_in_minus_pi_to_pi():
    """A start heading 3 rad off: the PD run's robot turns the long way and ends a whole turn from
    the reference heading (θ_d − θ → −2π), tracking it (the law sees e_θ only through sin and
    cos).  e_θ is reported wrapped, so it goes to 0 and its indices do not count the turn."""
    a = np.linspace(-20.0, 20.0, 4001)
    w = np.array([kinematics.wrap(v) for v in a])
    assert (w >= -math.pi).all() and (w < math.pi).all()
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    sc, r = sim("controller=pd", "sim.q0=[1,1,3.0]", "sim.T=40")
    assert r.ok
    raw = r.column("theta_d") - r.column("theta")
    assert raw[-1] < -6.0  # a whole turn off, unwrapped
    e = r.column("e_theta")
    np.testing.assert_allclose(e, np.angle(np.exp(1j * raw)), atol=1e-9)
    assert (e >= -math.pi).all() and (e < math.pi).all() and abs(e[-1]) < 0.05
    # the run that does not wind is unchanged: e_θ is θ_d − θ itself
    _, r0 = sim("controller=pd", "sim.T=5")
    np.testing.assert_array_equal(r0.column("e_theta"), r0.column("theta_d") - r0.column("theta"))


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8, 11, 25, 28])
def test_lu_solve_matches_numpy(n):
    """The integrator's LU with partial pivoting and its four-rows-at-a-time substitution
    against numpy's LAPACK solve, on matrices that need row exchanges (every size covers the
    blocks of four and the rows left over)."""
    from wmr_exp.integrator import _lu, _solve

    rng = np.random.default_rng(n)
    for trial in range(5):
        a = rng.standard_normal((n, n))
        a[0, 0] = 1e-3 * (trial + 1)  # a small leading pivot: forces an exchange (n > 1)
        b = rng.standard_normal(n)
        lu, piv = a.copy(), np.zeros(n, dtype=np.int64)
        if trial % 2:  # zeros, as in the loop's iteration matrix: the pivot rows' skipped terms
            a[rng.random((n, n)) < 0.4] = 0.0
            a[np.arange(n), np.arange(n)] += 2.0
            lu = a.copy()
        assert _lu(lu, piv, np.zeros(n, dtype=np.int64), n)
        x = b.copy()
        _solve(lu, piv, x, n)
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-9, atol=1e-11)
    assert not _lu(np.zeros((n, n)), np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), n)


def test_rodas4_converges_with_order_four():
    """Fixed steps on the smooth LQR loop; error against a tight Radau solution of the
    independent reference right-hand side."""
    base = ("controller=lqr", "sim.T=2", "sim.dt=0.2")
    _, _, y_true = ReferenceLoop(make_cfg(*base)).solve(2.0, method="Radau", rtol=1e-12, atol=1e-14)
    errs = []
    hs = [0.1, 0.05, 0.025]
    for h in hs:
        _, r = sim(*base, fixed_h=h)
        last = r.signals[-1]
        state = np.r_[last[cl.S_X:cl.S_X + 3], last[cl.S_V:cl.S_V + 2]]
        errs.append(np.abs(state - y_true[:5]).max())
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(len(errs) - 1)]
    assert all(3.5 < o < 4.8 for o in orders), (errs, orders)


def test_step_error_norm_is_the_rms_over_the_advanced_states_only():
    # Hairer's norm over the states the step advances: a loop's constant states (a PD loop's
    # learner) must not dilute the error estimate
    from wmr_exp.engine import Scenario
    from wmr_exp.integrator import error_norm

    sc = Scenario.from_config(make_cfg("controller=pd"))
    act = np.flatnonzero(sc.active).astype(np.int64)
    assert 0 < len(act) < len(sc.active)  # the PD loop leaves states constant
    rng = np.random.default_rng(3)
    x, xn = rng.normal(size=len(sc.active)), rng.normal(size=len(sc.active))
    e = rng.normal(size=len(act)) * 1e-6
    rtol, atol = 1e-7, 1e-9
    scale = atol + rtol * np.maximum(np.abs(x[act]), np.abs(xn[act]))
    want = np.sqrt(np.mean((e / scale) ** 2))
    assert error_norm(e, x, xn, act, len(act), rtol, atol) == pytest.approx(want, rel=1e-12)


def test_paper_loop_matches_errata_value_and_radau_at_0_3s():
    ov = ("sim.T=0.3", "sim.dt=0.05", "sim.rtol=1e-9", "sim.atol=1e-11")
    _, r = sim(*ov)
    last = r.signals[-1]
    wc, wa = last[cl.S_WC:cl.S_WC + 3], last[cl.S_WA:cl.S_WA + 3]
    np.testing.assert_allclose(wc, ERRATA_T03_WC, atol=1e-4)
    np.testing.assert_allclose(wa, ERRATA_T03_WA, atol=1e-4)
    ref = ReferenceLoop(make_cfg(*ov))
    _, _, y = ref.solve(0.3, method="Radau", rtol=1e-10, atol=1e-12)
    wc_ref, wa_ref = ref.weights(y)
    np.testing.assert_allclose(wc, wc_ref, atol=2e-6)
    np.testing.assert_allclose(wa, wa_ref, atol=2e-6)


REFERENCE_CASES = {
    "lqr-varying-step-coupled_QR": (
        "controller=lqr", "trajectory=varying", "disturbance=step", "disturbance.step.t_on=0.7",
        "disturbance.step.t_off=1.3", "controller.Q=[[5,1],[1,2]]", "controller.R=[[1,0],[0,3]]"),
    "pd-sinusoid-fast-mismatch-eta0": (
        "controller=pd", "controller.kp=[5,3]", "controller.kd=[0.1,0.3]", "trajectory=sinusoid",
        "disturbance=fast", "plant=mismatch", "sim.eta0=[0.2,-0.1]"),
    "actor_critic-line-impulse-payload": (
        "controller=actor_critic", "trajectory=line", "disturbance=impulse", "disturbance.impulse.t_on=0.5",
        "disturbance.impulse.width=0.2", "plant=payload", "controller.Wa0=null"),
    "actor_critic-textbook-sum-offsets": (
        "controller=actor_critic", "plant=textbook", "disturbance=sum", "controller.feedforward=false",
        "controller.xi=[5,20]", "sim.q0=[0.5,-0.3,1.0]", "trajectory.q_d0=[0.1,0.2,-0.3]"),
    "actor_critic-frozen-known_payload": (
        "controller=actor_critic", "controller.freeze=true", "controller.observer=false", "plant=payload",
        "plant.payload.known=true", "disturbance.paper.scale=3"),
}


@pytest.mark.parametrize("overrides", list(REFERENCE_CASES.values()), ids=list(REFERENCE_CASES))
def test_engine_matches_the_independent_reference_across_scenarios(overrides):
    """The reference builds its plant gains, reference velocities, disturbance, initial state and
    LQR gain from the config itself; the engine's loop, at tight tolerances, follows its LSODA
    solution on scenarios that exercise each of those (coupled Q and R, unequal gains, switching
    disturbances, plant mismatch and payload, nonzero initial velocity and offsets)."""
    cfg = make_cfg(*overrides, "sim.T=2", "sim.dt=0.05", "sim.rtol=1e-10", "sim.atol=1e-12")
    sc = Scenario.from_config(cfg)
    r = simulate(sc)
    assert r.ok
    ref = ReferenceLoop(cfg)
    # the engine's initial state is the reference's, entry by entry
    np.testing.assert_allclose(np.r_[sc.x0[0:5], sc.x0[6:9], sc.x0[cl.X_Z:]], ref.y0(), rtol=0, atol=1e-15)
    t, ys, _ = ref.solve(2.0, method="LSODA", rtol=1e-11, atol=1e-13, t_eval=r.column("t"))
    assert len(t) == len(r.column("t"))
    for name, row in (("x", 0), ("y", 1), ("theta", 2), ("v", 3), ("w", 4)):
        np.testing.assert_allclose(r.column(name), ys[row], rtol=0, atol=1e-8, err_msg=name)
    if "controller=actor_critic" in overrides:
        np.testing.assert_allclose(r.signals[:, cl.S_WC:cl.S_WC + 3], ys[10:13].T, rtol=1e-7, atol=1e-6)
        np.testing.assert_allclose(r.signals[:, cl.S_WA:cl.S_WA + 3], ys[13:16].T, rtol=1e-7, atol=1e-6)
    tau_d = np.array([ref.disturbance(ti) for ti in t])
    np.testing.assert_allclose(r.signals[:, cl.S_TAUD:cl.S_TAUD + 2], tau_d, rtol=0, atol=1e-14)


def test_reference_refuses_what_it_does_not_cover():
    for ov, key in ((("disturbance=random",), "disturbance.profiles"), (("trajectory=figure8",), "trajectory.name"),
                    (("controller=mlp_actor_critic",), "controller.kind"), (("plant=lagrangian",), "plant.model"),
                    (("plant=saturated",), "plant.tau_max"), (("sim=sampled",), "sim.mode"),
                    (("controller.forgetting=0.1",), "controller.forgetting")):
        with pytest.raises(ValueError, match=rf"ReferenceLoop: {key}=.*allowed") as e:
            ReferenceLoop(make_cfg(*ov))
        assert "\n" not in str(e.value)


@pytest.mark.slow
def test_paper_loop_matches_radau_over_the_full_horizon():
    sc, r = sim()
    ref = ReferenceLoop(make_cfg())
    # for states the loop does not depend on (zero Jacobian columns) scipy's difference
    # Jacobian enlarges its step until it overflows to inf, which still gives those columns'
    # zeros: its overflow warnings say nothing about either solution
    with np.errstate(over="ignore"):
        _, _, y = ref.solve(sc.T, method="Radau", rtol=1e-10, atol=1e-12)
    last = r.signals[-1]
    np.testing.assert_allclose(last[cl.S_WC:cl.S_WC + 3], ref.weights(y)[0], atol=1e-4)
    np.testing.assert_allclose(last[cl.S_X:cl.S_X + 3], ref.pose(y), atol=1e-6)


def test_sampled_mode_converges_to_continuous_as_period_shrinks():
    common = ("controller=pd", "sim.T=4")
    _, rc = sim(*common, "sim.dt=0.04", "sim.rtol=1e-10")
    ref = rc.signals[-1, cl.S_X:cl.S_X + 3]
    errs = []
    for dt in (0.01, 0.005, 0.0025):
        _, rs = sim(*common, "sim=sampled", f"sim.dt={dt}")
        assert rs.ok
        errs.append(np.abs(rs.signals[-1, cl.S_X:cl.S_X + 3] - ref).max())
    assert errs[0] > errs[1] > errs[2]
    # zero-order hold is first order in the period
    assert 1.6 < errs[0] / errs[1] < 2.6 and 1.6 < errs[1] / errs[2] < 2.6, errs


# the learner's stiff transient (README, "Execution modes") is first order only below ~2 ms
@pytest.mark.parametrize("controller,periods", [("lqr", (0.01, 0.005, 0.0025)),
                                                pytest.param("actor_critic_plus", (0.001, 0.0005, 0.00025),
                                                             marks=pytest.mark.slow)])
def test_sampled_mode_with_observer_and_learner_converges_to_continuous(controller, periods):
    """PD above runs without the observer: here the held measurements also drive the observer
    (and the learner), so a slip in what the sampled loop holds shows as an error that does not
    shrink with the period."""
    common = (f"controller={controller}", "controller.observer=true", "disturbance=bias", "sim.T=2")
    _, rc = sim(*common, "sim.dt=0.04", "sim.rtol=1e-10")
    states = [slice(cl.S_X, cl.S_X + 3), slice(cl.S_DHAT, cl.S_DHAT + 2)]
    if controller == "actor_critic_plus":
        states.append(slice(cl.S_WC, cl.S_WC + 3))
    errs = []
    for dt in periods:
        _, rs = sim(*common, "sim=sampled", f"sim.dt={dt}")
        assert rs.ok
        errs.append(max(np.abs(rs.signals[-1, s] - rc.signals[-1, s]).max() for s in states))
    assert 1.6 < errs[0] / errs[1] < 2.6 and 1.6 < errs[1] / errs[2] < 2.6, errs


def test_observer_converges_at_the_rate_xi_for_a_constant_disturbance():
    _, r = sim("disturbance=bias", "controller.xi=[10.0,3.0]", "sim.T=3", "sim.rtol=1e-10",
               "sim.atol=1e-12")
    t = r.column("t")
    for i, xi in ((1, 10.0), (2, 3.0)):
        d, dh = r.column(f"d_{i}"), r.column(f"d_hat_{i}")
        np.testing.assert_allclose(d, d[0])  # constant
        np.testing.assert_allclose(dh, d * (1 - np.exp(-xi * t)), atol=1e-7)


@pytest.mark.parametrize("plant", ["paper", "lagrangian", "saturated", "mismatch", "payload"])
def test_lumped_disturbance_is_d_plus_the_model_error(plant):
    """d_lumped = η̇ − g_nom τ_applied against the rate of the logged η (a fourth-order central
    difference, away from the kinks where a wheel's torque saturates) and against
    d + (g_true − g_nom) τ_applied from the run's plant parameters: equal to d when the model is
    exact (the Lagrangian model through its constraint, to the integrated drift)."""
    sc, r = sim(f"plant={plant}", "sim.T=1.9", "sim.dt=0.002", "sim.rtol=1e-10", "sim.atol=1e-12")
    g_true, g_nom = sc.true_plant.g(), sc.nominal_plant.g()
    ta = np.stack([r.column("tau_applied_1"), r.column("tau_applied_2")], 1)
    d = np.stack([r.column("d_1"), r.column("d_2")], 1)
    got = np.stack([r.column("d_lumped_1"), r.column("d_lumped_2")], 1)
    eta = np.stack([r.column("v"), r.column("w")], 1)
    h = r.column("t")[1] - r.column("t")[0]
    rate = (eta[:-4] - 8 * eta[1:-3] + 8 * eta[3:-1] - eta[4:]) / (12 * h)
    clipped = np.abs(np.stack([r.column("tau_1"), r.column("tau_2")], 1) - ta) > 1e-12
    smooth = np.array([(clipped[i:i + 5] == clipped[i]).all() for i in range(len(clipped) - 4)])
    assert smooth.mean() > 0.9
    fd = rate - ta[2:-2] @ g_nom.T
    np.testing.assert_allclose(got[2:-2][smooth], fd[smooth], rtol=0, atol=1e-3 * np.abs(got).max())
    np.testing.assert_allclose(got, d + ta @ (g_true - g_nom).T, rtol=0, atol=1e-8)
    apart = np.abs(got - d).max() / np.abs(d).max()
    assert (apart > 0.5) if plant in ("mismatch", "payload") else (apart < 1e-8), apart


@pytest.mark.parametrize("plant", ["mismatch", "payload", "lagrangian", "saturated"])
def test_observer_estimate_relaxes_to_the_lumped_disturbance_at_rate_xi(plant):
    """(18), d̂ = ζ + Ξη with ζ̇ = −Ξ(ζ + Ξη + g_nom τ_applied), gives d(d̂)/dt = Ξ(d_lumped − d̂)
    on any plant: the rate of the logged d̂ (a fourth-order central difference) against Ξ times
    the logged difference.  Under a mismatch, Ξ(d − d̂) misses it by the order of the signal."""
    _, r = sim(f"plant={plant}", "disturbance=random", "controller.xi=[10.0,3.0]", "sim.T=2",
               "sim.rtol=1e-10", "sim.atol=1e-12")
    h = r.column("t")[1] - r.column("t")[0]
    for i, xi in ((1, 10.0), (2, 3.0)):
        dh, lumped, d = r.column(f"d_hat_{i}"), r.column(f"d_lumped_{i}"), r.column(f"d_{i}")
        rate = (-dh[4:] + 8 * dh[3:-1] - 8 * dh[1:-3] + dh[:-4]) / (12 * h)
        want = xi * (lumped - dh)[2:-2]
        scale = np.abs(want).max()
        np.testing.assert_allclose(rate, want, rtol=0, atol=5e-4 * scale)
        if plant in ("mismatch", "payload"):
            assert np.abs(rate - xi * (d - dh)[2:-2]).max() > 0.1 * scale


def test_lyapunov_v1_never_increases_under_perfect_velocity_tracking():
    c1, c2, c3, vr, wr = 2.0, 4.0, 5.0, 0.5, 0.4

    def f(t, y):
        x, yy, th, xd, yd, thd = y
        ex, ey, eth = kinematics.pose_error(x, yy, th, xd, yd, thd)
        v, w = kinematics.law(ex, ey, eth, vr, wr, c1, c2, c3)
        return [v * math.cos(th), v * math.sin(th), w, vr * math.cos(thd), vr * math.sin(thd), wr]

    sol = solve_ivp(f, (0, 20), [1, 1, math.pi / 6, 0, 0, 0], rtol=1e-11, atol=1e-13,
                    t_eval=np.linspace(0, 20, 4001))
    e = [kinematics.pose_error(*sol.y[:, k]) for k in range(sol.y.shape[1])]
    V1 = np.array([kinematics.lyapunov(*ek, c2) for ek in e])
    assert V1[-1] < 1e-3 * V1[0]
    assert np.all(np.diff(V1) <= 1e-12)
    # and at the rate (16) gives it: V̇1 = −c1 e_x² − (c3/c2) v_r sin² e_θ (fourth-order differences)
    ex, eth = np.array([ek[0] for ek in e]), np.array([ek[2] for ek in e])
    h = sol.t[1] - sol.t[0]
    rate = (-V1[4:] + 8 * V1[3:-1] - 8 * V1[1:-3] + V1[:-4]) / (12 * h)
    want = (-c1 * ex ** 2 - c3 / c2 * vr * np.sin(eth) ** 2)[2:-2]
    np.testing.assert_allclose(rate, want, rtol=0, atol=1e-6 * np.abs(want).max())


@pytest.mark.parametrize("form,expected", [("paper", [0.7115, 0.0, 8.538]), ("textbook", [0.3558, 0.0, 2.1345])])
def test_w_star_matches_riccati(form, expected):
    g = PlantParams(4.5, 2.7, 0.1, 0.05, form).g()
    Q, R = 5 * np.eye(2), np.eye(2)
    P, K, W = riccati(g, Q, R)
    P_ref = solve_continuous_are(np.zeros((2, 2)), g, Q, R)
    np.testing.assert_allclose(W, [P_ref[0, 0], 2 * P_ref[0, 1], P_ref[1, 1]], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(W, expected, atol=6e-4)
    np.testing.assert_allclose(-P @ g @ np.linalg.solve(R, g.T) @ P + Q, 0, atol=1e-9)
    np.testing.assert_allclose(K, g.T @ P, atol=1e-12)


def test_riccati_gain_and_weights_on_coupled_costs():
    """(P, K, W*) against scipy's CARE where the paper's inputs hide mistakes: R ≠ I (K = R⁻¹gᵀP)
    and a coupled Q (P12 ≠ 0, so W*'s cross weight is 2 P12)."""
    rng = np.random.default_rng(11)
    g = PlantParams(4.5, 2.7, 0.1, 0.05, "paper").g()
    for _ in range(20):
        A, B = rng.normal(size=(2, 2)), rng.normal(size=(2, 2))
        Q, R = A @ A.T + 0.1 * np.eye(2), B @ B.T + 0.1 * np.eye(2)
        Q, R = 0.5 * (Q + Q.T), 0.5 * (R + R.T)
        P, K, W = riccati(g, Q, R)
        P_ref = solve_continuous_are(np.zeros((2, 2)), g, Q, R)
        assert abs(P_ref[0, 1]) > 1e-3 * np.abs(P_ref).max()
        np.testing.assert_allclose(P, P_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(K, np.linalg.solve(R, g.T @ P_ref), rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(W, [P_ref[0, 0], 2 * P_ref[0, 1], P_ref[1, 1]], rtol=1e-9, atol=1e-12)
        # and the weights are those of eᵀPe on [e_v², e_v e_w, e_w²]
        e = rng.normal(size=2)
        assert W @ [e[0] ** 2, e[0] * e[1], e[1] ** 2] == pytest.approx(e @ P_ref @ e, rel=1e-9)


def test_riccati_solutions_are_reused_by_exact_inputs_and_never_shared():
    from wmr_exp import optimal

    g = PlantParams(4.5, 2.7, 0.1, 0.05, "paper").g()
    Q, R = 5 * np.eye(2), np.eye(2)
    first = riccati(g, Q, R)
    first[0][:] = 0.0  # a caller's copy: the next answer is unaffected
    again = riccati(g.copy(), Q.copy(), R.copy())
    np.testing.assert_allclose(again[0], solve_continuous_are(np.zeros((2, 2)), g, Q, R), rtol=1e-12,
                               atol=1e-14)
    other = riccati(g, 6 * np.eye(2), R)  # other weights: solved anew
    assert not np.allclose(other[2], again[2])
    assert len(optimal._SOLVED) <= optimal._SOLVED_MAX


def test_riccati_closed_form_matches_scipy_and_declines_what_it_should():
    """P = S^-1/2 (S^1/2 Q S^1/2)^1/2 S^-1/2 against scipy's CARE solver (A = 0) on random
    systems of 1..4 states; ill-conditioned or indefinite inputs go to scipy."""
    from wmr_exp import optimal

    rng = np.random.default_rng(7)
    used = 0
    for i in range(600):
        n = 2 if i % 3 else int(rng.integers(1, 5))
        g = rng.normal(size=(n, n)) * 10 ** rng.uniform(-2, 2)
        A, B = rng.normal(size=(n, n)), rng.normal(size=(n, n))
        Q = A @ A.T + 10 ** rng.uniform(-3, 1) * np.eye(n)
        R = B @ B.T + 10 ** rng.uniform(-3, 1) * np.eye(n)
        Q, R = 0.5 * (Q + Q.T), 0.5 * (R + R.T)
        P = optimal.closed_form(g, Q, R)
        S = g @ np.linalg.solve(R, g.T)
        if np.linalg.cond(S) > optimal.COND_MAX:
            assert P is None
            continue
        used += 1
        P_ref = solve_continuous_are(np.zeros((n, n)), g, Q, R)
        np.testing.assert_allclose(P, P_ref, rtol=1e-9, atol=1e-12 * np.abs(P_ref).max())
        assert np.linalg.eigvals(-S @ P).real.max() < 0  # the stabilizing solution
    assert used > 500
    g = np.array([[1.0, 1.0], [1.0, 1.0]])  # singular: S is
    assert optimal.closed_form(g, np.eye(2), np.eye(2)) is None
    assert optimal.closed_form(np.eye(2), np.diag([1.0, 0.0]), np.eye(2)) is None  # Q only semidefinite
    assert optimal.closed_form(np.eye(2), np.array([[1.0, 0.1], [0.0, 1.0]]), np.eye(2)) is None  # not symmetric
    assert optimal.closed_form(np.ones((2, 3)), np.eye(2), np.eye(3)) is None
    # declined inputs still get scipy's answer
    P, _, _ = riccati(np.diag([1.0, 1e-5]), np.eye(2), np.eye(2))
    np.testing.assert_allclose(P, solve_continuous_are(np.zeros((2, 2)), np.diag([1.0, 1e-5]), np.eye(2),
                                                       np.eye(2)), rtol=1e-9)


def test_w_star_in_summary_uses_the_run_plant(tmp_path):
    from wmr_exp.app import run

    s = run(make_cfg("plant=textbook", "sim.T=0.2"), tmp_path)
    np.testing.assert_allclose(s["W_star"], [0.3558, 0.0, 2.1345], atol=6e-4)


def test_chunking_never_changes_results():
    # sensor noise too: a sample is a pure function of (seed, tick, channel), whatever the chunks
    for ov in (("sim=continuous",), ("sim=sampled",),
               ("sim=sampled", "plant.noise.pose=0.01", "plant.noise.velocity=0.02", "disturbance=random")):
        sc = Scenario.from_config(make_cfg(*ov, "sim.T=2"))
        seen = []
        a = simulate(sc, chunk=0.37, on_chunk=lambda rows: seen.append(rows.copy()))
        b = simulate(sc, chunk=100.0)
        assert a.signals.tobytes() == b.signals.tobytes()
        assert np.concatenate(seen).tobytes() == a.signals.tobytes()


def test_kernels_divide_by_zero_as_ieee_floats():
    """Kernels compile with numba's numpy error model: no Python exception from inside the
    engine, a non-finite value instead (which the engine reports as divergence)."""
    from wmr_exp._jit import njit

    @njit
    def ratio(a, b):
        return a / b

    assert ratio(1.0, 0.0) == math.inf
    assert math.isnan(ratio(0.0, 0.0))
    assert ratio(3.0, 2.0) == 1.5


def test_sampled_ticks_start_with_the_step_that_followed_the_last_ticks_first():
    """After each tick the held torque jumps; starting the tick with the step grown over the
    previous tick's smooth end had ~40% of the actor-critic's sampled steps rejected."""
    sc = Scenario.from_config(make_cfg("sim=sampled", "sim.T=1"))
    whole = simulate(sc)
    assert whole.status == "ok" and whole.rejected <= 0.01 * whole.steps, (whole.steps, whole.rejected)
    chunked = simulate(sc, chunk=0.1)  # the restart step is run state: chunks change nothing
    assert chunked.signals.tobytes() == whole.signals.tobytes()
    assert (chunked.steps, chunked.rejected) == (whole.steps, whole.rejected)

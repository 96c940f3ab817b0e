"""The scenario library: plant variants, disturbance profiles, reference trajectories, the LQR
oracle, ablation switches and the extra indices, each checked against an independent truth."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from conftest import ROOT, make_cfg
from wmr_exp import closedloop as cl
from wmr_exp import disturbance, metrics, noise, plant, trajectory
from wmr_exp.app import run
from wmr_exp.engine import Scenario, simulate

GROUPS = ("plant", "disturbance", "trajectory", "controller", "sim")


def options(group):
    return sorted(p.stem for p in (ROOT / "conf" / group).glob("*.yaml"))


def sim(*overrides):
    sc = Scenario.from_config(make_cfg(*overrides))
    return sc, simulate(sc)


# ---- every option ---------------------------------------------------------------------------------
@pytest.mark.parametrize("group,option", [(g, o) for g in GROUPS for o in options(g)])
def test_every_option_runs_and_writes_all_indices(group, option, tmp_path):
    s = run(make_cfg(f"{group}={option}", "sim.T=0.5", "logging.timeseries=false"), tmp_path)
    assert s["status"] == "ok", s["reason"]
    m = pd.read_csv(tmp_path / "metrics.csv")
    assert list(m["error"]) == list(metrics.ERRORS)
    assert set(metrics.ERROR_INDICES + metrics.RUN_INDICES) <= set(m.columns)
    assert set(s["indices"]) == set(metrics.RUN_INDICES)
    assert all(np.isfinite(s["indices"][k]) for k in ("J", "effort", "chattering", "peak_tau"))


def test_issue_command_line_composes_with_field_overrides():
    cfg = make_cfg("controller=actor_critic", "trajectory=figure8", "disturbance=step", "plant=mismatch",
                   "plant.mismatch.m=1.4", "trajectory.period=30", "disturbance.step.t_on=2")
    sc = Scenario.from_config(cfg)
    assert sc.true_plant.m == pytest.approx(4.5 * 1.4) and sc.nominal_plant.m == 4.5
    assert sc.trajectory.params[trajectory.TR_OM] == pytest.approx(2 * math.pi / 30)
    assert 2.0 in sc.breaks


def test_every_switching_time_inside_the_run_is_a_breakpoint():
    # the integrator stops at each jump of the right-hand side: a disturbance's switch-on and
    # switch-off, the end of the probing signal (t_explore); times at 0 or beyond T are no stops
    def breaks(*ov):
        return Scenario.from_config(make_cfg("sim.T=20", *ov)).breaks.tolist()

    assert breaks("controller=pd", "disturbance=step", "disturbance.step.t_on=2", "disturbance.step.t_off=6") == [2.0, 6.0]
    assert breaks("controller=pd", "disturbance=impulse", "disturbance.impulse.t_on=8",
                  "disturbance.impulse.width=0.05") == pytest.approx([8.0, 8.05])
    assert breaks("controller=pd", "disturbance=step", "disturbance.step.t_on=2", "disturbance.step.t_off=25") == [2.0]
    assert breaks("controller=actor_critic", "controller.t_explore=3", "disturbance=step",
                  "disturbance.step.t_on=2", "disturbance.step.t_off=6") == [2.0, 3.0, 6.0]
    assert breaks("controller=actor_critic", "controller.exploration=false", "disturbance=none") == []


# a pulse narrower than a control tick and off the tick grid (0.5 s + 1.37 ms, 0.47 ms wide)
_PULSE = ("disturbance=impulse", "disturbance.impulse.amplitude=[2.0,-2.0]", "disturbance.impulse.t_on=0.50137",
          "disturbance.impulse.width=0.00047")


def _kick(*overrides, fixed_h=0.0):
    """Velocity change at the end of the pulse's tick (t = 0.505 s) that the pulse makes, and the
    scenario."""
    sc = Scenario.from_config(make_cfg("sim.T=0.52", *overrides, *_PULSE))
    calm = Scenario.from_config(make_cfg("sim.T=0.52", *overrides, "disturbance=none"))
    a, b = simulate(sc, fixed_h=fixed_h).signals, simulate(calm, fixed_h=fixed_h).signals
    k = int(round(0.505 / sc.dt))
    assert a[k, cl.S_T] == pytest.approx(0.505)
    return a[k, [cl.S_V, cl.S_W]] - b[k, [cl.S_V, cl.S_W]], sc


@pytest.mark.parametrize("controller", ["lqr", "mlp_actor_critic"])
def test_a_pulse_inside_a_control_tick_acts_in_full(controller):
    # with the torque held over the tick, the reduced plant's velocity integrates the pulse
    # alone: Δη = -g a width exactly (the integrator stops at the pulse's edges, not only at ticks)
    kick, sc = _kick(f"controller={controller}", "sim=sampled")
    np.testing.assert_allclose(kick, -sc.true_plant.g() @ np.array([2.0, -2.0]) * 0.00047, rtol=1e-3, atol=1e-9)


def test_fixed_steps_stop_at_the_pulse_edges_too():
    # the fixed-step path (order checks) against the adaptive one, which stops at every break
    fixed, _ = _kick("controller=lqr", "sim=continuous", fixed_h=2.5e-4)
    adaptive, _ = _kick("controller=lqr", "sim=continuous")
    np.testing.assert_allclose(fixed, adaptive, rtol=0, atol=1e-2 * np.abs(adaptive).max())

# ---- plant variants ---------------------------------------------------------------------------------
def test_payload_and_mismatch_scale_the_true_plant_only():
    sc = Scenario.from_config(make_cfg("plant=payload", "plant.payload.m=2", "plant.payload.I=3",
                                       "plant.mismatch.r=0.5"))
    assert (sc.true_plant.m, sc.true_plant.I, sc.true_plant.r) == pytest.approx((9.0, 8.1, 0.025))
    assert (sc.nominal_plant.m, sc.nominal_plant.I, sc.nominal_plant.r) == (4.5, 2.7, 0.05)
    known = Scenario.from_config(make_cfg("plant=payload", "plant.payload.m=2", "plant.payload.known=true"))
    assert known.nominal_plant.m == known.true_plant.m == 9.0
    # the oracle and the controller's model follow the nominal plant
    np.testing.assert_allclose(known.controller.g, known.nominal_plant.g())
    assert not np.allclose(sc.controller.g, sc.true_plant.g())


@pytest.mark.parametrize("override,key", [("plant.mismatch.m=0", "plant.mismatch.m"),
                                          ("plant.payload.I=-1", "plant.payload.I"),
                                          ("plant.tau_max=0", "plant.tau_max"),
                                          ("plant.noise.pose=-0.1", "plant.noise.pose")])
def test_bad_plant_values_are_refused_naming_the_key(override, key):
    with pytest.raises(ValueError, match=key.replace(".", r"\.")) as e:
        Scenario.from_config(make_cfg("sim=sampled", override))
    assert "allowed" in str(e.value) and "\n" not in str(e.value)


def test_lagrangian_rhs_satisfies_the_constraint_and_projects_to_the_reduced_model():
    """Independent of the closed loop: d/dt (A q̇) = 0 on the constraint manifold, and
    Sᵀ(M q̈ − B u) = 0, i.e. the projected dynamics are the reduced model (8)."""
    rng = np.random.default_rng(1)
    for form in ("paper", "textbook"):
        pp = plant.PlantParams(4.5, 2.7, 0.1, 0.05, form, model="lagrangian").pack()
        for _ in range(20):
            th, v, w, t1, t2, d1, d2 = rng.normal(size=7)
            xd, yd = v * math.cos(th), v * math.sin(th)
            r = plant.lagrangian_rhs(pp, th, xd, yd, w, t1, t2, d1, d2)
            qdd = np.array(r[3:6])
            A = np.array([-math.sin(th), math.cos(th), 0.0])
            Adot = np.array([-math.cos(th) * w, -math.sin(th) * w, 0.0])
            assert abs(A @ qdd + Adot @ np.array([xd, yd, w])) < 1e-12
            # v̇ = ẍ cθ + ÿ sθ + θ̇ (A q̇) and ẇ = θ̈ against the reduced model
            red = plant.reduced_rhs(pp, th, v, w, t1, t2, d1, d2)
            np.testing.assert_allclose([qdd[0] * math.cos(th) + qdd[1] * math.sin(th), qdd[2]], red[3:5],
                                       rtol=1e-12, atol=1e-12)
            assert r[6] == pytest.approx(-4.5 * v * w)  # λ = −m v θ̇


def test_lagrangian_velocity_rate_is_the_derivative_of_v_also_off_the_constraint():
    # The loop's η̇ of the Lagrangian model (in the lumped disturbance d_lumped = η̇ − g τ_a) is
    # d/dt (ẋ cθ + ẏ sθ), which holds θ̇ (ẏ cθ − ẋ sθ): zero on the constraint (2), so a state
    # that drifts off it is needed to see that term.  Truth: central differences of v along q̈.
    sc = Scenario.from_config(make_cfg("plant=lagrangian", "controller=pd"))
    g = sc.nominal_plant.g()
    def v_of(x):
        return x[cl.X_VEL] * math.cos(x[cl.X_TH]) + x[cl.X_VEL + 1] * math.sin(x[cl.X_TH])

    for th, xd, yd, thd in ((0.3, 1.0, 0.8, 0.7), (-2.0, -0.4, 0.5, -1.2), (1.2, 0.2, -0.6, 0.4)):
        x = sc.x0.copy()
        x[cl.X_TH], x[cl.X_VEL], x[cl.X_VEL + 1], x[cl.X_VEL + 2] = th, xd, yd, thd
        sig, dx = np.zeros(cl.N_SIG), np.zeros_like(x)
        cl.closed_loop(0.3, x, sc.p, sc.table, np.zeros(cl.N_HOLD), sig, dx)
        assert abs(sig[cl.S_DRIFT]) > 0.3  # off the constraint
        eta = sig[cl.S_DLUMP:cl.S_DLUMP + 2] + g @ sig[cl.S_TAUA:cl.S_TAUA + 2]
        eps = 1e-6
        vdot = (v_of(x + eps * dx) - v_of(x - eps * dx)) / (2 * eps)
        np.testing.assert_allclose(eta, [vdot, dx[cl.X_VEL + 2]], rtol=1e-7, atol=1e-7)


def _agreement(*overrides):
    _, ra = sim(*overrides)
    _, rl = sim(*overrides, "plant=lagrangian")
    assert ra.ok and rl.ok
    pose = slice(cl.S_X, cl.S_X + 3)
    dpose = np.abs(ra.signals[:, pose] - rl.signals[:, pose]).max()
    deta = np.abs(ra.signals[:, cl.S_V:cl.S_V + 2] - rl.signals[:, cl.S_V:cl.S_V + 2]).max()
    drift = np.abs(rl.column("constraint_drift")).max()
    return dpose, deta, drift


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_lagrangian_agrees_with_the_reduced_model_on_the_paper_scenario(mode):
    dpose, deta, drift = _agreement("sim.T=2", f"sim={mode}")
    assert dpose < 1e-6 and deta < 1e-6 and drift < 1e-8, (dpose, deta, drift)


def test_drift_index_reports_the_constraint(tmp_path):
    s = run(make_cfg("plant=lagrangian", "sim.T=1", "logging.timeseries=false"), tmp_path)
    assert 0 < s["indices"]["constraint_drift"] < 1e-8
    s = run(make_cfg("sim.T=1", "logging.timeseries=false"), tmp_path)
    assert s["indices"]["constraint_drift"] < 1e-15  # reduced model: (2) by construction


def test_issue_command_line_runs_from_the_cli(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "r"
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "controller=actor_critic", "trajectory=figure8",
                        "disturbance=step", "plant=mismatch", "plant.mismatch.I=0.7", "sim.T=0.5",
                        f"hydra.run.dir={out}"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["config"]["plant"]["mismatch"]["I"] == 0.7
    bad = subprocess.run([sys.executable, "-m", "wmr_exp", "trajectory=line", "trajectory.v_r=-1",
                          f"hydra.run.dir={tmp_path / 'bad'}"], capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "trajectory.v_r" in bad.stderr


def test_lagrangian_maps_the_initial_velocity():
    # the drift is at the level of the integrator's local error: tight tolerances here
    dpose, deta, drift = _agreement("controller=lqr", "sim.T=1", "sim.eta0=[0.4,-0.3]",
                                    "sim.q0=[1.0,1.0,2.0]", "sim.rtol=1e-9", "sim.atol=1e-12")
    assert dpose < 1e-6 and deta < 1e-6 and drift < 1e-8, (dpose, deta, drift)


def test_baumgarte_stabilization_stops_the_drift_from_accumulating():
    ov = ("controller=lqr", "sim.T=20", "sim.eta0=[0.4,-0.3]", "plant=lagrangian")
    pure = np.abs(sim(*ov)[1].column("constraint_drift"))
    stab = np.abs(sim(*ov, "plant.baumgarte=10")[1].column("constraint_drift"))
    assert stab.max() < 0.5 * pure.max()
    assert stab[-1000:].max() < 0.25 * pure[-1000:].max()


@pytest.mark.slow
def test_lagrangian_agrees_over_the_full_paper_run():
    dpose, deta, drift = _agreement("sim.rtol=1e-9", "sim.atol=1e-12")
    assert dpose < 1e-6 and deta < 1e-6 and drift < 1e-8, (dpose, deta, drift)


@pytest.mark.parametrize("controller", ["actor_critic", "pd", "lqr"])
@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_saturation_bounds_hold_in_the_logged_torques(controller, mode):
    _, r = sim("plant=saturated", f"controller={controller}", f"sim={mode}", "sim.T=2")
    assert r.ok
    lim = 1.5
    applied = r.signals[:, cl.S_TAUA:cl.S_TAUA + 2]
    command = r.signals[:, cl.S_TAU:cl.S_TAU + 2]
    assert np.abs(applied).max() <= lim
    assert np.abs(command).max() > lim  # the limit is active in this scenario
    np.testing.assert_array_equal(applied, np.clip(command, -lim, lim))
    assert metrics.run_indices(r.frame())["saturated_fraction"] > 0


# ---- sensor noise ---------------------------------------------------------------------------------------
def test_noise_generator_is_standard_normal_and_deterministic():
    key = noise.key_for_seed(0)
    z = np.array([[noise.standard_normal(key, k, c) for c in range(5)] for k in range(20000)])
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1.0) < 0.02
    assert np.abs(np.corrcoef(z.T) - np.eye(5)).max() < 0.03  # channels independent
    assert abs(np.corrcoef(z[1:, 0], z[:-1, 0])[0, 1]) < 0.03  # white across ticks
    # compiled and interpreted agree bit for bit; another seed gives another stream
    with np.errstate(over="ignore"):  # uint64 wrap-around is the generator's arithmetic
        assert noise.standard_normal(key, 123, 2) == noise.standard_normal.py_func(key, 123, 2)
    other = noise.key_for_seed(1)
    assert all(noise.standard_normal(other, k, 0) != z[k, 0] for k in range(100))


def test_sensor_noise_is_seeded_and_measured_not_true():
    ov = ("sim=sampled", "controller=lqr", "sim.T=2", "plant.noise.pose=0.01", "plant.noise.velocity=0.02")
    _, a = sim(*ov, "seed=4")
    _, b = sim(*ov, "seed=4")
    _, c = sim(*ov, "seed=5")
    assert a.ok and a.signals.tobytes() == b.signals.tobytes()
    assert not np.allclose(a.column("x_m"), c.column("x_m"))
    # every channel with its own standard deviation: pose (x, y, θ) 0.01, velocity (v, w) 0.02
    for name, sigma in (("x", 0.01), ("y", 0.01), ("theta", 0.01), ("v", 0.02), ("w", 0.02)):
        n = a.column(f"{name}_m") - a.column(name)
        if name == "theta":
            n = (n + np.pi) % (2 * np.pi) - np.pi
        assert 0.8 * sigma < n.std() < 1.2 * sigma, (name, n.std())
    _, clean = sim("sim=sampled", "controller=lqr", "sim.T=2")
    np.testing.assert_array_equal(clean.column("x_m"), clean.column("x"))


def test_sampled_pd_filter_integrates_the_measured_error_held_over_each_tick():
    # The derivative filter ż = (e_m − z)/T_f with e_m held over a tick has the exact solution
    # z_{k+1} = φ z_k + (1 − φ) e_m,k, φ = exp(−dt/T_f).  z_k is recovered from the logged PD
    # torque, τ_o = −g⁻¹ (K_p e_m + K_d (e_m − z)/T_f), channel by channel with unequal gains.
    ov = ("sim=sampled", "controller=pd", "controller.kp=[5,3]", "controller.kd=[0.1,0.3]",
          "sim.T=1", "plant.noise.pose=0.01", "plant.noise.velocity=0.02", "seed=3")
    sc, res = sim(*ov)
    assert res.ok
    kp, kd, tf, dt = (1.0 * np.array([5, 3]), np.array([0.1, 0.3]), 0.01, 0.005)
    em = np.stack([res.column("e_v_m"), res.column("e_w_m")], axis=1)
    a = -np.stack([res.column("tau_o_1"), res.column("tau_o_2")], axis=1) @ sc.controller.g.T  # K_p e + K_d ė
    z = em - tf * (a - kp * em) / kd
    phi = math.exp(-dt / tf)
    np.testing.assert_allclose(z[1:], phi * z[:-1] + (1 - phi) * em[:-1], rtol=0, atol=1e-6)
    # the true errors differ from the measured ones by the noise, far above that tolerance
    e_true = np.stack([res.column("e_v"), res.column("e_w")], axis=1)
    assert np.abs((1 - phi) * (em - e_true)).max() > 1e-3


def test_sensor_noise_needs_the_sampled_mode():
    with pytest.raises(ValueError, match=r"plant\.noise.*sim=sampled"):
        Scenario.from_config(make_cfg("plant.noise.pose=0.01"))


# ---- disturbance profiles ----------------------------------------------------------------------------------
def _tau(table, ts):
    return np.array([disturbance.evaluate(table, t) for t in ts])


def test_random_profile_is_reproducible_for_a_seed_and_differs_across_seeds():
    cfg = make_cfg("disturbance=random").disturbance
    ts = np.linspace(0, 30, 301)
    a, b, c = (disturbance.build_table(cfg, s) for s in (7, 7, 8))
    assert a.tobytes() == b.tobytes()
    assert np.abs(_tau(a, ts) - _tau(c, ts)).max() > 0.05
    # band-limited below the cut-off, RMS = amplitude per channel (Σ (k a)²/2 = a²)
    assert np.all(a[:, 3] <= 2 * math.pi * cfg.random.cutoff)
    np.testing.assert_allclose(np.sqrt((a[:, 1:3] ** 2).sum(axis=0) / 2), cfg.random.amplitude, rtol=1e-12)


def test_initial_pose_perturbation_is_seeded_uniform_and_a_stream_of_its_own(tmp_path):
    from wmr_exp.engine import initial_pose

    q0, half = [1.0, 1.0, math.pi / 6], [0.5, 0.2, 0.1]
    assert initial_pose(q0, [0.0, 0.0, 0.0], 3).tolist() == q0  # off: sim.q0 exactly
    draws = np.array([initial_pose(q0, half, s) for s in range(400)])
    assert initial_pose(q0, half, 7).tolist() == draws[7].tolist()
    assert len({tuple(d) for d in draws}) == 400
    off = draws - q0
    assert np.all(np.abs(off) <= half) and np.all(np.abs(off).max(axis=0) > 0.95 * np.array(half))
    np.testing.assert_allclose(off.std(axis=0), np.array(half) / math.sqrt(3), rtol=0.1)  # uniform
    assert np.all(np.abs(off.mean(axis=0)) < 0.1 * np.array(half))
    # an entry without spread stays where sim.q0 puts it
    assert {initial_pose(q0, [0.5, 0.0, 0.1], s)[1] for s in range(20)} == {1.0}
    # the run starts there, and turning it on changes no other seeded draw or initial state
    ov = ("disturbance=random", "seed=5", "sim.T=0.5")
    a = Scenario.from_config(make_cfg(*ov))
    b = Scenario.from_config(make_cfg(*ov, "sim.q0_spread=[0.5,0.2,0.1]"))
    pose = slice(cl.X_X, cl.X_X + 3)
    assert b.table.tobytes() == a.table.tobytes()
    assert b.x0[pose].tolist() == initial_pose(q0, half, 5).tolist() != a.x0[pose].tolist()
    rest = np.ones(cl.N_X, dtype=bool)
    rest[pose] = False
    assert b.x0[rest].tobytes() == a.x0[rest].tobytes()
    s = run(make_cfg(*ov, "sim.q0_spread=[0.5,0.2,0.1]"), tmp_path)
    ts = pd.read_parquet(tmp_path / "timeseries.parquet")
    assert s["q0"] == ts[["x", "y", "theta"]].iloc[0].tolist() == b.x0[pose].tolist()


def test_repeated_random_profiles_are_independent_draws():
    cfg = make_cfg("disturbance=sum", "disturbance.profiles=[random,random]").disturbance
    tab = disturbance.build_table(cfg, 0)
    n = cfg.random.n_modes
    assert not np.allclose(tab[:n], tab[n:])


def test_sum_is_the_sum_of_its_profiles():
    names = ["paper", "step", "bias", "random", "impulse", "fast"]
    cfg = make_cfg("disturbance=sum", f"disturbance.profiles=[{','.join(names)}]").disturbance
    ts = np.linspace(0, 20, 2001)
    total = _tau(disturbance.build_table(cfg, 3), ts)
    parts = sum(_tau(disturbance.build_table(make_cfg(f"disturbance={n}").disturbance, 3), ts) for n in names)
    np.testing.assert_allclose(total, parts, atol=1e-12)


def test_profile_fields_amplitude_timing_frequency():
    ts = np.linspace(0, 20, 4001)
    paper = _tau(disturbance.build_table(make_cfg("disturbance=paper").disturbance, 0), ts)
    np.testing.assert_allclose(paper[:, 0], 0.3 * np.sin(ts + 0.5) * np.sin(0.2 * ts), atol=1e-14)
    np.testing.assert_allclose(paper[:, 1], 0.2 * np.cos(ts + 0.4) * np.sin(0.2 * ts), atol=1e-14)
    d = make_cfg("disturbance=paper", "disturbance.paper.scale=2", "disturbance.paper.carrier=3",
                 "disturbance.paper.envelope=0.5", "disturbance.paper.t_on=1", "disturbance.paper.t_off=9")
    got = _tau(disturbance.build_table(d.disturbance, 0), ts)
    on = (ts >= 1) & (ts < 9)
    np.testing.assert_allclose(got[on, 0], 0.6 * np.sin(3 * ts[on] + 0.5) * np.sin(0.5 * ts[on]), atol=1e-14)
    assert np.all(got[~on] == 0)
    step = _tau(disturbance.build_table(make_cfg("disturbance=step", "disturbance.step.t_on=2",
                                                 "disturbance.step.t_off=4").disturbance, 0), ts)
    np.testing.assert_array_equal(step[:, 0], np.where((ts >= 2) & (ts < 4), 0.3, 0.0))
    imp = _tau(disturbance.build_table(make_cfg("disturbance=impulse", "disturbance.impulse.t_on=3",
                                                "disturbance.impulse.width=0.5").disturbance, 0), ts)
    np.testing.assert_array_equal(imp[:, 1], np.where((ts >= 3) & (ts < 3.5), -2.0, 0.0))
    fast = _tau(disturbance.build_table(make_cfg("disturbance=fast", "disturbance.fast.frequency=7").disturbance, 0), ts)
    np.testing.assert_allclose(fast[:, 0], 0.3 * np.sin(2 * math.pi * 7 * ts), atol=1e-12)
    np.testing.assert_allclose(fast[:, 1], 0.2 * np.cos(2 * math.pi * 7 * ts), atol=1e-12)


def test_bad_disturbance_window_is_refused():
    with pytest.raises(ValueError, match=r"disturbance\.step\.t_off.*allowed"):
        disturbance.build_table(make_cfg("disturbance=step", "disturbance.step.t_off=1").disturbance, 0)


# ---- trajectories ----------------------------------------------------------------------------------------
TRAJECTORIES = ["circle", "line", "sinusoid", "figure8", "varying"]


@pytest.mark.parametrize("name", TRAJECTORIES)
def test_trajectory_derivatives_are_analytic(name):
    sc = Scenario.from_config(make_cfg(f"trajectory={name}"))
    tp, h = sc.trajectory.params, 1e-5
    for t in np.linspace(0.1, 60, 37):
        vr, wr, vr_dot, wr_dot = trajectory.velocity(tp, t)
        vp, wp, _, _ = trajectory.velocity(tp, t + h)
        vm, wm, _, _ = trajectory.velocity(tp, t - h)
        assert vr > 0
        assert vr_dot == pytest.approx((vp - vm) / (2 * h), abs=1e-8)
        assert wr_dot == pytest.approx((wp - wm) / (2 * h), abs=1e-8)


@pytest.mark.parametrize("name", TRAJECTORIES)
def test_trajectory_satisfies_the_constraint_and_feedforward_is_exact(name):
    _, r = sim(f"trajectory={name}", "controller=lqr", "sim.T=6", "sim.dt=0.002", "sim.rtol=1e-10",
               "sim.atol=1e-12")
    assert r.ok
    t, dt = r.column("t"), 0.002
    xd, yd, thd = r.column("x_d"), r.column("y_d"), r.column("theta_d")
    # (2) on the generated reference, by central differences of the logged path
    c = np.gradient(xd, dt)[1:-1] * np.sin(thd[1:-1]) - np.gradient(yd, dt)[1:-1] * np.cos(thd[1:-1])
    assert np.abs(c).max() < 1e-5
    speed = np.hypot(np.gradient(xd, dt), np.gradient(yd, dt))[1:-1]
    np.testing.assert_allclose(speed, r.column("v_r")[1:-1], atol=1e-5)
    # η̇_d (feedforward input) against finite differences of the logged η_d; skip the
    # probing signal's switch-off (none for lqr) — the signals are smooth
    for sig, dsig in (("v_d", "v_d_dot"), ("w_d", "w_d_dot")):
        fd = np.gradient(r.column(sig), dt)[2:-2]
        an = r.column(dsig)[2:-2]
        assert np.abs(fd - an).max() < 1e-4 * max(1.0, np.abs(an).max()), (sig, np.abs(fd - an).max())
    assert t[-1] == pytest.approx(6.0)


def test_figure8_is_the_lemniscate():
    _, r = sim("trajectory=figure8", "trajectory.size=1.5", "trajectory.period=20", "controller=lqr",
               "sim.T=20", "sim.rtol=1e-10", "sim.atol=1e-12")
    t, om, a = r.column("t"), 2 * math.pi / 20, 1.5
    np.testing.assert_allclose(r.column("x_d"), a * np.sin(om * t), atol=1e-7)
    np.testing.assert_allclose(r.column("y_d"), a / 2 * np.sin(2 * om * t), atol=1e-7)


@pytest.mark.parametrize("overrides,key", [
    (("trajectory.v_r=0",), "trajectory.v_r"),
    (("trajectory=line", "trajectory.v_r=-0.5"), "trajectory.v_r"),
    (("trajectory=sinusoid", "trajectory.v_r=0"), "trajectory.v_r"),
    (("trajectory=varying", "trajectory.a_v=0.6"), "trajectory.v_r"),
    (("trajectory=figure8", "trajectory.size=0"), "trajectory.size"),
    (("trajectory=figure8", "trajectory.period=-3"), "trajectory.period"),
    (("trajectory=line", "trajectory.w_r=0.2"), "trajectory.w_r"),
])
def test_infeasible_trajectories_are_refused(overrides, key):
    with pytest.raises(ValueError) as e:
        Scenario.from_config(make_cfg(*overrides))
    msg = str(e.value)
    assert msg.startswith(key + ":") and "allowed" in msg and "\n" not in msg


def test_every_shape_of_the_schema_has_a_reference_and_another_is_refused():
    """A shape added to the schema's enum without its reference is refused, not run as a circle."""
    from wmr_exp.schema import TrajectoryName

    for shape in TrajectoryName:
        tr = trajectory.Trajectory(_named(make_cfg(f"trajectory.name={shape.value}").trajectory, shape.value))
        assert tr.name == shape.value
        # and from the composed config itself, whose name is the schema's enum
        assert trajectory.Trajectory(make_cfg(f"trajectory.name={shape.value}").trajectory).name == shape.value
    with pytest.raises(ValueError) as e:
        trajectory.Trajectory(_named(make_cfg().trajectory, "slalom"))
    assert str(e.value).startswith("trajectory.name: no reference for the shape 'slalom'; allowed: figure8, circle")


def _named(cfg, name):
    class View:  # the trajectory config with another shape name (engine._TrajView's role)
        def __getattr__(self, key):
            return name if key == "name" else getattr(cfg, key)
    return View()


def test_min_forward_speed_bound_is_tight():
    for name in TRAJECTORIES:
        tr = Scenario.from_config(make_cfg(f"trajectory={name}")).trajectory
        v = np.array([tr.velocity(t)[0] for t in np.linspace(0, 200, 20001)])
        assert v.min() >= tr.min_forward_speed() - 1e-12
        assert v.min() <= tr.min_forward_speed() + 1e-3


# ---- controllers: the LQR oracle and the ablation switches -------------------------------------------------
FAIR = ("disturbance=none", "controller.observer=true", "controller.feedforward=true",
        "controller.exploration=false", "sim.T=12")


def test_lqr_attains_the_lowest_cost_27():
    """Nominal plant, no disturbance, observer and feedforward on, no probing: then
    ė_η = g τ_o exactly for every controller, and the optimum of (27) from e_η(0) is
    V*(e_η(0)) = e_η(0)ᵀ P e_η(0).  By dynamic programming every policy's cost over [0, T] plus
    the optimal cost-to-go V*(e_η(T)) is ≥ V*(e_η(0)), with equality for the LQR."""
    costs = {}
    for name in ("actor_critic", "pd", "lqr"):
        sc, r = sim(f"controller={name}", *FAIR)
        assert r.ok
        P = sc.controller.P
        e0 = r.signals[0, cl.S_EV:cl.S_EV + 2]
        eT = r.signals[-1, cl.S_EV:cl.S_EV + 2]
        J = metrics.run_indices(r.frame())["J"]
        costs[name] = (J, J + eT @ P @ eT, e0 @ P @ e0)
    J_lqr, bound_lqr, v_star = costs["lqr"]
    assert bound_lqr == pytest.approx(v_star, rel=1e-4)
    for name, (J, bound, v0) in costs.items():
        assert v0 == pytest.approx(v_star)  # same e_η(0) for every controller
        assert bound >= v_star * (1 - 1e-4), name
        if name != "lqr":
            assert J > J_lqr * 1.01, (name, J, J_lqr)


def test_lqr_gain_is_the_riccati_solution_of_the_nominal_model():
    from scipy.linalg import solve_continuous_are

    sc = Scenario.from_config(make_cfg("controller=lqr", "plant=mismatch"))
    g = sc.nominal_plant.g()
    P = solve_continuous_are(np.zeros((2, 2)), g, 5 * np.eye(2), np.eye(2))
    np.testing.assert_allclose(sc.p[cl.P_CTRL + cl.C_K:cl.P_CTRL + cl.C_K + 4], (g.T @ P).ravel(), rtol=1e-10)


@pytest.mark.parametrize("controller", ["actor_critic", "pd", "lqr"])
def test_ablation_switches_work_on_every_controller(controller):
    base = (f"controller={controller}", "disturbance=bias", "sim.T=3")
    on = sim(*base, "controller.observer=true", "controller.feedforward=true", "controller.exploration=true")[1]
    off = sim(*base, "controller.observer=false", "controller.feedforward=false", "controller.exploration=false")[1]
    assert on.ok and off.ok
    t = on.column("t")
    for sig in ("d_hat_1", "tau_c_1", "tau_f_1", "tau_pe_1"):
        assert np.abs(on.column(sig)).max() > 1e-3, sig
        assert np.all(off.column(sig) == 0.0), sig
    assert np.all(on.column("tau_pe_1")[t >= 2.0] == 0.0)  # probing only for t < t_explore
    # the observer removes the constant disturbance's offset in the velocity error
    tail = t > 2.5
    assert np.abs(on.column("e_v")[tail]).max() < np.abs(off.column("e_v")[tail]).max()


def test_frozen_actor_critic_keeps_its_weights():
    _, r = sim("controller=actor_critic", "controller.freeze=true", "sim.T=1")
    for i in range(3):  # constant up to the rounding of the linear solves
        np.testing.assert_allclose(r.column(f"Wc_{i}"), r.column(f"Wc_{i}")[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(r.column(f"Wa_{i}"), r.column(f"Wa_{i}")[0], rtol=0, atol=1e-12)


# ---- indices ------------------------------------------------------------------------------------------------
def test_indices_on_analytic_signals():
    t = np.linspace(0, 10, 100001)
    e = np.exp(-t)
    # Eqs. (38)-(41) in closed form for e = ∓exp(−t) on [0, 10] (the sign must not matter)
    for sign in (1.0, -1.0):
        ix = metrics.indices(t, sign * e)
        assert ix["ISE"] == pytest.approx((1 - math.exp(-20)) / 2, rel=1e-8)
        assert ix["ITSE"] == pytest.approx(0.25 - 5.25 * math.exp(-20), rel=1e-8)
        assert ix["IAE"] == pytest.approx(1 - math.exp(-10), rel=1e-8)
        assert ix["ITAE"] == pytest.approx(1 - 11 * math.exp(-10), rel=1e-8)
    # a sign-changing error: |sin| has three whole humps (2 each) and part of a fourth on [0, 10]
    ix = metrics.indices(t, np.sin(t))
    assert ix["IAE"] == pytest.approx(7 + math.cos(10.0), rel=1e-6)
    assert ix["ISE"] == pytest.approx(5 - math.sin(20.0) / 4, rel=1e-8)
    assert ix["ITSE"] == pytest.approx(25 - 2.5 * math.sin(20.0) - (math.cos(20.0) - 1) / 8, rel=1e-8)
    assert metrics.settling_time(t, e) == pytest.approx(math.log(50), abs=1e-3)
    assert math.isnan(metrics.settling_time(t, np.cos(t)))  # still moving at the end: not settled
    assert metrics.rms_steady(t, np.full_like(t, 0.3)) == pytest.approx(0.3)
    assert metrics.rms_steady(t, np.where(t < 7.5, 5.0, np.sin(2 * math.pi * t))) == pytest.approx(
        math.sqrt(0.5), rel=1e-4)
    frame = pd.DataFrame({"t": t, "cost_rate": 2 * t, "tau_1": 3 * np.sin(t), "tau_2": np.ones_like(t)})
    frame["tau_applied_1"] = np.clip(frame["tau_1"], -2, 2)
    frame["tau_applied_2"] = frame["tau_2"]
    ri = metrics.run_indices(frame)
    assert ri["J"] == pytest.approx(100.0)
    assert math.isnan(ri["J_applied"])  # no Q, R
    frame["e_v"], frame["e_w"] = np.sin(t), np.ones_like(t)
    # Q = [[2, 1], [1, 3]], R = 4 I: ∫ 2 sin²t + 2 sin t + 3 + 4 (τ_a1² + 1) dt
    ja = metrics.run_indices(frame, Q=[[2, 1], [1, 3]], R=[4, 0, 0, 4])["J_applied"]
    ta1 = frame["tau_applied_1"].to_numpy()
    expect = 2 * (5 - math.sin(20.0) / 4) + 2 * (1 - math.cos(10.0)) + 30 + 4 * np.trapezoid(ta1 ** 2, t) + 40
    assert ja == pytest.approx(expect, rel=1e-6)
    ta = frame["tau_applied_1"].to_numpy()
    assert ri["effort"] == pytest.approx(np.trapezoid(ta ** 2, t) + 10.0, rel=1e-9)
    # total variation of clip(3 sin t): rises 0→2, falls 2→−2, rises −2→2, falls 2→3 sin 10
    assert ri["chattering"] == pytest.approx(2 + 4 + 4 + (2 - 3 * math.sin(10.0)), rel=1e-6)
    assert ri["peak_tau"] == 2.0
    assert ri["saturated_fraction"] == pytest.approx(np.mean(np.abs(3 * np.sin(t)) > 2), abs=1e-9)
    # a blown-up run's torques: its effort is inf, without numpy's overflow warning on stderr
    frame["tau_applied_2"] = frame["tau_2"] = 1e200
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert metrics.run_indices(frame)["effort"] == math.inf


def test_indices_on_a_coarse_grid_by_hand():
    """The definitions, sample by sample, where a coarse grid tells them apart: settling is the
    first sample after the last one outside the band; the steady-state RMS is over the last
    quarter; chattering sums |Δτ_i| per wheel; the peak is of |τ|."""
    t = np.arange(9.0)  # 0..8 s
    e = np.array([10.0, -5.0, 3.0, 0.1, 0.5, 0.1, 0.1, 0.1, 0.1])  # band 0.2: 0.5 at t = 4 is outside
    assert metrics.settling_time(t, e) == 5.0
    assert metrics.settling_time(t, e, band=0.06) == 3.0  # band 0.6: the last sample outside is t = 2
    # e = t on [0, 8]: RMS over [6, 8] is √(∫ t² dt / 2) = √(152 / 6) (trapezoidal: √((18 + 2·24.5 + 32)/4))
    assert metrics.rms_steady(t, t) == pytest.approx(math.sqrt((36 / 2 + 49 + 64 / 2) / 2), rel=1e-12)
    tau1 = np.array([0.0, 1.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    tau2 = -tau1  # opposite wheels: Σ|Δτ1 + Δτ2| would be 0
    frame = pd.DataFrame({"t": t, "cost_rate": 0 * t, "tau_1": tau1, "tau_2": tau2 - 3.0,
                          "tau_applied_1": tau1, "tau_applied_2": tau2 - 3.0})
    ri = metrics.run_indices(frame)
    assert ri["chattering"] == 2 * (1 + 3 + 2)
    assert ri["peak_tau"] == 4.0  # |−1 − 3| on wheel 2 at t = 1 s, not max τ = 1
    assert ri["saturated_fraction"] == 0.0


@pytest.mark.parametrize("n", [0, 1])
def test_a_run_without_a_time_span_has_no_integral_indices(n):
    """A run stopped or diverged at t = 0 has 0 or 1 samples: its integrals are no value (NaN),
    not a cost of 0 that ranked it best in a sweep's table."""
    t = np.zeros(n)
    frame = pd.DataFrame({"t": t, "cost_rate": t + 1, "tau_1": t + 1, "tau_2": t, "tau_applied_1": t + 1,
                          "tau_applied_2": t, "e_v": t + 1, "e_w": t})
    ri = metrics.run_indices(frame, Q=np.eye(2), R=np.eye(2))
    assert all(math.isnan(ri[k]) for k in ("J", "J_applied", "effort", "chattering"))
    assert all(math.isnan(metrics.indices(t, t + 1)[k]) for k in metrics.INDICES)


def test_cost_index_is_the_integral_of_the_running_cost(tmp_path):
    # coupled weights, R ≠ I: each entry of Q and R counts where it should
    s = run(make_cfg("controller=lqr", "sim.T=2", "controller.Q=[[5.0,2.0],[2.0,3.0]]",
                     "controller.R=[[1.0,0.3],[0.3,2.0]]"), tmp_path)
    ts = pd.read_parquet(tmp_path / "timeseries.parquet")
    q = (5 * ts.e_v ** 2 + 4 * ts.e_v * ts.e_w + 3 * ts.e_w ** 2
         + ts.tau_o_1 ** 2 + 0.6 * ts.tau_o_1 * ts.tau_o_2 + 2 * ts.tau_o_2 ** 2)
    np.testing.assert_allclose(ts.cost_rate, q, rtol=1e-12, atol=1e-15)
    assert s["indices"]["J"] == pytest.approx(np.trapezoid(q, ts.t), rel=1e-12)
    m = pd.read_csv(tmp_path / "metrics.csv")
    assert (m["J"] == s["indices"]["J"]).all()


@pytest.mark.parametrize("controller", ["pd", "actor_critic"])
def test_cost_of_the_applied_torques(controller, tmp_path):
    """J_applied: (27)'s integrand with the applied torques.  PD's torque is all τ_o, so its J_applied
    is its J; the actor-critic's applied torque adds the observer's, feedforward and probing terms,
    which J leaves out."""
    s = run(make_cfg(f"controller={controller}", "sim.T=2"), tmp_path)
    ts = pd.read_parquet(tmp_path / "timeseries.parquet")
    Q, R = np.array(s["Q"]), np.array(s["R"])
    e, tau = ts[["e_v", "e_w"]].to_numpy(), ts[["tau_applied_1", "tau_applied_2"]].to_numpy()
    q = ((e @ Q) * e).sum(1) + ((tau @ R) * tau).sum(1)
    J = s["indices"]["J_applied"]
    assert J == pytest.approx(np.trapezoid(q, ts.t), rel=1e-12)
    assert (pd.read_csv(tmp_path / "metrics.csv")["J_applied"] == J).all()
    if controller == "pd":
        assert J == pytest.approx(s["indices"]["J"], rel=1e-12)
    else:
        assert J > (1 + 1e-3) * s["indices"]["J"]  # 0.3 % over the first 2 s; 17 % over 5 s


def test_scenario_variants_batch_bitwise_like_solo_runs():
    from wmr_exp.batch import simulate_batch

    scs = [Scenario.from_config(make_cfg(*ov, "sim.T=1")) for ov in
           (("plant=lagrangian",), ("disturbance=sum", "disturbance.profiles=[paper,random,step]"),
            ("plant=saturated", "trajectory=figure8"), ("plant=payload", "trajectory=varying"),
            ("seed=3", "sim.q0_spread=[0.5,0.5,0.2]"))]
    for sc, rb in zip(scs, simulate_batch(scs)):
        assert rb.signals.tobytes() == simulate(sc).signals.tobytes()


@pytest.mark.parametrize("controller", ["actor_critic", "lqr"])
def test_the_observer_estimate_starts_at_zero_from_any_velocity(controller):
    """ζ(0) = −Ξη(0), so d̂(0) = ζ(0) + Ξη(0) = 0 in both channels whatever the robot's initial
    velocity (with η(0) = 0 a wrong channel would not show)."""
    _, r = sim(f"controller={controller}", "sim.eta0=[0.5,-0.3]", "controller.xi=[10.0,7.0]", "sim.T=0.05")
    assert r.signals[0, cl.S_V] == pytest.approx(0.5) and r.signals[0, cl.S_W] == pytest.approx(-0.3)
    assert abs(r.signals[0, cl.S_DHAT]) < 1e-12 and abs(r.signals[0, cl.S_DHAT + 1]) < 1e-12


def test_the_lqr_law_applies_minus_k_e():
    """τ_o = −K e_η at every sample, K = R⁻¹gᵀP of the nominal plant: with a coupled cost (K not
    symmetric, so Kᵀ in place of K would show)."""
    sc, r = sim("controller=lqr", "controller.Q=[[5.0,2.0],[2.0,3.0]]", "controller.R=[[1.0,0.3],[0.3,2.0]]",
                "sim.T=1")
    K = sc.controller.K
    assert abs(K[0, 1] - K[1, 0]) > 0.05 * np.abs(K).max()
    e = r.signals[:, cl.S_EV:cl.S_EV + 2]
    np.testing.assert_allclose(r.signals[:, cl.S_TAUO:cl.S_TAUO + 2], -e @ K.T, rtol=1e-10, atol=1e-12)


def test_the_pd_law_uses_each_channels_gains():
    """τ_o = −ĝ⁻¹(K_p e + K_d ė_f), ė_f the filter's derivative estimate (e − x_F)/τ_f with
    ẋ_F = ė_f: recovering ė_f from the logged τ_o with each channel's own gains must satisfy
    the filter, e − τ_f ė_f = e(0) + ∫ ė_f dt (distinct gains per channel, so a gain read from
    the other channel would show)."""
    sc, r = sim("controller=pd", "controller.kp=[5.0,8.0]", "controller.kd=[0.1,0.4]", "controller.t_filter=0.2",
                "sim.T=2")
    g = sc.nominal_plant.g()
    t = r.signals[:, cl.S_T]
    e = r.signals[:, cl.S_EV:cl.S_EV + 2]
    a = -r.signals[:, cl.S_TAUO:cl.S_TAUO + 2] @ g.T  # K_p e + K_d ė_f
    ed = (a - e * [5.0, 8.0]) / [0.1, 0.4]
    integral = np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (ed[1:] + ed[:-1]) * np.diff(t)[:, None], 0)])
    np.testing.assert_allclose(e - 0.2 * ed, e[0] + integral, rtol=0, atol=2e-4 * np.abs(e).max())


def test_the_sinusoid_reference_heading_is_as_documented():
    """θ_d(t) = θ_d(0) + w_r t + amplitude·sin(omega t) (conf/trajectory/sinusoid.yaml), from the
    integrated reference, with omega ≠ 1 so a dropped frequency factor would show."""
    sc, r = sim("trajectory=sinusoid", "trajectory.w_r=0.1", "trajectory.amplitude=0.4", "trajectory.omega=2.0",
                "sim.T=4")
    t = r.signals[:, cl.S_T]
    want = sc.x0[cl.X_XD + 2] + 0.1 * t + 0.4 * np.sin(2.0 * t)
    np.testing.assert_allclose(r.signals[:, cl.S_THD], want, rtol=0, atol=1e-6)


def test_the_critic_value_signal_is_its_quadratic_form():
    """V_hat = Ŵc · [e_v², e_v e_w, e_w²] at every sample (the learner's weights logged beside it)."""
    _, r = sim("controller=actor_critic", "sim.T=3")
    s = r.signals
    ev, ew = s[:, cl.S_EV], s[:, cl.S_EV + 1]
    wc = s[:, cl.S_WC:cl.S_WC + 3]
    assert np.abs(wc[:, 1]).max() > 0.1  # a cross weight that counts
    want = wc[:, 0] * ev ** 2 + wc[:, 1] * ev * ew + wc[:, 2] * ew ** 2
    np.testing.assert_allclose(s[:, cl.S_VHAT], want, rtol=1e-9, atol=1e-12)


def test_payload_and_mismatch_factors_go_to_their_own_parameters():
    """Each factor multiplies its own parameter: the true robot carries the payload (m, I) and
    the mismatch (m, I, b, r); the nominal model knows the payload only when payload.known.
    Distinct factors per parameter, so one applied to another parameter would show."""
    cfg = make_cfg("plant.payload.m=1.5", "plant.payload.I=1.8", "plant.payload.known=true",
                   "plant.mismatch.m=1.2", "plant.mismatch.I=0.8", "plant.mismatch.b=1.1", "plant.mismatch.r=0.9")
    m, I, b, r = (float(cfg.plant[k]) for k in ("m", "I", "b", "r"))
    true, nominal = plant.build(cfg.plant, seed=0, dt=0.005, sampled=False)
    assert (true.m, true.I, true.b, true.r) == pytest.approx((m * 1.5 * 1.2, I * 1.8 * 0.8, b * 1.1, r * 0.9), rel=1e-15)
    assert (nominal.m, nominal.I, nominal.b, nominal.r) == pytest.approx((m * 1.5, I * 1.8, b, r), rel=1e-15)
    cfg.plant.payload.known = False
    _, nominal = plant.build(cfg.plant, seed=0, dt=0.005, sampled=False)
    assert (nominal.m, nominal.I, nominal.b, nominal.r) == (m, I, b, r)


def test_the_visited_grid_spans_the_errors_the_run_visited():
    """The convergence metrics' grid: 21 × 21 points from min to max of e_v and of e_w, each
    over its own logged range."""
    from wmr_exp.convergence import visited_grid

    frame = pd.DataFrame({"e_v": [0.5, -1.0, 2.0, np.nan], "e_w": [0.1, 0.3, -0.2, 0.0]})
    E = visited_grid(frame)
    assert E.shape == (441, 2)
    assert (E[:, 0].min(), E[:, 0].max(), E[:, 1].min(), E[:, 1].max()) == (-1.0, 2.0, -0.2, 0.3)
    assert len(np.unique(E[:, 0])) == len(np.unique(E[:, 1])) == 21

"""The MLP learner batched across runs: every member of a batch gives the results of the same
run done alone (bitwise: a member's arithmetic depends neither on the other members nor on the
batch size), a diverging member stops alone, and the batch launcher writes the run directories
of solo runs."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from conftest import make_cfg
from wmr_exp.batch import simulate_batch, structure_key
from wmr_exp.convergence import summarize
from wmr_exp.engine import Scenario, simulate
from wmr_exp.external import run_external

MLP = ("controller=mlp_actor_critic", "controller.prior_steps=40")


def scenarios(*overrides_per_member):
    return [Scenario.from_config(make_cfg(*MLP, *o)) for o in overrides_per_member]


def assert_same_run(a, b):
    """Bitwise equality of two SimResults of the MLP learner (signals, extra columns, learner)."""
    assert a.status == b.status and a.reason == b.reason and a.t_end == b.t_end
    assert (a.steps, a.rejected) == (b.steps, b.rejected)
    assert a.signals.shape == b.signals.shape and a.signals.tobytes() == b.signals.tobytes()
    assert list(a.extra) == list(b.extra)
    for name in a.extra:
        assert a.extra[name].tobytes() == b.extra[name].tobytes(), name
    sa, sb = a.learner.state_dict(), b.learner.state_dict()
    for part in ("critic", "actor"):
        assert list(sa[part]) == list(sb[part])
        for k in sa[part]:
            assert sa[part][k].numpy().tobytes() == sb[part][k].numpy().tobytes(), (part, k)


def test_batch_split_over_processes_gives_the_same_results():
    """simulate_batch splits the members over forked processes (each part a batch of its own):
    any split gives the results of one batch, bit for bit, in the members' order, also after a
    multi-threaded torch operation in this process (an OpenMP team the children must not use)."""
    import torch

    x = torch.ones(600, 600, dtype=torch.float64)
    assert float((x @ x).sum()) == 600.0 ** 3
    scs = scenarios(*[("sim.T=0.2", f"seed={s}") for s in range(5)])
    one = simulate_batch(scs, processes=1)
    for k in (2, 3):
        split = simulate_batch(scs, processes=k)
        assert len(split) == len(one)
        for a, b in zip(one, split):
            assert_same_run(a, b)
    assert one[0].signals.tobytes() != one[1].signals.tobytes()  # the members differ


def test_members_equal_solo_runs_and_a_diverging_member_stops_alone():
    members = [("sim.T=0.3", f"seed={s}") for s in range(3)]
    members += [("sim.T=0.3", "controller.lr_critic=0.05", "controller.lr_halving=20", "controller.lr_warmup=0",
                 "disturbance=random"),
                ("sim.T=0.3", "plant.mismatch.m=1.3", "controller.extrapolation.extent=[1.5,3.0]",
                 "controller.prior=[8.0,0.5,15.0]", "controller.R=[[0.05,0.0],[0.0,0.2]]"),
                ("sim.T=0.3", "controller.extrapolation.follow=1.5", "seed=5"),  # its box grows
                ("sim.T=0.3", "controller.c1=500", "seed=4")]  # the sampled loop is unstable: diverges at t ≈ 0.155 s
    scs = scenarios(*members)
    assert len({structure_key(s) for s in scs}) == 1
    batch = simulate_batch(scs)
    assert [r.status for r in batch] == ["ok"] * 6 + ["diverged"]
    assert "bound" in batch[-1].reason and 0 < len(batch[-1].signals) < scs[-1].n_samples
    for sc, b in zip(scs, batch):
        solo = simulate(sc)
        assert_same_run(b, solo)  # bitwise, hence within 1e-9
        assert len(b.extra["mlp_delta"]) == len(b.signals)
        fb, fs = b.frame(), solo.frame()
        assert summarize(fb, sc.controller, b.learner) == summarize(fs, sc.controller, solo.learner)
    # the members differ (seeds, parameters): equality above is not vacuous
    assert not np.array_equal(batch[0].signals, batch[1].signals)
    assert not np.array_equal(batch[0].extra["mlp_loss_critic"], batch[3].extra["mlp_loss_critic"])


def test_the_step_sizes_warm_up():
    """lr_warmup = w: step k (1, 2, ...) is taken at min(1, k/w) of the step size.  Two members
    alike but for w = 0 and w = 4: Adam's first step moves each weight by about lr·sign(gradient),
    so the warming member's critic (whose first gradient is the same in both) moves a quarter as
    far."""
    from wmr_exp.mlp import MLPBatch

    kw = dict(n_x=2, n_u=2, Q=np.eye(2), R=np.eye(2), seeds=[3, 3], n_points=8, extent=[1.0, 1.0])
    L = MLPBatch(**kw, lr_warmup=[0, 4])
    X = np.random.default_rng(0).uniform(-1, 1, (2, 8, 2))
    X[1] = X[0]
    F, G = -X, np.broadcast_to(np.eye(2), (2, 8, 2, 2)).copy()
    before = [p.detach().clone() for p in L.phi.params]
    L.learn(X, F, G)
    for p0, p in zip(before, L.phi.params):
        d = (p.detach() - p0).numpy()
        big = np.abs(d[0]) > 1e-4  # weights Adam moved by ~lr
        assert big.any() and np.allclose(d[1][big], 0.25 * d[0][big], rtol=1e-3)
    with pytest.raises(ValueError, match="lr_warmup"):
        MLPBatch(**kw, lr_warmup=[0, 4, 8])


def test_the_box_follows_the_live_error():
    """extrapolation.follow = f: at every tick each member's box grows to hold f·|e| of its live
    error, never shrinks, and only for the members that ask for it; the draws themselves (the
    members' generators) are the same, only scaled to the larger box."""
    from wmr_exp.mlp import MLPBatch

    kw = dict(n_x=2, n_u=2, Q=np.eye(2), R=np.eye(2), seeds=[3, 3], n_points=4, extent=[1.0, 2.0])
    fixed, follows = MLPBatch(**kw), MLPBatch(**kw, follow=[0.0, 1.5])
    e = np.array([[3.0, -0.5], [3.0, -0.5]])
    for L in (fixed, follows):
        L.track(e)
    assert np.array_equal(fixed.hi, [[1.0, 2.0], [1.0, 2.0]])
    assert np.array_equal(follows.hi, [[1.0, 2.0], [4.5, 2.0]]) and np.array_equal(follows.lo, -follows.hi)
    follows.track(np.zeros((2, 2)))  # it never shrinks
    assert np.array_equal(follows.hi[1], [4.5, 2.0])
    a, b = fixed.sample(), follows.sample()
    assert np.array_equal(a[0], b[0]) and np.allclose(b[1][:, 0], 4.5 * a[1][:, 0]) and np.array_equal(a[1][:, 1], b[1][:, 1])
    # in a run: the live e_v(0) ≈ 2.3 exceeds the box's 2.5 / 1.5, so the learner's box grows
    sc, = scenarios(("sim.T=0.1", "controller.extrapolation.follow=1.5"))
    r = simulate(sc)
    assert r.ok and r.learner.batch.hi[0, 0] > 2.5


def test_the_thread_split_does_not_change_results():
    scs = scenarios(*[("sim.T=0.2", f"seed={s}", "controller.updates=2") for s in range(3)])
    one = run_external(scs, workers=1)
    three = run_external(scs, workers=3)
    for a, b in zip(one, three):
        assert_same_run(a, b)


def test_chunks_of_a_batch_member_are_its_signals():
    scs = scenarios(("sim.T=0.2",), ("sim.T=0.2", "seed=1"))
    seen = [[], []]
    res = run_external(scs, chunk=0.07, on_chunk=[seen[0].append, seen[1].append])
    for rows, r in zip(seen, res):
        assert len(rows) > 2 and np.concatenate(rows).tobytes() == r.signals.tobytes()


def _check_learner_members(critic_width, critic_features, actor_width, n_points):
    from wmr_exp.mlp import MLPActorCritic, MLPBatch

    B = 5
    rng = np.random.default_rng(0)
    Qs = np.array([np.diag(rng.uniform(0.5, 2.0, 2)) for _ in range(B)])
    Rs = np.array([np.diag(rng.uniform(0.05, 0.5, 2)) for _ in range(B)])
    g = np.array([[1.0, 0.3], [-0.2, 2.0]])
    kw = dict(n_x=2, n_u=2, critic_depth=2, critic_width=critic_width, critic_features=critic_features,
              actor_depth=1, actor_width=actor_width, activation="softplus", updates=2, n_points=n_points)
    lr_c, halving = np.linspace(0.01, 0.03, B), np.array([0.0, 5.0, 10.0, 0.0, 3.0])
    ext = rng.uniform(1.0, 3.0, (B, 2))
    batch = MLPBatch(Q=Qs, R=Rs, seeds=[7, 1, 2, 9, 4], lr_critic=lr_c, lr_actor=0.02, lr_halving=halving,
                     extent=ext, **kw)
    solos = [MLPActorCritic(Q=Qs[b], R=Rs[b], seed=s, lr_critic=lr_c[b], lr_actor=0.02, lr_halving=halving[b],
                            extent=ext[b], **kw) for b, s in enumerate([7, 1, 2, 9, 4])]
    P0 = np.array([[3.0, 0.2], [0.2, 5.0]])
    fit = batch.fit_prior(P0, lambda X: np.broadcast_to(g, (*X.shape[:2], 2, 2)), steps=20)
    for b, L in enumerate(solos):
        assert L.fit_prior(P0, lambda X: np.broadcast_to(g, (len(X), 2, 2)), steps=20) == (fit[0][b], fit[1][b])
    for _ in range(15):
        X = np.concatenate([rng.uniform(-1, 1, (B, 1, 2)), batch.sample()], 1)
        F = 0.1 * X
        G = np.broadcast_to(g, (*X.shape[:2], 2, 2))
        _, (lc, la) = batch.learn(X, F, G)
        for b, L in enumerate(solos):
            assert L.sample().tobytes() == X[b, 1:].tobytes()  # each member's own seeded draws
            assert L.learn(X[b], F[b], G[b]) == (lc[b], la[b])
    E = rng.uniform(-2, 2, (B, 30, 2))
    for b, L in enumerate(solos):
        assert L.value(E[b]).tobytes() == batch.value(E)[b].tobytes()
        assert L.policy(E[b]).tobytes() == batch.policy(E)[b].tobytes()
        assert MLPActorCritic.member(batch, b).value(E[b]).tobytes() == L.value(E[b]).tobytes()
    assert len({lc[b] for b in range(B)}) == B


@pytest.mark.parametrize("widths", [(10, 3, 7, 13), (16, 3, 16, 12)])
def test_learner_members_are_independent_of_the_batch(widths):
    """MLPBatch members with different seeds, Q, R, step sizes, decay and boxes, trained
    together, equal each learner trained alone, bit for bit.  Widths and point counts whose
    tensors are no multiple of the SIMD block: without the padding of mlp.ALIGN the vectorized
    and scalar tails of softplus round differently and members drift apart (first case); in the
    second only IEEE-exact operations (+, ×, ...) see a tail."""
    _check_learner_members(*widths)


def test_members_of_different_architectures_are_not_batched_together():
    scs = scenarios(("sim.T=0.2",), ("sim.T=0.2", "controller.critic.width=16"))
    assert structure_key(scs[0]) != structure_key(scs[1])
    with pytest.raises(ValueError, match="structure"):
        simulate_batch(scs)


def test_batch_launcher_batches_mlp_runs_into_the_run_directories_of_solo_runs(tmp_path):
    from wmr_exp.app import run

    sweep = tmp_path / "sweep"
    common = ["controller=mlp_actor_critic", "sim.T=0.3", "controller.prior_steps=40"]
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", "seed=0,1", *common, "hydra/launcher=batch",
                        f"hydra.sweep.dir={sweep}"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert "batch of 2 simulations" in p.stderr + p.stdout
    for seed in (0, 1):
        job = next(sweep.glob(f"*seed={seed}*"))
        solo = tmp_path / f"solo{seed}"
        run(make_cfg(*common, f"seed={seed}"), solo)
        a, b = pd.read_csv(job / "metrics.csv"), pd.read_csv(solo / "metrics.csv")
        assert list(a.columns) == list(b.columns) and len(a) == len(b) > 0
        np.testing.assert_array_equal(a.select_dtypes("number").to_numpy(), b.select_dtypes("number").to_numpy())
        ta, tb = pd.read_parquet(job / "timeseries.parquet"), pd.read_parquet(solo / "timeseries.parquet")
        assert "mlp_loss_critic" in ta and ta.equals(tb)
        # the summary says what ran (an MLP run with sim=continuous runs sampled), as alone
        sa, sb = (json.loads((d / "summary.json").read_text()) for d in (job, solo))
        assert sa["mode"] == sb["mode"] == "sampled"
        # the batch's time counts: its share of the tick loop and of the learners' warm start
        ia = sa["integrator"]
        assert ia["setup_wall_time"] > 0 and sa["wall_time"] > ia["sim_wall_time"] + ia["setup_wall_time"]
        volatile = {"wall_time", "integrator", "invocation", "environment", "signals_mcap"}
        assert {k: v for k, v in sa.items() if k not in volatile} == {k: v for k, v in sb.items() if k not in volatile}
        import torch

        from wmr_exp.mlp import _net

        sd, ref = torch.load(job / "learner.pt"), torch.load(solo / "learner.pt")
        c = make_cfg(*common).controller
        critic = _net(2, c.critic.features, c.critic.depth, c.critic.width, "tanh")
        critic.load_state_dict(sd["critic"])  # the contract: torch.nn.Sequential state dicts
        for part in ("critic", "actor"):
            for k in ref[part]:
                assert torch.equal(sd[part][k], ref[part][k])


def test_a_batch_of_mlp_runs_reports_the_simulated_time(caplog, capfd):
    """The lockstep members of an MLP batch report the simulated time they reached: one line per
    period for the batch in this process, one per part when it is split over forked processes
    (whose lines go to the same stderr); the results do not depend on it."""
    import logging

    scs = scenarios(*[("sim.T=0.2", f"seed={s}") for s in range(2)])
    caplog.set_level(logging.INFO, logger="wmr_exp.progress")
    one = simulate_batch(scs, processes=1, progress=1e-9)
    lines = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("batch of 2: t = ") and "of 0.2 s" in m and "ETA" in m for m in lines), lines
    assert any("(100%)" in m for m in lines)
    # forked parts: their records go through the handlers the children inherit
    handler = logging.StreamHandler(sys.stderr)
    logging.getLogger("wmr_exp.progress").addHandler(handler)
    try:
        capfd.readouterr()
        split = simulate_batch(scs, processes=2, progress=1e-9)
        err = capfd.readouterr().err
    finally:
        logging.getLogger("wmr_exp.progress").removeHandler(handler)
    assert "batch of 2 (part 1 of 2, 1 member): t = " in err and "batch of 2 (part 2 of 2, 1 member): t = " in err, err
    for a, b in zip(one, split):
        assert_same_run(a, b)


def test_greedy_policy_and_hjb_residual_against_finite_differences():
    """The learner's ∇V̂ (autograd), its greedy policy −½R⁻¹gᵀ∇V̂ and its HJB residual
    δ = xᵀQx + uᵀRu + ∇V̂ᵀ(f + g u) (forward-mode directional derivative), each against the same
    formula with ∇V̂ from central differences of its value, on random networks, points, f, g and
    coupled Q, R per member."""
    from wmr_exp.mlp import MLPBatch

    rng = np.random.default_rng(5)
    B, N = 2, 7
    Q = np.array([[[3.0, 1.0], [1.0, 2.0]], [[1.0, -0.4], [-0.4, 0.5]]])
    R = np.array([[[1.0, 0.2], [0.2, 0.5]], [[2.0, 0.0], [0.0, 0.7]]])
    L = MLPBatch(n_x=2, n_u=2, Q=Q, R=R, seeds=[4, 9], n_points=N)
    X = rng.uniform(-1.5, 1.5, (B, N, 2))
    F = rng.normal(size=(B, N, 2))
    G = rng.normal(size=(B, N, 2, 2))
    h = 1e-5
    dV = np.zeros((B, N, 2))
    for i in range(2):
        step = np.zeros(2)
        step[i] = h
        dV[..., i] = (L.value(X + step) - L.value(X - step)) / (2 * h)
    np.testing.assert_allclose(L.value_grad(X), dV, rtol=1e-6, atol=1e-8)
    greedy = -0.5 * np.einsum("bij,bnkj,bnk->bni", np.linalg.inv(R), G, dV)
    np.testing.assert_allclose(L.greedy(X, G), greedy, rtol=1e-6, atol=1e-8)
    U = L.policy(X)
    xdot = F + np.einsum("bnij,bnj->bni", G, U)
    delta = (np.einsum("bni,bij,bnj->bn", X, Q, X) + np.einsum("bni,bij,bnj->bn", U, R, U)
             + (dV * xdot).sum(-1))
    np.testing.assert_allclose(L.residual(X, F, G), delta, rtol=1e-6, atol=1e-8)


def test_a_small_mlp_batch_stays_in_one_process():
    """A forked part costs a fork and its learners' set-up, and one process already runs torch
    on every core: by default a part has MIN_PART members at least (2 members in two parts took
    1.91 s against 1.44 s in one)."""
    from wmr_exp.batch import MIN_PART, part_count
    from wmr_exp.parallel import default_jobs

    assert part_count(2) == part_count(MIN_PART) == 1
    assert part_count(64) == min(default_jobs(), 64 // MIN_PART)
    assert part_count(2, processes=2) == 2 and part_count(3, processes=8) == 3 and part_count(5, processes=1) == 1

"""The engine: one place that runs the closed loop.

``Scenario.from_config(cfg)`` turns a composed config into the packed arrays of the compiled
closed loop (initial state, parameters, disturbance table); ``simulate(scenario)`` runs it in
the configured mode and returns every signal on the output grid t_k = k·dt.

Modes (``sim.mode``):
  continuous — every state integrated together by Rodas4 with error control; the output grid
               only sets where signals are recorded (steps are shortened to land on it).
  sampled    — a digital controller: at each tick the torque is computed and held; the plant
               and the controller's internal laws (driven by the held measurements) are
               integrated to the next tick.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import closedloop as cl
from . import controllers, disturbance, plant, trajectory
from . import _jit
from ._jit import njit
from .integrator import (BOUND, MAX_STEPS, NONFINITE, OK, STATUS_TEXT, STEP_UNDERFLOW, _jacobian,
                         _step, active_indices, advance, beyond, interpolate, make_work, next_step)
from .plant import PlantParams
from .trajectory import Trajectory


def _plain(v):
    return getattr(v, "value", v)


@dataclass
class Scenario:
    """Everything one run needs, as arrays (the compiled side) plus the objects that made them."""

    x0: np.ndarray
    p: np.ndarray
    table: np.ndarray
    T: float
    dt: float
    sampled: bool
    rtol: float
    atol: float
    h_min: float
    max_steps: int
    bound: float
    controller: controllers.Hierarchical
    true_plant: PlantParams
    nominal_plant: PlantParams
    trajectory: Trajectory
    active: np.ndarray = field(default_factory=lambda: np.ones(cl.N_X, dtype=np.bool_))
    breaks: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gamma0: np.ndarray = field(default_factory=lambda: np.zeros(9))
    reset_below: float = 0.0
    seed: int = 0

    @classmethod
    def from_config(cfg_cls, cfg) -> "Scenario":
        from .validate import _sim_grid

        sim = cfg.sim
        grid: list = []  # a horizon off the output grid would run past sim.T (n_samples rounds)
        _sim_grid(cfg, grid)
        if any(p.error for p in grid):
            raise next(p for p in grid if p.error).exception()
        # an external (Python) controller is a digital one: it always runs sampled
        sampled = str(_plain(sim.mode)) == "sampled" or controllers.is_external(cfg.controller)
        true, nominal = plant.build(cfg.plant, seed=int(cfg.seed), dt=float(sim.dt), sampled=sampled)
        trajectory.validate(_TrajView(cfg.trajectory))
        traj = Trajectory(_TrajView(cfg.trajectory))
        ctrl = controllers.build(cfg.controller, nominal)

        p = np.zeros(cl.N_P)
        p[cl.P_TRUE:cl.P_TRUE + len(true.pack())] = true.pack()
        p[cl.P_NOM:cl.P_NOM + len(nominal.pack())] = nominal.pack()
        p[cl.P_TRAJ:cl.P_TRAJ + len(traj.params)] = traj.params
        ctrl.pack(p)
        table = disturbance.build_table(cfg.disturbance, int(cfg.seed))

        x0 = np.zeros(cl.N_X)
        x0[cl.X_X:cl.X_X + 3] = initial_pose(sim.q0, sim.q0_spread, int(cfg.seed))
        x0[cl.X_VEL:cl.X_VEL + 3] = true.velocity_state(x0[cl.X_TH], *(float(v) for v in sim.eta0))
        x0[cl.X_XD:cl.X_XD + 3] = traj.q0
        sig0 = signals_at(0.0, x0, p, table)
        ctrl.init_state(x0, sig0)
        gamma0 = ctrl.gamma0() if hasattr(ctrl, "gamma0") else np.zeros(9)
        reset = float(getattr(cfg.controller, "reset_below", 0.0) or 0.0)
        active = ctrl.active_states()
        if true.model == "lagrangian":
            active[cl.X_VEL:cl.X_VEL + 3] = True  # (ẋ, ẏ, θ̇)
        return cfg_cls(
            x0=x0, p=p, table=table, T=float(sim.T), dt=float(sim.dt),
            sampled=sampled, rtol=float(sim.rtol), atol=float(sim.atol),
            h_min=float(sim.h_min), max_steps=int(sim.max_steps), bound=float(sim.bound),
            controller=ctrl, true_plant=true, nominal_plant=nominal, trajectory=traj,
            active=active, breaks=_breakpoints(ctrl, table, float(sim.T)),
            gamma0=gamma0, reset_below=reset, seed=int(cfg.seed),
        )

    @property
    def n_samples(self) -> int:
        return int(round(self.T / self.dt)) + 1


#: Tag of the initial-pose perturbation's generator stream (with the seed): a stream of its own,
#: so turning the perturbation on changes no other seeded draw.
Q0_TAG = 0x905E


def initial_pose(q0, spread, seed: int) -> np.ndarray:
    """The robot's initial pose: ``sim.q0``, moved by a seeded uniform draw in ±``sim.q0_spread``
    (per entry, [m, m, rad]) where a spread is > 0; exactly ``q0`` where it is 0."""
    q = np.array([float(v) for v in q0], dtype=float)
    half = np.array([float(v) for v in spread], dtype=float)
    if np.any(half > 0.0):
        u = np.random.default_rng([int(seed), Q0_TAG]).uniform(-1.0, 1.0, 3)
        q = np.where(half > 0.0, q + u * half, q)
    return q


def _breakpoints(ctrl, table, T) -> np.ndarray:
    """Discontinuities of the right-hand side inside (0, T): the probing signal's end and the
    switching times of windowed disturbances."""
    ts = set(ctrl.breakpoints())
    for row in table:
        ts.update(float(v) for v in row[6:8])
    return np.array(sorted(t for t in ts if 0.0 < t < T), dtype=float)


class _TrajView:
    """Trajectory config with the enum name as a plain string."""

    def __init__(self, cfg):
        self._cfg = cfg
        self.name = str(_plain(cfg.name))

    def __getattr__(self, key):
        return getattr(self._cfg, key)


@njit(aot="void(f8, f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1])")
def _signals(t, x, p, table, hold, sig):
    dx = np.empty(x.shape[0])
    cl.closed_loop(t, x, p, table, hold, sig, dx)


def signals_at(t: float, x: np.ndarray, p: np.ndarray, table: np.ndarray) -> np.ndarray:
    """All signals at (t, x) (continuous-mode evaluation)."""
    sig = np.zeros(cl.N_SIG)
    _signals(float(t), np.ascontiguousarray(x, dtype=float), p, table, np.zeros(cl.N_HOLD), sig)
    return sig


@njit(aot="i8(f8, f8[::1], f8[::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8)")
def _record(t, x, p, table, hold, row, dx, bound):
    """Signals at (t, x) into `row`; returns a divergence status (OK if none)."""
    hold[cl.H_USE] = 0.0
    cl.closed_loop(t, x, p, table, hold, row, dx)
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return NONFINITE
        if abs(x[i]) > bound:
            return BOUND
    return OK


@njit
def _maybe_reset(x, gamma0, reset_below):
    """Covariance resetting: Γ ← Γ(0) when λ_min(Γ) < reset_below."""
    if reset_below > 0.0:
        g = x[cl.X_GAM:cl.X_GAM + 9].copy().reshape(3, 3)
        if np.linalg.eigvalsh(0.5 * (g + g.T))[0] < reset_below:
            x[cl.X_GAM:cl.X_GAM + 9] = gamma0


# Resumable run state: the run is advanced in chunks (so that signals can be written while it
# runs), and a chunk boundary never changes the step sequence: the continuous loop resumes from
# the exact step it stopped at.
R_T, R_H, R_LASTREJ, R_STEPS, R_REJ, R_K = range(6)
N_RUNSTATE = 6


# the arguments of simulate(): C-contiguous arrays, as Scenario makes them
_RUN_SIGNATURE = ("Tuple((i8, f8))(f8[::1], f8[::1], i8, f8[::1], f8[:, ::1], f8, i8, b1, b1[::1], f8[::1], "
                  "f8, f8, f8, f8, f8, i8, f8[::1], f8, f8[:, ::1])")


@njit(aot=_RUN_SIGNATURE)
def _run(x, rs, k_end, p, table, dt, n, sampled, active, breaks, rtol, atol, hmin, fixed_h,
         bound, max_steps, gamma0, reset_below, out):
    """Advance the run until out[0:k_end] holds the signals at t_k = k dt.

    `x` (state) and `rs` (run state, layout R_*) are updated in place; a fresh run has
    rs[R_K] = 0.  Returns (status, t_fail); on failure out[0:rs[R_K]] is valid.
    """
    nx = x.shape[0]
    hold = np.zeros(cl.N_HOLD)
    dx = np.empty(nx)
    wk = make_work(nx)
    k_next = int(rs[R_K])
    steps, rejected = int(rs[R_STEPS]), int(rs[R_REJ])
    if k_next == 0:
        rs[R_T], rs[R_H] = 0.0, min(dt, 1e-4)
        status = _record(0.0, x, p, table, hold, out[0], dx, bound)
        if status != OK:
            return status, 0.0
        k_next = 1
        rs[R_K] = 1
    h = rs[R_H]
    if sampled or fixed_h > 0.0:
        # tick by tick: the torque is held over each control period
        while k_next < k_end:
            k = k_next - 1
            t = k * dt
            if sampled:
                sk = out[k]
                hold[cl.H_USE] = 1.0
                hold[cl.H_TAU1], hold[cl.H_TAU2] = sk[cl.S_TAU], sk[cl.S_TAU + 1]
                # what the controller measured at the tick (equal to the true values without noise)
                hold[cl.H_EV], hold[cl.H_EW] = sk[cl.S_EVM], sk[cl.S_EWM]
                hold[cl.H_V], hold[cl.H_W] = sk[cl.S_VM], sk[cl.S_WM]
            # each tick starts with the step proposed after the last tick's first one (advance)
            status, _, st, rj, h = advance(x, t, k_next * dt, h, p, table, hold, active, breaks, rtol, atol,
                                           hmin, fixed_h, max_steps - steps - rejected, wk, bound)
            steps += st
            rejected += rj
            rs[R_H], rs[R_STEPS], rs[R_REJ] = h, steps, rejected
            if status != OK:
                return status, t
            _maybe_reset(x, gamma0, reset_below)
            status = _record(k_next * dt, x, p, table, hold, out[k_next], dx, bound)
            if status != OK:
                return status, k_next * dt
            k_next += 1
            rs[R_K], rs[R_T] = k_next, (k_next - 1) * dt
        return OK, 0.0

    # continuous: natural steps, signals by Rodas4's dense output at the grid points
    sig, jac, w, piv, ft, f0, fa, u, xn, kk, xi, dense, jw, nz, act = wk
    m = active_indices(active, act)
    t_end = (n - 1) * dt
    t = rs[R_T]
    last_rejected = rs[R_LASTREJ] != 0.0
    need_jac = True
    ib = 0
    while k_next < k_end:
        if steps + rejected >= max_steps:
            return MAX_STEPS, t
        while ib < breaks.shape[0] and breaks[ib] <= t + 1e-12:
            ib += 1
        t_stop = t_end if ib >= breaks.shape[0] else min(t_end, breaks[ib])
        hs = min(h, t_stop - t)
        if t_stop - (t + hs) < 1e-12 * max(1.0, t_stop):
            hs = t_stop - t
        if need_jac:
            cl.closed_loop(t, x, p, table, hold, sig, f0)
            _jacobian(t, x, f0, p, table, hold, active, sig, jac, ft, fa, u, xi, jw)
        ok, finite, err = _step(t, x, hs, p, table, hold, sig, jac, ft, f0, w, piv, u, fa, kk,
                                xn, dense, rtol, atol, nz, act, m)
        if ok and finite and err <= 1.0:
            t_new = t + hs if hs < t_stop - t else t_stop
            # grid points inside (t, t_new]: interpolate (all of them, even past k_end, so
            # the chunking never alters what is computed)
            while k_next < n and k_next * dt <= t_new + 1e-12 * max(1.0, t_new):
                tk = k_next * dt
                if abs(tk - t_new) <= 1e-12 * max(1.0, t_new):
                    xi[:] = xn
                else:
                    interpolate(x, xn, dense, (tk - t) / hs, xi)
                status = _record(tk, xi, p, table, hold, out[k_next], dx, bound)
                if status != OK:
                    rs[R_K] = k_next
                    return status, tk
                k_next += 1
            x[:] = xn
            t = t_new
            steps += 1
            if beyond(x, bound):  # between grid points too: a blow-up stops at once
                rs[R_K], rs[R_STEPS], rs[R_REJ] = k_next, steps, rejected
                return BOUND, t
            h = next_step(h, hs, err, last_rejected)
            last_rejected = False
            need_jac = True
            _maybe_reset(x, gamma0, reset_below)
        else:
            h = hs * (0.2 if not (ok and finite) else max(0.2, 0.9 * err ** -0.25))
            rejected += 1
            last_rejected = True
            need_jac = False
            if h < hmin:
                rs[R_K] = k_next
                return (STEP_UNDERFLOW if finite else NONFINITE), t
        rs[R_T], rs[R_H], rs[R_LASTREJ] = t, h, 1.0 if last_rejected else 0.0
        rs[R_STEPS], rs[R_REJ], rs[R_K] = steps, rejected, k_next
    return OK, 0.0


@dataclass
class SimResult:
    signals: np.ndarray  # (n_valid, N_SIG)
    status: str  # "ok" or "diverged"
    reason: str
    t_end: float
    steps: int
    rejected: int
    wall_time: float
    final_state: np.ndarray | None = None
    #: controller-specific signals of an external controller (name -> (n_valid,) array), on the
    #: same grid as ``signals``; ``frame()`` appends them as columns after closedloop.SIGNALS
    extra: dict = field(default_factory=dict)
    #: the external controller's learner after the run (None for compiled controllers)
    learner: object = None
    #: the compiled engine that simulated it: "aot" (ahead of time) or "jit" (numba's),
    #: recorded at the time (a later call in the same process may need the JIT, which then
    #: replaces the engine's entry points)
    kernels: str = "jit"
    #: an external controller's construction and warm start (its share of a batch's), which
    #: ``wall_time`` leaves out: a batched run's summary counts both, as a solo run's does
    setup_time: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def column(self, name: str) -> np.ndarray:
        if name in self.extra:
            return self.extra[name]
        return self.signals[:, cl.SIGNALS.index(name)]

    def columns(self):
        """The signals by name without pandas (:class:`wmr_exp.columns.Columns`): the columns of
        :meth:`frame`."""
        from .columns import Columns

        return Columns(self.signals, cl.SIGNALS, self.extra)

    def frame(self):
        """The signals as a pandas DataFrame, closedloop.SIGNALS then the ``extra`` columns."""
        return self.columns().to_frame()


def simulate(sc: Scenario, *, fixed_h: float = 0.0, chunk: float = 1.0, on_chunk=None) -> SimResult:
    """Run the scenario and return every signal on the output grid.

    The run advances in chunks of ``chunk`` seconds of simulated time; after each, ``on_chunk``
    (if given) is called with the new rows of signals (an (m, N_SIG) array, layout
    ``closedloop.SIGNALS``), e.g. to write them to disk while the run goes on.  Chunking never
    changes the results.  ``fixed_h > 0`` replaces error control by fixed steps (order checks).
    An external controller (``controller.external``, e.g. the MLP learner) runs in
    :func:`_run_external` with the same contract.
    """
    if getattr(sc.controller, "external", False):
        return _run_external(sc, fixed_h=fixed_h, chunk=chunk, on_chunk=on_chunk)
    n = sc.n_samples
    out = np.full((n, cl.N_SIG), np.nan)
    x = sc.x0.copy()
    rs = np.zeros(N_RUNSTATE)
    per_chunk = max(1, int(round(chunk / sc.dt)))
    t0 = time.perf_counter()
    done = 0
    status, t_fail = OK, 0.0
    run = _run  # this call's entry point (the JIT may replace the module's name meanwhile)
    while done < n:
        k_end = min(n, done + per_chunk + (1 if done == 0 else 0))
        status, t_fail = run(x, rs, k_end, sc.p, sc.table, sc.dt, n, sc.sampled, sc.active,
                             sc.breaks, sc.rtol, sc.atol, sc.h_min, fixed_h, sc.bound,
                             sc.max_steps, sc.gamma0, sc.reset_below, out)
        valid = int(rs[R_K]) if status != OK else k_end
        if on_chunk is not None and valid > done:
            on_chunk(out[done:valid])
        done = valid
        if status != OK:
            break
    wall = time.perf_counter() - t0
    steps, rejected = int(rs[R_STEPS]), int(rs[R_REJ])
    kernels = _jit.backend(run)
    if status == OK:
        return SimResult(out, "ok", "", sc.T, steps, rejected, wall, x, kernels=kernels)
    reason = f"{STATUS_TEXT[status]} at t = {t_fail:.6g} s"
    return SimResult(out[:done], "diverged", reason, t_fail, steps, rejected, wall, x, kernels=kernels)


# ---- external controllers ---------------------------------------------------------------------


def _run_external(sc: Scenario, *, fixed_h: float, chunk: float, on_chunk) -> SimResult:
    """The sampled loop with the optimal term computed in Python (optimal kind K_EXT): the
    batch of one of :func:`wmr_exp.external.run_external`, which documents the tick."""
    from .external import run_external

    return run_external([sc], fixed_h=fixed_h, chunk=chunk, on_chunk=[on_chunk])[0]

"""The tick loop of external (Python-side) controllers, for one run or a batch of runs.

An external controller (``controller.external``, e.g. the MLP learner) computes the optimal
term τ_o in Python; the compiled closed loop applies it through the hold vector (optimal kind
K_EXT).  :func:`run_external` advances B runs of one structure in lockstep: at each tick every
member's measurement is recorded by the compiled loop, the controller ticks once for all
members (one batched network call, :class:`wmr_exp.mlp.RobotMLP`), then every member's plant is
integrated to the next tick.  A solo run is the batch of one (``engine.simulate``), so a member
of a batch gives the results of the same run alone.  A member that diverges stops there (status
``diverged``, its learner as it was), and the controller goes on with the others.
"""

from __future__ import annotations

import time

import numpy as np

from . import _jit
from . import closedloop as cl
from .engine import SimResult, _record
from .integrator import NONFINITE, OK, STATUS_TEXT, advance, make_work
from .interrupts import Interrupted


class _Member:
    """One run's arrays and progress in the tick loop."""

    def __init__(self, sc, on_chunk):
        self.sc = sc
        self.on_chunk = on_chunk
        n = sc.n_samples
        self.out = np.full((n, cl.N_SIG), np.nan)
        self.x = sc.x0.copy()
        self.hold = np.zeros(cl.N_HOLD)
        self.dx = np.empty(self.x.shape[0])
        self.wk = make_work(self.x.shape[0])
        self.meas = np.empty(cl.N_SIG)
        self.h = min(sc.dt, 1e-4)
        self.steps = self.rejected = 0
        self.status, self.t_fail = OK, 0.0
        self.why = ""  # the reason when it is the controller's, not the integrator's
        self.k = 0  # rows recorded
        self.done = 0  # rows already handed to on_chunk
        self.learner = None
        self.extra = None


def run_external(scenarios: list, *, fixed_h: float = 0.0, chunk: float = 1.0, on_chunk=None,
                 workers: int = 1, stop=None) -> list[SimResult]:
    """Run external-controller scenarios of one structure (:func:`batch.structure_key` equal,
    which includes the controller's ``batch_key``) in lockstep; one SimResult per scenario, in
    order.

    ``on_chunk``: None or one callback (or None) per scenario, called with each member's new
    rows every ``chunk`` seconds of simulated time, as :func:`engine.simulate` does.
    ``workers``: threads for the controller's batched call (results do not depend on it).
    ``stop``: None or a callable checked at every tick; a signal number it returns raises
    :class:`Interrupted` there (a batch outside any run's guard: :func:`batch.simulate_batch`).

    Per member and tick t_k: the compiled loop gives the signals with τ_o = 0 (the measurement),
    the controller returns τ_o(e_η(t_k)) and learns, the signals are recomputed with that τ_o
    (the row recorded at t_k), and the plant and observer are integrated to t_{k+1} by Rodas4
    with the total torque, the measurements and τ_o held (the compiled sampled mode's hold
    vector).  The learner's own signals go to ``SimResult.extra`` (columns
    ``controller.COLUMNS``); ``delta`` and ``V_hat`` hold the learner's HJB residual and value
    at the live error; the polynomial learner's ``Wc_*``, ``Wa_*``, ``Gamma_*`` stay 0 (its
    states are unused).
    """
    if not scenarios:
        return []
    callbacks = [None] * len(scenarios) if on_chunk is None else list(on_chunk)
    if len(callbacks) != len(scenarios):
        raise ValueError(f"on_chunk: expected one callback per scenario ({len(scenarios)}); got {len(callbacks)}")
    s0 = scenarios[0]
    n, dt = s0.n_samples, s0.dt
    if any(s.n_samples != n or s.dt != dt for s in scenarios):
        raise ValueError("run_external: scenarios differ in horizon or dt; group them by structure first")
    members = [_Member(s, cb) for s, cb in zip(scenarios, callbacks)]
    # the learner's construction and warm start are not simulation time (as for a solo run),
    # but they are the runs' time: each member's share goes with its result (setup_time)
    t_setup = time.perf_counter()
    policy = type(s0.controller).start_batch([s.controller for s in scenarios], [s.seed for s in scenarios],
                                             workers=min(len(scenarios), max(1, int(workers))))
    t0 = time.perf_counter()
    names = _column_names(policy)
    # a learner's residual and value at the live error, if it has them, fill delta and V_hat
    i_delta = names.index("mlp_delta") if "mlp_delta" in names else None
    i_vhat = names.index("mlp_V_hat") if "mlp_V_hat" in names else None
    for m in members:
        m.extra = np.full((n, len(names)), np.nan)
    per_chunk = max(1, int(round(chunk / dt)))
    alive = list(range(len(members)))  # members still running; policy member j is members[alive[j]]

    def drop(failed: list[int]) -> None:
        """Stop the members at these positions of `alive` (their learner as it is now)."""
        nonlocal alive
        if not failed:
            return
        for j in failed:
            members[alive[j]].learner = policy.member(j)
        keep = [j for j in range(len(alive)) if j not in set(failed)]
        if keep:
            policy.keep(keep)
        alive = [alive[j] for j in keep]

    k = 0
    while k < n and alive:
        t = k * dt
        if stop is not None and (signum := stop()) is not None:
            raise Interrupted(signum, t)
        failed = []
        E = np.empty((len(alive), 2))
        for j, b in enumerate(alive):
            m, sc = members[b], members[b].sc
            m.hold[cl.H_TO1] = m.hold[cl.H_TO2] = 0.0
            st = _record(t, m.x, sc.p, sc.table, m.hold, m.meas, m.dx, sc.bound)
            if st != OK:
                m.status, m.t_fail = st, t
                failed.append(j)
            # the controller acts on what it measures (equal to the true errors without noise)
            E[j] = m.meas[cl.S_EVM], m.meas[cl.S_EWM]
        if failed:
            drop(failed)
            E = np.delete(E, failed, axis=0)
            if not alive:
                break
        tau_o, cols = _checked(policy, t, E, len(names))
        bad = [j for j in range(len(alive)) if not np.all(np.isfinite(tau_o[j]))]
        for j in bad:  # stopped where the controller failed, before the tick's row
            m = members[alive[j]]
            m.status, m.t_fail, m.why = NONFINITE, t, "the controller returned a non-finite τ_o"
        if bad:
            keep = [j for j in range(len(alive)) if j not in set(bad)]
            drop(bad)
            tau_o, cols = tau_o[keep], cols[keep]
            if not alive:
                break
        k += 1
        failed = []
        for j, b in enumerate(alive):
            m, sc = members[b], members[b].sc
            m.hold[cl.H_TO1], m.hold[cl.H_TO2] = float(tau_o[j, 0]), float(tau_o[j, 1])
            row = m.out[k - 1]
            _record(t, m.x, sc.p, sc.table, m.hold, row, m.dx, sc.bound)
            m.extra[k - 1] = cols[j]
            if i_delta is not None:
                row[cl.S_DELTA] = cols[j, i_delta]
            if i_vhat is not None:
                row[cl.S_VHAT] = cols[j, i_vhat]
            m.k = k
            if m.on_chunk is not None and (k - m.done >= per_chunk + (1 if m.done == 0 else 0) or k == n):
                try:
                    m.on_chunk(m.out[m.done:k])
                except Interrupted as exc:  # the run stops here: its learner and columns go with it
                    exc.learner = policy.member(j)
                    exc.extra = {name: m.extra[:k, i].copy() for i, name in enumerate(names)}
                    raise
                m.done = k
            if k == n:
                continue
            m.hold[cl.H_USE] = 1.0
            m.hold[cl.H_TAU1], m.hold[cl.H_TAU2] = row[cl.S_TAU], row[cl.S_TAU + 1]
            m.hold[cl.H_EV], m.hold[cl.H_EW] = row[cl.S_EVM], row[cl.S_EWM]
            m.hold[cl.H_V], m.hold[cl.H_W] = row[cl.S_VM], row[cl.S_WM]
            # each tick starts with the step proposed after the last tick's first one (advance)
            st, _, ns, nr, m.h = advance(m.x, t, k * dt, m.h, sc.p, sc.table, m.hold, sc.active, sc.breaks, sc.rtol,
                                         sc.atol, sc.h_min, fixed_h, sc.max_steps - m.steps - m.rejected,
                                         m.wk, sc.bound)
            m.steps += ns
            m.rejected += nr
            if st != OK:
                m.status, m.t_fail = st, t
                failed.append(j)
        drop(failed)
    for j, b in enumerate(alive):
        members[b].learner = policy.member(j)
    if hasattr(policy, "close"):
        policy.close()
    wall = (time.perf_counter() - t0) / len(members)
    setup = (t0 - t_setup) / len(members)
    # what ran the loop's compiled parts (the run record's integrator.kernels)
    kernels = "aot" if all(_jit.backend(f) == "aot" for f in (_record, advance, make_work)) else "jit"
    results = []
    for m in members:
        if m.on_chunk is not None and m.k > m.done:
            try:
                m.on_chunk(m.out[m.done:m.k])
            except Interrupted as exc:
                exc.learner = m.learner
                exc.extra = {name: m.extra[:m.k, i].copy() for i, name in enumerate(names)}
                raise
        extras = {name: m.extra[:m.k, i].copy() for i, name in enumerate(names)}
        if m.status == OK:
            results.append(SimResult(m.out, "ok", "", m.sc.T, m.steps, m.rejected, wall, m.x, extras, m.learner,
                                     kernels=kernels, setup_time=setup))
        else:
            reason = f"{m.why or STATUS_TEXT[m.status]} at t = {m.t_fail:.6g} s"
            results.append(SimResult(m.out[:m.k], "diverged", reason, m.t_fail, m.steps, m.rejected, wall,
                                     m.x, extras, m.learner, kernels=kernels, setup_time=setup))
    return results


def _column_names(policy) -> tuple:
    """The controller's COLUMNS, checked before the first tick (a name that shadows one of the
    run's signals would replace it in timeseries.parquet and the metrics but not in
    signals.mcap; one that is no message field name would fail the run after the simulation)."""
    from .mcap_log import FIELD_NAME, msg_field

    who = f"{type(policy).__name__}.COLUMNS"
    names = getattr(policy, "COLUMNS", None)
    if isinstance(names, str) or not all(isinstance(n, str) for n in (names or ())):
        raise ValueError(f"{who}: {names!r}; allowed: a sequence of column names (str)")
    names = tuple(names)
    taken = sorted(set(names) & {"t", *cl.SIGNALS})
    if taken:
        raise ValueError(f"{who}: {taken} are names of the run's own signals; allowed: other names "
                         f"(e.g. with a prefix of the controller's, as the MLP learner's mlp_*)")
    fields = [msg_field(n) for n in names]
    bad = [n for n, f in zip(names, fields) if not FIELD_NAME.fullmatch(f)]
    if bad:
        raise ValueError(f"{who}: {bad} are not message field names; allowed: a letter, then letters, digits "
                         f"and single underscores, not ending in one")
    if len(set(fields)) != len(fields):
        raise ValueError(f"{who}: {list(names)} repeat a name (letter case aside); allowed: distinct names")
    return names


def _checked(policy, t: float, E: np.ndarray, n_columns: int):
    """The controller's tick, its outputs as arrays of the shapes the loop needs: τ_o (B, 2) and
    its signal columns (B, len(COLUMNS)), or a one-line error naming the controller."""
    out = policy.tick(t, E)
    who = f"{type(policy).__name__}.tick"
    if not (isinstance(out, tuple) and len(out) == 2):
        raise ValueError(f"{who}: returned {type(out).__name__}; allowed: a pair (τ_o, columns)")
    B = E.shape[0]
    try:
        tau_o, cols = np.asarray(out[0], dtype=float), np.asarray(out[1], dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{who}: returned values that are not arrays of numbers ({exc})") from None
    if tau_o.shape != (B, 2):
        raise ValueError(f"{who}: returned τ_o of shape {tau_o.shape}; allowed: ({B}, 2), one (τ_o1, τ_o2) per run")
    if cols.shape != (B, n_columns):
        raise ValueError(f"{who}: returned columns of shape {cols.shape}; allowed: ({B}, {n_columns}), "
                         f"one value per run and name of its COLUMNS")
    return tau_o, cols

"""Batched simulation: many runs of the same structure integrated in one compiled call.

Members share the structure (mode, horizon, output period, tolerances, state layout) and may
differ in every numeric parameter (seed-dependent disturbances, gains, plant factors, initial
pose...).  Each member runs the very same compiled loop as a run done alone (its own adaptive
steps), so its results are bitwise identical to the solo run; members run in parallel on the
machine's cores (threads over the compiled, GIL-free solo kernel), and one member diverging leaves the others untouched.
Runs of an external controller (the MLP learner) go through :func:`wmr_exp.external.run_external`:
one lockstep tick loop whose controller call is batched across members (the same code a solo
run takes, as its batch of one), one such loop per part of the members in forked processes.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

from . import _jit  # noqa: F401,I001  (sets the cache directory before numba is imported)

import numba
import numpy as np

from . import closedloop as cl
from . import disturbance
from .engine import N_RUNSTATE, R_K, R_REJ, R_STEPS, Scenario, SimResult, _run
from .integrator import OK, STATUS_TEXT


def _threads() -> int:
    return max(1, numba.get_num_threads())


def structure_key(sc: Scenario) -> tuple:
    """Scenarios with equal keys can share one batch."""
    external = getattr(sc.controller, "external", False)
    # external controllers batch their learners too: those must share an architecture
    return (sc.n_samples, sc.dt, sc.sampled, sc.rtol, sc.atol, sc.h_min, sc.max_steps,
            external, sc.controller.batch_key() if external else ())


def _pad(rows: list[np.ndarray], fill_row: np.ndarray) -> np.ndarray:
    m = max(len(r) for r in rows)
    out = np.empty((len(rows), m, fill_row.shape[0]))
    for i, r in enumerate(rows):
        out[i, :len(r)] = r
        out[i, len(r):] = fill_row
    return out


def _external_part(scenarios: list[Scenario], on_chunk=None) -> list[SimResult]:
    """One part of an external controller's batch, in a forked process."""
    import sys

    from .external import run_external

    if "torch" in sys.modules:
        # before any torch operation: an OpenMP thread team inherited from the parent is unusable
        # in a forked child (libgomp hangs at its first parallel region); one thread never starts
        # one (the learner's own calls are single-threaded anyway)
        sys.modules["torch"].set_num_threads(1)
    return run_external(scenarios, on_chunk=on_chunk, workers=1)


def simulate_batch(scenarios: list[Scenario], *, processes: int | None = None,
                   progress: float = 0.0) -> list[SimResult]:
    """Run scenarios of one structure as one batch; results in the same order.

    ``processes``: for an external controller (the MLP learner), the members are split into this
    many parts simulated in forked processes (default: the cores this process may use; 1: this
    process); results do not depend on it.  ``progress > 0``: a progress line every that many
    seconds (:mod:`wmr_exp.progress`): the simulated time of each part of an external batch
    (its members run in lockstep), the members done of a compiled one."""
    from .progress import BatchProgress, RunProgress
    if not scenarios:
        return []
    keys = {structure_key(s) for s in scenarios}
    if len(keys) != 1:
        raise ValueError("simulate_batch: scenarios differ in structure (mode, horizon, dt, tolerances, "
                         "learner architecture); group them with structure_key first")
    if getattr(scenarios[0].controller, "external", False):
        # external (Python) controllers: one lockstep tick loop with one batched controller call
        # per tick (the MLP learner's networks batched across members)
        from .external import run_external
        from .parallel import default_jobs, run_all

        # The batched call is bound by fp64 arithmetic and holds the GIL between torch's kernels:
        # split over threads it measured slower (12.9 vs 9.2 ms a 32-member tick on 2 cores).
        # Split over forked processes instead, each part a batch of its own (a member's
        # arithmetic does not depend on its batch): on 2 cores, 64 members of 5 s took 13.6 s as
        # two parts against 31.1 s as one batch, 32 members of 2 s 3.8-4.4 s against 4.7 s.
        k = min(len(scenarios), default_jobs() if processes is None else max(1, int(processes)))
        parts = [p.tolist() for p in np.array_split(np.arange(len(scenarios)), k)]

        def watch(j: int, p: list) -> list:
            # one instance for the part's lockstep members: its line goes on while any runs
            where = f" (part {j} of {k}, {len(p)} member{'s' if len(p) > 1 else ''})" if k > 1 else ""
            bar = RunProgress(f"of {len(scenarios)}{where}", scenarios[0].T, progress, what="batch")
            return [bar] * len(p)

        if k == 1:
            return run_external(scenarios, on_chunk=watch(1, parts[0]), workers=1)
        done = run_all([lambda j=j, p=p: _external_part([scenarios[i] for i in p], watch(j, p))
                        for j, p in enumerate(parts, 1)], k)
        return [r for part in done for r in part]
    s0 = scenarios[0]
    B, n = len(scenarios), s0.n_samples
    X = np.stack([s.x0 for s in scenarios]).copy()
    RS = np.zeros((B, N_RUNSTATE))
    P = np.stack([s.p for s in scenarios])
    # padding rows are never active (t_on = +inf), padding breaks are +inf: neither changes
    # a member's arithmetic, so results equal the solo runs bit for bit
    never = disturbance.never_row()
    TABLES = _pad([s.table for s in scenarios], never)
    nb = max(1, max(len(s.breaks) for s in scenarios))
    BREAKS = np.full((B, nb), np.inf)
    for i, s in enumerate(scenarios):
        BREAKS[i, :len(s.breaks)] = s.breaks
    ACTIVE = np.stack([s.active for s in scenarios])
    GAMMA0 = np.stack([s.gamma0 for s in scenarios])
    RESET = np.array([s.reset_below for s in scenarios])
    OUT = np.full((B, n, cl.N_SIG), np.nan)
    STATUS = np.zeros(B, dtype=np.int64)
    TFAIL = np.zeros(B)
    t0 = time.perf_counter()
    bounds = np.array([s.bound for s in scenarios])

    finished = BatchProgress(f"of {B}", B, progress)

    def member(b: int) -> None:
        # the very dispatcher a solo run uses (compiled nogil): threads run members truly in
        # parallel, and no member is compiled differently from a run done alone
        STATUS[b], TFAIL[b] = _run(X[b], RS[b], n, P[b], TABLES[b], s0.dt, n, s0.sampled, ACTIVE[b],
                                   BREAKS[b], s0.rtol, s0.atol, s0.h_min, 0.0, bounds[b], s0.max_steps,
                                   GAMMA0[b], RESET[b], OUT[b])
        finished()

    member(0)  # compiles or loads the kernel once, outside the pool
    with ThreadPoolExecutor(max_workers=min(_threads(), B)) as pool:
        list(pool.map(member, range(1, B)))
    wall = (time.perf_counter() - t0) / B
    results = []
    for b, s in enumerate(scenarios):
        steps, rej = int(RS[b, R_STEPS]), int(RS[b, R_REJ])
        if STATUS[b] == OK:
            results.append(SimResult(OUT[b], "ok", "", s.T, steps, rej, wall, X[b].copy()))
        else:
            k = int(RS[b, R_K])
            reason = f"{STATUS_TEXT[int(STATUS[b])]} at t = {TFAIL[b]:.6g} s"
            results.append(SimResult(OUT[b, :k], "diverged", reason, float(TFAIL[b]), steps, rej, wall,
                                     X[b].copy()))
    return results

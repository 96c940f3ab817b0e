"""Batched simulation: many runs of the same structure simulated together.

Members share the structure (mode, horizon, output period, tolerances, state layout) and may
differ in every numeric parameter (seed-dependent disturbances, gains, plant factors, initial
pose...).  Each member runs the very same compiled loop as a run done alone (its own adaptive
steps), so its results are bitwise identical to the solo run; members run in parallel on the
machine's cores (threads over the compiled, GIL-free solo kernel: `MemberPool`, which starts
each run as soon as it is handed over), and one member diverging leaves the others untouched.
Runs of an external controller (the MLP learner) go through :func:`wmr_exp.external.run_external`:
one lockstep tick loop whose controller call is batched across members (the same code a solo
run takes, as its batch of one), one such loop per part of the members: the first part in this
process, each other in a forked child.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .engine import Scenario, SimResult, simulate


def _threads() -> int:
    from .parallel import default_jobs

    return default_jobs()


#: the fewest members of an external batch's forked part by default: a part pays a fork and the
#: learners' set-up of its own, and a batch in one process already runs torch's kernels on every
#: core (2 members of 2 s: 1.44 s in one part, 1.91 s in two; 4: 1.73 and 1.72 s; 16: 3.27 and
#: 3.05 s, on 2 cores)
MIN_PART = 4


def part_count(n: int, processes: int | None = None) -> int:
    """How many parts an external batch of ``n`` members is split into (see simulate_batch)."""
    from .parallel import default_jobs

    if processes is not None:
        return max(1, min(n, int(processes)))
    return max(1, min(default_jobs(), n // MIN_PART))


def structure_key(sc: Scenario) -> tuple:
    """Scenarios with equal keys can share one batch."""
    external = getattr(sc.controller, "external", False)
    # external controllers batch their learners too: those must share an architecture
    return (sc.n_samples, sc.dt, sc.sampled, sc.rtol, sc.atol, sc.h_min, sc.max_steps,
            external, sc.controller.batch_key() if external else ())


def simulate_batch(scenarios: list[Scenario], *, processes: int | None = None,
                   progress: float = 0.0) -> list[SimResult]:
    """Run scenarios of one structure as one batch; results in the same order.

    ``processes``: for an external controller (the MLP learner), the members are split into this
    many parts simulated at the same time, the first in this process and each other in a forked
    child (default: the cores this process may use, with MIN_PART members a part at least;
    1: all here); results do not depend on it.  ``progress > 0``: a progress line every that many
    seconds (:mod:`wmr_exp.progress`): the simulated time of each part of an external batch
    (its members run in lockstep), the members done of a compiled one."""
    from .progress import RunProgress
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
        from .parallel import PartFailed, default_jobs, run_parts

        # The batched call is bound by fp64 arithmetic and holds the GIL between torch's kernels:
        # split over threads it measured slower (12.9 vs 9.2 ms a 32-member tick on 2 cores).
        # Split over forked processes instead, each part a batch of its own (a member's
        # arithmetic does not depend on its batch): on 2 cores, 64 members of 5 s took 13.6 s as
        # two parts against 31.1 s as one batch, 32 members of 2 s 3.8-4.4 s against 4.7 s.
        k = part_count(len(scenarios), processes)
        parts = [p.tolist() for p in np.array_split(np.arange(len(scenarios)), k)]

        def watch(j: int, p: list) -> list:
            # one instance for the part's lockstep members: its line goes on while any runs
            where = f" (part {j} of {k}, {len(p)} member{'s' if len(p) > 1 else ''})" if k > 1 else ""
            bar = RunProgress(f"of {len(scenarios)}{where}", scenarios[0].T, progress, what="batch")
            return [bar] * len(p)

        # the first part here, each other in a forked child of its own (one per core)
        from .interrupts import stopped

        # an interrupt stops the part run here at its next tick (the command line passes the
        # signal on to the other parts, forked children, and records it: interrupts.stopped);
        # one recorded before this batch began is not this batch's
        earlier = stopped()

        def stop():
            return None if earlier is not None else stopped()

        tasks = [lambda j=j, p=p: run_external([scenarios[i] for i in p], on_chunk=watch(j, p), workers=1,
                                               stop=stop)
                 for j, p in enumerate(parts, 1)]
        try:
            done = run_parts(tasks)
        except PartFailed as exc:  # the member's own error, as from a batch run here
            raise exc.error from None
        return [r for part in done for r in part]
    with MemberPool(total=len(scenarios), progress=progress) as pool:
        futures = [pool.submit(s) for s in scenarios]
        return [f.result() for f in futures]


def _member(sc: Scenario) -> SimResult:
    # a compiled run whole, in one call of the very kernel a run done alone uses (compiled,
    # GIL-free, ahead of time or by numba's JIT: threads run members truly in parallel;
    # chunking never changes a result)
    return simulate(sc, chunk=max(sc.T, sc.dt))


class MemberPool:
    """Compiled runs on the machine's cores, each started as soon as it is handed over:
    ``submit(scenario)`` returns a Future of its SimResult, equal to the run done alone bit for
    bit.  Threads over the compiled, GIL-free kernel, so a caller can go on preparing the next
    runs in Python while the handed ones simulate.  The first run loads (or compiles) the kernel
    before any other starts.  ``total``: the runs expected (for the progress line, which counts
    the runs done; ``progress`` its period in seconds, 0: silent).  Leaving the ``with`` block
    waits for the running runs; after an exception the ones not started are cancelled."""

    def __init__(self, *, total: int = 0, progress: float = 0.0, threads: int | None = None):
        from .progress import BatchProgress

        self.finished = BatchProgress(f"of {total}", total, progress)
        self._pool = ThreadPoolExecutor(max_workers=max(1, threads or _threads()))
        self._first = None

    def expect(self, total: int, *, up_to: bool = False) -> None:
        """The number of runs the progress line counts towards (``up_to``: at most that many,
        while the caller does not know yet)."""
        self.finished.total, self.finished.name = int(total), f"of {'up to ' if up_to else ''}{int(total)}"

    def _run(self, sc: Scenario) -> SimResult:
        res = _member(sc)
        self.finished()
        return res

    def _after_first(self, sc: Scenario) -> SimResult:
        self._first.result()  # the kernel is loaded
        return self._run(sc)

    def submit(self, sc: Scenario):
        if getattr(sc.controller, "external", False):
            raise ValueError("MemberPool runs compiled controllers; an external one batches in simulate_batch")
        if self._first is None:
            self._first = self._pool.submit(self._run, sc)
            return self._first
        return self._pool.submit(self._after_first, sc)

    def __enter__(self) -> "MemberPool":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self._pool.shutdown(wait=True, cancel_futures=exc_type is not None)

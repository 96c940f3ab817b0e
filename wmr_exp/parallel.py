"""Independent tasks in forked processes: the report's runs and figures, the MLP learner's
batch split over the cores (:func:`wmr_exp.batch.simulate_batch`).

Fork (Linux): the workers see the tasks as closures over the parent's data, which would not
pickle; only each task's result travels back.  Elsewhere, and with jobs=1, the tasks run in this
process.  Results come back in task order, so the report does not depend on ``jobs``.
"""

from __future__ import annotations

import multiprocessing
import os
import sys

_TASKS: list | None = None  # the forked workers' view of the tasks


def default_jobs() -> int:
    """The cores this process may use (a SLURM or taskset allocation is respected)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _task(i: int):
    return _TASKS[i]()


def run_all(tasks: list, jobs: int) -> list:
    """[task() for task in tasks], in ``jobs`` forked processes; results in order."""
    global _TASKS
    if jobs <= 1 or len(tasks) <= 1 or sys.platform != "linux":
        return [t() for t in tasks]
    _TASKS = tasks
    try:
        with multiprocessing.get_context("fork").Pool(min(jobs, len(tasks))) as pool:
            # a few tasks per message: reading a run takes ~30 ms, so one at a time would be
            # dominated by the round trips
            out = pool.map(_task, range(len(tasks)), chunksize=max(1, len(tasks) // (8 * jobs)))
            # the workers end on their own: leaving the block would SIGTERM them, and a worker
            # of the command line has its SIGTERM handler (cli), which then printed tracebacks
            # from inside the worker's exit (on an error the block still terminates them)
            pool.close()
            pool.join()
            return out
    finally:
        _TASKS = None

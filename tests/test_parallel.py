"""wmr_exp.parallel: forked tasks give their results in order, and the workers end on their own."""

from __future__ import annotations

import multiprocessing.util
import os
import signal
import sys
import time

import pytest

from wmr_exp.parallel import run_all

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="forked workers are Linux-only")


def test_results_come_back_in_task_order():
    tasks = [lambda i=i: (i, os.getpid()) for i in range(12)]
    out = run_all(tasks, 2)
    assert [i for i, _ in out] == list(range(12))
    assert os.getpid() not in {pid for _, pid in out}  # they ran in the workers


def test_workers_are_not_sent_sigterm_when_the_tasks_are_done(tmp_path):
    """The command line's SIGTERM handler is inherited by the forked workers; a pool that ends by
    terminating its workers fired it in every worker (and the handler's exception printed a
    traceback from inside the worker's exit) after a successful batch."""
    marks = tmp_path / "sigterm"
    marks.mkdir()

    def handler(signum, frame):
        (marks / str(os.getpid())).touch()
        os._exit(1)

    def task(i):
        # a worker that takes a moment to exit (as one forked from a large process does): the
        # pool's terminate() reached it while it was still exiting
        multiprocessing.util.Finalize(None, time.sleep, args=(0.3,), exitpriority=10)
        return i * i

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        out = run_all([lambda i=i: task(i) for i in range(6)], 2)
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert out == [i * i for i in range(6)]
    assert list(marks.iterdir()) == []


def test_a_failing_task_raises_in_the_caller():
    def bad():
        raise ValueError("task 3 failed")

    with pytest.raises(ValueError, match="task 3 failed"):
        run_all([lambda: 1, lambda: 2, lambda: 3, bad], 2)


# ---- fork_map: each worker takes the next task when it is free ----------------------------------


def test_fork_map_gives_results_in_task_order_and_balances_unequal_tasks():
    from wmr_exp.parallel import fork_map

    # one long task first: with a task sent to whichever worker is free, the other worker does
    # all the short ones meanwhile
    tasks = [lambda: (time.sleep(1.0), os.getpid())[1]] + [lambda i=i: (time.sleep(0.02), os.getpid())[1]
                                                          for i in range(10)]
    pids = fork_map(tasks, 2)
    assert len(pids) == 11 and os.getpid() not in pids
    assert pids[0] not in pids[1:] and len(set(pids[1:])) == 1


def test_fork_map_runs_init_in_each_worker_and_leaves_this_process_alone():
    from wmr_exp.parallel import fork_map

    os.environ.pop("WMR_EXP_FORK_MAP_TEST", None)
    out = fork_map([lambda: os.environ.get("WMR_EXP_FORK_MAP_TEST")] * 4, 2,
                   init=lambda: os.environ.__setitem__("WMR_EXP_FORK_MAP_TEST", str(os.getpid())))
    assert all(v is not None for v in out) and "WMR_EXP_FORK_MAP_TEST" not in os.environ


def test_fork_map_raises_a_tasks_exception_here_and_reports_a_dead_worker():
    from wmr_exp.parallel import fork_map

    def bad():
        raise ValueError("task 2 failed")

    with pytest.raises(ValueError, match="task 2 failed"):
        fork_map([lambda: 1, lambda: 2, bad, lambda: 4], 2)

    class Unpicklable(Exception):
        def __reduce__(self):
            raise TypeError("no")

    def odd():
        raise Unpicklable("odd")

    with pytest.raises(RuntimeError, match="Unpicklable: odd"):
        fork_map([odd], 2)
    with pytest.raises(RuntimeError, match="ended during task 1"):
        fork_map([lambda: 1, lambda: os._exit(3), lambda: 3], 1)


def test_fork_map_workers_are_never_signalled_to_end(tmp_path):
    """They leave when told nothing is left: a SIGTERM handler inherited from the command line
    never fires, and one that ignores SIGTERM (a worker between runs) cannot make it hang."""
    from wmr_exp.parallel import fork_map

    marks = tmp_path / "sigterm"
    marks.mkdir()

    def handler(signum, frame):
        (marks / str(os.getpid())).touch()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        assert fork_map([lambda i=i: i * i for i in range(6)], 2) == [i * i for i in range(6)]
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert list(marks.iterdir()) == []

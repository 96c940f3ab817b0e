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

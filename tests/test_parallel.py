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


class Unpicklable(Exception):
    """A task's exception that cannot travel back from a worker."""

    def __reduce__(self):
        raise TypeError("no")


def _odd():
    raise Unpicklable("odd")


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

    with pytest.raises(RuntimeError, match="Unpicklable: odd"):
        fork_map([_odd], 2)
    with pytest.raises(RuntimeError, match="ended during task 1"):
        fork_map([lambda: 1, lambda: os._exit(3), lambda: 3], 1)


def test_fork_map_replaces_a_worker_that_dies_when_told_what_a_lost_task_gives():
    """A worker killed on its task (SIGKILL, the out-of-memory killer) ended the whole map; with
    ``lost`` that task gives lost(k) and a new worker takes the rest, on one worker or two."""
    from wmr_exp.parallel import fork_map

    def die():
        os.kill(os.getpid(), signal.SIGKILL)

    for workers in (1, 2):
        tasks = [lambda: 1, die, lambda: 3, die, lambda: 5, lambda: os.getpid()]
        got = fork_map(tasks, workers, lost=lambda k: f"lost {k}")
        assert got[:5] == [1, "lost 1", 3, "lost 3", 5] and got[5] != os.getpid()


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


# ---- run_parts: the first part here, each other one in a forked child ------------------------------


def test_run_parts_runs_the_first_part_here_and_each_other_in_a_child_of_its_own():
    from wmr_exp.parallel import run_parts

    here = os.getpid()
    # part 0 the longest: the children run meanwhile, and their results wait in the pipes
    out = run_parts([lambda: (time.sleep(0.3), os.getpid())[1]]
                    + [lambda i=i: (i, os.getpid(), bytes(200_000)) for i in range(1, 4)])
    assert out[0] == here
    assert [r[0] for r in out[1:]] == [1, 2, 3] and all(len(r[2]) == 200_000 for r in out[1:])
    pids = {r[1] for r in out[1:]}
    assert len(pids) == 3 and here not in pids
    assert run_parts([lambda: os.getpid()]) == [here] and run_parts([]) == []


def test_run_parts_raises_failures_once_every_part_has_ended(tmp_path):
    from wmr_exp.interrupts import Interrupted
    from wmr_exp.parallel import PartFailed, run_parts

    def bad():
        raise ValueError("part 2 failed")

    with pytest.raises(PartFailed, match=r"part 2 failed: ValueError: part 2 failed") as info:
        run_parts([lambda: 1, lambda: 2, bad])
    assert info.value.part == 2 and isinstance(info.value.error, ValueError)

    with pytest.raises(PartFailed, match="RuntimeError: Unpicklable: odd"):
        run_parts([lambda: 1, _odd])
    with pytest.raises(PartFailed, match="part 1 failed: RuntimeError: the process ended without its result"):
        run_parts([lambda: 1, lambda: os._exit(3)])

    def interrupted():
        raise Interrupted(signal.SIGINT, 1.0)

    # a child's interrupt is raised as one; this process's own failure comes first, after the
    # children have ended (the child's mark is written before the failure here is raised)
    with pytest.raises(Interrupted):
        run_parts([lambda: 1, interrupted])
    mark = tmp_path / "child_ended"

    def slow_child():
        time.sleep(0.3)
        mark.touch()
        raise ValueError("child")

    with pytest.raises(KeyError, match="own"):
        run_parts([lambda: {}["own"], slow_child])
    assert mark.exists()


class _SignalledWhileReported(Exception):
    """A part's failure during whose report a second signal comes (Ctrl-C reaches the whole
    process group, and the command line passes the signal on to its children too)."""

    def __reduce__(self):
        os.kill(os.getpid(), signal.SIGINT)
        return (RuntimeError, ("the part's own failure",))


def _reported_under_a_second_signal():
    raise _SignalledWhileReported()


def test_run_parts_child_reports_its_outcome_whatever_signal_comes_next():
    from wmr_exp.parallel import PartFailed, run_parts

    with pytest.raises(PartFailed, match="part 1 failed: RuntimeError: the part's own failure"):
        run_parts([lambda: 1, _reported_under_a_second_signal])


def _until_sigterm():
    """A part that waits (at most 20 s) for a SIGTERM and says whether it came."""
    got = []
    signal.signal(signal.SIGTERM, lambda signum, frame: got.append(signum))
    deadline = time.monotonic() + 20
    while not got and time.monotonic() < deadline:
        time.sleep(0.01)
    return got


def test_a_signal_to_this_process_inside_a_run_reaches_the_parts_it_runs():
    """The batch launcher writes its own part of the run directories (a run's Guard holds its
    signals) while forked writers write theirs: a SIGTERM to it alone reached none of them, and
    they wrote all their jobs.  The Guard passes it on to the running parts."""
    from wmr_exp.interrupts import Guard
    from wmr_exp.parallel import _PARTS, run_parts

    def own():
        with Guard() as guard:
            time.sleep(0.5)  # the parts have set their handlers
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
            return guard.pending

    t0 = time.monotonic()
    assert run_parts([own, _until_sigterm, _until_sigterm]) == [True, [signal.SIGTERM], [signal.SIGTERM]]
    assert time.monotonic() - t0 < 15 and not _PARTS


def test_fork_map_replaces_a_worker_that_dies_after_sending_its_result():
    """A worker killed while it waits for its next task, after its result went out: the parent's
    send to it raised BrokenPipeError, which killed every other worker and ended the map."""
    import threading
    import traceback

    from wmr_exp.parallel import fork_map

    def big_then_die():
        main = threading.main_thread().ident

        def later():  # once the worker waits for its next task: the result has gone out
            while True:
                frame = sys._current_frames().get(main)
                names = [f.name for f in traceback.extract_stack(frame)] if frame else []
                if "recv" in names and "big_then_die" not in names:
                    os.kill(os.getpid(), signal.SIGKILL)
                time.sleep(0.0005)

        threading.Thread(target=later, daemon=True).start()
        return b"x" * 200_000_000  # the parent takes a while to read it before it sends the next task

    got = fork_map([big_then_die, lambda: 2, lambda: 3], 1, lost=lambda k: f"lost {k}")
    assert len(got[0]) == 200_000_000 and got[1:] == [2, 3]

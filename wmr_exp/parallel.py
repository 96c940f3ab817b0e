"""Independent tasks in forked processes: the report's runs and figures (:func:`run_all`), the
MLP learner's batch and the batch launcher's run directories split over the cores
(:func:`run_parts`), the joblib launcher's jobs (:func:`fork_map`).

Fork (Linux): the workers see the tasks as closures over the parent's data, which would not
pickle; only each task's result travels back.  Elsewhere, and with jobs=1, the tasks run in this
process.  Results come back in task order, so the report does not depend on ``jobs``.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import sys

_TASKS: list | None = None  # the forked workers' view of the tasks
_PARTS: set[int] = set()  # pids of run_parts' children while they run (forward_to_parts)


def forward_to_parts(signum: int) -> None:
    """Pass a signal that came to this process alone on to the parts it is running
    (:func:`run_parts`), which then stop as it does: a SIGTERM to the batch launcher while it
    writes its own part reached none of its forked writers.  Ctrl-C (SIGINT to the process
    group) reaches parts of the same group by itself and is not sent twice."""
    import signal

    for pid in list(_PARTS):
        try:
            if signum != signal.SIGINT or os.getpgid(pid) != os.getpgrp():
                os.kill(pid, signum)
        except OSError:  # ended meanwhile
            pass


def default_jobs() -> int:
    """The cores this process may use (a SLURM or taskset allocation is respected)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _task(i: int) -> bytes:
    # plain pickle: multiprocessing's own pickler sends each torch tensor through shared memory
    # (torch registers that reduction), ~0.1-0.3 s for the MLP learner's 32-member results here
    return pickle.dumps(_TASKS[i](), protocol=pickle.HIGHEST_PROTOCOL)


def run_all(tasks: list, jobs: int) -> list:
    """[task() for task in tasks], in ``jobs`` forked processes; results in order."""
    global _TASKS
    if jobs <= 1 or len(tasks) <= 1 or sys.platform != "linux":
        return [t() for t in tasks]
    _TASKS = tasks
    try:
        with multiprocessing.get_context("fork").Pool(min(jobs, len(tasks)), initializer=_pool_worker) as pool:
            # a few tasks per message: reading a run takes ~30 ms, so one at a time would be
            # dominated by the round trips
            out = [pickle.loads(b) for b in
                   pool.map(_task, range(len(tasks)), chunksize=max(1, len(tasks) // (8 * jobs)))]
            # the workers end on their own: leaving the block would SIGTERM them, and a worker
            # of the command line has its SIGTERM handler (cli), which then printed tracebacks
            # from inside the worker's exit (on an error the block still terminates them)
            pool.close()
            pool.join()
            return out
    finally:
        _TASKS = None


def _pool_worker() -> None:
    """A pool worker leaves a stop to the parent: Ctrl-C (which reaches the whole process group)
    is ignored here, and SIGTERM, the parent's ending of the pool, ends the worker at once; the
    parent's own handlers, inherited by the fork, printed a traceback per worker."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


class PartFailed(RuntimeError):
    """A part of :func:`run_parts` run in a forked child raised ``error`` (the exception itself
    if it pickles; else a RuntimeError with its text) or ended without its result."""

    def __init__(self, part: int, error: BaseException):
        super().__init__(f"part {part} failed: {type(error).__name__}: {error}")
        self.part, self.error = part, error

    def __reduce__(self):
        return (type(self), (self.part, self.error))


def _drop_sweep_locks() -> None:
    """A forked child closes its copies of the sweep folder's lock (``sweep.lock_sweep_dir``):
    the lock is the launching process's, and goes when that one ends, killed too."""
    sweep = sys.modules.get(f"{__package__}.sweep")
    for fd in getattr(sweep, "_HELD", {}).values():
        try:
            os.close(fd)
        except OSError:
            pass


def run_parts(tasks: list) -> list:
    """[task() for task in tasks] at the same time: the first in this process, each other one in
    a forked child of its own (Linux); results in order.  For a few long parts, one per core:
    this process works instead of waiting, and its own part's result is never pickled (a pool
    forks a worker for it and sends its result back: ~40 ms a part of 16 MLP members).

    Failures are raised once every part has ended, this process's own first.  A child's
    KeyboardInterrupt (an interrupt reaches every process of the group: each part stops where
    its task stops) is raised as it is; any other failure of a child as :class:`PartFailed`,
    which names the part.  A child starts with torch (if loaded) on one intra-op thread: a
    thread pool inherited mid-state is unusable in a forked process.  Elsewhere than on Linux
    the parts run here, one after another."""
    if len(tasks) <= 1 or sys.platform != "linux" or not hasattr(os, "fork"):
        return [t() for t in tasks]
    children = []
    try:
        return _fork_and_run(tasks, children)
    finally:  # no pid of an ended (or never waited for) part stays: the system may give it to another process
        _PARTS.difference_update(pid for pid, _, _ in children)


def _fork_and_run(tasks: list, children: list) -> list:
    for j, task in enumerate(tasks[1:], 1):
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # child: its part, the result (or failure) down the pipe, no cleanup handlers
            _PARTS.clear()  # its siblings are not its parts
            _drop_sweep_locks()
            os.close(r)
            for _, other, _ in children:
                os.close(other)
            code = 0
            try:
                if "torch" in sys.modules:
                    sys.modules["torch"].set_num_threads(1)
                result = task()
                _mute()
                payload = pickle.dumps(("ok", result), protocol=pickle.HIGHEST_PROTOCOL)
            except BaseException as exc:  # noqa: BLE001  (raised in the parent)
                _mute()
                code = 1
                try:
                    payload = pickle.dumps(("error", exc), protocol=pickle.HIGHEST_PROTOCOL)
                except Exception:  # noqa: BLE001
                    payload = pickle.dumps(("error", RuntimeError(f"{type(exc).__name__}: {exc}")))
            try:
                with os.fdopen(w, "wb") as f:
                    f.write(payload)
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(code)
        os.close(w)
        children.append((pid, r, j))
        _PARTS.add(pid)
    own = None
    out: list = [None] * len(tasks)
    try:
        out[0] = tasks[0]()
    except BaseException as exc:  # raised once the children have ended
        own = exc
    failure = None
    for pid, r, j in children:
        with os.fdopen(r, "rb") as f:
            data = f.read()
        os.waitpid(pid, 0)
        _PARTS.discard(pid)
        kind, value = pickle.loads(data) if data else (
            "error", RuntimeError("the process ended without its result"))
        if kind == "ok":
            out[j] = value
        elif failure is None:
            failure = value if isinstance(value, KeyboardInterrupt) else PartFailed(j, value)
    if own is not None:
        raise own
    if failure is not None:
        raise failure
    return out


def _mute() -> None:
    """A child that has its part's outcome takes no more signals: Ctrl-C reaches every process
    of the group and the command line passes a signal on to its children as well, and a second
    one cut the report short (the parent then read "the process ended without its result")."""
    import signal

    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


def fork_map(tasks: list, workers: int, *, init=None, lost=None) -> list:
    """[task() for task in tasks] in ``workers`` forked processes, each task sent to the next
    free worker (tasks of unequal length balance); results in task order.  Linux only.

    Unlike a multiprocessing pool, no lock is shared: each worker has its own pipes, reads the
    index of its next task and writes back the result, so a worker is never killed to end the
    pool (they leave when told there is nothing left) and one that dies cannot hang the others
    by holding a queue's lock.  ``init()`` runs first in each worker.  A task that raises makes
    its exception (if it pickles; else a RuntimeError with its text) raised here once every
    worker has ended.  A worker that dies on its task (SIGKILL, the out-of-memory killer) is
    reported the same way, or, with ``lost``, the task's result is ``lost(k)`` and a new worker
    takes the dead one's place for the tasks still to come.  If this process is interrupted
    meanwhile, the workers are killed (SIGKILL) and the exception goes on."""
    import signal
    from multiprocessing.connection import wait

    global _TASKS
    if not tasks:
        return []
    ctx = multiprocessing.get_context("fork")
    _TASKS = tasks
    procs, conns = [], {}

    def spawn():
        parent_end, child_end = ctx.Pipe()
        pid = os.fork()
        if pid == 0:  # worker: tasks until told to stop, then leave without cleanup handlers
            parent_end.close()
            _drop_sweep_locks()
            for other in conns:  # the other workers' ends: each pipe has two holders only
                other.close()
            code = 0
            try:
                if init is not None:
                    init()
                while (k := child_end.recv()) is not None:
                    try:  # the result as plain pickle bytes (see _task)
                        child_end.send(("ok", k, pickle.dumps(_TASKS[k](), protocol=pickle.HIGHEST_PROTOCOL)))
                    except BaseException as exc:  # noqa: BLE001  (raised in the parent)
                        try:
                            blob = pickle.dumps(exc)
                        except Exception:  # noqa: BLE001
                            blob = pickle.dumps(RuntimeError(f"{type(exc).__name__}: {exc}"))
                        child_end.send(("error", k, blob))
            except BaseException:  # noqa: BLE001  (the pipe closed: the parent is gone)
                code = 1
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        child_end.close()
        procs.append(pid)
        conns[parent_end] = None  # the task each worker is on
        return parent_end, pid

    results: dict = {}
    failure = None

    def retire(conn) -> None:
        """A worker gone: its pipe closed, the process reaped."""
        dead = pids.pop(conn)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(dead, 0)
        procs.remove(dead)
        conn.close()
        del conns[conn]

    def dispatch(conn, k) -> None:
        """Hand task k (None: nothing left) to a worker; one that died after sending its last
        result (the pipe broken) is replaced for k when ``lost`` is given."""
        nonlocal failure
        conns[conn] = k
        try:
            conn.send(k)
            return
        except OSError:  # BrokenPipeError: the worker is gone
            pass
        retire(conn)
        if k is None:
            return
        if lost is None:
            if failure is None:
                failure = RuntimeError(f"a worker process ended before task {k}")
            return
        new, pid = spawn()
        pids[new] = pid
        dispatch(new, k)

    try:
        pids = dict(spawn() for _ in range(max(1, min(workers, len(tasks)))))
        todo = iter(range(len(tasks)))
        for conn in list(conns):
            dispatch(conn, next(todo, None))
        while any(k is not None for k in conns.values()):
            for conn in wait([c for c, k in conns.items() if k is not None]):
                try:
                    kind, k, value = conn.recv()
                except EOFError:  # the worker died on its task
                    k, conns[conn] = conns[conn], None
                    if lost is None:
                        if failure is None:
                            failure = RuntimeError(f"a worker process ended during task {k}")
                        continue
                    results[k] = lost(k)
                    retire(conn)
                    if failure is None and (nxt := next(todo, None)) is not None:
                        new, pid = spawn()  # in the dead one's place
                        pids[new] = pid
                        dispatch(new, nxt)
                    continue
                if kind == "ok":
                    results[k] = pickle.loads(value)
                elif failure is None:
                    failure = pickle.loads(value)
                dispatch(conn, next(todo, None) if failure is None else None)
    except BaseException:
        for pid in procs:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        raise
    finally:
        for conn in conns:
            conn.close()
        for pid in procs:
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass
        _TASKS = None
    if failure is not None:
        raise failure
    return [results[k] for k in range(len(tasks))]

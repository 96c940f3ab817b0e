"""Interrupts (Ctrl-C = SIGINT, SIGTERM) that stop a run cleanly at the next chunk boundary.

The simulation runs inside compiled code in chunks of simulated time (``engine.simulate(...,
chunk=, on_chunk=)``); a Python signal handler can only run between chunks.  So the handler
only records the signal, and the run's ``on_chunk`` calls :meth:`Guard.check`, which raises
:class:`Interrupted` there: the rows computed so far are complete, the files are finalized from
them and the run is marked ``interrupted``.  A second signal raises at once (useful while the
kernel compiles), except while the run directory is being finalized (:meth:`Guard.deferred`),
so a summary is never abandoned half-way; a repeat within REPEAT seconds counts as the same
interrupt (Ctrl-C reaches a joblib worker twice: from the terminal and forwarded by the parent).
Once a signal has stopped a run, the process stops: later runs in it (queued jobs of a joblib
worker) do not start (:func:`stopped`).  The process then exits with 128 + signal number (130
for SIGINT, 143 for SIGTERM).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time

SIGNALS = (signal.SIGINT, signal.SIGTERM)
REPEAT = 1.0  # [s] a second signal sooner than this is the same interrupt


def run_signals() -> tuple:
    """The signals that stop a run: SIGINT, SIGTERM and, in a SLURM task of submitit, its
    warning signal (``#SBATCH --signal=USR2@120``: two minutes before the time limit or a
    preemption), on which submitit itself would fail the task with the run's files unwritten."""
    import os

    if os.environ.get("SUBMITIT_EXECUTOR") != "slurm":
        return SIGNALS
    warn = getattr(signal, "SIG" + os.environ.get("SUBMITIT_PREEMPT_SIGNAL", "USR2"), None)
    return SIGNALS if warn is None or warn in SIGNALS else (*SIGNALS, warn)

_stopped: int | None = None  # the signal that stopped a run of this process, if any


def stopped() -> int | None:
    """The signal that interrupted a run of this process (later runs must not start)."""
    return _stopped


def between_runs(signum, frame) -> None:
    """SIGINT/SIGTERM handler of a worker process outside its runs (a forked joblib worker,
    waiting for its next jobs or between them; a run's :class:`Guard` takes over inside it):
    the signal stops the jobs still to come here, which then do not start.  It never raises:
    a worker waiting for its next jobs stays, takes the jobs still queued (which end at once,
    leaving no directory) and leaves when the launcher has none left."""
    global _stopped
    if _stopped is None:
        _stopped = signum


class Interrupted(KeyboardInterrupt):
    """The run was stopped by a signal; ``t`` is the simulated time reached (if known) and
    ``status`` what the run directory records: ``interrupted``, or the run's own status when
    the signal came after the run was complete (its files are then written as usual).
    ``learner``: an external controller's learner as it was when the run stopped (set by
    :func:`wmr_exp.external.run_external`; the run directory saves it as for a finished run),
    and ``extra`` its own signal columns over the rows delivered (``SimResult.extra``)."""

    def __init__(self, signum: int, t: float | None = None, status: str = "interrupted"):
        self.signum = int(signum)
        self.t = t
        self.status = status
        self.learner = None
        self.extra = None
        self.context = ""  # where it came, said by whoever knows (the batch launcher's simulation phase)
        super().__init__(self.describe())

    def __reduce__(self):  # picklable, so that a worker process (joblib) can report it
        return (Interrupted, (self.signum, self.t, self.status))

    @property
    def signame(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def describe(self) -> str:
        where = "" if self.t is None else f" at t = {self.t:.6g} s"
        return f"interrupted by {self.signame}{where}"


class Guard:
    """Context manager: while active, SIGINT/SIGTERM are recorded and raised at a safe point.

    Outside the main thread signals cannot be caught (Python delivers them to the main thread
    only), so the guard is inactive there and :meth:`check` never raises.
    """

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict[int, object] = {}
        self._defer = 0
        self._first_at = 0.0

    @property
    def pending(self) -> bool:
        return self.signum is not None

    def _handler(self, signum, frame):
        global _stopped
        now = time.monotonic()
        if self.signum is None:
            self.signum, self._first_at = signum, now
            _stopped = signum
            parallel = sys.modules.get("wmr_exp.parallel")  # loaded if this process runs parts
            if parallel is not None:
                parallel.forward_to_parts(signum)
        elif self._defer == 0 and now - self._first_at >= REPEAT:
            raise Interrupted(signum)

    def check(self, t: float | None = None) -> None:
        """Raise :class:`Interrupted` if a signal arrived (called at chunk boundaries)."""
        if self.signum is not None:
            raise Interrupted(self.signum, t)

    @contextlib.contextmanager
    def deferred(self):
        """Signals are only recorded inside this block (the run directory is being finalized)."""
        self._defer += 1
        try:
            yield
        finally:
            self._defer -= 1

    def __enter__(self) -> "Guard":
        if threading.current_thread() is threading.main_thread():
            for s in run_signals():
                self._previous[s] = signal.getsignal(s)
                signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        self._previous.clear()

"""Progress of long runs and sweeps as periodic log lines (done/total, elapsed, ETA).

Log lines, not carriage-return bars: they stay readable in Hydra's per-job log files, in the
interleaved console of parallel launchers and in SLURM output files.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from pathlib import Path

log = logging.getLogger("wmr_exp.progress")

# Held by the sweep's progress thread while it writes a line, and by a fork of this process
# (os.register_at_fork): a worker process forked while that thread was inside stderr's buffer
# lock would inherit the lock held by a thread it does not have, and hang at its first log line.
# (logging's own locks are reset in a forked child; a stream's buffer lock is not.)  The hook
# runs before logging's, so the fork never waits with logging's lock held.
FORK_LOCK = threading.Lock()
if hasattr(os, "register_at_fork"):
    os.register_at_fork(before=FORK_LOCK.acquire, after_in_parent=FORK_LOCK.release,
                        after_in_child=FORK_LOCK.release)


def duration(seconds: float) -> str:
    """A short human duration: 42 s, 3 min 05 s, 2 h 10 min."""
    s = max(0, int(round(seconds)))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {(s % 3600) // 60:02d} min"


class RunProgress:
    """``simulate(..., on_chunk=RunProgress(...))``: a line every ``period`` s of wall time with
    the simulated time reached and an ETA (period 0: silent).  ``what`` names the thing that
    runs ("run", or "batch" for lockstep members sharing one instance).

    The ETA is the rate since the first chunk arrived: what comes before it (building the
    scenario, an MLP learner's construction and prior fit, loading torch) is not simulation and
    would make the ETA of a short learner run many times too long.  A line before a second
    chunk has no rate yet (``ETA -``)."""

    def __init__(self, name: str, T: float, period: float, *, what: str = "run"):
        self.name, self.T, self.period, self.what = name, float(T), float(period), what
        self.t0 = self.last = time.perf_counter()
        self.first: tuple[float, float] | None = None  # (wall, simulated) time of the first chunk

    def __call__(self, rows) -> None:
        if self.period <= 0 or len(rows) == 0:
            return
        now = time.perf_counter()
        t_sim = float(rows[-1, 0])
        if self.first is None:
            self.first = (now, t_sim)
        if now - self.last < self.period:
            return
        self.last = now
        frac = t_sim / self.T if self.T > 0 else 1.0
        wall0, sim0 = self.first
        if frac >= 1.0:
            eta = "0 s"
        elif t_sim > sim0:
            eta = duration((now - wall0) * (self.T - t_sim) / (t_sim - sim0))
        else:
            eta = "-"
        log.info("%s %s: t = %.4g of %.4g s (%.0f%%), %s elapsed, ETA %s",
                 self.what, self.name, t_sim, self.T, 100 * frac, duration(now - self.t0), eta)


class BatchProgress:
    """Members of a compiled batch, each run whole on a thread: call it as each one finishes; a
    line every ``period`` s of wall time with the members done and an ETA (period 0: silent)."""

    def __init__(self, name: str, total: int, period: float):
        self.name, self.total, self.period = name, int(total), float(period)
        self.done = 0
        self.t0 = self.last = time.perf_counter()
        self._lock = threading.Lock()

    def __call__(self) -> None:
        with self._lock:
            self.done += 1
            now = time.perf_counter()
            if self.period <= 0 or now - self.last < self.period:
                return
            self.last = now
            elapsed = now - self.t0
            eta = elapsed * (self.total - self.done) / self.done
            log.info("batch %s: %d/%d members simulated, %s elapsed, ETA %s",
                     self.name, self.done, self.total, duration(elapsed), duration(eta))


def summary_files(sweep_dir: Path):
    """The summary.json of every run directory under a sweep directory, at any depth (a
    ``hydra.sweep.subdir`` may nest them: ``${controller.name}/${hydra.job.num}``); submitit's
    own folders hold none of ours."""
    for path in Path(sweep_dir).rglob("summary.json"):
        if ".submitit" not in path.parts:
            yield path


def _final_status(run_dir: Path) -> str | None:
    try:
        return json.loads((run_dir / "summary.json").read_text()).get("status")
    except (OSError, ValueError):
        return None


def _started_since(marker: Path, since: float) -> bool:
    try:
        return marker.stat().st_mtime >= since or any(p.stat().st_mtime >= since for p in marker.iterdir())
    except OSError:
        return False


class SweepProgress:
    """Polls a sweep directory from a background thread and logs how many runs have finished.

    Works with every launcher (the jobs may run in other processes or on other nodes: only the
    shared sweep directory is read).  A run counts as finished when its summary.json was
    written after the sweep started, and as skipped (resume) when it was complete before and a
    job of this sweep has started in its directory since: every launcher writes the job's
    ``marker`` directory (``hydra.output_subdir``, ``.hydra``) before the job looks at what is
    there.  (A complete directory the sweep's jobs never reach, from other values in the same
    sweep directory, is neither.)  Without a marker (``hydra.output_subdir: null``) the
    ``skipped`` runs known complete at the start are counted instead, at most as many as the
    jobs not finished.  done = skipped + finished.  The ETA uses the rate of this session's
    runs since the first of them finished.
    """

    def __init__(self, sweep_dir: Path, total: int | None, period: float, skipped: int = 0,
                 marker: str | None = ".hydra"):
        self.sweep_dir, self.total, self.period = Path(sweep_dir), total, float(period)
        self.skipped, self.marker = skipped, marker
        self.t0 = time.time()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def counts(self) -> dict[str, int]:
        return self._scan()[0]

    def _scan(self) -> tuple[dict[str, int], float | None, int]:
        """Finished runs by status, when the first of them finished, and the runs skipped."""
        from .sweep import FINAL

        out = {"ok": 0, "diverged": 0, "failed": 0, "interrupted": 0}
        first, skipped = None, 0
        since = self.t0 - 0.05  # file times can lag the clock a little
        for summary in summary_files(self.sweep_dir):
            try:
                mtime = summary.stat().st_mtime
            except OSError:
                continue
            if mtime < since:
                if self.marker is not None and _started_since(summary.parent / self.marker, since) \
                        and _final_status(summary.parent) in FINAL:
                    skipped += 1
                continue
            status = _final_status(summary.parent)
            if status in out:
                out[status] += 1
                first = mtime if first is None else min(first, mtime)
        if self.marker is None:
            skipped = self.skipped if self.total is None else min(self.skipped, max(0, self.total - sum(out.values())))
        return out, first, skipped

    def line(self, *, final: bool = False) -> str:
        """The progress line; ``final``: the sweep's last, with no ETA (the jobs not done then
        will not be)."""
        c, first, skipped = self._scan()
        finished = sum(c.values())
        done = skipped + finished
        now = time.time()
        elapsed = now - self.t0
        of = f"/{self.total}" if self.total else ""
        text = f"sweep {self.sweep_dir}: {done}{of} runs done ({c['failed']} failed, {c['diverged']} diverged"
        text += f", {c['interrupted']} interrupted" if c["interrupted"] else ""
        text += f", {skipped} skipped)" if skipped else ")"
        text += f", {duration(elapsed)} elapsed"
        if self.total and finished > 0 and done < self.total and not final:
            # the rate since the first run finished: start-up, and a batch launcher simulating
            # everything before it writes any run, do not count as time per run
            per_run = (now - first) / (finished - 1) if finished > 1 and now > first else elapsed / finished
            text += f", ETA {duration(per_run * (self.total - done))}"
        return text

    def start(self) -> None:
        if self.period <= 0:
            return
        self._thread = threading.Thread(target=self._loop, name="sweep-progress", daemon=True)
        self._thread.start()
        _RUNNING.add(self)

    def _loop(self) -> None:
        while not self._stop.wait(self.period):
            text = self.line()  # the sweep directory's scan, outside the lock
            with FORK_LOCK:
                log.info(text)

    def stop(self) -> None:
        self._stop.set()
        _RUNNING.discard(self)
        if self._thread is not None:
            self._thread.join(timeout=5)


#: the progress threads running in this process: a sweep refused or failed after it started
#: has no end to stop its own, and the command line stops them as it ends (stop_all)
_RUNNING: set = set()


def stop_all() -> None:
    for p in list(_RUNNING):
        p.stop()

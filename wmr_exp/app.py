"""The application: ``run(cfg)`` does one run and writes its run directory; ``main`` is the
Hydra entry point (``python -m wmr_exp`` and the ``wmr-exp`` script) and only calls ``run``.
"""

from __future__ import annotations

import io
import logging
import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf, open_dict

from . import schema  # noqa: F401  (registers the structured configs)

def _conf_dir() -> str:
    """conf/ beside the package (a clone, an editable install), else where a wheel put it
    (pyproject's data-files: <prefix>/share/wmr_exp/conf; for a user install, under its base)."""
    here = Path(__file__).resolve().parent.parent / "conf"
    if (here / "config.yaml").is_file():
        return str(here)
    import site
    import sysconfig

    for base in (sysconfig.get_path("data"), sys.prefix, getattr(site, "USER_BASE", None)):
        if base and (Path(base) / "share" / "wmr_exp" / "conf" / "config.yaml").is_file():
            return str(Path(base) / "share" / "wmr_exp" / "conf")
    return str(here)  # found nowhere: Hydra's message names this path


CONF_DIR = _conf_dir()
log = logging.getLogger("wmr_exp")


def _name(v) -> str:
    return str(getattr(v, "value", v))


def labels(cfg, choices=None) -> dict[str, object]:
    """The columns that name a run in every table (``choices``: Hydra's group choices of the
    job, if known; in a Hydra job they are read from it)."""
    return {
        "plant": _name(cfg.plant.name),
        "disturbance": _name(cfg.disturbance.name),
        "trajectory": _trajectory_label(cfg, choices),
        "controller": _name(cfg.controller.name),
        "seed": int(cfg.seed),
    }


def _trajectory_label(cfg, choices=None) -> str:
    """A trajectory's ``name`` is its shape, which options of one shape share (a larger circle of
    the user's is a circle): an option of another name than a shape labels the run (the group
    choice, from ``choices`` or the Hydra job); else the shape, which ``trajectory.name=...``
    may have changed (``trajectory=circle trajectory.name=figure8`` is a figure eight)."""
    from .schema import TrajectoryName

    shape = _name(cfg.trajectory.name)
    if choices is None and _in_hydra_job():
        from hydra.core.hydra_config import HydraConfig

        choices = HydraConfig.get().runtime.choices
    choice = (choices or {}).get("trajectory")
    if isinstance(choice, str) and choice and choice not in TrajectoryName.__members__:
        return choice
    return shape


def _in_hydra_job() -> bool:
    from hydra.core.hydra_config import HydraConfig

    return HydraConfig.initialized()


def output_dir() -> Path:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


def _run_root() -> Path | None:
    """The fixed part of the single-run directory pattern (hydra.run.dir; rundir.pattern_root)."""
    from hydra.core.hydra_config import HydraConfig

    try:
        pattern = OmegaConf.to_container(HydraConfig.get().run, resolve=False)["dir"]
    except Exception:  # noqa: BLE001  (no Hydra run: nothing above the run directory to tidy)
        return None
    from .rundir import pattern_root

    return pattern_root(str(pattern))


#: Simulated seconds per engine chunk: a signal takes effect at the next chunk boundary, so this
#: bounds the delay of Ctrl-C (the paper run computes 0.1 s in under 0.1 s of wall time).
CHUNK = 0.1


def run(cfg: DictConfig, out_dir: str | Path | None = None, *, precomputed=None,
        checked: list[str] | None = None, choices=None) -> dict:
    """One run of the configured closed loop; writes the run directory and returns the summary.

    ``precomputed`` = (scenario, SimResult) skips the simulation (the batch launcher simulates
    many runs at once and then writes each through this function); ``checked`` = the warnings
    of a validation already made of this very config (by the batch launcher) skips a second one.
    ``choices``: Hydra's group choices of the job, for the validation (:func:`validate.problems`).

    The config is validated first (:func:`validate.validate`); a bad value raises
    :class:`validate.ConfigError` before anything is written (under Hydra, the job directory
    Hydra made for it is removed when it holds only Hydra's files).  A run that diverges returns
    normally (status ``diverged``).  SIGINT/SIGTERM stop the run at the next chunk boundary: the
    files are written from the rows computed so far (status ``interrupted``) and
    :class:`interrupts.Interrupted` is raised.
    """
    import numpy as np

    from . import closedloop as cl
    from . import convergence, interrupts, metrics, rundir, validate
    from .engine import Scenario, simulate
    from .interrupts import Guard, Interrupted
    from .progress import RunProgress

    if out_dir is None and not _in_hydra_job():
        raise ValueError("run(cfg): out_dir is needed outside the command line (there Hydra makes the run "
                         "directory), e.g. run(cfg, 'runs/mine')")
    if "hydra" in cfg:  # composed with return_hydra_config=True: the job's config is the rest
        if choices is None:
            choices = OmegaConf.to_container(cfg.hydra.runtime.choices)
        cfg = cfg.copy()
        with open_dict(cfg):
            del cfg["hydra"]
    try:
        if out_dir is None and interrupts.stopped() is not None and _multirun():
            raise Interrupted(interrupts.stopped())  # a queued job of a worker after an interrupt
        if checked is None:
            warnings = validate.validate(cfg, choices=choices)
        else:
            warnings = list(checked)
            for w in warnings:
                validate.log.warning(w)
    except (validate.ConfigError, Interrupted) as exc:
        # a refused job of a multirun keeps its directory: the sweep records and counts it
        if out_dir is None and not (isinstance(exc, validate.ConfigError) and _multirun()):
            rundir.discard_if_bare(output_dir(), below=_run_root())
        raise
    out = Path(out_dir) if out_dir is not None else output_dir()
    out.mkdir(parents=True, exist_ok=True)
    rundir.clear_run_files(out)  # the directory describes this run only
    t_start = time.perf_counter()
    if precomputed is not None:  # simulated beforehand (a batch): its wall time counts too
        t_start -= float(precomputed[1].wall_time) + float(getattr(precomputed[1], "setup_time", 0.0))
    summary: dict = {
        "schema_version": rundir.SCHEMA_VERSION,
        **labels(cfg, choices),
        "status": "failed",
        "reason": "",
        "mode": _name(cfg.sim.mode),
        "T": float(cfg.sim.T),
        "warnings": warnings,
    }
    interrupted = None
    learner = None  # an external controller's trained learner (SimResult.learner)
    mlog = None  # signals.mcap, written while the run runs
    with Guard() as guard:
        blocks: list = []  # the rows delivered so far (an interrupted run is written from them)
        feed = None  # rows to signals.mcap, regrouped into logging.chunk-second MCAP chunks

        progress = RunProgress(out.name, float(cfg.sim.T), float(cfg.logging.progress))

        def on_chunk(rows):
            blocks.append(rows)
            if feed is not None:
                feed.push(rows)
            progress(rows)
            guard.check(float(rows[-1, 0]))

        try:
            sc = None
            sc = precomputed[0] if precomputed is not None else Scenario.from_config(cfg)
            # the mode that runs (an external controller always runs sampled), also for a
            # precomputed (batched) run
            summary["mode"] = "sampled" if sc.sampled else "continuous"
            summary["q0"] = sc.x0[cl.X_X:cl.X_X + 3].tolist()  # the pose it starts from (sim.q0_spread)
            if precomputed is None:
                log.info("simulating %g s (%s mode) into %s", sc.T, summary["mode"], out)
            mlog = _open_log(out, cfg, sc)
            if mlog is not None:
                feed = _Rechunker(max(1, int(round(float(cfg.logging.chunk) / sc.dt))), mlog.write)
            try:
                if precomputed is not None:
                    res = precomputed[1]
                    if mlog is not None:  # simulated elsewhere (batch): the same file, written afterwards
                        # the run is complete: a signal now takes effect once its files are
                        # written (a second one raised here and recorded the run as stopped at t = 0)
                        with guard.deferred():
                            mlog.write_all(res.signals, chunk=float(cfg.logging.chunk))
                        feed = None
                else:
                    res = simulate(sc, chunk=min(CHUNK, float(cfg.logging.chunk)), on_chunk=on_chunk)
                if feed is not None:
                    feed.flush()
                if mlog is not None and res.extra:  # an external controller's own signals
                    from .mcap_log import learner_topic

                    mlog.write_columns(learner_topic(res.extra), res.column("t"), res.extra)
                # from the signals, whatever is logged (signals.mcap, if on, is still being
                # written: its last blocks go on while the tables below are made)
                bad = int(np.count_nonzero(~np.isfinite(res.signals)))
                if bad and res.status == "ok":
                    res.status, res.reason = "diverged", f"non-finite signal values ({bad} of them)"
                frame, status, reason, t_end = res.columns(), res.status, res.reason, res.t_end
                learner = res.learner
                integ = {"steps": res.steps, "rejected": res.rejected, "sim_wall_time": res.wall_time,
                         "setup_wall_time": res.setup_time, "kernels": res.kernels}
            except Interrupted as exc:
                with guard.deferred():
                    interrupted = exc
                    learner = exc.learner  # an external controller's, as it was (learner.pt)
                    if feed is not None:
                        feed.flush()
                    frame = _frame(blocks, exc.extra)
                    extra = {k: frame[k] for k in (exc.extra or {})}
                    if mlog is not None and extra and len(frame):  # its own signals, as a finished run's
                        from .mcap_log import learner_topic

                        mlog.write_columns(learner_topic(extra), frame["t"], extra)
                    t_end = float(frame["t"][-1]) if len(frame) else 0.0
                    status, reason, integ = "interrupted", f"{exc.signame} at t = {t_end:.6g} s", None
                    interrupted.t = t_end
        except Interrupted as exc:  # a second signal, before the simulation started
            interrupted, sc, frame = exc, None, _frame([])
            interrupted.t = 0.0
            status, reason, t_end, integ = "interrupted", f"{exc.signame} before the simulation started", 0.0, None
        except Exception as exc:  # recorded in the run directory, then re-raised
            with guard.deferred():
                # t_end: how far the simulation got (None: it failed before its first sample)
                summary.update(status="failed", reason=f"{type(exc).__name__}: {exc}",
                               t_end=float(blocks[-1][-1, 0]) if blocks else None)
                _finish(out, summary, cfg, t_start, mlog)
            _recorded(exc, out)
            raise
        with guard.deferred():  # from here on a signal only takes effect once the files are written
            try:
                ctrl = sc.controller if sc is not None else None
                wc, wa = (None, None)
                if ctrl is not None and hasattr(ctrl, "initial_weights") and len(frame):
                    wc = frame[["Wc_0", "Wc_1", "Wc_2"]][-1]
                    wa = frame[["Wa_0", "Wa_1", "Wa_2"]][-1]
                summary.update(
                    status=status,
                    reason=reason,
                    t_end=t_end,
                    Wc=wc,
                    Wa=wa,
                    W_star=getattr(ctrl, "W_star", None),
                    P=getattr(ctrl, "P", None),
                    K_lqr=getattr(ctrl, "K", None),
                    Q=getattr(ctrl, "Q", None),
                    R=getattr(ctrl, "R", None),
                    integrator=integ,
                )
                summary["indices"] = metrics.run_indices(frame, Q=getattr(ctrl, "Q", None), R=getattr(ctrl, "R", None))
                # torques so large that their integrals overflow: the run blew up, though its
                # state stayed within sim.bound (e.g. plant.m=1e300)
                blown = [k for k in ("J", "effort", "chattering", "peak_tau")
                         if k in summary["indices"] and not np.isfinite(summary["indices"][k])]
                if blown and status == "ok":
                    status = "diverged"
                    reason = f"non-finite run index ({', '.join(blown)}): the torques overflowed"
                    summary.update(status=status, reason=reason)
                # rows of plain values, written as pandas would write them (without its import)
                table = metrics.rows(frame, {**labels(cfg, choices), "status": status}, run=summary["indices"])
                conv = (convergence.summarize(frame, ctrl, learner) if ctrl is not None
                        else dict.fromkeys(convergence.KEYS))
                summary["convergence"] = conv
                for row in table:  # one value per run, repeated on each row like the labels
                    row.update((key, conv[key]) for key in convergence.KEYS)
                if learner is not None and hasattr(learner, "state_dict"):
                    import torch  # only reached by torch learners

                    buf = io.BytesIO()
                    torch.save(learner.state_dict(), buf)
                    rundir.atomic_write_bytes(out / "learner.pt", buf.getvalue())  # as every run file
                rundir.write_csv(out / "metrics.csv", table)
                if cfg.logging.timeseries:
                    rundir.write_parquet(out / "timeseries.parquet", frame)
                if mlog is not None:
                    mlog.drain()  # every block on disk; a writing error fails the run here
            except Exception as exc:
                summary.update(status="failed", reason=f"{type(exc).__name__}: {exc}")
                _finish(out, summary, cfg, t_start, mlog)
                _recorded(exc, out)
                raise
            _finish(out, summary, cfg, t_start, mlog)
        if status == "diverged":
            log.warning("run diverged: %s (%s)", reason, out)
        elif status == "ok" and out_dir is None:
            # a job of a multirun too: its app.log then says how the run ended
            log.info("%s", _headline(summary, table, out))
        if interrupted is None and guard.pending:
            # the signal came after the last chunk: the run is complete (status ok), then stop
            interrupted = Interrupted(guard.signum, t_end, status=status)
    if interrupted is not None:
        raise interrupted
    return summary


def _recorded(exc: BaseException, out: Path) -> None:
    """Mark an exception as recorded in ``out``/summary.json (the command line's error line
    says where; an exception no run recorded says nothing of a summary)."""
    try:
        exc.wmr_summary = str(out / "summary.json")  # type: ignore[attr-defined]
    except AttributeError:  # an exception type without attributes
        pass


def _headline(summary: dict, table, out: Path) -> str:
    """The line a finished command-line run ends with: its time, each error's ISE and, for the
    polynomial learner, how far its critic weights ended from the optimum W*."""
    ise = ", ".join(f"{row['error']} {row['ISE']:.3g}" for row in table)
    w = (summary.get("convergence") or {}).get("W_err")
    learned = f"; critic weights {100 * w:.1f} % from W*" if isinstance(w, float) and w == w else ""
    return f"run ok in {summary['wall_time']:.2f} s: ISE {ise}{learned} ({out})"


def _multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig

    return HydraConfig.initialized() and str(getattr(HydraConfig.get().mode, "name", "")) == "MULTIRUN"


def _frame(blocks, extra=None):
    """The rows delivered so far, with an external controller's own columns over them."""
    import numpy as np

    from .closedloop import N_SIG, SIGNALS
    from .columns import Columns

    rows = np.concatenate(blocks) if blocks else np.zeros((0, N_SIG))
    return Columns(rows, SIGNALS, {k: v[:len(rows)] for k, v in (extra or {}).items()})


def _open_log(out: Path, cfg, sc):
    """signals.mcap of the run (None with logging.mcap=false)."""
    if not cfg.logging.mcap:
        return None
    from .mcap_log import FILE_NAME, SignalLog

    return SignalLog.for_run(out / FILE_NAME, cfg, sc)


class _Rechunker:
    """Regroups the engine's blocks of rows into MCAP chunks of `per` samples (the first with the
    t = 0 sample extra, as SignalLog.write_all does), so the file does not depend on how often
    the engine hands rows over."""

    def __init__(self, per: int, sink):
        self.per, self.sink = per, sink
        self.need = per + 1
        self.pending: list = []
        self.count = 0

    def push(self, rows) -> None:
        import numpy as np

        self.pending.append(rows)
        self.count += len(rows)
        while self.count >= self.need:
            allrows = np.concatenate(self.pending)
            self.sink(allrows[:self.need])
            rest = allrows[self.need:]
            self.pending, self.count = ([rest] if len(rest) else []), len(rest)
            self.need = self.per

    def flush(self) -> None:
        import numpy as np

        if self.count:
            self.sink(np.concatenate(self.pending))
        self.pending, self.count = [], 0


def _finish(out: Path, summary: dict, cfg, t_start: float, mlog=None) -> None:
    from . import rundir

    summary["wall_time"] = time.perf_counter() - t_start
    summary["packages"] = rundir.package_versions()
    summary["git"] = rundir.git_revision()
    summary["environment"] = rundir.environment()
    summary["invocation"] = rundir.invocation()
    summary["config"] = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    summary["config_sha256"] = rundir.config_digest(summary["config"])
    if mlog is not None:  # the summary goes into signals.mcap too, which is then finished
        summary["signals_mcap"] = mlog.close(summary)
    rundir.write_json(out / "summary.json", summary)


def log_failure(run_dir: Path, exc: BaseException) -> None:
    """A multirun job's failure in the log: a refused config as its one line (a user's value,
    not a bug), anything else with its traceback."""
    from .validate import ConfigError

    if isinstance(exc, ConfigError):
        log.error("run %s refused (recorded in its summary.json); the sweep goes on: %s", run_dir, exc)
    else:
        log.error("run %s failed (recorded in its summary.json); the sweep goes on", run_dir,
                  exc_info=(type(exc), exc, exc.__traceback__))


def job(cfg: DictConfig, *, precomputed=None, checked: list[str] | None = None) -> float | None:
    """One job of the command line (in Hydra's job directory).  Returns the run's objective
    (sweep.objective) for sweepers such as Optuna.

    ``resume=true`` skips a complete run directory.  In a multirun a run that raises is logged
    and recorded (summary.json, status failed) and the job returns None, so the other jobs go on
    and the end-of-sweep callback (sweep.SweepCallback) counts it and exits non-zero; a single
    run that raises ends the program as before (cli.run_cli).  ``precomputed``, ``checked``: as
    for :func:`run` (the batch launcher's jobs, simulated beforehand, go through here too)."""
    from . import rundir, sweep
    from .cli import refusals

    with refusals():
        _warn_sweep_without_multirun()
        if cfg.resume:
            found = sweep.complete_run(output_dir(), cfg, _sweep_dir())
            if found is not None:
                if found[0].resolve() != output_dir().resolve():  # Hydra made the job's directory
                    rundir.discard_if_bare(output_dir(), below=_sweep_dir())
                return sweep.skip(found, output_dir(), "skipped")
        try:
            summary = run(cfg, precomputed=precomputed, checked=checked, choices=_choices())
        except Exception as exc:
            if not sweep.in_multirun():
                raise
            sweep.record_failure(output_dir(), cfg, exc)
            log_failure(output_dir(), exc)
            return None
        return sweep.objective(summary)


def _sweep_dir() -> Path | None:
    """The multirun's sweep directory (None outside a multirun)."""
    from hydra.core.hydra_config import HydraConfig

    from . import sweep

    if not HydraConfig.initialized() or not sweep.in_multirun():
        return None
    return Path(str(HydraConfig.get().sweep.dir))


def _warn_sweep_without_multirun() -> None:
    """A preset that sweeps (``hydra.sweeper.params``: every ``+experiment``, tune_pd's Optuna
    search space too) run without ``-m`` is one run of its defaults: say so, since nothing else
    does."""
    from hydra.core.hydra_config import HydraConfig

    from . import sweep

    if not HydraConfig.initialized() or sweep.in_multirun():
        return
    params = OmegaConf.select(HydraConfig.get(), "sweeper.params") or {}
    if not params:
        return
    # a key the command line sets is not left at its default (a run record's "rerun the job
    # alone" command sets every swept key of its job); the overrides as typed, unresolved
    task = OmegaConf.to_container(HydraConfig.get().overrides.task, resolve=False)
    given = {str(o).split("=", 1)[0].lstrip("+~") for o in task}
    left = [str(k) for k in params if str(k).lstrip("+~") not in given]
    if left:
        log.warning("this config sweeps %s (hydra.sweeper.params) only as a multirun: without -m it is one run "
                    "of its defaults; add -m to run the sweep", ", ".join(left))


def _choices() -> dict | None:
    """The job's group choices (Hydra sets them for the job it runs)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return None
    return OmegaConf.to_container(HydraConfig.get().runtime.choices)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def hydra_main(cfg: DictConfig) -> float | None:
    """Hydra's entry point: :func:`job`."""
    return job(cfg)


def main() -> None:
    """The command line: Hydra's entry point with one-line errors and meaningful exit codes."""
    from .cli import run_cli

    run_cli(hydra_main)


def console() -> None:
    """The ``wmr-exp`` script: :func:`main` in a process of its own (cli.own_process)."""
    from .cli import own_process

    own_process()
    main()

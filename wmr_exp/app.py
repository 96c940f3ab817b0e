"""The application: ``run(cfg)`` does one run and writes its run directory; ``main`` is the
Hydra entry point (``python -m wmr_exp`` and the ``wmr-exp`` script) and only calls ``run``.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from . import schema  # noqa: F401  (registers the structured configs)

log = logging.getLogger("wmr_exp")

CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


def _name(v) -> str:
    return str(getattr(v, "value", v))


def labels(cfg) -> dict[str, object]:
    """The columns that name a run in every table."""
    return {
        "plant": _name(cfg.plant.name),
        "disturbance": _name(cfg.disturbance.name),
        "trajectory": _name(cfg.trajectory.name),
        "controller": _name(cfg.controller.name),
        "seed": int(cfg.seed),
    }


def output_dir() -> Path:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir)


def run(cfg: DictConfig, out_dir: str | Path | None = None, *, precomputed=None) -> dict:
    """One run of the configured closed loop; writes the run directory and returns the summary.

    ``precomputed`` = (scenario, SimResult) skips the simulation (the batch launcher simulates
    many runs at once and then writes each through this function)."""
    from . import metrics, rundir
    from .engine import Scenario, simulate
    from .progress import RunProgress

    out = Path(out_dir) if out_dir is not None else output_dir()
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    summary: dict = {
        "schema_version": rundir.SCHEMA_VERSION,
        **labels(cfg),
        "status": "failed",
        "reason": "",
        "mode": _name(cfg.sim.mode),
        "T": float(cfg.sim.T),
    }
    try:
        if precomputed is None:
            sc = Scenario.from_config(cfg)
            res = simulate(sc, on_chunk=RunProgress(out.name, sc.T, cfg.logging.progress))
        else:
            sc, res = precomputed
        frame = res.frame()
        ctrl = sc.controller
        wc, wa = (None, None)
        if hasattr(ctrl, "initial_weights") and len(frame):  # a run can diverge at t = 0
            wc, wa = frame[["Wc_0", "Wc_1", "Wc_2"]].iloc[-1].to_numpy(), frame[["Wa_0", "Wa_1", "Wa_2"]].iloc[-1].to_numpy()
        summary.update(
            status=res.status,
            reason=res.reason,
            t_end=res.t_end,
            Wc=wc,
            Wa=wa,
            W_star=ctrl.W_star,
            P=ctrl.P,
            K_lqr=ctrl.K,
            Q=ctrl.Q,
            R=ctrl.R,
            integrator={"steps": res.steps, "rejected": res.rejected, "sim_wall_time": res.wall_time},
        )
        table = metrics.table(frame, {**labels(cfg), "status": res.status})
        summary["indices"] = metrics.run_indices(frame)
        rundir.write_csv(out / "metrics.csv", table)
        if cfg.logging.timeseries:
            rundir.write_parquet(out / "timeseries.parquet", frame)
    except Exception as exc:  # recorded in the run directory, then re-raised
        summary.update(status="failed", reason=f"{type(exc).__name__}: {exc}")
        _finish(out, summary, cfg, t_start)
        raise
    _finish(out, summary, cfg, t_start)
    return summary


def _finish(out: Path, summary: dict, cfg, t_start: float) -> None:
    from . import rundir

    summary["wall_time"] = time.perf_counter() - t_start
    summary["packages"] = rundir.package_versions()
    summary["git"] = rundir.git_revision()
    summary["config"] = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    rundir.write_json(out / "summary.json", summary)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> float | None:
    """One job.  Returns the run's objective (sweep.objective) for sweepers such as Optuna.

    ``resume=true`` skips a complete run directory.  In a multirun a run that raises is logged
    and recorded (summary.json, status failed) and the job returns None, so the sweep goes on
    and its end-of-sweep callback reports the failure and exits non-zero; a single run re-raises.
    """
    from . import sweep

    out = output_dir()
    if cfg.resume:
        done = sweep.completed(out, cfg)
        if done is not None:
            log.info("resume: %s is complete (status %s), skipped", out, done["status"])
            return sweep.objective(done)
    try:
        summary = run(cfg, out)
    except Exception:
        if not sweep.in_multirun():
            raise
        log.exception("run %s failed (recorded in its summary.json); the sweep goes on", out)
        return None
    return sweep.objective(summary)

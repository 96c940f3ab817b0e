"""The application: ``run(cfg)`` does one run and writes its run directory; ``main`` is the
Hydra entry point (``python -m wmr_exp`` and the ``wmr-exp`` script) and only calls ``run``.
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from . import schema  # noqa: F401  (registers the structured configs)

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
    log = None  # signals.mcap, written while the run runs
    try:
        if precomputed is None:
            sc = Scenario.from_config(cfg)
            log = _open_log(out, cfg, sc)
            res = simulate(sc, chunk=float(cfg.logging.chunk), on_chunk=None if log is None else log.write)
        else:
            sc, res = precomputed
            log = _open_log(out, cfg, sc)
            if log is not None:  # simulated elsewhere (batch): the same file, written afterwards
                log.write_all(res.signals, chunk=float(cfg.logging.chunk))
        if log is not None and log.drain()["non_finite"] and res.status == "ok":
            res.status, res.reason = "diverged", "non-finite signal values (logged as null in signals.mcap)"
        frame = res.frame()
        ctrl = sc.controller
        wc, wa = (None, None)
        if hasattr(ctrl, "initial_weights"):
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
        _finish(out, summary, cfg, t_start, log)
        raise
    except BaseException as exc:  # interrupted (KeyboardInterrupt): signals.mcap is still finished
        summary.update(status="failed", reason=f"interrupted: {type(exc).__name__}")
        if log is not None:
            log.close(summary)
        raise
    _finish(out, summary, cfg, t_start, log)
    return summary


def _open_log(out: Path, cfg, sc):
    """signals.mcap of the run (None with logging.mcap=false)."""
    if not cfg.logging.mcap:
        return None
    from .mcap_log import FILE_NAME, SignalLog

    return SignalLog.for_run(out / FILE_NAME, cfg, sc)


def _finish(out: Path, summary: dict, cfg, t_start: float, log=None) -> None:
    from . import rundir

    summary["wall_time"] = time.perf_counter() - t_start
    summary["packages"] = rundir.package_versions()
    summary["git"] = rundir.git_revision()
    summary["config"] = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    if log is not None:  # the summary goes into signals.mcap too, which is then finished
        summary["signals_mcap"] = log.close(summary)
    rundir.write_json(out / "summary.json", summary)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> None:
    run(cfg)

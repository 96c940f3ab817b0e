"""Where a command-line run's time goes before it simulates: fresh processes that each stop at
one stage of a run's start, timed against the bare ``python -c 'import hydra, numpy'``.

    stage      what the process does
    bare       import hydra, numpy (the CLI row's baseline)
    modules    + import the modules a run imports (wmr_exp.app, engine, rundir, mcap_log, metrics)
    start      the same command as ``run``, but one control period long and without the two
               signal files (signals.mcap, timeseries.parquet): Hydra's start and composition,
               validation, the engine, summary.json and metrics.csv
    run        the whole command, ``python -m wmr_exp`` with every file
    run_jit    the same with numba's JIT engine (``WMR_EXP_AOT=0``): numba's import, its
               compiler context (which imports scipy.linalg for BLAS) and the run's kernels
               from numba's cache

Every process runs with Python's bytecode cache, as on a user's machine and as the baseline's
packages have it (pip compiled them when it installed them): ``PYTHONDONTWRITEBYTECODE``, which
some containers set, is removed from the processes' environment, so that the project's modules
(an editable install is not compiled by pip) are compiled once, not at every run.  Without
the cache a run compiles them every time: ~20-60 ms more here (min 563 against 543 ms, median
664 against 599 ms, eight runs each).

The runs use the ahead-of-time engine (``python -m wmr_exp.aot``, built first unless
``--no-build``) where it is built, as a user's runs do.  ``start`` is what any run costs
before it simulates: its ratio to ``bare`` says what the CLI row's target leaves for the
simulation and the signal files.

    python benchmarks/bench_startup.py [--repeat 5] [--no-build] [overrides ...]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_MODULES = "import wmr_exp.app, wmr_exp.engine, wmr_exp.rundir, wmr_exp.mcap_log, wmr_exp.metrics"
STAGES = {
    "bare": "import hydra, numpy",
    "modules": _MODULES,
}
START = ["sim.T=${sim.dt}", "logging.mcap=false", "logging.timeseries=false"]


def _env(**extra) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), **extra}
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # the bytecode cache on (see the module doc)
    return env


def aot_built(build: bool) -> bool:
    """Whether runs here use the ahead-of-time engine (``build``: build it first if need be)."""
    if build:
        subprocess.run([sys.executable, "-m", "wmr_exp.aot"], capture_output=True, env=_env())
    if os.environ.get("WMR_EXP_AOT", "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    return subprocess.run([sys.executable, "-m", "wmr_exp.aot", "--check"], capture_output=True,
                          env=_env()).returncode == 0


def _time(args: list[str], cwd: str, **env) -> float:
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=cwd, env=_env(**env))
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(args)[:80]} failed:\n{p.stderr[-2000:]}")
    return wall


def measure(overrides=(), repeat: int = 3, build: bool = True) -> dict:
    """Best wall time [s] of each stage (``STAGES``, ``start``, ``run``, ``run_jit``), the stages
    interleaved round by round so that a slow spell of the machine does not fall on one of them;
    ``aot``: whether the runs used the ahead-of-time engine."""
    overrides = list(overrides)
    aot = aot_built(build)
    best = {name: float("inf") for name in [*STAGES, "start", "run", "run_jit"]}
    with tempfile.TemporaryDirectory() as d:
        _time(["-m", "wmr_exp", *overrides, f"hydra.run.dir={d}/warm"], d, WMR_EXP_AOT="0")  # numba's cache
        for r in range(repeat):
            for name, code in STAGES.items():
                best[name] = min(best[name], _time(["-c", code], d))
            best["start"] = min(best["start"], _time(["-m", "wmr_exp", *overrides, *START,
                                                      f"hydra.run.dir={d}/s{r}"], d))
            best["run"] = min(best["run"], _time(["-m", "wmr_exp", *overrides, f"hydra.run.dir={d}/r{r}"], d))
            best["run_jit"] = min(best["run_jit"], _time(["-m", "wmr_exp", *overrides, f"hydra.run.dir={d}/j{r}"],
                                                         d, WMR_EXP_AOT="0"))
    return {**best, "aot": aot}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-build", action="store_true", help="do not build the ahead-of-time engine first")
    ap.add_argument("overrides", nargs="*", default=["sim.T=20"])
    a = ap.parse_args()
    best = measure(a.overrides, a.repeat, build=not a.no_build)
    aot = best.pop("aot")
    print(f"engine: {'ahead of time (wmr_exp.aot)' if aot else 'numba JIT (the ahead-of-time engine is not built)'}")
    print(f"{'stage':10s} {'wall':>8s} {'x bare':>7s} {'added':>8s}")
    prev = 0.0
    for name, t in best.items():
        print(f"{name:10s} {t:7.3f}s {t / best['bare']:6.2f}x {t - (best['run'] if name == 'run_jit' else prev):+7.3f}s")
        prev = t


if __name__ == "__main__":
    main()

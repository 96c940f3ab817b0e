"""A 20-run sweep with the basic (serial) launcher vs the joblib launcher with 2 workers.

Both are the user's command, ``python -m wmr_exp -m ... [hydra/launcher=joblib
hydra.launcher.n_jobs=2]``, timed wall-clock end to end (start-up, worker start-up, every run,
the sweep table) in this one invocation, into temporary sweep directories.  The script checks
that both sweeps produce the same table (the launcher never changes a result) and prints the
speed-up (target ≥ 1.8× on 2 free cores).  With it the script prints the machine's capacity at
that moment (how much faster 2 CPU-bound processes finish than 1: ≈ 2 on free cores, less when
other processes share them), the CPU seconds of each sweep and the load average: on a shared
machine no launcher can beat the capacity.  The joblib launcher forks its workers once it has
loaded the jobs' modules and kernels (with ``hydra.launcher.backend=loky``, each worker's fresh
Python loads them again, CPU that the serial sweep pays once).

    python benchmarks/bench_sweep.py [--T 300] [--repeat 1] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
# 20 runs: the learner under 20 seeded realisations of the random disturbance.  Without
# signals.mcap: its writer compresses on a second thread (logging.background), so with it even
# the "serial" sweep keeps more than one core busy and the ratio would not measure the launcher.
SWEEP = ["controller=actor_critic", "disturbance=random", "seed=range(20)", "logging.progress=0", "logging.mcap=false"]


def sweep(sweep_dir: Path, T: float, launcher: list[str]) -> float:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "wmr_exp", "-m", *SWEEP, f"sim.T={T}", *launcher,
                        f"hydra.sweep.dir={sweep_dir}"], capture_output=True, text=True, cwd=ROOT, env=env)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"sweep failed ({' '.join(launcher) or 'basic'}):\n{p.stderr[-3000:]}")
    return wall


SPIN = "x = 0\nfor i in range(20_000_000):\n    x += i\n"


def capacity(workers: int) -> float:
    """How much faster ``workers`` CPU-bound processes finish than one does, alone, on this
    machine now: the ceiling for any launcher (≈ workers on free cores, less when shared)."""
    def spin(n: int) -> float:
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", SPIN]) for _ in range(n)]
        for p in procs:
            p.wait()
        return time.perf_counter() - t0
    return workers * spin(1) / spin(workers)


def ceiling(sweep_dir: Path, wall: float, workers: int) -> tuple[float, float]:
    """Amdahl's bound of a serial sweep: (its serial part [s], the best speed-up ``workers``
    could give).  A job's span is from Hydra's first file of the run directory
    (.hydra/config.yaml) to its last (summary.json).  Serial in any launcher: the wall time
    before the first job and after the last (start-up, composition, the sweep table), and what
    the first job pays beyond a typical one (importing the project, loading numba's kernels),
    which the joblib launcher pays before it forks its workers.  The rest (the spans and Hydra's bookkeeping
    between them) divides among the workers.  The bound assumes free cores and workers that
    start at no other cost."""
    runs = sorted((d for d in sweep_dir.iterdir() if (d / "summary.json").is_file()),
                  key=lambda d: (d / ".hydra" / "config.yaml").stat().st_mtime)
    first = [(d / ".hydra" / "config.yaml").stat().st_mtime for d in runs]
    last = [(d / "summary.json").stat().st_mtime for d in runs]
    spans = [b - a for a, b in zip(first, last)]
    gaps = sum(max(0.0, a - b) for b, a in zip(last, first[1:]))
    outside = max(0.0, wall - sum(spans) - gaps)
    excess = max(0.0, spans[0] - float(np.median(spans[1:]))) if len(spans) > 1 else 0.0
    serial = outside + excess
    return serial, wall / (serial + (sum(spans) - excess + gaps) / workers)


def cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    # A 20 s run costs well under a second of CPU, while the launching process starts, checks
    # every job's config and loads the jobs' modules and kernels before any worker starts
    # (about 1.5 s, serial): by Amdahl's law two workers approach 2x only when the runs are long
    # against that, hence T = 300 s.
    ap.add_argument("--T", type=float, default=300.0, help="horizon of each run [s] (default 300)")
    ap.add_argument("--repeat", type=int, default=1, help="pairs of sweeps; the median ratio is reported")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    parallel = ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={args.workers}"]
    # warm the numba cache so neither side pays the one-off compilation
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([sys.executable, "-m", "wmr_exp", "sim.T=0.1", f"hydra.run.dir={tmp}/warm"], cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, check=True)
    ratios = []
    for i in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            a, b = Path(tmp) / "serial", Path(tmp) / "joblib"
            load0 = os.getloadavg()[0]
            cap = capacity(args.workers)
            c0 = cpu_children()
            t_serial = sweep(a, args.T, [])
            c1 = cpu_children()
            t_par = sweep(b, args.T, parallel)
            c2 = cpu_children()
            ta = pd.read_parquet(a / "sweep_metrics.parquet").set_index(["run", "error"]).sort_index()
            tb = pd.read_parquet(b / "sweep_metrics.parquet").set_index(["run", "error"]).sort_index()
            cols = ["ISE", "ITSE", "IAE", "ITAE", "J"]
            assert ta.index.equals(tb.index) and len(ta.index.get_level_values(0).unique()) == 20
            assert np.array_equal(ta[cols].to_numpy(), tb[cols].to_numpy()), "launchers disagree"
            ratios.append(t_serial / t_par)
            s_part, bound = ceiling(a, t_serial, args.workers)
            print(f"pair {i + 1}: 20 runs of T = {args.T:g} s: serial {t_serial:.1f} s ({c1 - c0:.1f} CPU s), "
                  f"joblib×{args.workers} {t_par:.1f} s ({c2 - c1:.1f} CPU s), speed-up {t_serial / t_par:.2f}x; "
                  f"serial part of the serial sweep (outside the jobs, and the first job's imports) "
                  f"{s_part:.1f} s, so at most {bound:.2f}x with {args.workers} free workers that start at no "
                  f"other cost; "
                  f"machine capacity for {args.workers} processes now {cap:.2f}x "
                  f"(load average {load0:.1f} before, {os.getloadavg()[0]:.1f} after, {os.cpu_count()} cores)")
    print(f"sweep speed-up, joblib with {args.workers} workers vs serial: {np.median(ratios):.2f}x "
          f"(median of {len(ratios)}; target >= 1.8x); tables identical")


if __name__ == "__main__":
    main()

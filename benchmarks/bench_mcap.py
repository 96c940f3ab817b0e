"""Cost of signals.mcap: the paper run with and without MCAP logging, in one process.

    python benchmarks/bench_mcap.py [--repeats N] [--profile]

Measures, after a warm-up of both variants (numba cache, Arrow kernels):
  * the whole paper run (`app.run`, default config: 20 s, dt = 5 ms, 4001 samples) with
    logging.mcap=true and =false, interleaved, median wall and CPU time of N repeats each, and
    their ratio (target: with MCAP at most 2x the run without it);
  * the engine alone, simulate() with and without the log as its on_chunk callback;
  * the writer alone on the precomputed signals (inline, no worker thread): messages per second.
`--profile` adds a cProfile of the writer alone.  Outputs go to a temporary directory.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hydra import compose, initialize_config_dir  # noqa: E402

from wmr_exp import mcap_log  # noqa: E402
from wmr_exp.app import CONF_DIR, run  # noqa: E402
from wmr_exp.engine import Scenario, simulate  # noqa: E402


def cfg(*overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def median_pair(xs):
    return statistics.median(x[0] for x in xs), statistics.median(x[1] for x in xs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile", action="store_true", help="cProfile the writer alone")
    args = ap.parse_args()

    with_mcap, without = cfg(), cfg("logging.mcap=false")
    sc = Scenario.from_config(with_mcap)
    tmp = Path(tempfile.mkdtemp(prefix="bench_mcap_"))
    counter = iter(range(10**6))

    def app_run(c):
        return lambda: run(c, tmp / f"run{next(counter)}")

    def engine(log_it):
        def go():
            if not log_it:
                simulate(sc)
                return
            log = mcap_log.SignalLog.for_run(tmp / f"engine{next(counter)}.mcap", with_mcap, sc)
            simulate(sc, chunk=float(with_mcap.logging.chunk), on_chunk=log.write)
            log.close({"status": "ok"})
        return go

    rows = simulate(sc).signals
    per_chunk = int(round(float(with_mcap.logging.chunk) / sc.dt))

    def writer_only():
        log = mcap_log.SignalLog(tmp / f"writer{next(counter)}.mcap", dt=sc.dt, n_samples=sc.n_samples,
                                 background=False)
        log.write(rows[:per_chunk + 1])
        for i in range(per_chunk + 1, rows.shape[0], per_chunk):
            log.write(rows[i:i + per_chunk])
        return log.close({"status": "ok"})

    # warm-up: numba cache load, Arrow kernels, file system
    for fn in (app_run(without), app_run(with_mcap), engine(False), engine(True), writer_only):
        fn()

    runs = {"app_without": [], "app_with": [], "engine_without": [], "engine_with": [], "writer": []}
    for _ in range(args.repeats):
        runs["app_without"].append(timed(app_run(without)))
        runs["app_with"].append(timed(app_run(with_mcap)))
        runs["engine_without"].append(timed(engine(False)))
        runs["engine_with"].append(timed(engine(True)))
        runs["writer"].append(timed(writer_only))
    stats = writer_only()
    med = {k: median_pair(v) for k, v in runs.items()}

    print(f"paper run: {sc.n_samples} samples, {stats['messages']} messages, "
          f"signals.mcap {stats['bytes'] / 1e6:.2f} MB ({stats['bytes']} bytes); median of {args.repeats}")
    for label, a, b in (("app.run (whole paper run)", "app_without", "app_with"),
                        ("simulate() alone         ", "engine_without", "engine_with")):
        (w0, c0), (w1, c1) = med[a], med[b]
        print(f"{label}: without {w0 * 1e3:7.1f} ms, with MCAP {w1 * 1e3:7.1f} ms -> ratio {w1 / w0:.2f}x wall "
              f"(CPU {c0 * 1e3:.0f} / {c1 * 1e3:.0f} ms -> {c1 / c0:.2f}x)")
    (w0, _), (w1, _) = med["app_without"], med["app_with"]
    ww, wc = med["writer"]
    print(f"writer alone (inline): {ww * 1e3:.1f} ms wall, {wc * 1e3:.1f} ms CPU -> "
          f"{stats['messages'] / ww:,.0f} messages/s ({stats['samples'] / ww:,.0f} samples/s)")
    print(f"added wall time per run: {(w1 - w0) * 1e3:.1f} ms -> {stats['messages'] / max(w1 - w0, 1e-9):,.0f} "
          f"messages/s of added time; target: ratio <= 2x -> {'ok' if w1 / w0 <= 2.0 else 'MISSED'}")

    if args.profile:
        prof = cProfile.Profile()
        prof.runcall(writer_only)
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)


if __name__ == "__main__":
    main()

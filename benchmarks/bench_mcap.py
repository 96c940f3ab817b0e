"""Cost of signals.mcap: the paper run with and without MCAP logging, in one process.

    python benchmarks/bench_mcap.py [--repeats N] [--profile]

Measures, after a warm-up of both variants (numba cache, Arrow kernels):
  * the whole paper run (`app.run`, default config: 20 s, dt = 5 ms, 4001 samples) with
    logging.mcap=true and =false, interleaved, wall and CPU time of N repeats each, and
    their ratio (target: with MCAP at most 2x the run without it);
  * the engine alone, simulate() with and without the log as its on_chunk callback;
  * the writer alone on the precomputed signals (inline, no worker thread): messages per second.
Ratios use the best of the repeats (the machine may be shared); medians are printed beside them.
`--profile` adds a cProfile of the writer alone.  Outputs go to a temporary directory.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import shutil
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


def measure(overrides=(), repeat: int = 5) -> dict:
    """Times (best and median of `repeat`, wall and CPU) of the paper run with and without MCAP."""
    with_mcap, without = cfg(*overrides), cfg(*overrides, "logging.mcap=false")
    sc = Scenario.from_config(with_mcap)
    tmp = Path(tempfile.mkdtemp(prefix="bench_mcap_"))
    counter = iter(range(10**6))
    chunk = float(with_mcap.logging.chunk)

    def app_run(c):
        return lambda: run(c, tmp / f"run{next(counter)}")

    def engine(log_it):
        def go():
            if not log_it:
                simulate(sc, chunk=chunk)
                return
            log = mcap_log.SignalLog.for_run(tmp / f"engine{next(counter)}.mcap", with_mcap, sc)
            simulate(sc, chunk=chunk, on_chunk=log.write)
            log.close({"status": "ok"})
        return go

    rows = simulate(sc).signals

    def writer_only():
        log = mcap_log.SignalLog(tmp / f"writer{next(counter)}.mcap", dt=sc.dt, n_samples=sc.n_samples,
                                 background=False)
        log.write_all(rows, chunk=chunk)
        return log.close({"status": "ok"})

    # warm-up: numba cache load, Arrow kernels, file system
    for fn in (app_run(without), app_run(with_mcap), engine(False), engine(True), writer_only):
        fn()
    times = {"app_without": [], "app_with": [], "engine_without": [], "engine_with": [], "writer": []}
    for _ in range(repeat):  # interleaved, so that a load change hits both sides
        times["app_without"].append(timed(app_run(without)))
        times["app_with"].append(timed(app_run(with_mcap)))
        times["engine_without"].append(timed(engine(False)))
        times["engine_with"].append(timed(engine(True)))
        times["writer"].append(timed(writer_only))
    stats = writer_only()
    shutil.rmtree(tmp, ignore_errors=True)
    best = {k: min(w for w, _ in v) for k, v in times.items()}
    med = {k: median_pair(v) for k, v in times.items()}
    return {
        "samples": sc.n_samples, "messages": stats["messages"], "bytes": stats["bytes"], "repeat": repeat,
        "best": best, "median": med,
        "ratio": best["app_with"] / best["app_without"],
        "engine_ratio": best["engine_with"] / best["engine_without"],
        "messages_per_s": stats["messages"] / best["writer"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile", action="store_true", help="cProfile the writer alone")
    args = ap.parse_args()
    r = measure(repeat=args.repeats)
    b, m = r["best"], r["median"]
    print(f"paper run: {r['samples']} samples, {r['messages']} messages, signals.mcap "
          f"{r['bytes'] / 1e6:.2f} MB ({r['bytes']} bytes); best (median) of {r['repeat']}")
    for label, a, c in (("app.run (whole paper run)", "app_without", "app_with"),
                        ("simulate() alone         ", "engine_without", "engine_with")):
        print(f"{label}: without {b[a] * 1e3:6.1f} ms ({m[a][0] * 1e3:.1f}), with MCAP {b[c] * 1e3:6.1f} ms "
              f"({m[c][0] * 1e3:.1f}) -> ratio {b[c] / b[a]:.2f}x wall (median {m[c][0] / m[a][0]:.2f}x; "
              f"CPU {m[c][1] / m[a][1]:.2f}x)")
    print(f"writer alone (inline, no simulation): {b['writer'] * 1e3:.1f} ms -> {r['messages_per_s']:,.0f} messages/s "
          f"({r['samples'] / b['writer']:,.0f} samples/s)")
    print(f"target: paper run with MCAP <= 2x without -> {r['ratio']:.2f}x {'ok' if r['ratio'] <= 2.0 else 'MISSED'}")
    if args.profile:
        with_mcap = cfg()
        sc = Scenario.from_config(with_mcap)
        rows = simulate(sc).signals
        tmp = Path(tempfile.mkdtemp(prefix="bench_mcap_prof_"))
        log = mcap_log.SignalLog(tmp / "p.mcap", dt=sc.dt, n_samples=sc.n_samples, background=False)
        prof = cProfile.Profile()
        prof.runcall(lambda: (log.write_all(rows, chunk=float(with_mcap.logging.chunk)), log.close()))
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()

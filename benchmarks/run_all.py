"""The benchmark suite: every speed target of the project as a ratio against a baseline
measured in the same run, printed as one table and written to reports/benchmarks.md with a
description of the machine.

    python benchmarks/run_all.py            # full measurements
    python benchmarks/run_all.py --quick    # small sizes (used by the test suite; no timing asserted),
                                            # into reports/benchmarks-quick.md

Ratios, not seconds: the machine may be shared and noisy, so each figure compares two things
measured back to back in this process (best of a few repeats).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


@dataclass
class Row:
    name: str
    ratio: float | None
    target: str  # e.g. ">= 50x"
    detail: str

    def met(self) -> str:
        if self.ratio is None:
            return "n/a"
        op, val = self.target.split()
        val = float(val.rstrip("x"))
        return "yes" if (self.ratio >= val if op == ">=" else self.ratio <= val) else "no"


def _best(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _cli(args: list[str], cwd: str) -> None:
    p = subprocess.run([sys.executable, "-m", "wmr_exp", *args], cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"wmr_exp {' '.join(args)} failed:\n{p.stderr[-2000:]}")


def bench_engine(quick: bool) -> Row:
    import bench_engine

    base = ["sim.T=1"] if quick else []
    r = bench_engine.measure(overrides=base, repeat=1 if quick else 5)
    # the default rtol 1e-7 is ~10x less accurate than LSODA at 1e-8: also at equal accuracy
    eq = bench_engine.measure(overrides=[*base, "sim.rtol=1e-8"], repeat=1 if quick else 5)
    return Row("engine vs scipy solve_ivp LSODA (paper run)", r["ratio"], ">= 50x",
               f"engine {r['engine_s'] * 1e3:.0f} ms vs reference {r['reference_s'] * 1e3:.0f} ms; "
               f"agree: {r['agree']}; at engine rtol 1e-8 (LSODA's accuracy): {eq['ratio']:.1f}x")


def bench_cli(quick: bool) -> Row:
    import bench_startup

    T = "0.5" if quick else "20"
    # the bare baseline, the run, and the stages of a run's start, interleaved (best of 3); the
    # full suite builds the ahead-of-time engine first (as a user does once), quick mode does not
    t = bench_startup.measure([f"sim.T={T}"], repeat=1 if quick else 3, build=not quick)
    engine = "the ahead-of-time engine" if t["aot"] else "numba's JIT (the ahead-of-time engine not built)"
    return Row(f"CLI paper run (T={T} s, all files) vs bare `python -c 'import hydra, numpy'`", t["run"] / t["bare"],
               "<= 3x", f"run {t['run']:.2f} s vs bare {t['bare']:.2f} s, with {engine}; the run's modules "
               f"{t['modules'] - t['bare']:+.2f} s over bare, the same command one control period long without "
               f"the signal files {t['start']:.2f} s ({t['start'] / t['bare']:.2f}x bare); with numba's JIT "
               f"(WMR_EXP_AOT=0) the run takes {t['run_jit']:.2f} s ({t['run_jit'] / t['bare']:.2f}x); Python's bytecode "
               f"cache on; bench_startup.py")


def bench_batch(quick: bool) -> Row:
    n, T = (4, "0.5") if quick else (64, "20")
    with tempfile.TemporaryDirectory() as d:
        _cli([f"sim.T={T}", f"hydra.run.dir={d}/warm"], d)
        _cli(["-m", "seed=0,1", f"sim.T={T}", "hydra/launcher=batch", f"hydra.sweep.dir={d}/warmb"], d)
        # best of 3: on a shared machine a slow baseline flatters the ratio
        one = _best(lambda: _cli([f"sim.T={T}", "disturbance=random", f"hydra.run.dir={d}/o{time.time_ns()}"], d),
                    1 if quick else 3)
        many = _best(lambda: _cli(["-m", f"seed=range({n})", "disturbance=random", f"sim.T={T}",
                                    "hydra/launcher=batch", f"hydra.sweep.dir={d}/b{time.time_ns()}"], d),
                     1 if quick else 2)
    sim = _sim_time(T, 2 if quick else 8)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return Row(f"{n}-run batched sweep vs one run (CLI, T={T} s)", many / one, "<= 4x",
               f"{n} runs {many:.2f} s vs one run {one:.2f} s (best of {1 if quick else 2} and "
               f"{1 if quick else 3}): each run after the first "
               f"{(many - one) / (n - 1) * 1e3:.0f} ms (the target leaves {3 * one / (n - 1) * 1e3:.0f} ms); "
               f"its simulation alone {sim * 1e3:.0f} ms on one core, so on {cores} cores the simulations "
               f"of the other runs take at least {(n - 1) * sim / cores:.2f} s of the {3 * one:.2f} s the target "
               f"leaves for them and their files")


def _sim_time(T: str, k: int) -> float:
    """Median time of one run's simulation alone (engine only, in this process, one thread), over
    k seeds of the batch row's scenario: the floor under each batched run's cost."""
    import statistics

    from hydra import compose, initialize_config_dir

    import wmr_exp.schema  # noqa: F401  (the structured-config schemas)
    from wmr_exp.app import CONF_DIR
    from wmr_exp.engine import Scenario, simulate

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base=None):
        scs = [Scenario.from_config(compose(config_name="config",
                                            overrides=["disturbance=random", f"sim.T={T}", f"seed={i}"]))
               for i in range(k)]
    simulate(scs[0])  # load the engine outside the timing
    times = []
    for sc in scs:
        t0 = time.perf_counter()
        simulate(sc)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_mcap(quick: bool) -> Row:
    import bench_mcap

    r = bench_mcap.measure(overrides=["sim.T=1"] if quick else [], repeat=1 if quick else 9)  # ~0.3 s each: a steadier best
    b = r["best"]
    return Row("paper run with signals.mcap vs without (app.run)", r["ratio"], "<= 2x",
               f"{b['app_with'] * 1e3:.0f} ms vs {b['app_without'] * 1e3:.0f} ms; {r['messages']} messages, "
               f"{r['bytes'] / 1e6:.2f} MB; writer {r['messages_per_s']:,.0f} messages/s")


def bench_sweep(quick: bool) -> Row:
    import bench_sweep

    T, pairs = (0.5, 1) if quick else (300.0, 2)
    with tempfile.TemporaryDirectory() as d:
        # serial and 2 workers interleaved, best of `pairs` each: a slow spell over one sweep
        # would flatter or sink the ratio (one suite measured 2.18x, above the bound below)
        serial, par = [], []
        for i in range(pairs):
            serial.append((bench_sweep.sweep(Path(d) / f"serial{i}", T, []), Path(d) / f"serial{i}"))
            par.append(bench_sweep.sweep(Path(d) / f"joblib{i}", T, ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]))
        (t_serial, best_dir), t_par = min(serial), min(par)
        s_part, bound = bench_sweep.ceiling(best_dir, t_serial, 2)
    # how much faster 2 CPU-bound processes finish than 1 on this machine now (2 on free cores)
    cap = "not measured in quick mode" if quick else f"{bench_sweep.capacity(2):.2f}x"
    return Row(f"20-run sweep (T={T:g} s): serial vs 2 joblib workers", t_serial / t_par, ">= 1.8x",
               f"serial {t_serial:.1f} s vs 2 workers {t_par:.1f} s (best of {pairs} each, interleaved); the "
               f"serial sweep's serial part (start-up, composition, table, and the first job's imports, which the "
               f"launcher pays before it forks the workers) {s_part:.1f} s bounds any 2-worker launcher to {bound:.2f}x; "
               f"the machine's capacity after the sweeps (how much faster two CPU-bound processes finish than "
               f"one): {cap}")


def bench_mlp_batch(quick: bool) -> Row:
    import bench_mlp_batch

    n, T, repeat = (4, 0.2, 1) if quick else (32, 2.0, 3)
    r = bench_mlp_batch.measure(n=n, T=T, repeat=repeat)
    return Row(f"MLP learner: {n} seeds batched vs one seed (T={T:g} s, in process)", r["ratio"], "<= 3x",
               f"{n} seeds {r['batch_s']:.2f} s vs one seed {r['one_s']:.2f} s (learner set-up, prior fit "
               f"and {int(round(T / 0.005))} ticks); seed 0 bitwise equal to the solo run: {r['agree']}")


BENCHES = [bench_engine, bench_cli, bench_batch, bench_mcap, bench_sweep, bench_mlp_batch]


def machine() -> str:
    try:
        cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")), "")
    except OSError:
        cpu = platform.processor()
    return f"{platform.node()}: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.platform()}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Run the benchmark suite and print a table of ratios.")
    ap.add_argument("--quick", action="store_true", help="small sizes, for smoke tests")
    ap.add_argument("--out", default=None,
                    help="the Markdown table (default reports/benchmarks.md; with --quick "
                         "reports/benchmarks-quick.md, so a smoke test keeps the last full suite's table)")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = str(ROOT / "reports" / ("benchmarks-quick.md" if args.quick else "benchmarks.md"))
    # every process with Python's bytecode cache, as on a user's machine and as the baselines'
    # packages have it (bench_startup.py); a container may set PYTHONDONTWRITEBYTECODE
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    rows = []
    for bench in BENCHES:
        try:
            rows.append(bench(args.quick))
        except Exception as exc:  # one broken benchmark does not hide the others
            rows.append(Row(bench.__name__, None, ">= 0x", f"failed: {type(exc).__name__}: {exc}"))
        r = rows[-1]
        print(f"{r.name}: {'n/a' if r.ratio is None else f'{r.ratio:.2f}x'} (target {r.target}) {r.detail}", flush=True)
    lines = [
        "# wmr_exp benchmarks" + (" (quick mode)" if args.quick else ""),
        "",
        f"Machine: {machine()}",
        f"Date: {time.strftime('%Y-%m-%d %H:%M:%S %Z')}",
        "",
        "| benchmark | ratio | target | met | detail |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        ratio = "n/a" if r.ratio is None else f"{r.ratio:.2f}x"
        lines.append(f"| {r.name} | {ratio} | {r.target} | {r.met()} | {r.detail} |")
    table = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(table)
    print()
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())

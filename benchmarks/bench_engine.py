"""Engine vs a straightforward reference on the paper scenario (20 s, continuous mode, no files).

Reference: the plain-numpy right-hand side of :mod:`wmr_exp.reference` handed to
``scipy.integrate.solve_ivp`` (LSODA, rtol 1e-8, atol 1e-10).  Both run in this process; the
script checks that they agree (final pose within 1e-4, final weights within 1e-3) and prints
the speed ratio.  With ``--truth`` it also measures both against a tight Radau solution.

    python benchmarks/bench_engine.py [--repeat 3] [--truth]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hydra import compose, initialize_config_dir  # noqa: E402

import wmr_exp.schema  # noqa: E402,F401
from wmr_exp import closedloop as cl  # noqa: E402
from wmr_exp.app import CONF_DIR  # noqa: E402
from wmr_exp.engine import Scenario, simulate  # noqa: E402
from wmr_exp.reference import ReferenceLoop  # noqa: E402


def measure(overrides=(), repeat: int = 3, truth: bool = False) -> dict:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    sc = Scenario.from_config(cfg)
    simulate(sc)  # compile / load the cache outside the timing
    ref = ReferenceLoop(cfg)
    t_eng, t_ref = [], []
    # interleaved, as many of each (a best of more tries is biased low): a slow spell of a
    # shared machine then falls on both sides instead of on one side's whole block
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = simulate(sc)
        t_eng.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        _, _, y = ref.solve(sc.T, method="LSODA", rtol=1e-8, atol=1e-10)
        t_ref.append(time.perf_counter() - t0)
    last = res.signals[-1]
    pose_eng = last[cl.S_X:cl.S_X + 3]
    w_eng = np.r_[last[cl.S_WC:cl.S_WC + 3], last[cl.S_WA:cl.S_WA + 3]]
    pose_ref, w_ref = ref.pose(y), np.r_[ref.weights(y)]
    out = {
        "engine_s": min(t_eng),
        "reference_s": min(t_ref),
        "ratio": min(t_ref) / min(t_eng),
        "pose_diff": float(np.abs(pose_eng - pose_ref).max()),
        "weight_diff": float(np.abs(w_eng - w_ref).max()),
        "steps": res.steps,
    }
    out["agree"] = out["pose_diff"] <= 1e-4 and out["weight_diff"] <= 1e-3
    if truth:
        # scipy's difference Jacobian overflows harmlessly on the columns the loop ignores
        with np.errstate(over="ignore"):
            _, _, yt = ref.solve(sc.T, method="Radau", rtol=1e-11, atol=1e-13)
        wt = np.r_[ref.weights(yt)]
        out["engine_err_vs_radau"] = float(np.abs(w_eng - wt).max())
        out["reference_err_vs_radau"] = float(np.abs(w_ref - wt).max())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--truth", action="store_true", help="also compare both with a tight Radau solution")
    args = ap.parse_args(argv)
    r = measure(repeat=args.repeat, truth=args.truth)
    print(f"engine (Rodas4, compiled)      : {r['engine_s'] * 1e3:9.1f} ms  ({r['steps']} steps)")
    print(f"reference (solve_ivp LSODA 1e-8): {r['reference_s'] * 1e3:9.1f} ms")
    print(f"agreement: final pose {r['pose_diff']:.2e} (<= 1e-4), final weights {r['weight_diff']:.2e} (<= 1e-3)"
          f" -> {'ok' if r['agree'] else 'MISMATCH'}")
    if args.truth:
        print(f"error vs Radau(1e-11): engine {r['engine_err_vs_radau']:.2e}, reference {r['reference_err_vs_radau']:.2e}")
    print(f"speed ratio reference/engine: {r['ratio']:.1f}x (target >= 50x)")
    return 0 if r["agree"] else 1


if __name__ == "__main__":
    sys.exit(main())

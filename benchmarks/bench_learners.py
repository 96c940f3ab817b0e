"""Wall time of each learner on the paper scenario (20 s, disturbance=paper, no files), with
its convergence, against baselines measured in the same process:

  lqr (sampled)        the compiled sampled loop with the same number of ticks: the cost of
                       the tick-by-tick engine without any learner
  actor_critic         the paper's law (continuous, compiled)
  actor_critic_plus    the converging polynomial learner (continuous, compiled)
  mlp_actor_critic     the torch MLP learner (external Python tick loop, sampled)

Prints one line per learner: best-of-`repeat` wall time, ratio to the compiled sampled loop,
and the convergence metrics (wmr_exp/convergence.py); the MLP line also gives the time per
control tick.  ``--json PATH`` writes the table.

    python benchmarks/bench_learners.py [--repeat 1] [--T 20] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hydra import compose, initialize_config_dir  # noqa: E402

import wmr_exp.schema  # noqa: E402,F401
from wmr_exp.app import CONF_DIR  # noqa: E402
from wmr_exp.convergence import summarize  # noqa: E402
from wmr_exp.engine import Scenario, simulate  # noqa: E402

CASES = [
    ("lqr (sampled)", ["controller=lqr", "sim=sampled"]),
    ("actor_critic", ["controller=actor_critic"]),
    ("actor_critic_plus", ["controller=actor_critic_plus"]),
    ("mlp_actor_critic", ["controller=mlp_actor_critic"]),
]


def measure(overrides, repeat: int, T: float) -> dict:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["disturbance=paper", f"sim.T={T}", *overrides])
    sc = Scenario.from_config(cfg)
    if not getattr(sc.controller, "external", False):
        simulate(sc)  # compile / load the numba cache outside the timing
    best, res = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = simulate(sc)
        best = min(best, time.perf_counter() - t0)
    conv = summarize(res.frame(), sc.controller, res.learner)
    return {"wall": best, "status": res.status, "ticks": sc.n_samples, **conv}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--T", type=float, default=20.0)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    rows = {}
    for name, ov in CASES:
        rows[name] = measure(ov, a.repeat, a.T)
    base = rows["lqr (sampled)"]["wall"]
    print(f"paper scenario, T = {a.T:g} s, best of {a.repeat}")
    print(f"{'learner':20s} {'wall [s]':>9s} {'÷ sampled':>10s} {'W_err':>9s} {'V_err':>9s} "
          f"{'K_err':>9s} {'K_greedy':>9s} {'HJB res':>9s} {'t 5% [s]':>8s}")

    def fmt(v):
        return f"{v:9.2e}" if isinstance(v, float) else f"{'-':>9s}"

    for name, r in rows.items():
        t5 = r["t_W_5pct"]
        print(f"{name:20s} {r['wall']:9.3f} {r['wall'] / base:10.1f} {fmt(r['W_err'])} {fmt(r['V_err'])} "
              f"{fmt(r['K_err'])} {fmt(r['K_greedy_err'])} {fmt(r['hjb_residual'])} "
              f"{(f'{t5:8.2f}' if t5 is not None else '       -')}")
    m = rows["mlp_actor_critic"]
    print(f"mlp_actor_critic: {1e3 * m['wall'] / m['ticks']:.2f} ms per control tick ({m['ticks']} ticks)")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The MLP learner batched across seeds vs one seed, in this process (no files).

One seed: ``engine.simulate`` of ``controller=mlp_actor_critic`` (learner construction, prior
fit and the tick loop); batched: ``batch.simulate_batch`` of the same run for seeds 0..n-1 (one
lockstep tick loop, the members' networks as batched tensors on the machine's cores).  The
script checks that the batch's seed-0 member equals the solo run bit for bit and prints
batched time / one-seed time.

    python benchmarks/bench_mlp_batch.py [--n 32] [--T 2] [--repeat 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hydra import compose, initialize_config_dir  # noqa: E402

import wmr_exp.schema  # noqa: E402,F401
from wmr_exp.app import CONF_DIR  # noqa: E402
from wmr_exp.batch import simulate_batch  # noqa: E402
from wmr_exp.engine import Scenario, simulate  # noqa: E402


def _scenario(seed: int, T: float) -> Scenario:
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["controller=mlp_actor_critic", f"sim.T={T}", f"seed={seed}"])
    return Scenario.from_config(cfg)


def _timed(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def measure(n: int = 32, T: float = 2.0, repeat: int = 3) -> dict:
    scs = [_scenario(s, T) for s in range(n)]
    simulate(_scenario(0, 0.02))  # torch import and the compiled kernels outside the timing
    # one seed and the batch interleaved, best of `repeat` each: on a shared machine a slow
    # spell then hits both sides rather than one whole block
    one = many = float("inf")
    for _ in range(repeat):
        t, solo = _timed(lambda: simulate(scs[0]))
        one = min(one, t)
        t, batch = _timed(lambda: simulate_batch(scs))
        many = min(many, t)
    agree = batch[0].signals.tobytes() == solo.signals.tobytes() and all(
        batch[0].extra[k].tobytes() == solo.extra[k].tobytes() for k in solo.extra)
    return {"one_s": one, "batch_s": many, "ratio": many / one, "n": n, "T": T, "agree": agree,
            "ok": sum(r.ok for r in batch)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--T", type=float, default=2.0)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    r = measure(a.n, a.T, a.repeat)
    print(f"one seed {r['one_s']:.2f} s, {r['n']} seeds batched {r['batch_s']:.2f} s: {r['ratio']:.2f}x "
          f"(T = {r['T']:g} s; seed 0 bitwise equal: {r['agree']}; {r['ok']}/{r['n']} ok)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

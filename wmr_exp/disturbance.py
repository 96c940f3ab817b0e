"""Input disturbances τ_d(t): named, seeded, composable profiles.

Every profile compiles to rows of one table; τ_d(t) is the sum of all rows, so a sum of
profiles is just their rows stacked.  A row is
    [kind, a1, a2, omega, phase1, phase2, t_on, t_off]
and is active for t_on ≤ t < t_off.  Kinds:
    PAPER     τ1 = a1 sin(t + φ1) sin(ω t),  τ2 = a2 cos(t + φ2) sin(ω t)       (Eq. 36)
    CONSTANT  τ = (a1, a2)                                                      (bias, step, impulse)
    SINE      τ = (a1 sin(ω t + φ1), a2 sin(ω t + φ2))                          (random, fast)
Randomness (the ``random`` profile) is drawn in Python from the run's seed when the table is
built; evaluation is then deterministic and compiled.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

PAPER, CONSTANT, SINE = 0, 1, 2
ROW = 8

#: Names and one-line meaning of every profile (used by docs and error messages).
PROFILES = {
    "paper": "Eq. (36): 0.3 sin(t+0.5) sin(0.2t), 0.2 cos(t+0.4) sin(0.2t)",
    "none": "no disturbance",
    "step": "constant torque switched on at t_on",
    "bias": "constant torque for the whole run",
    "random": "band-limited random torque: a seeded sum of sinusoids below a cut-off frequency",
    "impulse": "short rectangular torque pulse at t_on of length width",
    "fast": "high-frequency sinusoid that violates Assumption 1 (slowly varying d)",
}


@njit
def evaluate(table, t):
    """τ_d(t) = sum over the table's active rows."""
    d1 = 0.0
    d2 = 0.0
    for i in range(table.shape[0]):
        row = table[i]
        if t < row[6] or t >= row[7]:
            continue
        kind = row[0]
        if kind == PAPER:
            s = math.sin(row[3] * t)
            d1 += row[1] * math.sin(t + row[4]) * s
            d2 += row[2] * math.cos(t + row[5]) * s
        elif kind == CONSTANT:
            d1 += row[1]
            d2 += row[2]
        else:
            d1 += row[1] * math.sin(row[3] * t + row[4])
            d2 += row[2] * math.sin(row[3] * t + row[5])
    return d1, d2


def _row(kind, a1=0.0, a2=0.0, omega=0.0, ph1=0.0, ph2=0.0, t_on=0.0, t_off=math.inf):
    return [float(kind), a1, a2, omega, ph1, ph2, t_on, t_off]


def build_table(cfg, seed: int) -> np.ndarray:
    """Rows for the profiles listed in ``cfg.profiles`` (a disturbance config node)."""
    rows: list[list[float]] = []
    for name in cfg.profiles:
        name = str(getattr(name, "name", name))
        if name == "none":
            continue
        if name == "paper":
            c = cfg.paper
            rows.append(_row(PAPER, c.scale * 0.3, c.scale * 0.2, 0.2, 0.5, 0.4))
        elif name == "bias":
            rows.append(_row(CONSTANT, *map(float, cfg.bias.amplitude)))
        elif name == "step":
            rows.append(_row(CONSTANT, *map(float, cfg.step.amplitude), t_on=cfg.step.t_on))
        elif name == "impulse":
            c = cfg.impulse
            rows.append(_row(CONSTANT, *map(float, c.amplitude), t_on=c.t_on, t_off=c.t_on + c.width))
        elif name == "fast":
            c = cfg.fast
            w = 2 * math.pi * c.frequency
            rows.append(_row(SINE, *map(float, c.amplitude), omega=w, ph2=math.pi / 2))
        elif name == "random":
            c = cfg.random
            # Independent stream per profile: the seed and a fixed tag, so adding other random
            # elements to a run never changes this signal.
            rng = np.random.default_rng([int(seed), 0xD157])
            freqs = rng.uniform(0.0, c.cutoff, size=c.n_modes) * 2 * math.pi
            phases = rng.uniform(0.0, 2 * math.pi, size=(c.n_modes, 2))
            # Scale so each channel's RMS equals the configured amplitude.
            k = math.sqrt(2.0 / c.n_modes)
            for f, (p1, p2) in zip(freqs, phases):
                rows.append(
                    _row(SINE, k * c.amplitude[0], k * c.amplitude[1], float(f), float(p1), float(p2))
                )
        else:  # guarded by the schema's enum; kept as a clear failure for programmatic use
            raise ValueError(f"disturbance.profiles: unknown profile {name!r}; allowed: {sorted(PROFILES)}")
    if not rows:
        rows.append(_row(CONSTANT, t_on=math.inf))  # a never-active row keeps the table non-empty
    return np.asarray(rows, dtype=float)

"""Input disturbances τ_d(t): named, seeded, composable profiles.

Every profile compiles to rows of one table; τ_d(t) is the sum of all rows, so a sum of
profiles is just their rows stacked.  A row is
    [kind, a1, a2, omega, phase1, phase2, t_on, t_off, carrier]
and is active for t_on ≤ t < t_off.  Kinds:
    PAPER     τ1 = a1 sin(ω_c t + φ1) sin(ω t),  τ2 = a2 cos(ω_c t + φ2) sin(ω t)   (Eq. 36)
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
ROW = 9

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
            d1 += row[1] * math.sin(row[8] * t + row[4]) * s
            d2 += row[2] * math.cos(row[8] * t + row[5]) * s
        elif kind == CONSTANT:
            d1 += row[1]
            d2 += row[2]
        else:
            d1 += row[1] * math.sin(row[3] * t + row[4])
            d2 += row[2] * math.sin(row[3] * t + row[5])
    return d1, d2


@njit
def rate(table, t):
    """dτ_d/dt at t (the active rows' derivatives; a row switching on or off is a breakpoint of
    the integrator, which never steps across one)."""
    d1 = 0.0
    d2 = 0.0
    for i in range(table.shape[0]):
        row = table[i]
        if t < row[6] or t >= row[7]:
            continue
        kind = row[0]
        om = row[3]
        if kind == PAPER:
            s, c = math.sin(om * t), math.cos(om * t)
            wc = row[8]
            a1, a2 = wc * t + row[4], wc * t + row[5]
            d1 += row[1] * (wc * math.cos(a1) * s + om * math.sin(a1) * c)
            d2 += row[2] * (-wc * math.sin(a2) * s + om * math.cos(a2) * c)
        elif kind != CONSTANT:
            d1 += row[1] * om * math.cos(om * t + row[4])
            d2 += row[2] * om * math.cos(om * t + row[5])
    return d1, d2


def _row(kind, a1=0.0, a2=0.0, omega=0.0, ph1=0.0, ph2=0.0, t_on=0.0, t_off=math.inf, carrier=0.0):
    return [float(kind), a1, a2, omega, ph1, ph2, t_on, t_off, carrier]


def never_row() -> np.ndarray:
    """A row that is never active (t_on = +inf): pads tables without changing τ_d."""
    return np.asarray(_row(CONSTANT, t_on=math.inf), dtype=float)


def _pair(key, v) -> tuple[float, float]:
    vals = [float(x) for x in v]
    if len(vals) != 2 or not all(math.isfinite(x) for x in vals):
        raise ValueError(f"{key}: needs two finite values (one per wheel) [N m]; got {list(v)!r}")
    return vals[0], vals[1]


def _window(key, c) -> tuple[float, float]:
    t_on = float(c.t_on)
    t_off = math.inf if getattr(c, "t_off", None) is None else float(c.t_off)
    if not (math.isfinite(t_on) and t_off > t_on):
        raise ValueError(f"{key}.t_off: the profile is active for t_on ≤ t < t_off and needs "
                         f"t_off > t_on (got t_on = {t_on!r}, t_off = {t_off!r}); allowed: t_off > t_on or null")
    return t_on, t_off


def _positive(key, v) -> float:
    v = float(v)
    if not (v > 0.0 and math.isfinite(v)):
        raise ValueError(f"{key}: must be positive (got {v!r}); allowed: > 0")
    return v


#: Tag of the random profile's generator stream (with the seed and the profile's position).
RANDOM_TAG = 0xD157


def build_table(cfg, seed: int) -> np.ndarray:
    """Rows for the profiles listed in ``cfg.profiles`` (a disturbance config node)."""
    rows: list[list[float]] = []
    n_random = 0
    for name in cfg.profiles:
        name = str(getattr(name, "name", name))
        if name == "none":
            continue
        if name == "paper":
            c = cfg.paper
            on, off = _window("disturbance.paper", c)
            rows.append(_row(PAPER, c.scale * 0.3, c.scale * 0.2, float(c.envelope), 0.5, 0.4, on, off,
                             carrier=float(c.carrier)))
        elif name == "bias":
            rows.append(_row(CONSTANT, *_pair("disturbance.bias.amplitude", cfg.bias.amplitude)))
        elif name == "step":
            on, off = _window("disturbance.step", cfg.step)
            rows.append(_row(CONSTANT, *_pair("disturbance.step.amplitude", cfg.step.amplitude), t_on=on, t_off=off))
        elif name == "impulse":
            c = cfg.impulse
            w = _positive("disturbance.impulse.width", c.width)
            if not float(c.t_on) + w > float(c.t_on):  # the pulse would end where it starts
                raise ValueError(f"disturbance.impulse.width: {w!r} is lost in t_on + width at t_on = "
                                 f"{float(c.t_on)!r}, so the pulse would never act; allowed: a width above "
                                 f"{math.ulp(float(c.t_on)):.3g} s")
            rows.append(_row(CONSTANT, *_pair("disturbance.impulse.amplitude", c.amplitude), t_on=float(c.t_on),
                             t_off=float(c.t_on) + w))
        elif name == "fast":
            c = cfg.fast
            w = 2 * math.pi * _positive("disturbance.fast.frequency", c.frequency)
            on, off = _window("disturbance.fast", c)
            rows.append(_row(SINE, *_pair("disturbance.fast.amplitude", c.amplitude), omega=w, ph2=math.pi / 2,
                             t_on=on, t_off=off))
        elif name == "random":
            c = cfg.random
            cutoff = _positive("disturbance.random.cutoff", c.cutoff)
            if int(c.n_modes) < 1:
                raise ValueError(f"disturbance.random.n_modes: needs at least one mode (got {c.n_modes}); allowed: ≥ 1")
            a1, a2 = _pair("disturbance.random.amplitude", c.amplitude)
            on, off = _window("disturbance.random", c)
            # Independent stream per profile: the seed and a fixed tag (and, for a repeated
            # entry, its position), so adding other random elements never changes this signal.
            key = [int(seed), RANDOM_TAG] + ([n_random] if n_random else [])
            n_random += 1
            rng = np.random.default_rng(key)
            freqs = rng.uniform(0.0, cutoff, size=c.n_modes) * 2 * math.pi
            phases = rng.uniform(0.0, 2 * math.pi, size=(c.n_modes, 2))
            # Scale so each channel's RMS equals the configured amplitude.
            k = math.sqrt(2.0 / c.n_modes)
            for f, (p1, p2) in zip(freqs, phases):
                rows.append(_row(SINE, k * a1, k * a2, float(f), float(p1), float(p2), on, off))
        else:  # guarded by the schema's enum; kept as a clear failure for programmatic use
            raise ValueError(f"disturbance.profiles: unknown profile {name!r}; allowed: {sorted(PROFILES)}")
    if not rows:
        rows.append(list(never_row()))  # a never-active row keeps the table non-empty
    return np.asarray(rows, dtype=float)

"""Range and consistency checks of a composed config, run before anything is written.

The structured configs (:mod:`schema`) already enforce types, keys and option names at compose
time; this module checks what a type cannot say: ranges (positive mass, gains, horizon...), list
shapes, symmetric positive-definite weights, and consistency between values (the horizon is a
whole number of output periods, the reference keeps ``v_r > 0``, the divergence bound lies above
the initial state...).  Every problem is one line naming the key, the bad value and what is
allowed.  The observer gain condition of Theorem 2 (λmin(Ξ) > 0.5) is a warning: the run is
legitimate, only the paper's guarantee does not cover it.

Use on its own::

    from wmr_exp.validate import validate
    warnings = validate(cfg)           # raises ConfigError (a ValueError) on the first error

or from the shell, to check a config without running it (exit status 2 on an error)::

    python -m wmr_exp.validate controller=pd controller.kp=[5,-1]

This module imports no compiled code (numba) until every simpler check has passed (the last
checks need the signal count, the plant's input gain and the scenario builder), so a typo fails
fast.
"""

from __future__ import annotations

import dataclasses
import difflib
import logging
import contextvars
import math
import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf, ValueNode, open_dict

log = logging.getLogger("wmr_exp")

_MISSING = object()


class ConfigError(ValueError):
    """A config value outside what the pipeline accepts (one line: key, value, allowed)."""

    def __init__(self, key: str, value, allowed: str, message: str | None = None):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(message or f"{key} = {_fmt(value)} is not allowed; allowed: {allowed}")


_UNKNOWN = object()  # the value of an unknown key


@dataclass(frozen=True)
class Problem:
    key: str
    value: object
    allowed: str
    error: bool = True  # False: a warning
    note: str = ""
    text: str = ""  # a complete message (from a model-side check)

    @property
    def message(self) -> str:
        if self.text:
            return self.text
        if self.value is _UNKNOWN:
            return f"{self.key}: unknown key{self.note}; allowed: {self.allowed}"
        if self.error:
            return f"{self.key} = {_fmt(self.value)} is not allowed; allowed: {self.allowed}"
        return f"{self.key} = {_fmt(self.value)}: {self.allowed}"

    def exception(self) -> ConfigError:
        return ConfigError(self.key, self.value, self.allowed, self.message)


def _fmt(v) -> str:
    if isinstance(v, (DictConfig, ListConfig)):
        v = OmegaConf.to_container(v, resolve=False)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(getattr(v, "value", v))


# ---- value checks: each is (predicate, text of what is allowed) -----------------------------------
def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


@dataclass(frozen=True)
class Check:
    ok: Callable[[object], bool]
    allowed: str


def gt(lo: float) -> Check:
    return Check(lambda v: _num(v) and v > lo, f"a finite number > {lo:g}")


def ge(lo: float) -> Check:
    return Check(lambda v: _num(v) and v >= lo, f"a finite number ≥ {lo:g}")


def int_ge(lo: int) -> Check:
    return Check(lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= lo, f"an integer ≥ {lo}")


def int_in(lo: int, hi: int) -> Check:
    return Check(lambda v: isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi,
                 f"an integer in [{lo}, {hi}]")


def interval(lo: float, hi: float) -> Check:
    """lo < v < hi."""
    return Check(lambda v: _num(v) and lo < v < hi, f"a number in ({lo:g}, {hi:g})")


FINITE = Check(_num, "a finite number")


def vec(n: int, elem: Check = FINITE) -> Check:
    def ok(v):
        return isinstance(v, (list, tuple, ListConfig)) and len(v) == n and all(elem.ok(x) for x in v)

    return Check(ok, f"a list of {n} entries, each {elem.allowed}")


def optional(c: Check, none_means: str) -> Check:
    return Check(lambda v: v is None or c.ok(v), f"null ({none_means}) or {c.allowed}")


def spd(n: int) -> Check:
    def ok(v):
        try:
            if any(isinstance(x, (str, bool)) for row in v for x in row):
                return False
            a = np.array([[float(x) for x in row] for row in v], dtype=float)
        except (TypeError, ValueError):
            return False
        if a.shape != (n, n) or not np.all(np.isfinite(a)):
            return False
        if not np.allclose(a, a.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(a).max()))):
            return False
        lam = np.linalg.eigvalsh(a)
        return bool(lam.min() > 1e-12 * lam.max() > 0.0)

    return Check(ok, f"a symmetric positive-definite {n}×{n} matrix [[a, b], [b, c]] (a > 0, ac > b², "
                     "condition number < 1e12)")


NAME = Check(lambda v: isinstance(v, str) and re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,99}", v) is not None,
             "a name of at most 100 letters, digits and _ . + - (it names the run directory)")

# ---- the ranges of every value ----------------------------------------------------------------------
# A key absent from the composed config (e.g. controller.kc under controller=pd) is skipped.
RULES: dict[str, Check] = {
    # below 2^53: the sensor-noise stream's key is the seed mapped one to one onto [0, 2^53)
    # (noise.key_for_seed), and torch and numpy take it as well
    "seed": int_in(0, 2**53 - 1),
    # plant (Table 1)
    "plant.name": NAME,
    "plant.m": gt(0), "plant.I": gt(0), "plant.b": gt(0), "plant.r": gt(0),
    "plant.tau_max": optional(gt(0), "no torque limit"),
    "plant.mismatch.m": gt(0), "plant.mismatch.I": gt(0), "plant.mismatch.b": gt(0), "plant.mismatch.r": gt(0),
    "plant.noise.pose": ge(0), "plant.noise.velocity": ge(0),
    "plant.baumgarte": ge(0), "plant.payload.m": gt(0), "plant.payload.I": gt(0),
    # disturbance
    "disturbance.name": NAME,
    "disturbance.paper.scale": FINITE, "disturbance.paper.carrier": FINITE, "disturbance.paper.envelope": FINITE,
    "disturbance.paper.t_on": ge(0), "disturbance.paper.t_off": optional(ge(0), "never switched off"),
    "disturbance.bias.amplitude": vec(2),
    "disturbance.step.amplitude": vec(2), "disturbance.step.t_on": ge(0),
    "disturbance.step.t_off": optional(ge(0), "stays on"),
    "disturbance.random.amplitude": vec(2, ge(0)), "disturbance.random.cutoff": gt(0),
    "disturbance.random.t_on": ge(0), "disturbance.random.t_off": optional(ge(0), "never switched off"),
    "disturbance.fast.t_on": ge(0), "disturbance.fast.t_off": optional(ge(0), "never switched off"),
    # each mode is a row the right-hand side sums at every evaluation
    "disturbance.random.n_modes": Check(lambda v: isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 1024,
                                        "an integer in [1, 1024]"),
    "disturbance.impulse.amplitude": vec(2), "disturbance.impulse.t_on": ge(0), "disturbance.impulse.width": gt(0),
    "disturbance.fast.amplitude": vec(2), "disturbance.fast.frequency": gt(0),
    # trajectory (v_r(t) > 0 for the kinematic law (15): trajectory.validate, via the scenario)
    "trajectory.v_r": FINITE, "trajectory.w_r": FINITE, "trajectory.q_d0": vec(3),
    "trajectory.size": gt(0), "trajectory.period": gt(0),
    "trajectory.amplitude": FINITE, "trajectory.omega": ge(0),
    "trajectory.a_v": FINITE, "trajectory.omega_v": ge(0), "trajectory.a_w": FINITE, "trajectory.omega_w": ge(0),
    # every hierarchical controller: kinematic law (15) needs c1..c3 > 0 (V̇1 of (17) ≤ 0),
    # the observer (18) a positive Ξ, the cost (27) Q, R ≻ 0
    "controller.name": NAME,
    "controller.c1": gt(0), "controller.c2": gt(0), "controller.c3": gt(0),
    "controller.xi": vec(2, gt(0)),
    "controller.t_explore": ge(0),
    "controller.Q": spd(2), "controller.R": spd(2),
    # actor-critic (32)-(35)
    "controller.kc": gt(0), "controller.ka1": gt(0), "controller.ka2": gt(0),
    "controller.sigma": gt(0), "controller.kappa": gt(0),
    "controller.Wc0": vec(3), "controller.Wa0": optional(vec(3), "Ŵa(0) = Ŵc(0)"),
    "controller.forgetting": ge(0), "controller.gamma_max": gt(0), "controller.reset_below": ge(0),
    "controller.extrapolation.n": int_in(0, 4096),  # the polynomial learner's grid: n ≤ 11 (controllers.py)
    # a half-width (polynomial grid) or one per error (MLP sampling box); from 1e-6 up: a box
    # of 1e-300 made the value error's grid 0/0 (the squares underflow)
    "controller.extrapolation.extent": Check(lambda v: ge(1e-6).ok(v) or vec(2, ge(1e-6)).ok(v),
                                             "a finite number ≥ 1e-06 or a list of 2 such numbers"),
    "controller.extrapolation.gain": ge(0), "controller.extrapolation.follow": ge(0),
    # MLP actor-critic (mlp.py); the upper bounds keep a run within one machine's memory and
    # time (16 layers of 1024 with 4096 states: ~0.5 GB of activations a step)
    "controller.critic.depth": int_in(1, 16), "controller.critic.width": int_in(1, 1024),
    "controller.critic.features": int_in(1, 1024), "controller.actor.depth": int_in(1, 16),
    "controller.actor.width": int_in(1, 1024), "controller.lr_critic": gt(0), "controller.lr_actor": gt(0),
    "controller.lr_halving": ge(0), "controller.lr_warmup": ge(0), "controller.updates": int_in(1, 100),
    # the prior V = w1 e_v² + w2 e_v e_w + w3 e_w² warm-starts the critic and, through its greedy
    # policy, the actor: only a positive-definite one gives a stabilizing initial policy
    "controller.prior": optional(Check(lambda v: vec(3).ok(v) and v[0] > 0 and v[2] > 0 and 4 * v[0] * v[2] > v[1] ** 2,
                                       "weights [w1, w2, w3] of a positive-definite prior w1 e_v² + w2 e_v e_w + "
                                       "w3 e_w² (w1 > 0, w3 > 0, w2² < 4 w1 w3: its greedy policy stabilizes)"),
                                 "seeded random initial weights"),
    "controller.prior_steps": int_in(0, 100_000),
    # PD baseline
    "controller.kp": vec(2, ge(0)), "controller.kd": vec(2, ge(0)), "controller.t_filter": gt(0),
    # simulation
    "sim.T": gt(0), "sim.dt": gt(0),
    "sim.rtol": Check(lambda v: _num(v) and 1e-13 <= v < 1, "a number in [1e-13, 1)"),
    "sim.atol": gt(0), "sim.h_min": gt(0), "sim.max_steps": int_in(1, 2**62), "sim.bound": gt(0),
    "sim.q0": vec(3), "sim.q0_spread": Check(lambda v: vec(3, ge(0)).ok(v) and float(v[2]) <= math.pi,
                                                  "a list of 3 entries, each a finite number ≥ 0, the heading's "
                                                  "(the third, rad) at most π"), "sim.eta0": vec(2),
    # logging (signals.mcap)
    "logging.decimation": int_in(1, 2**31),
    "logging.progress": ge(0),
    "resume": Check(lambda v: isinstance(v, bool), "true or false"),
    "logging.chunk": gt(0),
    "logging.scene_period": Check(lambda v: _num(v) and 0 < v <= 1e9, "a number in (0, 1e9]"),
    "logging.path_points": int_in(2, 10**6),
    "logging.zstd_level": Check(lambda v: isinstance(v, int) and not isinstance(v, bool) and -7 <= v <= 22,
                                "an integer in [-7, 22]"),
}

#: A run holds its signals about this many times (the array, the DataFrame, the parquet buffer);
#: together they may take at most MEMORY_SHARE of the machine's memory.
COPIES, MEMORY_SHARE = 3, 0.5


def allowed(key: str) -> str | None:
    """What a key of RULES takes, with what it means (None for a key without a rule)."""
    check = RULES.get(key)
    if check is None:
        return None
    return check.allowed + (f" ({MEANING[key]})" if key in MEANING else "")


#: What a key means, appended to its message.
MEANING = {
    "plant.m": "mass m [kg]", "plant.I": "inertia I [kg m²]", "plant.b": "half-track b [m]",
    "plant.r": "wheel radius r [m]", "plant.tau_max": "wheel torque limit [N m]",
    "controller.c1": "kinematic gain of (15)", "controller.c2": "kinematic gain of (15)",
    "controller.c3": "kinematic gain of (15)", "controller.xi": "observer gains, Ξ = diag(xi)",
    "controller.Q": "state weight of the cost (27)", "controller.R": "input weight of the cost (27)",
    "controller.kc": "critic gain of (33)", "controller.ka1": "actor gain of (33)",
    "controller.ka2": "actor gain of (33)", "controller.sigma": "normalization of (33)",
    "controller.kappa": "Γ(0) = κ I", "controller.kp": "PD proportional gains [1/s]",
    "controller.kd": "PD derivative gains", "controller.t_filter": "PD derivative filter [s]",
    "sim.T": "horizon [s]", "sim.dt": "output and control period [s]", "sim.rtol": "Rodas4 relative tolerance",
    "sim.atol": "Rodas4 absolute tolerance", "sim.h_min": "smallest integrator step [s]",
    "sim.bound": "divergence bound on |state|", "sim.q0": "initial pose [x, y, θ]",
    "sim.q0_spread": "half-widths [m, m, rad] of the seeded initial-pose perturbation",
    "sim.eta0": "initial velocity [v, w]", "trajectory.q_d0": "initial reference pose [x, y, θ]",
    "seed": "seeds every random choice", "logging.decimation": "log every n-th sample",
    "logging.chunk": "simulated seconds per MCAP chunk [s]", "logging.scene_period": "3D scene update period [s]",
    "logging.path_points": "points per drawn path", "logging.zstd_level": "zstd compression level",
    "logging.progress": "seconds between progress lines (0: none)",
    "resume": "skip a complete run directory",
}


#: (config, {dotted key: resolved value} of its leaves) of the config `problems` is checking:
#: ~100 key lookups by OmegaConf.select cost ~2.5 ms a job, a dict ~0.1 ms
_LEAVES: contextvars.ContextVar = contextvars.ContextVar("leaves", default=None)


def _flat(node, prefix: str, out: dict) -> dict:
    for k, v in node.items():
        if isinstance(v, dict):
            _flat(v, f"{prefix}{k}.", out)
        else:
            out[f"{prefix}{k}"] = _MISSING if v == "???" else v
    return out


def _get(cfg, key):
    leaves = _LEAVES.get()
    if leaves is not None and leaves[0] is cfg and key in leaves[1]:
        return leaves[1][key]
    return OmegaConf.select(cfg, key, default=_MISSING, throw_on_missing=False)


def _plain(v):
    if isinstance(v, (DictConfig, ListConfig)):
        return OmegaConf.to_container(v, resolve=True)
    return getattr(v, "value", v)


def _leaves(node, prefix=""):
    """(dotted key, value) of every leaf of a config node."""
    if isinstance(node, DictConfig):
        for k in node.keys():
            yield from _leaves(node._get_node(k), f"{prefix}{k}.")
    elif isinstance(node, ListConfig) and node._is_none():  # an Optional list set to null
        yield prefix[:-1], None
    elif isinstance(node, ListConfig) and any(isinstance(x, (DictConfig, ListConfig)) for x in node._iter_ex(resolve=False)):
        yield prefix[:-1], node
    else:
        yield prefix[:-1], node._value() if hasattr(node, "_value") else node


def _non_finite(v) -> bool:
    """v (a leaf: a number, or a list of them, nested or not) holds a NaN or an infinity."""
    v = _plain(v)
    if isinstance(v, ValueNode):  # entries of an untyped list
        v = v._value()
    if isinstance(v, (list, tuple)):
        return any(_non_finite(x) for x in v)
    if isinstance(v, dict):  # a mapping inside a list
        return any(_non_finite(x) for x in v.values())
    return isinstance(v, float) and not math.isfinite(v)


def _raw(cfg, key: str):
    """The unresolved value at a dotted key (e.g. the text of a broken interpolation)."""
    node = cfg
    try:
        for part in re.split(r"\.|\[(\d+)\]", key):
            if part:
                node = node._get_node(int(part) if part.isdigit() else part)
        return node._value()
    except Exception:
        return "?"


def fields_of(object_type) -> list[str] | None:
    """The keys a schema node allows (None if ``object_type`` is not one of ours)."""
    from . import schema

    cls = getattr(schema, object_type, None) if isinstance(object_type, str) else object_type
    if cls is None or not dataclasses.is_dataclass(cls) or getattr(cls, "__module__", "") != schema.__name__:
        return None
    return sorted(f.name for f in dataclasses.fields(cls) if f.name != "defaults")


def unknown_key(full_key: str, object_type) -> Problem:
    """An unknown key, with the allowed keys and the closest one."""
    parent, _, key = full_key.rpartition(".")
    fields = fields_of(object_type) or []
    if key in fields:  # the schema's own key, removed from the config (~seed): not a typo
        return Problem(full_key, "???", f"a value ({full_key}=...)", text=f"{full_key} has no value; a value ({full_key}=...)")
    close = difflib.get_close_matches(key, fields, n=1)
    hint = f" (did you mean {parent + '.' if parent else ''}{close[0]}?)" if close else ""
    if not fields:  # a free mapping (vars): its keys are added, as Hydra adds a key
        return Problem(full_key, _UNKNOWN, f"a key added with +{full_key}=VALUE ({parent or 'the config'} has no "
                                           f"key '{key}' to set)")
    return Problem(full_key, _UNKNOWN, ", ".join(fields), note=hint)


def _unknown_keys(cfg, prefix: str = "") -> list[Problem]:
    """Keys added with ``+key=value`` that no schema declares (they would be silently ignored)."""
    out: list[Problem] = []
    if not isinstance(cfg, DictConfig):
        return out
    fields = fields_of(cfg._metadata.object_type)
    for k in cfg.keys():
        full = f"{prefix}{k}"
        if not prefix and k == "hydra":  # a config as Hydra's launchers hold it
            continue
        if fields is not None and k not in fields:
            out.append(unknown_key(full, cfg._metadata.object_type))
            continue
        child = cfg._get_node(k)
        if isinstance(child, DictConfig):
            out.extend(_unknown_keys(child, f"{full}."))
    return out


# ---- consistency checks -----------------------------------------------------------------------------
def _sim_grid(cfg, out: list[Problem]) -> None:
    T, dt = _get(cfg, "sim.T"), _get(cfg, "sim.dt")
    if not (gt(0).ok(T) and gt(0).ok(dt)):
        return
    if dt > T:
        out.append(Problem("sim.dt", dt, f"a step ≤ sim.T = {T:g}"))
        return
    # engine.Scenario.n_samples = round(T/dt) + 1 samples at t_k = k dt: the grid ends at T only
    # if T is a whole number of steps.
    ratio = T / dt
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
        k = max(1, round(ratio))
        out.append(Problem("sim.T", T, f"a whole multiple of sim.dt = {dt:g} (e.g. {k * dt:.10g}), "
                                       "so that the output grid ends at T"))
        return
    h_min = _get(cfg, "sim.h_min")
    if gt(0).ok(h_min) and h_min >= dt:
        out.append(Problem("sim.h_min", h_min, f"a number in (0, sim.dt = {dt:g})"))


def _physical_memory() -> float:
    try:
        import os

        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8.0 * 2**30


def _disturbance(cfg, out: list[Problem]) -> None:
    """A disturbance named after one profile must be that profile (the name labels every table)."""
    name = str(_plain(_get(cfg, "disturbance.name")))
    profiles = _get(cfg, "disturbance.profiles")
    if profiles is _MISSING:
        return
    profiles = [str(_plain(p)) for p in profiles]
    from .schema import Profile

    if name in Profile.__members__ and profiles != [name]:
        out.append(Problem("disturbance.profiles", profiles,
                           f"[{name}] for disturbance={name} (use disturbance=sum to combine profiles)"))
    elif not profiles:
        out.append(Problem("disturbance.profiles", profiles, "at least one profile (disturbance=none for none)"))
    T = _get(cfg, "sim.T")
    for p in dict.fromkeys(profiles):  # a profile switched on at or after the end: a run without it
        key = f"disturbance.{p}.t_on"
        t_on = _get(cfg, key)
        if _num(t_on) and _num(T) and t_on >= T:
            out.append(Problem(key, t_on, "", error=False,
                               text=f"{key} = {t_on:g} s is not before sim.T = {T:g} s: the {p} profile never "
                                    f"acts in this run"))
    _step_budget(cfg, profiles, out)


#: the fewest integrator steps a period of the disturbance can take (error control needs more)
STEPS_PER_PERIOD = 4


def _step_budget(cfg, profiles: list[str], out: list[Problem]) -> None:
    """A disturbance whose periods need more integrator steps than sim.max_steps allows over
    the time it acts can only end in divergence, after minutes (1e12 Hz took 220 s for a 0.2 s
    run): refuse it."""
    T, budget = _get(cfg, "sim.T"), _get(cfg, "sim.max_steps")
    if not (_num(T) and T > 0 and isinstance(budget, int) and budget > 0) or any(p.key == "sim.T" for p in out):
        return
    checks = {"paper": ("disturbance.paper.carrier", 1 / (2 * math.pi)), "fast": ("disturbance.fast.frequency", 1.0),
              "random": ("disturbance.random.cutoff", 1.0)}
    for name in dict.fromkeys(profiles):
        if name not in checks:
            continue
        key, to_hz = checks[name]
        f, t_on, t_off = _get(cfg, key), _get(cfg, f"disturbance.{name}.t_on"), _get(cfg, f"disturbance.{name}.t_off")
        if name == "paper":  # a product of two sines: its highest frequency is the sum
            f = f + _get(cfg, "disturbance.paper.envelope") if _num(f) and _num(_get(cfg, "disturbance.paper.envelope")) else f
        if not (_num(f) and _num(t_on)):
            continue
        active = min(T, t_off if _num(t_off) else T) - max(0.0, t_on)
        need = STEPS_PER_PERIOD * abs(f) * to_hz * active
        if active > 0 and need > budget:
            allowed = budget / (STEPS_PER_PERIOD * to_hz * active) - (f - _get(cfg, key))  # paper: less the envelope
            if allowed <= 0:  # the envelope alone needs too many steps: the horizon is the fault
                longest = budget / (STEPS_PER_PERIOD * abs(f) * to_hz) + max(0.0, t_on)
                out.append(Problem("sim.T", T, f"at most {longest:.6g} s with disturbance {name} (its periods need at "
                                               f"least {STEPS_PER_PERIOD} integrator steps each, {need:.3g} over the "
                                               f"{active:g} s it acts, above sim.max_steps = {budget})"))
                return
            out.append(Problem(key, _get(cfg, key),
                               f"at most {allowed:.3g}{' rad/s' if name == 'paper' else ' Hz'} for sim.T = {T:g} s: "
                               f"its periods need at least {STEPS_PER_PERIOD} integrator steps each, {need:.3g} over "
                               f"the {active:g} s it acts, above sim.max_steps = {budget}"))


def _kind(cfg, out: list[Problem]) -> None:
    """The law is the controller option's (its schema's kind): another kind would run a different
    law under this option's name, with keys that law does not have."""
    node = cfg.get("controller") if hasattr(cfg, "get") else None
    kind = _get(cfg, "controller.kind")
    schema = OmegaConf.get_type(node) if isinstance(node, DictConfig) else None
    if kind is _MISSING or schema is None or not dataclasses.is_dataclass(schema):
        return
    own = {f.name: f.default for f in dataclasses.fields(schema)}.get("kind")
    if own is None or own is dataclasses.MISSING or _plain(own) == "???" or _plain(kind) == _plain(own):
        return
    out.append(Problem("controller.kind", _plain(kind),
                       f"{_plain(own)}, the law of this controller's schema ({schema.__name__}); another law is "
                       f"another option (controller=...)"))


def _learner(cfg, out: list[Problem]) -> None:
    kappa, reset = _get(cfg, "controller.kappa"), _get(cfg, "controller.reset_below")
    if _num(kappa) and _num(reset) and kappa > 0 and reset >= kappa:
        out.append(Problem("controller.reset_below", reset,
                           f"a number in [0, controller.kappa = {kappa:g}) (Γ would be reset at every step)"))


def _bound(cfg, out: list[Problem]) -> None:
    """The divergence bound must lie above the initial state, or a run 'diverges' at t = 0."""
    bound = _get(cfg, "sim.bound")
    if not gt(0).ok(bound):
        return
    initial = {}
    for key in ("sim.q0", "sim.eta0", "trajectory.q_d0", "controller.Wc0", "controller.Wa0"):
        v = _get(cfg, key)
        if v is not _MISSING and v is not None and vec(len(v)).ok(v):
            initial[key] = max(abs(float(x)) for x in v)
    spread = _get(cfg, "sim.q0_spread")
    if "sim.q0" in initial and spread is not _MISSING and vec(3, ge(0)).ok(spread):
        q0 = _get(cfg, "sim.q0")  # the farthest pose the perturbation may draw
        if any(float(d) > 0 for d in spread):
            del initial["sim.q0"]
            initial["sim.q0 + sim.q0_spread"] = max(abs(float(x)) + float(d) for x, d in zip(q0, spread))
    kappa = _get(cfg, "controller.kappa")
    if _num(kappa):
        initial["controller.kappa"] = abs(kappa)
    # the observer's state starts at ζ(0) = −Ξ η(0) (controllers.Hierarchical.init_state)
    xi, eta0 = _get(cfg, "controller.xi"), _get(cfg, "sim.eta0")
    if _get(cfg, "controller.observer") is True and vec(2).ok(xi) and vec(2).ok(eta0):
        initial["controller.xi × sim.eta0 (the observer's ζ(0))"] = max(
            abs(float(x) * float(e)) for x, e in zip(xi, eta0))
    if initial:
        key, top = max(initial.items(), key=lambda kv: kv[1])
        if top > bound:  # as the engine: a state diverges when |x| > sim.bound
            out.append(Problem("sim.bound", bound, f"a number ≥ every initial |state| (here {top:g}, from {key})"))


def _signals(cfg, out: list[Problem]) -> None:
    """A run without timeseries.parquet and signals.mcap keeps no signals: the report, which
    draws them, skips it (its indices are still in metrics.csv and the sweep table)."""
    if _get(cfg, "logging.timeseries") is False and _get(cfg, "logging.mcap") is False:
        out.append(Problem("logging.timeseries", False, "", error=False,
                           text="logging.timeseries and logging.mcap are both false: the run keeps no signals, so "
                                "python -m wmr_exp.report skips it (its indices are in metrics.csv and the sweep table)"))


def _theorem2(cfg, out: list[Problem]) -> None:
    """Theorem 2: the estimation error of the DO (18) is UUB if λmin(Ξ) > 0.5 (Eq. 21)."""
    xi, observer = _get(cfg, "controller.xi"), _get(cfg, "controller.observer")
    if observer is True and vec(2, gt(0)).ok(xi) and min(xi) <= 0.5:
        out.append(Problem("controller.xi", xi, f"λmin(Ξ) = {min(xi):g} ≤ 0.5 violates the observer gain "
                                                 "condition of Theorem 2 (λmin(Ξ) > 0.5): the disturbance "
                                                 "estimate is not guaranteed to converge", error=False))


#: the trajectory keys each shape reads (trajectory.Trajectory); q_d0 and name: every shape
SHAPE_KEYS = {"circle": ("v_r", "w_r"), "line": ("v_r", "w_r"), "figure8": ("size", "period"),
              "sinusoid": ("v_r", "w_r", "amplitude", "omega"),
              "varying": ("v_r", "w_r", "a_v", "omega_v", "a_w", "omega_w")}


def _idle_sections(cfg) -> list[tuple[str, str]]:
    """(key, why it has no effect in this config): the sections and keys the chosen options do
    not read (a profile not in ``disturbance.profiles``, another shape's parameters, the
    observer's gain without the observer, ...)."""
    from .schema import Profile

    idle = []
    profiles = _get(cfg, "disturbance.profiles")
    if isinstance(profiles, list):
        listed = [str(_plain(p)) for p in profiles]
        for p in Profile.__members__:
            if p != "none" and p not in listed:
                idle.append((f"disturbance.{p}", f"disturbance.profiles = [{', '.join(listed)}] does not include {p}"))
    shape = _plain(_get(cfg, "trajectory.name"))
    if shape in SHAPE_KEYS:
        for key in dict.fromkeys(k for keys in SHAPE_KEYS.values() for k in keys):
            if key not in SHAPE_KEYS[shape]:
                idle.append((f"trajectory.{key}", f"trajectory.name = {shape} does not use it"))
    for key, switch in (("controller.xi", "controller.observer"), ("controller.t_explore", "controller.exploration")):
        if _get(cfg, switch) is False:
            idle.append((key, f"{switch} is false"))
    if _get(cfg, "controller.forgetting") == 0:
        idle.append(("controller.gamma_max", "controller.forgetting is 0 (Γ_max bounds the forgetting)"))
    if _get(cfg, "controller.extrapolation.n") == 0 and _plain(_get(cfg, "controller.kind")) == "actor_critic":
        for key in ("extent", "gain"):  # the MLP learner's extent bounds its prior fit and V_err grid too
            idle.append((f"controller.extrapolation.{key}", "controller.extrapolation.n is 0"))
    if _plain(_get(cfg, "plant.model")) not in ("lagrangian", _MISSING):
        idle.append(("plant.baumgarte", f"plant.model = {_plain(_get(cfg, 'plant.model'))} (it is the lagrangian "
                                        f"model's)"))
    return idle


def option_chain(group: str, option: str, dirs: list[Path], depth: int = 0) -> tuple[type | None, dict] | None:
    """(the schema, the values its YAML files set) of a group's option, following its defaults
    list (``- pd``, ``- /schema/pd@_here_``) through ``dirs`` (later ones first, as Hydra's
    search path has them); None where that cannot be told (a missing file, another kind of entry)."""
    import yaml

    from . import schema

    found = [path for d in reversed(dirs) if (path := Path(d) / group / f"{option}.yaml").is_file()]
    if not found or depth > 8:
        return None
    try:
        text = yaml.safe_load(found[0].read_text()) or {}
    except (OSError, yaml.YAMLError):
        return None
    if not isinstance(text, dict):
        return None
    cls, values = None, {}
    for entry in text.get("defaults") or []:
        if entry == "_self_":
            continue
        m = re.fullmatch(r"/schema/(\w+)@_here_", str(entry))
        if m and m.group(1) in schema.SCHEMAS:
            cls = schema.SCHEMAS[m.group(1)]
        elif isinstance(entry, str) and re.fullmatch(r"\w+", entry):
            base = option_chain(group, entry, dirs, depth + 1)
            if base is None:
                return None
            cls, values = base[0] or cls, {**values, **base[1]}
        else:
            return None
    return cls, {**values, **{k: v for k, v in text.items() if k != "defaults"}}


_DEFAULTS: dict = {}  # schema class, or (schema, group, option, dirs) -> {dotted key: default} of its leaves


def _defaults(cfg, group: str, option: str | None = None) -> dict | None:
    """The values a group's node has before any override, by dotted key below it: its schema's
    defaults, and those the chosen ``option``'s files set where Hydra's choices are known (an
    option's own setting is not the user's); None for a plain config (a saved config.yaml)."""
    node = cfg.get(group) if hasattr(cfg, "get") else None
    schema = OmegaConf.get_type(node) if isinstance(node, DictConfig) else None
    if schema is None or not dataclasses.is_dataclass(schema):
        return None
    if schema not in _DEFAULTS:
        _DEFAULTS[schema] = _flat(OmegaConf.to_container(OmegaConf.structured(schema), resolve=True), "", {})
    if option is None:
        return _DEFAULTS[schema]
    key = (schema, group, option, tuple(str(d) for d in _search_dirs()))
    if key not in _DEFAULTS:
        chain = option_chain(group, option, [Path(d) for d in key[3]])
        try:
            merged = OmegaConf.merge(OmegaConf.structured(schema), chain[1]) if chain is not None else None
            _DEFAULTS[key] = _flat(OmegaConf.to_container(merged, resolve=True), "", {}) if merged is not None else None
        except Exception:  # noqa: BLE001  (an interpolation into the rest of the config)
            _DEFAULTS[key] = None
    return _DEFAULTS[key] if _DEFAULTS[key] is not None else _DEFAULTS[schema]


def _idle(cfg, out: list[Problem], choices=None) -> None:
    """A value changed from its option's (or schema's) default where the run does not read it: a
    sweep over it would give equal runs under different names (``disturbance=paper
    disturbance.step.t_on=3``)."""
    idle = dict(_idle_sections(cfg))
    if not idle:
        return
    leaves = _LEAVES.get()
    leaves = leaves[1] if leaves is not None and leaves[0] is cfg else dict(_leaves(cfg))
    groups = {key.split(".", 1)[0] for key in idle}
    chosen = choices if isinstance(choices, dict) else {}
    defaults = {group: _defaults(cfg, group, chosen.get(group) if isinstance(chosen.get(group), str) else None)
                for group in groups}
    for full, value in leaves.items():
        group, dot, rest = full.partition(".")
        if group not in groups or defaults[group] is None:
            continue
        # the idle key this leaf is, or lies under (disturbance.step for disturbance.step.t_on)
        key = next((k for k in (full, full.rpartition(".")[0], ".".join(full.split(".")[:2])) if k in idle), None)
        if key is None:
            continue
        default = defaults[group].get(rest, _MISSING)
        if value is _MISSING or default is _MISSING or _plain(value) == _plain(default):
            continue
        out.append(Problem(full, _plain(value), "", error=False,
                           text=f"{full} = {_fmt(_plain(value))} has no effect in this run: {idle[key]}"))


def _memory(cfg, out: list[Problem]) -> None:
    """All signals of a run are held in memory: refuse a horizon that cannot fit."""
    from .closedloop import N_SIG

    T, dt = float(_get(cfg, "sim.T")), float(_get(cfg, "sim.dt"))
    n = int(round(T / dt)) + 1  # engine.Scenario.n_samples
    per_sample = COPIES * N_SIG * 8
    limit = MEMORY_SHARE * _physical_memory()
    if n * per_sample > limit:
        n_max = int(limit // per_sample) - 1
        out.append(Problem("sim.T", T, f"at most {n_max * dt:.6g} s at sim.dt = {dt:g} ({n_max} output periods; "
                                       f"{n - 1:.6g} would need {n * per_sample / 2**30:.6g} GiB, over "
                                       f"{MEMORY_SHARE:.0%} of this machine's memory)"))


def _optimum(cfg, out: list[Problem]) -> None:
    """Every controller reports the Riccati optimum of (27) for its Q, R on the nominal plant."""
    from .optimal import riccati
    from .plant import PlantParams

    pc, c = cfg.plant, cfg.controller
    form = str(_plain(pc.input_matrix))
    try:
        g = PlantParams(float(pc.m), float(pc.I), float(pc.b), float(pc.r), form).g()
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            P, K, _ = riccati(g, np.array(_plain(c.Q), dtype=float), np.array(_plain(c.R), dtype=float))
        ok = bool(np.all(np.isfinite(P)) and np.all(np.isfinite(K)))
        why = "non-finite solution"
    except Exception as exc:  # scipy's CARE solver refuses (badly scaled weights or plant)
        ok, why = False, _first_line(exc)
    if not ok:
        # blame the plant parameter furthest from Table 1 when it is off by orders of magnitude
        # (then g = M̄⁻¹B̄ itself is degenerate), else the weights
        table1 = {"plant.m": 4.5, "plant.I": 2.7, "plant.b": 0.1, "plant.r": 0.05}
        off = {k: abs(math.log10(abs(float(_get(cfg, k))) / v)) if float(_get(cfg, k)) != 0 else math.inf
               for k, v in table1.items()}
        worst = max(off, key=off.get)
        if off[worst] > 6:
            out.append(Problem(worst, _get(cfg, worst), f"a value for which the Riccati equation of the cost (27) "
                                                       f"on the nominal plant has a finite stabilizing solution "
                                                       f"({why})"))
        else:
            out.append(Problem("controller.Q", _plain(c.Q), f"weights with controller.R = {_fmt(_plain(c.R))} "
                                                            f"for which the Riccati equation of the cost (27) has a "
                                                            f"finite stabilizing solution ({why})"))


def _first_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


_KEYED = re.compile(r"^((?:plant|disturbance|trajectory|controller|sim|logging)(?:\.[A-Za-z_][\w]*|\[\d+\])*|seed): ")


def _scenario(cfg, out: list[Problem]) -> None:
    """Build the run's scenario as the run will: the model modules check what only they know
    (trajectory.validate: v_r(t) > 0; plant.build: noise needs sim=sampled; disturbance windows
    ...) and raise ValueError with a line that starts with the key; it becomes a problem here,
    before anything is written."""
    from .engine import Scenario

    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            sc = Scenario.from_config(cfg)
    except ValueError as exc:
        line = _first_line(exc)
        m = _KEYED.match(line)
        if m is None:
            raise
        v = _get(cfg, m.group(1))
        out.append(Problem(m.group(1), None if v is _MISSING else _plain(v), "", text=line))
        return
    _initial_state(cfg, sc, out)
    if any(p.error for p in out):
        return
    sink = _BUILT.get()
    if sink is not None:
        sink.append(sc)


def _initial_state(cfg, sc, out: list[Problem]) -> None:
    """Every initial state below sim.bound, also those the laws derive at t = 0 (the PD filter
    starts at e_η(0), the velocity reference's error): one above it made the run 'diverge' at
    t = 0, with no samples."""
    from . import closedloop as cl

    x0 = np.abs(np.asarray(sc.x0, dtype=float))
    i = int(np.argmax(x0))
    if not x0[i] > sc.bound:  # as the engine: a state diverges when |x| > sim.bound
        return
    slots = ((cl.X_X, "the pose q"), (cl.X_VEL, "the velocity η"), (cl.X_XD, "the reference pose q_d"),
             (cl.X_Z, "the observer's ζ"), (cl.X_WC, "the critic weights Ŵc"), (cl.X_WA, "the actor weights Ŵa"),
             (cl.X_GAM, "the gain matrix Γ"), (cl.X_F, "the PD derivative filter (at e_η(0))"))
    name = next(n for at, n in reversed(slots) if i >= at)
    out.append(Problem("sim.bound", _plain(_get(cfg, "sim.bound")),
                       f"a number ≥ every initial |state| (here {x0[i]:g}, from {name})"))


def _compiled(cfg, out: list[Problem]) -> None:
    """Checks that need the compiled modules (importing them imports numba)."""
    if _get(cfg, "controller.Q") is not _MISSING and _get(cfg, "controller.R") is not _MISSING:
        _optimum(cfg, out)
    if not any(p.error for p in out):
        _scenario(cfg, out)


# _memory before _disturbance: a horizon too long to hold is the fault, not the frequencies it
# would need too many steps for
CONSISTENCY = (_kind, _sim_grid, _memory, _disturbance, _learner, _bound, _theorem2, _signals)


#: problems(built=[]): the scenario the check builds, for a caller that builds it next anyway
_BUILT: contextvars.ContextVar = contextvars.ContextVar("built", default=None)


#: the groups whose ``name`` is a free label that every table shows
LABELLED_GROUPS = ("plant", "disturbance", "controller")


def _labels(choices, out: list[Problem]) -> None:
    """A plant, disturbance or controller may be given a name of its own
    (``controller.name=ac_fast``), but not the name of another option of its group:
    ``controller=actor_critic controller.name=lqr`` would be tabulated as the LQR controller, and
    an option of the user's that extends ``step`` without a name of its own as ``step``.  Needs
    Hydra's group choices (``hydra.runtime.choices``), which only the command line knows."""
    if not choices:
        return
    leaves = _LEAVES.get()
    for group in LABELLED_GROUPS:
        choice = choices.get(group)
        name = leaves[1].get(f"{group}.name") if leaves is not None else None
        if choice is None or not isinstance(name, str) or name == choice:
            continue
        if name in _group_options(group):
            out.append(Problem(f"{group}.name", name,
                               f"a name of this {group}'s own (it is {group}={choice}; '{name}' is the option "
                               f"{group}={name}, and the name labels every table)"))


def problems(cfg, *, built: list | None = None, choices=None, sources=None) -> list[Problem]:
    """Every problem of a composed config: errors first (in key order), then warnings.

    ``built``: a list that receives the run's Scenario if the check built one (the scenario is
    built as the run builds it, the last check; the batch launcher simulates that one).
    ``choices``: Hydra's group choices of the job (``hydra.runtime.choices``), for the check
    that a plant or controller is not named after another option (without them it is skipped).
    ``sources``: the job's config sources (``hydra.runtime.config_sources``) where no Hydra job
    is running, so that options of the user's config directories count as options."""
    if sources is not None:
        token = _SOURCES.set(list(sources))
        try:
            return problems(cfg, built=built, choices=choices)
        finally:
            _SOURCES.reset(token)
    out: list[Problem] = []
    try:
        plain = OmegaConf.to_container(cfg, resolve=True)
    except Exception as exc:  # an interpolation that cannot resolve
        key = str(getattr(exc, "full_key", None) or "config")
        out.append(Problem(key, _raw(cfg, key), f"a value whose interpolation resolves ({str(exc).splitlines()[0]})"))
        return out
    token = _LEAVES.set((cfg, _flat(plain, "", {})))
    sink = _BUILT.set(built)
    try:
        return _problems(cfg, out, choices)
    finally:
        _BUILT.reset(sink)
        _LEAVES.reset(token)


#: The job's config sources (Hydra's ``runtime.config_sources``) where no Hydra job is running
#: (``python -m wmr_exp.validate``); in a job they are read from HydraConfig.
_SOURCES: contextvars.ContextVar = contextvars.ContextVar("sources", default=None)


def _group_options(group: str) -> list[str]:
    """The options of a config group: conf/GROUP/*.yaml, and the same folder of every directory
    of configs the job was given (--config-dir, hydra.searchpath)."""
    return sorted({p.stem for d in _search_dirs() if (d / group).is_dir() for p in (d / group).glob("*.yaml")})


def _search_dirs() -> list[Path]:
    """The package's conf/, then every directory of configs the job was given (--config-dir,
    hydra.searchpath), in Hydra's search order."""
    from .app import CONF_DIR

    dirs, sources = [Path(CONF_DIR)], _SOURCES.get()
    if sources is None:
        try:
            from hydra.core.hydra_config import HydraConfig

            sources = HydraConfig.get().runtime.config_sources if HydraConfig.initialized() else []
        except Exception:  # noqa: BLE001  (no job config: the package's options only)
            sources = []
    package = Path(CONF_DIR).resolve()
    return dirs + [Path(str(src.path)) for src in sources
                   if str(src.schema) == "file" and Path(str(src.path)).resolve() != package]


def _shadowed(choices) -> list[Problem]:
    """An option of the user's named as one of the package's: Hydra searches the package's conf/
    first, so the package's option runs and the user's file is silently ignored."""
    dirs = _search_dirs()
    out = []
    for group, choice in (choices or {}).items():
        if not isinstance(choice, str) or group.startswith("hydra") or not (dirs[0] / group / f"{choice}.yaml").is_file():
            continue
        mine = [d for d in dirs[1:] if (d / group / f"{choice}.yaml").is_file()]
        if mine:
            out.append(Problem(group, choice, f"another name for {mine[0] / group / choice}.yaml (the package's "
                                              f"{group}={choice} is found first, so yours would be ignored)"))
    return out


def _missing(cfg) -> list[Problem]:
    """Keys left ``???``: a value the schema requires and nothing set (a schema added on its own,
    ``+schema/...``, or a group config that sets too little)."""
    out = []
    leaves = _LEAVES.get()  # the resolved config's leaves, ??? as _MISSING (problems())
    found = ([k for k, v in leaves[1].items() if v is _MISSING] if leaves is not None and leaves[0] is cfg
             else OmegaConf.missing_keys(cfg))
    for key in sorted(found):
        if key.split(".")[0] == "hydra":
            continue
        group = key.split(".")[0]
        options = _group_options(group)
        allowed = (f"set it ({key}=...) or choose an option of '{group}': {', '.join(options)}"
                   if options else f"a value ({key}=...)")
        out.append(Problem(key, "???", allowed, text=f"{key} has no value; {allowed}"))
    return out


def _unschemed_controller(cfg, choices) -> list[Problem]:
    """The controller group is typed by the option's own schema (its kind), so an option whose
    defaults list does not name one would reach the model code as a plain mapping."""
    from . import schema

    node = cfg._get_node("controller") if isinstance(cfg, DictConfig) and "controller" in cfg else None
    if not isinstance(node, DictConfig) or node._is_none() or node._is_missing():
        return []
    if OmegaConf.get_type(cfg) is not schema.Config:  # a plain config (a run's saved config.yaml)
        return []
    if OmegaConf.get_type(node) in schema.SCHEMAS.values():
        return []
    kinds = [k for k, v in schema.SCHEMAS.items() if isinstance(v, type) and issubclass(v, schema.HierarchicalConf)]
    option = (choices or {}).get("controller") or _plain(node.get("name", "?"))
    return [Problem("controller", option, f"an option built on a controller schema (its defaults list starts with "
                                          f"/schema/KIND@_here_, KIND one of {', '.join(kinds)}; e.g. conf/controller/pd.yaml)")]


def _problems(cfg, out: list[Problem], choices=None) -> list[Problem]:
    out.extend(_shadowed(choices))
    out.extend(_unschemed_controller(cfg, choices))
    if out:
        return out
    out.extend(_unknown_keys(cfg))
    if out:
        return out
    out.extend(_missing(cfg))
    if out:
        return out
    covered = set()
    for key, check in RULES.items():
        v = _get(cfg, key)
        if v is _MISSING:
            continue
        covered.add(key)
        if not check.ok(_plain(v)):
            out.append(Problem(key, _plain(v), allowed(key)))
    # every other number of the config (keys added later, values with no range) must be finite
    for key, v in _leaves(cfg):
        if key not in covered and _non_finite(v):
            out.append(Problem(key, _plain(v), "a finite number" if isinstance(v, float) else "finite numbers"))
    if not any(p.error for p in out):
        for rule in CONSISTENCY:
            rule(cfg, out)
        _idle(cfg, out, choices)
        _labels(choices, out)
    if not any(p.error for p in out):
        _compiled(cfg, out)
    return sorted(out, key=lambda p: not p.error)


def validate(cfg, *, choices=None) -> list[str]:
    """Raise :class:`ConfigError` for the first error of ``cfg``; log and return the warnings.
    ``choices``: as for :func:`problems`."""
    found = problems(cfg, choices=choices)
    for p in found:
        if p.error:
            raise p.exception()
    messages = [p.message for p in found]
    for w in messages:
        log.warning(w)
    return messages


def _config_dirs(args: list[str]) -> list[str]:
    """The command line's ``--config-dir DIR`` (``-cd``, ``--config-dir=DIR``) as the searchpath
    entries the compose API takes; the other arguments as they are."""
    import os

    dirs, rest, i = [], [], 0
    while i < len(args):
        a = args[i]
        if a in ("--config-dir", "-cd"):
            if i + 1 == len(args):
                raise ValueError(f"{a} needs a directory")
            dirs.append(args[i + 1])
            i += 2
            continue
        if a.startswith("--config-dir="):
            dirs.append(a.split("=", 1)[1])
        else:
            rest.append(a)
        i += 1
    for d in dirs:
        if not os.path.isdir(d):
            raise ValueError(f"--config-dir: {d!r} is not a directory")
    if dirs:
        rest.append("hydra.searchpath=[" + ",".join(f"file://{os.path.abspath(d)}" for d in dirs) + "]")
    return rest


def main(argv: list[str] | None = None) -> int:
    """``python -m wmr_exp.validate [--config-dir DIR] [overrides]``: compose, print every problem, exit 2 on errors."""
    import sys

    from hydra import compose, initialize_config_dir

    from . import cli, schema  # noqa: F401
    from .app import CONF_DIR

    args = sys.argv[1:] if argv is None else list(argv)
    if any(a in ("-h", "--help") for a in args):
        print("usage: python -m wmr_exp.validate [--config-dir DIR] [OVERRIDE ...]\n\n"
              "Compose the config with the command line's overrides (as python -m wmr_exp would) and print\n"
              "every problem: errors (exit 2) and warnings; 'config ok' (exit 0) when there is no error\n"
              "(warnings are printed before it).\n"
              "--config-dir (-cd): a directory of further config options, as for python -m wmr_exp.")
        return 0
    try:
        args = _config_dirs(args)
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose(config_name="config", overrides=args, return_hydra_config=True)
        from hydra.types import RunMode

        from .rundir import check_directories

        check_directories(cfg, RunMode.RUN)  # as the run refuses it (hydra.run.dir=)
    except Exception as exc:
        print(f"wmr_exp: error: {cli.group_choice_error(exc, args) or cli.one_line(exc)}", file=sys.stderr)
        return 2
    choices = OmegaConf.to_container(cfg.hydra.runtime.choices)
    sources = list(cfg.hydra.runtime.config_sources)
    with open_dict(cfg):
        del cfg["hydra"]
    found = problems(cfg, choices=choices, sources=sources)
    for p in found:
        print(("wmr_exp: error: " if p.error else "wmr_exp: warning: ") + p.message, file=sys.stderr)
    if any(p.error for p in found):
        return 2
    print("config ok")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

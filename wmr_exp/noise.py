"""Seeded sensor noise on the measured pose (x, y, θ) and velocity (v, w).

Design: white Gaussian noise drawn once per control tick k (t_k = k·dt) and held by the
sampled controller until the next tick — what a digital sensor read at 1/dt Hz delivers.
Noise therefore needs ``sim=sampled``: there the plant between ticks is driven only by held
values, so the ODE the stiff integrator sees stays smooth and deterministic, and the noise
only enters through the measurements taken at the ticks.  (In the continuous mode white noise
has no ODE meaning, and a held sequence would put a jump in the right-hand side at every tick.)

The sample for (tick k, channel c) is a pure function of (key, k, c): a counter-based
generator (the SplitMix64 finalizer, Steele et al. 2014) gives two uniforms, Box-Muller a
standard normal.  No generator state is carried, so a run is reproducible for a seed, chunking
or re-evaluating a tick never changes a sample, and two seeds give independent streams.
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

CHANNELS = ("x", "y", "theta", "v", "w")
N_CHANNELS = 5
_TAG = 0x5E45_0A5E  # separates this stream from any other use of the run's seed
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TWO53 = 1.0 / 9007199254740992.0  # 2**-53


def key_for_seed(seed: int) -> int:
    """The noise-stream key of a run seed (exactly representable in the float parameter vector)."""
    return (int(seed) * 0x2545F491 + _TAG) % (1 << 53)


@njit
def _mix(z):
    z = z ^ (z >> _S30)
    z = z * _M1
    z = z ^ (z >> _S27)
    z = z * _M2
    return z ^ (z >> _S31)


@njit
def standard_normal(key, k, channel):
    """N(0, 1) sample of (key, tick k ≥ 0, channel)."""
    base = np.uint64(key) * _GOLDEN + np.uint64(k * N_CHANNELS + channel) * np.uint64(2)
    h1 = _mix(base)
    h2 = _mix(base + np.uint64(1))
    u1 = (float(h1 >> _S11) + 1.0) * _TWO53  # (0, 1]: log is finite
    u2 = float(h2 >> _S11) * _TWO53
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit
def sample(key, k, sigma_pose, sigma_vel):
    """Noise (n_x, n_y, n_θ, n_v, n_w) of tick k."""
    return (sigma_pose * standard_normal(key, k, 0), sigma_pose * standard_normal(key, k, 1),
            sigma_pose * standard_normal(key, k, 2), sigma_vel * standard_normal(key, k, 3),
            sigma_vel * standard_normal(key, k, 4))

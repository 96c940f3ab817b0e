"""Kinematic loop: tracking error (13), its dynamics (14), the virtual velocity law (15)
(Kanayama's law, ERRATA (15)) and the law's exact time derivative η̇_d used by the
feedforward (24).  No finite differences anywhere: η̇_d follows from (14) and the
trajectory's analytic v̇_r, ẇ_r.
"""

from __future__ import annotations

import math

from ._jit import njit


@njit
def wrap(a):
    """An angle in [−π, π): how e_θ is reported.  The loop uses e_θ only through sin and cos, so
    a robot that ends a whole turn away from the reference heading tracks it; unwrapped, its
    e_θ would sit at ±2π and its e_θ indices would count that turn as error."""
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


@njit
def pose_error(x, y, th, xd, yd, thd):
    """(e_x, e_y, e_θ) of Eq. (13), the reference expressed in the robot frame."""
    c, s = math.cos(th), math.sin(th)
    dx, dy = xd - x, yd - y
    return dx * c + dy * s, -dx * s + dy * c, thd - th


@njit
def error_rate(ex, ey, eth, v, w, vr, wr):
    """(ė_x, ė_y, ė_θ) of Eq. (14)."""
    return ey * w + vr * math.cos(eth) - v, -ex * w + vr * math.sin(eth), wr - w


@njit
def law(ex, ey, eth, vr, wr, c1, c2, c3):
    """Virtual velocities η_d = (v_d, w_d) of Eq. (15), errata applied."""
    return c1 * ex + vr * math.cos(eth), wr + c2 * vr * ey + c3 * vr * math.sin(eth)


@njit
def law_rate(ex, ey, eth, exd, eyd, ethd, vr, wr_dot, vr_dot, c1, c2, c3):
    """η̇_d: the exact time derivative of (15) along (14)."""
    ce, se = math.cos(eth), math.sin(eth)
    vd_dot = c1 * exd + vr_dot * ce - vr * se * ethd
    wd_dot = wr_dot + c2 * (vr_dot * ey + vr * eyd) + c3 * (vr_dot * se + vr * ce * ethd)
    return vd_dot, wd_dot


@njit
def lyapunov(ex, ey, eth, c2):
    """V1 of Eq. (16)."""
    return 0.5 * ex * ex + 0.5 * ey * ey + (1.0 - math.cos(eth)) / c2

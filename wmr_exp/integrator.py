"""Stiff integrator for the closed loop: Rodas4, the 6-stage, order-4(3), L-stable, stiffly
accurate Rosenbrock method of Hairer & Wanner (Solving ODEs II, §IV.7; coefficients of their
code RODAS), with embedded error control and the loop's own chain-rule Jacobian
(:mod:`jacobian`; central differences where it has none: the Euler-Lagrange plant, sensor noise).

Why Rosenbrock: the paper's loop is stiff (ERRATA: the actor law contracts at rates of 1e5 1/s
and more; the loop's stiffest eigenvalues reach ~1e7 1/s and beyond at the start), so explicit
methods fail; a linearly implicit method needs one LU factorization per
step and no Newton iteration, which keeps each step cheap in compiled code.  Checked against
scipy's Radau in tests (including the ERRATA value at t = 0.3 s) and for its order (4).

The right-hand side is the closed loop of :mod:`closedloop` (called directly, so the whole
solver compiles and caches as one unit).
"""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from . import jacobian
from .closedloop import closed_loop

# status codes
OK, NONFINITE, STEP_UNDERFLOW, BOUND, MAX_STEPS = 0, 1, 2, 3, 4
STATUS_TEXT = {
    OK: "ok",
    NONFINITE: "non-finite state",
    STEP_UNDERFLOW: "integrator step size fell below its minimum (tolerance cannot be met)",
    BOUND: "state exceeded its divergence bound",
    MAX_STEPS: "integrator exceeded its step budget",
}

# Rodas4 (Hairer & Wanner)
GAMMA = 0.25
A21 = 1.544
A31, A32 = 0.9466785280815826, 0.2557011698983284
A41, A42, A43 = 3.314825187068521, 2.896124015972201, 0.9986419139977817
A51, A52, A53, A54 = 1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950
C21 = -5.6688
C31, C32 = -2.430093356833875, -0.2063599157091915
C41, C42, C43 = -0.1073529058151375, -9.594562251023355, -20.47028614809616
C51, C52, C53, C54 = 7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160
C61, C62, C63, C64, C65 = (8.083246795921522, -7.981132988064893, -31.52159432874371,
                           16.31930543123136, -6.058818238834054)
CC2, CC3, CC4 = 0.386, 0.21, 0.63
D1, D2, D3, D4 = 0.25, -0.1043, 0.1035, -0.0362


@njit
def _lu(a, piv, nz, n):
    """In-place LU with partial pivoting of a[:n, :n]; returns False if singular.  `nz` (n ints)
    is scratch.

    Each elimination step updates the rows below only at the pivot row's nonzero columns: the
    iteration matrix is about half zeros (the pose, reference and observer rows are sparse),
    and skipping a zero term leaves a value unchanged, so this is the same LU to the bit.  A
    contiguous update of every column (which the compiler vectorizes) is faster on one mid-run
    matrix in isolation (1.3 against 1.9 µs) but made the paper run slower (30 against 28 ms,
    interleaved), so the index list stays."""
    for k in range(n):
        m = k
        big = abs(a[k, k])
        for i in range(k + 1, n):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                m = i
        piv[k] = m
        if big == 0.0:
            return False
        if m != k:
            for j in range(n):
                a[k, j], a[m, j] = a[m, j], a[k, j]
        inv = 1.0 / a[k, k]
        c = 0
        for j in range(k + 1, n):
            if a[k, j] != 0.0:
                nz[c] = j
                c += 1
        for i in range(k + 1, n):
            a[i, k] *= inv
            f = a[i, k]
            if f != 0.0:
                for q in range(c):
                    j = nz[q]
                    a[i, j] -= f * a[k, j]
    return True


@njit
def _solve(a, piv, b, n):
    """Solve (LU) x = b[:n] in place, the LU in a[:n, :n].  Rows go four at a time: each row's
    sum is one chain of dependent subtractions, and four independent chains keep the
    floating-point pipeline full (2x faster than one row at a time on this size).  Forward rows sum in ascending j, backward
    rows in descending j, so every term that is not yet known comes last."""
    for k in range(n):
        m = piv[k]
        if m != k:
            b[k], b[m] = b[m], b[k]
    i = 0
    while i + 3 < n:
        s0, s1, s2, s3 = b[i], b[i + 1], b[i + 2], b[i + 3]
        for j in range(i):
            bj = b[j]
            s0 -= a[i, j] * bj
            s1 -= a[i + 1, j] * bj
            s2 -= a[i + 2, j] * bj
            s3 -= a[i + 3, j] * bj
        b[i] = s0
        s1 -= a[i + 1, i] * s0
        s2 -= a[i + 2, i] * s0
        s3 -= a[i + 3, i] * s0
        b[i + 1] = s1
        s2 -= a[i + 2, i + 1] * s1
        s3 -= a[i + 3, i + 1] * s1
        b[i + 2] = s2
        b[i + 3] = s3 - a[i + 3, i + 2] * s2
        i += 4
    while i < n:
        s0 = b[i]
        for j in range(i):
            s0 -= a[i, j] * b[j]
        b[i] = s0
        i += 1
    r = n - 1
    while r >= 3:
        s0, s1, s2, s3 = b[r], b[r - 1], b[r - 2], b[r - 3]
        for j in range(n - 1, r, -1):
            bj = b[j]
            s0 -= a[r, j] * bj
            s1 -= a[r - 1, j] * bj
            s2 -= a[r - 2, j] * bj
            s3 -= a[r - 3, j] * bj
        s0 = s0 / a[r, r]
        b[r] = s0
        s1 = (s1 - a[r - 1, r] * s0) / a[r - 1, r - 1]
        b[r - 1] = s1
        s2 = (s2 - a[r - 2, r] * s0 - a[r - 2, r - 1] * s1) / a[r - 2, r - 2]
        b[r - 2] = s2
        b[r - 3] = (s3 - a[r - 3, r] * s0 - a[r - 3, r - 1] * s1 - a[r - 3, r - 2] * s2) / a[r - 3, r - 3]
        r -= 4
    while r >= 0:
        s0 = b[r]
        for j in range(n - 1, r, -1):
            s0 -= a[r, j] * b[j]
        b[r] = s0 / a[r, r]
        r -= 1


H21, H22, H23, H24, H25 = (10.12623508344586, -7.487995877610167, -34.80091861555747,
                           -7.992771707568823, 1.025137723295662)
H31, H32, H33, H34, H35 = (-0.6762803392801253, 6.087714651680015, 16.43084320892478,
                           24.76722511418386, -6.594389125716872)


@njit
def _jacobian(t, x, f0, p, table, hold, active, sig, jac, ft, f1, xp, f2, jw):
    """Jacobian over the active states (inactive columns are zero) and ∂f/∂t, at the (t, x)
    whose signals `sig` and derivative f0 were just evaluated.

    Both come from the chain rule of :mod:`jacobian` where it covers the loop, else from central
    differences of the whole loop (50 evaluations for ∂f/∂x, two for ∂f/∂t).  Central rather
    than forward differences: Rosenbrock methods assume the exact Jacobian, and with forward
    differences the paper loop needs twice as many steps."""
    if not jacobian.analytic(t, x, p, table, hold, active, sig, jac, ft, jw):
        fd_jacobian(t, x, p, table, hold, active, sig, jac, f1, xp, f2)
        _time_derivative(t, x, p, table, hold, sig, ft, f1, f2)


@njit
def fd_jacobian(t, x, p, table, hold, active, sig, jac, f1, xp, f2):
    """∂f/∂x by central differences of the whole loop over the active states."""
    n = x.shape[0]
    for j in range(n):
        xp[j] = x[j]
    for j in range(n):
        if not active[j]:
            for i in range(n):
                jac[i, j] = 0.0
            continue
        d = 6.0e-6 * max(1.0, abs(x[j]))
        xp[j] = x[j] + d
        closed_loop(t, xp, p, table, hold, sig, f1)
        xp[j] = x[j] - d
        closed_loop(t, xp, p, table, hold, sig, f2)
        xp[j] = x[j]
        for i in range(n):
            jac[i, j] = (f1[i] - f2[i]) / (2.0 * d)


@njit
def _time_derivative(t, x, p, table, hold, sig, ft, f1, f2):
    n = x.shape[0]
    dt = 6.0e-6 * max(1.0, abs(t))
    closed_loop(t + dt, x, p, table, hold, sig, f1)
    closed_loop(t - dt, x, p, table, hold, sig, f2)
    for i in range(n):
        ft[i] = (f1[i] - f2[i]) / (2.0 * dt)


#: The work arrays of `make_work`, in numba's notation: the ahead-of-time signatures of the
#: kernels an external controller's tick loop (wmr_exp/external.py) calls from Python.
WORK_TYPE = ("Tuple((f8[::1], f8[:, ::1], f8[:, ::1], i8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], "
             "f8[:, ::1], f8[::1], f8[:, ::1], UniTuple(f8[:, ::1], 3), i8[::1], i8[::1]))")


@njit(aot=f"{WORK_TYPE}(i8)")
def make_work(n):
    return (np.empty(128), np.empty((n, n)), np.empty((n, n)), np.empty(n, dtype=np.int64),
            np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n),
            np.empty((6, n)), np.empty(n), np.empty((2, n)), jacobian.make_work(n),
            np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64))


@njit
def active_indices(active, act):
    """act[:m] = the indices of the active states, ascending; returns m."""
    m = 0
    for i in range(active.shape[0]):
        if active[i]:
            act[m] = i
            m += 1
    return m


@njit
def _step(t, x, hs, p, table, hold, sig, jac, ft, f0, w, piv, u, fa, k, xn, dense, rtol, atol, nz,
          act, m):
    """One Rodas4 step of size hs from (t, x) with Jacobian `jac`.

    Writes the candidate xn and the dense-output coefficients; returns (ok_lu, finite, err).

    The step works on the m active states act[:m] only.  The others' derivative is identically
    zero (controllers.Controller.active_states), so their rows and columns of the Jacobian are
    zero, W = I/(hγ) − J is I/(hγ) there, and every stage vector is zero there: the full
    step's values for them are x itself.  Over the active states this is the full step's
    arithmetic in the same order (the skipped terms are exact zeros), so the results are the
    same to the bit, on a smaller matrix (25 of 28 states for the actor-critic, 13 for PD).
    """
    n = x.shape[0]
    ig = 1.0 / (hs * GAMMA)
    for a in range(m):
        i = act[a]
        for b in range(m):
            w[a, b] = -jac[i, act[b]]
        w[a, a] += ig
    if not _lu(w, piv, nz, m):
        return False, False, math.inf
    ih = 1.0 / hs
    # stage vectors k[s, a] over the active states; u, fa and the state vectors stay full-size
    for i in range(n):
        u[i] = x[i]
    for a in range(m):
        i = act[a]
        k[0, a] = f0[i] + hs * D1 * ft[i]
    _solve(w, piv, k[0], m)
    for a in range(m):
        i = act[a]
        u[i] = x[i] + A21 * k[0, a]
    closed_loop(t + CC2 * hs, u, p, table, hold, sig, fa)
    for a in range(m):
        i = act[a]
        k[1, a] = fa[i] + hs * D2 * ft[i] + C21 * ih * k[0, a]
    _solve(w, piv, k[1], m)
    for a in range(m):
        i = act[a]
        u[i] = x[i] + A31 * k[0, a] + A32 * k[1, a]
    closed_loop(t + CC3 * hs, u, p, table, hold, sig, fa)
    for a in range(m):
        i = act[a]
        k[2, a] = fa[i] + hs * D3 * ft[i] + ih * (C31 * k[0, a] + C32 * k[1, a])
    _solve(w, piv, k[2], m)
    for a in range(m):
        i = act[a]
        u[i] = x[i] + A41 * k[0, a] + A42 * k[1, a] + A43 * k[2, a]
    closed_loop(t + CC4 * hs, u, p, table, hold, sig, fa)
    for a in range(m):
        i = act[a]
        k[3, a] = fa[i] + hs * D4 * ft[i] + ih * (C41 * k[0, a] + C42 * k[1, a] + C43 * k[2, a])
    _solve(w, piv, k[3], m)
    for a in range(m):
        i = act[a]
        u[i] = x[i] + A51 * k[0, a] + A52 * k[1, a] + A53 * k[2, a] + A54 * k[3, a]
    closed_loop(t + hs, u, p, table, hold, sig, fa)
    for a in range(m):
        i = act[a]
        k[4, a] = fa[i] + ih * (C51 * k[0, a] + C52 * k[1, a] + C53 * k[2, a] + C54 * k[3, a])
    _solve(w, piv, k[4], m)
    for a in range(m):
        u[act[a]] += k[4, a]
    closed_loop(t + hs, u, p, table, hold, sig, fa)
    for a in range(m):
        i = act[a]
        k[5, a] = fa[i] + ih * (C61 * k[0, a] + C62 * k[1, a] + C63 * k[2, a] + C64 * k[3, a] + C65 * k[4, a])
    _solve(w, piv, k[5], m)
    finite = True
    for i in range(n):
        xn[i] = x[i]
        dense[0, i] = 0.0
        dense[1, i] = 0.0
    for a in range(m):
        i = act[a]
        xn[i] = u[i] + k[5, a]
        if not math.isfinite(xn[i]):
            finite = False
        dense[0, i] = H21 * k[0, a] + H22 * k[1, a] + H23 * k[2, a] + H24 * k[3, a] + H25 * k[4, a]
        dense[1, i] = H31 * k[0, a] + H32 * k[1, a] + H33 * k[2, a] + H34 * k[3, a] + H35 * k[4, a]
    return True, finite, error_norm(k[5], x, xn, act, m, rtol, atol)


@njit
def error_norm(e, x, xn, act, m, rtol, atol):
    """Hairer's scaled RMS norm of the step's error estimate e[a] (active state act[a]), over the
    m states the integrator advances: the states a loop leaves constant (a PD loop's learner)
    are no part of it, or they would loosen the tolerance in proportion to their number."""
    err = 0.0
    for a in range(m):
        i = act[a]
        sc = atol + rtol * max(abs(x[i]), abs(xn[i]))
        err += (e[a] / sc) ** 2
    return math.sqrt(err / max(m, 1))


@njit
def interpolate(x0, x1, dense, theta, out):
    """Rodas4's third-order dense output at t0 + θ h."""
    for i in range(x0.shape[0]):
        out[i] = (1.0 - theta) * x0[i] + theta * (x1[i] + (1.0 - theta) * (dense[0, i] + theta * dense[1, i]))


@njit
def next_step(h, hs, err, last_rejected):
    """Step-size controller: (h_next) after an accepted step of size hs with error err."""
    fac = 0.9 * max(err, 1e-10) ** -0.25
    fac = min(5.0, max(0.2, fac))
    if last_rejected:
        fac = min(fac, 1.0)
    hn = hs * fac
    if hs < h and fac >= 1.0:  # a step shortened to land on a target does not shrink the next
        hn = max(h, hn)
    return hn


@njit
def beyond(x, bound):
    """Is any |x_i| above the divergence bound?"""
    for i in range(x.shape[0]):
        if abs(x[i]) > bound:
            return True
    return False


@njit(aot=f"Tuple((i8, f8, i8, i8, f8))(f8[::1], f8, f8, f8, f8[::1], f8[:, ::1], f8[::1], b1[::1], f8[::1], f8, "
          f"f8, f8, f8, i8, {WORK_TYPE}, f8)")
def advance(x, t0, t1, h, p, table, hold, active, breaks, rtol, atol, hmin, fixed_h, max_steps, wk, bound=math.inf):
    """Integrate x from t0 to t1 in place, landing exactly on t1 and on each of the sorted
    `breaks` (the right-hand side's jumps: a disturbance switching, the probing signal's end)
    in between: a step across a jump is inaccurate whatever its error estimate says, and one
    taken over a pulse narrower than itself may miss the pulse entirely.

    Returns (status, h_next, steps, rejected, h_restart).  `h` is the step to try first;
    `h_restart` is the step the controller proposed after the first accepted step (h_next if
    none was taken): where t0 is a discontinuity met again and again (a digital controller's
    tick, after which the held torque jumps), it is the step to try first at the next one,
    where h_next, grown over the smooth end of the interval, is typically rejected several
    times over in the fast transient after the jump.  `fixed_h > 0`
    switches error control off and takes equal steps of at most that size between t0, the
    breaks and t1 (order checks).  Every accepted step is checked against `bound` (BOUND), so a
    solution blowing up inside a long interval stops at once instead of grinding through ever
    smaller steps.
    """
    steps = 0
    rejected = 0
    h_first = h  # a break is a jump too: the segment after it starts with the tick's first step
    h_restart = -1.0
    t = t0
    for ib in range(breaks.shape[0]):
        b = breaks[ib]
        if b <= t + 1e-12 * max(1.0, abs(t)):
            continue
        if b >= t1 - 1e-12 * max(1.0, abs(t1)):
            break
        status, h, st, rj, hr = _segment(x, t, b, h, p, table, hold, active, rtol, atol, hmin, fixed_h,
                                         max_steps - steps - rejected, wk, bound)
        steps += st
        rejected += rj
        if h_restart < 0.0:
            h_restart = hr
        if status != OK:
            return status, h, steps, rejected, h_restart
        t = b
        h = h_first
    status, h, st, rj, hr = _segment(x, t, t1, h, p, table, hold, active, rtol, atol, hmin, fixed_h,
                                     max_steps - steps - rejected, wk, bound)
    if h_restart < 0.0:
        h_restart = hr
    return status, h, steps + st, rejected + rj, h_restart


@njit
def _segment(x, t0, t1, h, p, table, hold, active, rtol, atol, hmin, fixed_h, max_steps, wk, bound):
    """`advance` over [t0, t1], an interval without a break inside."""
    sig, jac, w, piv, ft, f0, fa, u, xn, k, _, dense, jw, nz, act = wk
    m = active_indices(active, act)
    t = t0
    steps = 0
    rejected = 0
    last_rejected = False
    nfix = 0
    if fixed_h > 0.0:
        nfix = max(int(math.ceil((t1 - t0) / fixed_h - 1e-9)), 1)
        h = (t1 - t0) / nfix
    need_jac = True
    h_restart = -1.0
    while t < t1:
        if steps + rejected >= max_steps:
            return MAX_STEPS, h, steps, rejected, h if h_restart < 0.0 else h_restart
        hs = min(h, t1 - t)
        if t1 - (t + hs) < 1e-12 * max(1.0, abs(t1)):
            hs = t1 - t
        if need_jac:
            closed_loop(t, x, p, table, hold, sig, f0)
            _jacobian(t, x, f0, p, table, hold, active, sig, jac, ft, fa, u, xn, jw)
        ok, finite, err = _step(t, x, hs, p, table, hold, sig, jac, ft, f0, w, piv, u, fa, k, xn, dense, rtol, atol,
                                nz, act, m)
        if fixed_h > 0.0:
            if not (ok and finite):
                return NONFINITE, h, steps, rejected, h
            x[:] = xn
            steps += 1
            t = t0 + steps * h if steps < nfix else t1
            continue
        if ok and finite and err <= 1.0:
            x[:] = xn
            t = t + hs if hs < t1 - t else t1
            steps += 1
            h = next_step(h, hs, err, last_rejected)
            if h_restart < 0.0:
                h_restart = h
            last_rejected = False
            need_jac = True
            if beyond(x, bound):
                return BOUND, h, steps, rejected, h_restart
        else:
            # same (t, x): the Jacobian is still exact, only the step changes
            h = hs * (0.2 if not (ok and finite) else max(0.2, 0.9 * err ** -0.25))
            rejected += 1
            last_rejected = True
            need_jac = False
            if h < hmin:
                return STEP_UNDERFLOW if finite else NONFINITE, h, steps, rejected, h
    return OK, h, steps, rejected, h if h_restart < 0.0 else h_restart

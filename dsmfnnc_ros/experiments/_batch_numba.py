"""
The batch plant step compiled with numba (the optional ``fast`` extra): ``_Plants.rk4_step`` per case in one loop.

The same scalar arithmetic as ``SeesawLagrange`` in the same order (``math.sin``/``math.cos`` are libm's, as numpy's
on this platform; no fast-math, no contraction), so the results equal the numpy path's bit for bit
(``test/test_batch.py`` compares both).  Imported only when numba is installed.
"""
from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True)
def _acc(pos, vel, th, om, u, d, m, M, r1, r2, inertia, B, mu, g, lim, track, tilt):
    u = -lim if u < -lim else (lim if u > lim else u)
    s = math.sin(th)
    c = math.cos(th)
    q = u + d - B * vel
    th_dd = (M * g * r2 * s + m * g * pos * c - mu * om
             - 2.0 * m * pos * vel * om - m * r1 * pos * om * om - r1 * q) / (inertia + m * pos * pos)
    x_dd = (q + m * pos * om * om + m * g * s) / m - r1 * th_dd
    # the stops (Plant.deriv): blocked while on a stop, moving and accelerating into it
    side_c = 1.0 if pos >= track else (-1.0 if pos <= -track else 0.0)
    side_w = 1.0 if th >= tilt else (-1.0 if th <= -tilt else 0.0)
    cart_b = side_c != 0.0 and side_c * vel >= 0.0 and side_c * x_dd >= 0.0
    wedge_b = side_w != 0.0 and side_w * om >= 0.0 and side_w * th_dd >= 0.0
    if cart_b and wedge_b:
        return 0.0, 0.0
    if wedge_b:
        return (q + m * pos * om * om + m * g * s) / m, 0.0
    if cart_b:
        return 0.0, (M * g * r2 * s + m * g * (r1 * s + pos * c) - mu * om
                     - 2.0 * m * pos * vel * om) / (inertia + m * r1 ** 2 + m * pos * pos)
    return x_dd, th_dd


@numba.njit(cache=True)
def rk4_step(x, u, d, h, m, M, r1, r2, inertia, B, mu, g, lim, track, tilt, out, track_hit, tilt_hit):
    """One RK4 step of every case into ``out`` (4, N), then the stops' plastic impacts; hit masks filled."""
    n = x.shape[1]
    hh = 0.5 * h
    h6 = h / 6.0
    for i in range(n):
        mi, Mi, r1i, r2i, Ii, Bi, mui, gi = m[i], M[i], r1[i], r2[i], inertia[i], B[i], mu[i], g[i]
        limi, tri, tii = lim[i], track[i], tilt[i]
        x0, x1, x2, x3 = x[0, i], x[1, i], x[2, i], x[3, i]
        ui, di = u[i], d[i]
        a1, b1 = _acc(x0, x1, x2, x3, ui, di, mi, Mi, r1i, r2i, Ii, Bi, mui, gi, limi, tri, tii)
        k1 = (x1, a1, x3, b1)
        y0, y1, y2, y3 = x0 + hh * k1[0], x1 + hh * k1[1], x2 + hh * k1[2], x3 + hh * k1[3]
        a2, b2 = _acc(y0, y1, y2, y3, ui, di, mi, Mi, r1i, r2i, Ii, Bi, mui, gi, limi, tri, tii)
        k2 = (y1, a2, y3, b2)
        y0, y1, y2, y3 = x0 + hh * k2[0], x1 + hh * k2[1], x2 + hh * k2[2], x3 + hh * k2[3]
        a3, b3 = _acc(y0, y1, y2, y3, ui, di, mi, Mi, r1i, r2i, Ii, Bi, mui, gi, limi, tri, tii)
        k3 = (y1, a3, y3, b3)
        y0, y1, y2, y3 = x0 + h * k3[0], x1 + h * k3[1], x2 + h * k3[2], x3 + h * k3[3]
        a4, b4 = _acc(y0, y1, y2, y3, ui, di, mi, Mi, r1i, r2i, Ii, Bi, mui, gi, limi, tri, tii)
        k4 = (y1, a4, y3, b4)
        o = [x0 + h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
             x1 + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
             x2 + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
             x3 + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])]
        # Plant.apply_contacts: track end first, then the tilt stop
        track_hit[i] = abs(o[0]) >= track[i]
        if track_hit[i]:
            side = 1.0 if o[0] > 0 else -1.0
            o[0] = side * track[i]
            if side * o[1] > 0.0:
                o[3] = o[3] + m[i] * r1[i] * o[1] / (inertia[i] + m[i] * r1[i] ** 2 + m[i] * o[0] ** 2)
                o[1] = 0.0
        tilt_hit[i] = abs(o[2]) >= tilt[i]
        if tilt_hit[i]:
            side = 1.0 if o[2] > 0 else -1.0
            o[2] = side * tilt[i]
            if side * o[3] > 0.0:
                o[1] = o[1] + r1[i] * o[3]
                o[3] = 0.0
        out[0, i], out[1, i], out[2, i], out[3, i] = o[0], o[1], o[2], o[3]


def warm_up() -> None:
    """Compile (or load from numba's cache) before the first timed call."""
    z = np.zeros((4, 1))
    one = np.ones(1)
    rk4_step(z, np.zeros(1), np.zeros(1), 1e-3, one, one, one, one, one, one, one, one, one, one, one, z.copy(),
             np.zeros(1, dtype=np.bool_), np.zeros(1, dtype=np.bool_))


@numba.njit(cache=True)
def _pairwise(v, n):
    """Sum a contiguous float64 row as numpy does (pairwise, 8 accumulators; ``test/test_batch.py`` checks it)."""
    if n < 8:
        res = v[0]
        for j in range(1, n):
            res += v[j]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7]
    j = 8
    while j < n - (n % 8):
        r0 += v[j]
        r1 += v[j + 1]
        r2 += v[j + 2]
        r3 += v[j + 3]
        r4 += v[j + 4]
        r5 += v[j + 5]
        r6 += v[j + 6]
        r7 += v[j + 7]
        j += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while j < n:
        res += v[j]
        j += 1
    return res


@numba.njit(cache=True)
def pairwise_rows(a):
    out = np.empty(a.shape[0])
    for i in range(a.shape[0]):
        out[i] = _pairwise(a[i], a.shape[1])
    return out


@numba.njit(cache=True)
def law_step(s1, mu1, mu2, theta, k_hat, u_model, u_out, b1_sign, phi1, lim, k_leak, k_init, theta_leak, dead_zone,
             eta_theta, eta_k, theta_max, k_max, adapt_when_saturated, frozen, dt):
    """
    Dsmfnnc._step after the memberships (numpy's exp, outside): FNN output, hitting, saturation, adaptation.

    ``u_model[i]``: case i's equivalent control on the model (0 without one), computed outside; ``b1_sign[i]``,
    ``phi1[i]``: case i's (the law's, or its fallback's).

    ``frozen[i]``: case i's Theta neither leaks nor learns this step (the stop hold, computed outside).
    """
    n1, n2 = mu1.shape[1], mu2.shape[1]
    nr = n1 * n2
    W = np.empty(nr)
    prod = np.empty(nr)
    leak_factor = 1.0 - theta_leak * dt
    for i in range(s1.shape[0]):
        th = theta[i]
        for a in range(n1):
            for b in range(n2):
                W[a * n2 + b] = mu1[i, a] * mu2[i, b]
        for j in range(nr):
            prod[j] = th[j] * W[j]
        u_fnn = _pairwise(prod, nr)
        x = s1[i] / phi1[i]
        sat = -1.0 if x < -1.0 else (1.0 if x > 1.0 else x)
        u_hit = -k_hat[i] * b1_sign[i] * sat
        u_unsat = u_model[i] + u_fnn + u_hit
        u = -lim if u_unsat < -lim else (lim if u_unsat > lim else u_unsat)
        u_out[i] = u
        k = k_hat[i] - k_leak * (k_hat[i] - k_init) * dt
        if theta_leak > 0.0 and not frozen[i]:
            for j in range(nr):
                th[j] *= leak_factor
        if abs(s1[i]) > dead_zone * phi1[i]:
            pushes = u != u_unsat and (u_unsat > 0) == (-b1_sign[i] * s1[i] > 0)
            if adapt_when_saturated or not pushes:
                if not frozen[i]:
                    c = -eta_theta * b1_sign[i] * s1[i] * dt
                    for j in range(nr):
                        th[j] += W[j] * c
                    for j in range(nr):
                        prod[j] = th[j] * th[j]
                    norm = math.sqrt(_pairwise(prod, nr))
                    if not norm <= theta_max:
                        if math.isfinite(norm):
                            f = theta_max / norm
                            for j in range(nr):
                                th[j] *= f
                        else:
                            for j in range(nr):
                                th[j] = 0.0
                k += eta_k * abs(s1[i]) * dt
        k_hat[i] = min(max(k, 0.0), k_max)

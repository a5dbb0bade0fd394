"""
Decoupled sliding surfaces (eqs. 2, 3, 12) and their design from a linearisation.

    s2 = c2 x_sub + x_sub_dot                      (eq. 3)
    z  = sigma sat(s2 / phi_z) z_max                (eq. 12, sigma = z_sign)
    s1 = c1 (x_main - z) + x_main_dot               (eq. 2)

In the linear region of sat, s1 = C x with C = [c1, 1, -c1 k c2, -c1 k] on (main, main_dot, sub,
sub_dot) and k = sigma z_max / phi_z: a linear sliding surface.  ``design_decoupled_surface``
picks c1, c2 and k so that the sliding dynamics of that surface (the zeros of C (sI - A)^-1 B) are
the requested poles: see docs/seesaw_analysis.md.  ``lqr_gain``: the LQR on a linearisation (the LQR baseline, and
the sliding poles of a rig's own model, ``model.lqr_sliding_poles``); ``equivalent_control``: eq. 9 on a model.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import scipy.linalg


def sat(v: float) -> float:
    """
    Saturate v to [-1, 1] (eq. 13).

    sat(v) = clip(v, -1, 1).
    """
    return -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)


def pair_indices(main_pair: int) -> tuple[int, int, int, int]:
    """Return the (main position, main velocity, sub position, sub velocity) indices into the plant state."""
    return (0, 1, 2, 3) if main_pair == 0 else (2, 3, 0, 1)


def decoupled_surfaces(state, idx, c1, c2, phi_z, z_max, z_sign) -> tuple[float, float, float]:
    """Return (s1, s2, z) for the state (plant order) and pair indices ``idx``."""
    s2 = c2 * state[idx[2]] + state[idx[3]]
    z = z_sign * sat(s2 / phi_z) * z_max
    s1 = c1 * (state[idx[0]] - z) + state[idx[1]]
    return s1, s2, z


def linear_surface_row(c1: float, c2: float, k: float, main_pair: int) -> np.ndarray:
    """C (plant state order) of the decoupled surface in the linear region of sat, k = sigma z_max/phi_z."""
    c = np.zeros(4)
    i = pair_indices(main_pair)
    c[i[0]], c[i[1]], c[i[2]], c[i[3]] = c1, 1.0, -c1 * k * c2, -c1 * k
    return c


def sliding_poles(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Poles of the sliding motion on C x = 0 under equivalent control (zeros of C (sI - A)^-1 B)."""
    B = B.reshape(4, 1)
    C = C.reshape(1, 4)
    cb = (C @ B).item()
    if abs(cb) < 1e-12:
        raise ValueError('C B = 0: the surface has no relative degree one, no equivalent control')
    A_eq = A - B @ (C @ A) / cb            # closed loop with u = -(C A x)/(C B): s stays 0
    eig = np.linalg.eigvals(A_eq)
    # one eigenvalue is 0 (the direction of s itself); drop the one closest to 0
    drop = int(np.argmin(np.abs(eig)))
    return np.delete(eig, drop)


@dataclass(frozen=True)
class SurfaceDesign:
    c1: float
    c2: float
    k: float            # sigma * z_max / phi_z
    z_sign: int
    b1_sign: int        # sign of C B, the effective d(s1_dot)/du in the linear region
    poles: tuple
    cb: float = 0.0     # C B itself (1/kg-like: d(s1_dot)/du in the linear region)

    def z_max_for(self, phi_z: float) -> float:
        return abs(self.k) * phi_z


def design_decoupled_surface(A: np.ndarray, B: np.ndarray, poles, main_pair: int) -> SurfaceDesign:
    """
    Choose c1, c2 and k so that the linear-region surface has sliding poles ``poles`` (3 values).

    The numerator of C (sI - A)^-1 B is linear in C; with the main-velocity coefficient fixed to 1
    the three others follow from matching it to (C B) * prod(s - p).  Raises ValueError if the
    result is not a decoupled surface (needs c1 > 0 and c2 > 0).
    """
    poles = np.asarray(poles, dtype=complex)
    if poles.shape != (3,) or (poles.real >= 0).any():
        raise ValueError('need three poles with negative real part')
    target = np.real(np.poly(poles))                     # monic degree-3 coefficients
    B = np.asarray(B, dtype=float).reshape(4)
    # n_k(s) = [adj(sI - A) B]_k, from s = samples (exact for degree <= 3 polynomials)
    samples = np.array([1.0, 2.0, 3.0, 5.0, 7.0])
    N = np.zeros((4, 4))    # N[k] = coefficients (deg 3..0) of n_k(s)
    vals = np.array([np.linalg.det(s * np.eye(4) - A) * np.linalg.solve(s * np.eye(4) - A, B) for s in samples])
    V = np.vander(samples, 4)
    for k in range(4):
        N[k] = np.linalg.lstsq(V, vals[:, k], rcond=None)[0]
    i = pair_indices(main_pair)
    free = [i[0], i[2], i[3]]
    # sum_k C_k (N[k] - B_k target) = 0, with C[i[1]] = 1 -> linear equations in the free entries
    M = np.array([N[k] - B[k] * target for k in range(4)]).T      # 4 x 4 (coefficient rows)
    rhs = -M[:, i[1]]
    sol, *_ = np.linalg.lstsq(M[:, free], rhs, rcond=None)
    C = np.zeros(4)
    C[i[1]] = 1.0
    C[free] = sol
    if not np.allclose(M @ C, 0.0, atol=1e-6 * max(1.0, np.abs(M).max())):
        raise ValueError('requested poles cannot be placed with a surface of this pairing')
    c1 = C[i[0]]
    if c1 <= 0:
        raise ValueError(f'design gives c1 = {c1:.4g} <= 0: not a decoupled surface for these poles')
    k = -C[i[3]] / c1
    if abs(k) < 1e-12:
        raise ValueError('design gives no coupling (k = 0)')
    c2 = C[i[2]] / C[i[3]]
    if c2 <= 0:
        raise ValueError(f'design gives c2 = {c2:.4g} <= 0: not a decoupled surface for these poles')
    cb = float(C @ B)
    return SurfaceDesign(c1=float(c1), c2=float(c2), k=float(k), z_sign=int(math.copysign(1, k)),
                         b1_sign=int(math.copysign(1, cb)), poles=tuple(poles.tolist()), cb=cb)


def equivalent_control(state, idx, g, s1: float, s2: float, model) -> tuple[float, float]:
    """
    Return (u_eq, b_eff): u_eq = -(a + r s1)/b_eff (eq. 9) on ``model``, the force that gives s1_dot = -r s1.

    s1_dot = a + b_eff u from the model's control-affine form (``model.affine_terms``), z's slope included while
    |s2| < phi_z (k_z = sigma z_max/phi_z) and 0 once z saturates:
    a = c1 (x_m_dot - k_z (c2 x_s_dot + f_s)) + f_m, b_eff = b_m - c1 k_z b_s; u_eq = 0 where |b_eff| < 1e-6 (no
    grip).  r = reach_rate_per_s.  Used by DSMC and by DSMFNNC with ``equivalent_control: model``.
    """
    _, vm, _, vs = idx                          # velocity indices of the main and the sub pair
    f, b = model.affine_terms(state)           # per pair: drift at u = 0, input gain
    fm, fs = (f[0], f[1]) if g['main_pair'] == 0 else (f[1], f[0])
    bm, bs = (b[0], b[1]) if g['main_pair'] == 0 else (b[1], b[0])
    kz = g['z_sign'] * g['z_max'] / g['phi_z'] if abs(s2) < g['phi_z'] else 0.0
    a = g['c1'] * (state[vm] - kz * (g['c2'] * state[vs] + fs)) + fm
    beff = bm - g['c1'] * kz * bs
    if abs(beff) < 1e-6:
        return 0.0, beff
    return -(a + g['reach_rate_per_s'] * s1) / beff, beff


def lqr_gain(A: np.ndarray, B: np.ndarray, q_diag, r: float) -> np.ndarray:
    """K of u = -K x minimising the integral of x'Qx + r u^2 (continuous Riccati equation)."""
    Q = np.diag(np.asarray(q_diag, dtype=float))
    R = np.array([[float(r)]])
    P = scipy.linalg.solve_continuous_are(A, B.reshape(4, 1), Q, R)
    return (np.linalg.solve(R, B.reshape(4, 1).T @ P)).reshape(4)

"""Hysteresis with minor loops and return-point memory (`plant.hysteresis: madill-wang`).

The martensite fraction xi follows two major branches in the Clausius-Clapeyron variable
u = T - b sigma (docs/plant-hysteresis.md):

    heating (M->A)  xi_h(u) = 1 / (1 + exp(a (u - c)))
    cooling (A->M)  xi_c(u) = 1 / (1 + exp(a (u - c + shift + (b - b_cool) sigma)))

After a reversal of u at (u_r, xi_r) the wire follows the major branch of the new direction
rescaled to pass through the reversal point and through the reversal point before it (the
target), Madill and Wang's minor-loop rule:

    xi(u) = xi_g + (xi_r - xi_g) (f(u) - f(u_g)) / (f(u_r) - f(u_g)),   f = xi_h or xi_c

so every minor loop closes on the point where it started, and once u passes that point the two
reversal points are forgotten and the outer branch goes on (return-point memory, wiping out).
The reversal points are a stack per row; its two bottom entries are the ends of the major loop,
(u = +inf, xi = 0) and (u = -inf, xi = 1).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

DEPTH = 32          # reversal points kept per wire; deeper nests drop their oldest loop
_HOT, _COLD = 0, 1  # which major-loop end the bottom entries are


def initial_state(rows: int, u0: np.ndarray, heating: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                             np.ndarray]:
    """(stack_u, stack_xi, depth, extreme_u) of wires on a major branch at u0: heating (a wire
    that starts cold, martensite) or cooling (one that starts hot, austenite)."""
    stack_u = np.zeros((rows, DEPTH))
    stack_xi = np.zeros((rows, DEPTH))
    hot, cold = (0, 1) if heating else (1, 0)
    stack_u[:, hot], stack_xi[:, hot] = math.inf, 0.0
    stack_u[:, cold], stack_xi[:, cold] = -math.inf, 1.0
    return stack_u, stack_xi, np.full(rows, 2, dtype=np.int64), np.array(u0, dtype=np.float64)


@njit(cache=True, nogil=True, inline="always")
def _major(u: float, heating: bool, a: float, c: float, cool_offset: float) -> float:
    if u == math.inf:
        return 0.0
    if u == -math.inf:
        return 1.0
    x = u - c if heating else u - c + cool_offset
    return 0.5 - 0.5 * math.tanh(0.5 * a * x)


@njit(cache=True, nogil=True, inline="always")
def branch_ends(stack_u: np.ndarray, stack_xi: np.ndarray, row: int, d: int, a: float, c: float,
                cool_offset: float) -> tuple[bool, float, float, float, float]:
    """(heating, f(u_s), f(u_g), xi_s, xi_g) of the branch row is on at stack depth d, for
    branch_value. They change only when the depth does (see `_move`), so a caller that steps
    many times keeps them and saves two tanh per step."""
    us, xs, ug, xg = stack_u[row, d - 1], stack_xi[row, d - 1], stack_u[row, d - 2], stack_xi[row, d - 2]
    heating = ug > us
    return heating, _major(us, heating, a, c, cool_offset), _major(ug, heating, a, c, cool_offset), xs, xg


@njit(cache=True, nogil=True, inline="always")
def branch_value(u: float, heating: bool, fs: float, fg: float, xs: float, xg: float, a: float, c: float,
                 cool_offset: float) -> float:
    """xi at u on the branch from (u_s, xs) to its target (u_g, xg), given branch_ends."""
    den = fs - fg
    if abs(den) < 1e-300:
        return xs
    x = xg + (xs - xg) * (_major(u, heating, a, c, cool_offset) - fg) / den
    lo, hi = (xg, xs) if xg < xs else (xs, xg)
    return min(max(x, lo), hi)


@njit(cache=True, nogil=True)
def branch_xi(u: float, us: float, xs: float, ug: float, xg: float, a: float, c: float,
              cool_offset: float) -> float:
    """xi on the branch that starts at (us, xs) and ends at its target (ug, xg)."""
    heating = ug > us
    return branch_value(u, heating, _major(us, heating, a, c, cool_offset), _major(ug, heating, a, c, cool_offset),
                        xs, xg, a, c, cool_offset)


@njit(cache=True, nogil=True, inline="always")
def quiet(u: float, d: int, us: float, ug: float, ue: float) -> bool:
    """Whether a move to u from the extreme ue, on the branch from us toward ug at depth d, is
    neither a reversal nor a wipe-out: then `_move` only sets the extreme to u. A caller tests this
    first, with scalars, and calls `_move` only when it is false: numba increfs and decrefs every
    array a call is handed (atomic operations), which cost more than a quiet move itself."""
    heating = ug > us
    if (heating and u < ue) or (not heating and u > ue):
        return False
    return d <= 2 or not ((heating and u >= ug) or (ug < us and u <= ug))


@njit(cache=True, nogil=True)
def _move(i: int, u: float, stack_u: np.ndarray, stack_xi: np.ndarray, depth: np.ndarray, extreme_u: np.ndarray,
          a: float, c: float, cool_offset: float) -> int:
    """The stack half of `step`: reversal and wiping out for a move of row i to u; returns the depth.

    Every change of the stack changes the depth (a push adds one, a wipe-out takes two), so a caller
    may keep the branch's end values while the depth stays the same."""
    d = depth[i]
    us, ug = stack_u[i, d - 1], stack_u[i, d - 2]
    heating = ug > us
    ue = extreme_u[i]
    if (heating and u < ue) or (not heating and u > ue):
        # the motion reverses at the extreme reached on the branch: a new reversal point
        xe = branch_xi(ue, us, stack_xi[i, d - 1], ug, stack_xi[i, d - 2], a, c, cool_offset)
        if d == stack_u.shape[1]:
            # full: forget the outermost minor loop (the pair above the major-loop ends)
            for q in range(2, d - 2):
                stack_u[i, q] = stack_u[i, q + 2]
                stack_xi[i, q] = stack_xi[i, q + 2]
            d -= 2
        stack_u[i, d] = ue
        stack_xi[i, d] = xe
        d += 1
    extreme_u[i] = u
    # wiping out: past the point where the current minor loop started, the loop is closed
    while d > 2:
        us, ug = stack_u[i, d - 1], stack_u[i, d - 2]
        if (ug > us and u >= ug) or (ug < us and u <= ug):
            d -= 2
        else:
            break
    depth[i] = d
    return d


@njit(cache=True, nogil=True)
def step(i: int, u: float, stack_u: np.ndarray, stack_xi: np.ndarray, depth: np.ndarray, extreme_u: np.ndarray,
         a: float, c: float, cool_offset: float) -> float:
    """Move row i's wire to u; return its xi. The path from the previous u is monotonic."""
    d = _move(i, u, stack_u, stack_xi, depth, extreme_u, a, c, cool_offset)
    return branch_xi(u, stack_u[i, d - 1], stack_xi[i, d - 1], stack_u[i, d - 2], stack_xi[i, d - 2],
                     a, c, cool_offset)


@njit(cache=True, nogil=True)
def advance_lumped(
    t0: np.ndarray, xi0: np.ndarray, sigma: np.ndarray, n_on: np.ndarray, conducting: np.ndarray,
    emf: np.ndarray, tamb: np.ndarray, h_factor: np.ndarray, series_ohm: float, dt_s: float,
    conductance_w_c: float, heat_capacity_j_c: float, a: float, b: float, b_cool: float, c: float,
    shift: float, rp: np.ndarray, latent_j: float, strain0: float, strain1: float, modulus_mpa: float,
    length_m: float,
    stack_u: np.ndarray, stack_xi: np.ndarray, depth: np.ndarray, extreme_u: np.ndarray,
    r: np.ndarray, t_end: np.ndarray, xi_end: np.ndarray, strain: np.ndarray, length: np.ndarray,
    r_end: np.ndarray, power_w: np.ndarray,
) -> None:
    """One PWM period of lumped wires with this hysteresis: the same thermal solution as the play
    plant (closed-form exponentials, power from R at the period's start, latent heat split off at
    the period's end), xi stepped sample by sample over the ON window and once at the period's end."""
    rows, n = r.shape
    a0, a1, a_s, d0, d1, d_s = rp[0], rp[1], rp[2], rp[3], rp[4], rp[5]
    for i in range(rows):
        s = sigma[i]
        bs = b * s
        cool_offset = shift + (b - b_cool) * s
        r0 = ((t0[i] * d1 + (d0 + d_s * s)) * xi0[i] + t0[i] * a1) + (a0 + a_s * s)
        current = emf[i] / (series_ohm + r0) if n_on[i] > 0 and conducting[i] else 0.0
        p = current * current * r0
        g = conductance_w_c * h_factor[i]
        t_inf = tamb[i] + p / g
        k = g * (dt_s / heat_capacity_j_c)
        span = t0[i] - t_inf
        m = n_on[i]
        t_on = t0[i]
        x = xi0[i]
        # branch_xi along the ON window with the branch's end values kept while the stack stands
        # still (the same numbers as `step`, two tanh fewer per sample)
        d_branch = -1
        heating = False
        fs = fg = xs = xg = 0.0
        for j in range(m + 1):
            t_on = math.exp(-k * j) * span + t_inf
            u = t_on - bs
            d = depth[i]
            if quiet(u, d, stack_u[i, d - 1], stack_u[i, d - 2], extreme_u[i]):
                extreme_u[i] = u
            else:
                d = _move(i, u, stack_u, stack_xi, depth, extreme_u, a, c, cool_offset)
            if d != d_branch:
                d_branch = d
                heating, fs, fg, xs, xg = branch_ends(stack_u, stack_xi, i, d, a, c, cool_offset)
            x = branch_value(u, heating, fs, fg, xs, xg, a, c, cool_offset)
            if j < n:
                r[i, j] = ((t_on * d1 + (d0 + d_s * s)) * x + t_on * a1) + (a0 + a_s * s)
        for j in range(m, n):
            r[i, j] = r[i, m - 1] if m > 0 else r0
        te = tamb[i] + (t_on - tamb[i]) * math.exp(-k * (n - m))
        xe = x
        for settle in range(2 if latent_j > 0.0 else 1):
            if settle:
                # the period's transformation absorbs (M->A) or releases (A->M) L m dxi, taken from
                # the sensible heat; the wire then moves to the corrected temperature
                te = te - latent_j * (xi0[i] - xe) / heat_capacity_j_c
            # `step` to te, its quiet case without the arrays' reference counts
            u = te - bs
            d = depth[i]
            if quiet(u, d, stack_u[i, d - 1], stack_u[i, d - 2], extreme_u[i]):
                extreme_u[i] = u
            else:
                d = _move(i, u, stack_u, stack_xi, depth, extreme_u, a, c, cool_offset)
            xe = branch_xi(u, stack_u[i, d - 1], stack_xi[i, d - 1], stack_u[i, d - 2], stack_xi[i, d - 2], a, c,
                           cool_offset)
        t_end[i] = te
        xi_end[i] = xe
        st = xe * (strain0 + strain1 * s)
        strain[i] = st
        length[i] = length_m * ((1.0 + s / modulus_mpa) + st / 100.0)
        r_end[i] = ((te * d1 + (d0 + d_s * s)) * xe + te * a1) + (a0 + a_s * s)
        power_w[i] = p * (m / n)


@njit(cache=True, nogil=True)
def trace(u: np.ndarray, stack_u: np.ndarray, stack_xi: np.ndarray, depth: np.ndarray, extreme_u: np.ndarray,
          a: float, c: float, cool_offset: float, out: np.ndarray) -> None:
    """xi along a path of u (one wire, row 0): for plots and tests of the loop itself."""
    for j in range(u.size):
        out[j] = step(0, u[j], stack_u, stack_xi, depth, extreme_u, a, c, cool_offset)

"""A wire of `plant.segments` lumps along its length (docs/plant-hysteresis.md, segmented wire).

Each segment is the lumped plant of its length (heat capacity, convection, latent heat, R and
strain all pro rata) with its own T and xi and its own hysteresis memory. Neighbours exchange
heat by axial conduction G_s = k A N / L; the two end segments lose heat into their clamps,
G_clamp (T_clamp - T). One current flows through all of them: I = E / (R_series + sum R_k).

The conduction and clamp fluxes are held at their period-start values for the period: the
axial time constant C_k / G_s is minutes, the period 40 ms. Within the period each segment's T
then follows the same closed-form exponentials as the lumped plant, sample by sample.
One segment is not run here: WireBatch keeps the lumped kernels, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from smad.plant.hysteresis import _move as _loop_move
from smad.plant.hysteresis import branch_ends, branch_value, branch_xi, quiet

PLAY, MADILL_WANG = 0, 1


@njit(cache=True, nogil=True, inline="always")
def _logistic(x: float) -> float:
    return 0.5 - 0.5 * math.tanh(0.5 * x)


@njit(cache=True, nogil=True)
def advance_segments(
    temp: np.ndarray, xi: np.ndarray, sigma: np.ndarray, n_on: np.ndarray, conducting: np.ndarray,
    emf: np.ndarray, tamb: np.ndarray, h_factor: np.ndarray, series_ohm: float, dt_s: float,
    p: np.ndarray, rp: np.ndarray, model: int,
    stack_u: np.ndarray, stack_xi: np.ndarray, depth: np.ndarray, extreme_u: np.ndarray,
    r: np.ndarray, t_mean: np.ndarray, xi_mean: np.ndarray, strain: np.ndarray, length: np.ndarray,
    r_end: np.ndarray, power_w: np.ndarray,
) -> None:
    """temp, xi: (rows, N) state, updated in place. p = (conductance_w_c, heat_capacity_j_c, a, b,
    b_cool, c, shift, latent_j, strain0, strain1, modulus_mpa, length_m, g_axial_w_c, g_clamp_w_c,
    clamp_offset_c), all for the whole wire (divided by N here). Hysteresis state row of segment
    k of wire i is i * N + k."""
    rows, n_seg = temp.shape
    n = r.shape[1]
    g_wire, cap_wire, a, b, b_cool, c, shift = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    latent_wire, strain0, strain1, modulus, length_m = p[7], p[8], p[9], p[10], p[11]
    g_ax, g_clamp, clamp_offset = p[12], p[13], p[14]
    a0, a1, a_s, d0, d1, d_s = rp[0], rp[1], rp[2], rp[3], rp[4], rp[5]
    inv = 1.0 / n_seg
    cap = cap_wire * inv
    latent = latent_wire * inv
    t_inf = np.empty(n_seg)
    t_inf_off = np.empty(n_seg)
    k_rate = np.empty(n_seg)
    span = np.empty(n_seg)
    t_now = np.empty(n_seg)
    x_now = np.empty(n_seg)
    # madill-wang along the ON window: each segment's branch end values kept while its stack stands
    # still (as advance_lumped does: the same numbers as `step`, two tanh fewer per sample)
    d_branch = np.empty(n_seg, dtype=np.int64)
    up = np.empty(n_seg, dtype=np.bool_)
    f_s = np.empty(n_seg)
    f_g = np.empty(n_seg)
    x_s = np.empty(n_seg)
    x_g = np.empty(n_seg)
    for i in range(rows):
        s = sigma[i]
        bs = b * s
        cool_offset = shift + (b - b_cool) * s
        r_sum = 0.0
        for q in range(n_seg):
            r_sum += inv * (((temp[i, q] * d1 + (d0 + d_s * s)) * xi[i, q] + temp[i, q] * a1) + (a0 + a_s * s))
        current = emf[i] / (series_ohm + r_sum) if n_on[i] > 0 and conducting[i] else 0.0
        t_clamp = tamb[i] + clamp_offset
        p_total = 0.0
        for q in range(n_seg):
            tq = temp[i, q]
            r_q = inv * (((tq * d1 + (d0 + d_s * s)) * xi[i, q] + tq * a1) + (a0 + a_s * s))
            p_q = current * current * r_q
            p_total += p_q
            # conduction from the neighbours (or the clamp at the ends), frozen over the period
            flux = 0.0
            flux += g_ax * (temp[i, q - 1] - tq) if q > 0 else g_clamp * (t_clamp - tq)
            flux += g_ax * (temp[i, q + 1] - tq) if q < n_seg - 1 else g_clamp * (t_clamp - tq)
            g = g_wire * inv * h_factor[i]
            t_inf[q] = tamb[i] + (p_q + flux) / g
            t_inf_off[q] = tamb[i] + flux / g
            k_rate[q] = g * (dt_s / cap)
            span[q] = tq - t_inf[q]
            x_now[q] = xi[i, q]
        m = n_on[i]
        d_branch[:] = -1
        for j in range(m + 1):
            r_tot = 0.0
            for q in range(n_seg):
                t = math.exp(-k_rate[q] * j) * span[q] + t_inf[q]
                t_now[q] = t
                if model == MADILL_WANG:
                    row = i * n_seg + q
                    u = t - bs
                    d = depth[row]
                    if quiet(u, d, stack_u[row, d - 1], stack_u[row, d - 2], extreme_u[row]):
                        extreme_u[row] = u
                    else:
                        d = _loop_move(row, u, stack_u, stack_xi, depth, extreme_u, a, c, cool_offset)
                    if d != d_branch[q]:
                        d_branch[q] = d
                        up[q], f_s[q], f_g[q], x_s[q], x_g[q] = branch_ends(stack_u, stack_xi, row, d, a, c,
                                                                            cool_offset)
                    x_now[q] = branch_value(u, up[q], f_s[q], f_g[q], x_s[q], x_g[q], a, c, cool_offset)
                else:
                    x_now[q] = _play(x_now[q], t, s, a, b, b_cool, c, shift)
                r_tot += inv * (((t * d1 + (d0 + d_s * s)) * x_now[q] + t * a1) + (a0 + a_s * s))
            if j < n:
                r[i, j] = r_tot
        for j in range(m, n):
            r[i, j] = r[i, m - 1] if m > 0 else r_sum
        t_sum = 0.0
        x_sum = 0.0
        r_tot = 0.0
        for q in range(n_seg):
            row = i * n_seg + q
            te = t_inf_off[q] + (t_now[q] - t_inf_off[q]) * math.exp(-k_rate[q] * (n - m))
            xe = x_now[q]
            for settle in range(2 if latent > 0.0 else 1):
                if settle:   # latent heat, as in advance_lumped
                    te = te - latent * (xi[i, q] - xe) / cap
                if model == MADILL_WANG:   # `step` to te, its quiet case without reference counts
                    u = te - bs
                    d = depth[row]
                    if quiet(u, d, stack_u[row, d - 1], stack_u[row, d - 2], extreme_u[row]):
                        extreme_u[row] = u
                    else:
                        d = _loop_move(row, u, stack_u, stack_xi, depth, extreme_u, a, c, cool_offset)
                    xe = branch_xi(u, stack_u[row, d - 1], stack_xi[row, d - 1], stack_u[row, d - 2],
                                   stack_xi[row, d - 2], a, c, cool_offset)
                else:
                    xe = _play(xe, te, s, a, b, b_cool, c, shift)
            temp[i, q] = te
            xi[i, q] = xe
            t_sum += te
            x_sum += xe
            r_tot += inv * (((te * d1 + (d0 + d_s * s)) * xe + te * a1) + (a0 + a_s * s))
        t_mean[i] = t_sum * inv
        xi_mean[i] = x_sum * inv
        st = xi_mean[i] * (strain0 + strain1 * s)
        strain[i] = st
        length[i] = length_m * ((1.0 + s / modulus) + st / 100.0)
        r_end[i] = r_tot
        power_w[i] = p_total * (m / n)


@njit(cache=True, nogil=True, inline="always")
def _play(x: float, t: float, s: float, a: float, b: float, b_cool: float, c: float, shift: float) -> float:
    """Play hysteresis: xi only moves where a major branch pushes it (scalars only, as `quiet`)."""
    heat = _logistic(a * (t - b * s - c))
    cool = _logistic(a * (t - b_cool * s - c + shift))
    return min(max(x, cool), heat)

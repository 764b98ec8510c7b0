"""Compiled analogue front end: one PWM period of samples for every row, for FrontEndBatch.sample.

The arithmetic is the numpy version's, operation for operation and in the same order (no
fastmath), so the codes are bit-for-bit what numpy gave. The supply ripple is the same for every
row and is computed once per period by numpy.
"""

from __future__ import annotations

import numpy as np
from numba import njit

R_NORMAL, R_OPEN, R_SHORT = 0, 1, 2


@njit(cache=True, nogil=True, inline="always")
def max_on(n_on: np.ndarray) -> int:
    m = 0
    for i in range(n_on.size):
        m = max(m, n_on[i])
    return m


@njit(cache=True, nogil=True, inline="always")
def _code(volts: float, scale: float, full_scale: int) -> np.int16:
    c = np.rint(volts * scale)
    if c < -full_scale - 1:
        c = -full_scale - 1
    if c > full_scale:
        c = full_scale
    return np.int16(c)


@njit(cache=True, nogil=True)
def sample_period(
    n_on: np.ndarray, r_ohm: np.ndarray, emf_v: np.ndarray, t0_s: float, t_offsets: np.ndarray,
    noise: np.ndarray, offsets: np.ndarray, r_mode: np.ndarray, vs_div: np.ndarray, tc_open: np.ndarray,
    tc_reading_c: np.ndarray, displacement_mm: np.ndarray, p: np.ndarray, transient_weight: np.ndarray,
    full_scale: int, blocks: np.ndarray, first_seq: int, t_us_step: int,
) -> None:
    """p = (ripple_v, r_o, source_ohm, b, vs_sag, vd_kick, vd_gain, vd_rail, vd_div, tc_open_v, adc_scale,
    open_ohm, short_ohm, ripple_w, tc_offset_c, tc_c_per_v, counts_per_mm);
    noise is the shared (sample, channel) table, row i reads it from offsets[i].
    blocks: (rows, n) SAMPLE_DTYPE, written a whole sample at a time (its field views would be five
    strided arrays: more address arithmetic than the sample's own); its seq and t_us too, as `stamp`
    writes them, unless t_us_step < 0 (the caller stamps)."""
    ripple_v, r_o, source_ohm, b = p[0], p[1], p[2], p[3]
    vs_sag, vd_kick, vd_gain, vd_rail, vd_div = p[4], p[5], p[6], p[7], p[8]
    tc_open_v, adc_scale, open_ohm, short_ohm = p[9], p[10], p[11], p[12]
    ripple_w, tc_offset_c, tc_c_per_v, counts_per_mm = p[13], p[14], p[15], p[16]
    rows, n = r_ohm.shape
    k = transient_weight.size
    stamping = t_us_step >= 0
    # the supply ripple, the same for every row; only ON samples read it
    phase = t0_s * ripple_w
    ripple = np.empty(n)
    for j in range(min(max_on(n_on), n)):
        ripple[j] = np.sin(t_offsets[j] * ripple_w + phase)
    for i in range(rows):
        off = offsets[i]
        mode = r_mode[i]
        e_row = emf_v[i]
        tc_row = (tc_reading_c[i] + tc_offset_c) / tc_c_per_v
        counts = np.rint(displacement_mm[i] * counts_per_mm)
        div = vs_div[i]
        m = n_on[i]
        tc_is_open = tc_open[i]
        for j in range(n):
            out = blocks[i, j]
            if stamping:
                seq = first_seq + j
                out.seq = seq
                out.t_us = seq * t_us_step
            nz = noise[off + j]
            if j < m:
                if mode == R_OPEN:
                    r = open_ohm
                elif mode == R_SHORT:
                    r = short_ohm
                else:
                    r = r_ohm[i, j]
                e = ripple[j] * ripple_v + e_row
                leg = r + r_o
                droop = 1.0 if mode == R_OPEN else leg / (leg + source_ohm)
                vb = droop * e
                vd = r / leg
                vd -= b
                vd *= vb
                if j < k:
                    w = transient_weight[j]
                    vb *= 1.0 - vs_sag * w
                    vd *= 1.0 - vs_sag * w
                    vd += vd_kick * w
                vs_v = nz[0] + vb * div
                vd_v = (nz[1] + vd) * vd_gain
                vd_v = min(max(vd_v, 0.0), vd_rail) * vd_div
                out.gate = 1
            else:
                # gate OFF: the bridge is unpowered, the channels read their noise alone
                vs_v = nz[0]
                vd_v = min(max(nz[1] * vd_gain, 0.0), vd_rail) * vd_div
                out.gate = 0
            tc_v = tc_open_v if tc_is_open else nz[2] + tc_row
            out.vs_code = _code(vs_v, adc_scale, full_scale)
            out.vd_code = _code(vd_v, adc_scale, full_scale)
            out.tamb_code = _code(tc_v, adc_scale, full_scale)
            out.enc_count = counts


@njit(cache=True, nogil=True)
def stamp(seq: np.ndarray, t_us: np.ndarray, first_seq: int, t_us_step: int) -> None:
    """Sequence numbers and board timestamps of a (rows, n) block: sample k of the run is seq k."""
    rows, n = seq.shape
    for i in range(rows):
        for j in range(n):
            s = first_seq + j
            seq[i, j] = s
            t_us[i, j] = s * t_us_step


@njit(cache=True, nogil=True)
def pwm_ticks(duty: np.ndarray, u: np.ndarray, ticks: int, dither: bool, golden: float, out: np.ndarray) -> None:
    """PwmDriver.ticks_on for every row; u (the rows' dither phases) advances in place."""
    for i in range(duty.size):
        d = duty[i]
        if not d > 0.0:  # also NaN: a NaN duty must never heat
            out[i] = 0
            continue
        x = min(d, 1.0) * ticks
        if dither:
            u[i] = (u[i] + golden) % 1.0
            ui = u[i] if u[i] > 0.0 else 0.5
            n = np.ceil(x + ui - 1.0)
        else:
            n = np.ceil(x - 1.0) if x != np.trunc(x) else np.trunc(x)
        out[i] = max(0, min(ticks, int(n)))


@njit(cache=True, nogil=True)
def heating_emf_rows(t0_s: float, t_offsets: np.ndarray, ripple_w: float, ripple_v: float, n_on: np.ndarray,
                     emf: np.ndarray, out: np.ndarray) -> None:
    """FrontEndBatch.heating_emf, operation for operation: the rms of emf + ripple over each row's
    ON samples (numpy's cumsum is a running sum, so the sums here are the same numbers)."""
    n = t_offsets.size
    sum_r = np.empty(n + 1)
    sum_r2 = np.empty(n + 1)
    sum_r[0] = 0.0
    sum_r2[0] = 0.0
    acc = 0.0
    acc2 = 0.0
    for j in range(min(max_on(n_on), n)):  # no row reads the sums beyond its ON window
        r = np.sin((t_offsets[j] + t0_s) * ripple_w) * ripple_v
        acc = r if j == 0 else acc + r
        acc2 = r * r if j == 0 else acc2 + r * r
        sum_r[j + 1] = acc
        sum_r2[j + 1] = acc2
    for i in range(emf.size):
        m = n_on[i]
        e = emf[i]
        if m > 0:
            mean_sq = e * e + (2.0 * e * sum_r[m] + sum_r2[m]) / m
            out[i] = np.sqrt(max(mean_sq, 0.0))
        else:
            out[i] = e

"""One PWM period of a batch of emulated boards in one or two compiled calls (EmulatedBoards.run_period).

The per-period steps the board ran as separate kernels with Python between them (PWM ticks,
chamber ambient, convection noise, heating EMF, the wire, sequence stamps, the encoder, the
analogue chain and ADC) are called here from one compiled function, so a period pays one
dispatch instead of eight and no numpy temporaries. Each step is the same compiled function as
before (smad/chain/kernel.py, smad/plant/kernel.py, hysteresis.py, segments.py) or the same
arithmetic in the same order, so the samples and the truth are bit-for-bit those of the
step-by-step path, which stays for faults, supply steps and the pair mechanics.

The play plant needs numpy's own tanh between its two halves (smad/plant/kernel.py), so it runs
as `play_heat`, numpy's tanh, `play_finish`; madill-wang and segmented wires are one call.

numba caches each function by its own file: after editing a kernel this one calls, delete the
__pycache__ *.nbi/*.nbc files of this module (CI and a fresh clone compile anew anyway).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from smad.chain.kernel import heating_emf_rows, pwm_ticks, sample_period
from smad.plant.hysteresis import advance_lumped
from smad.plant.kernel import chamber_rows, finish_period, heat_grid
from smad.plant.segments import advance_segments

# fp: the board's float parameters (EmulatedBoards._fused_floats)
F_GOLDEN, F_RIPPLE_W, F_RIPPLE_V, F_CONV_A, F_CONV_C, F_SERIES_OHM, F_DT_S = 0, 1, 2, 3, 4, 5, 6
# ip: its integer parameters
I_TICKS, I_DITHER, I_CONVECTION, I_FULL_SCALE, I_T_US_STEP, I_TC_CHANNELS = 0, 1, 2, 3, 4, 5
# lp: the lumped wire's parameters (WireBatch.lumped_params)
(L_CONDUCTANCE, L_HEAT_CAPACITY, L_A, L_B, L_B_COOL, L_C, L_SHIFT, L_LATENT, L_STRAIN0, L_STRAIN1, L_MODULUS,
 L_LENGTH, L_HALF_A) = range(13)


@njit(cache=True, nogil=True)
def copy_thermocouple(blocks: np.ndarray, channels: int) -> None:
    """One thermocouple per board of C channels (rows b*C .. b*C + C-1): every channel's sample carries
    channel 0's reading. Compiled: numpy copies a field of the packed sample dtype element by element
    through its unaligned path, ~10x the cost of this loop (and of the rest of a board's bookkeeping)."""
    rows, n = blocks.shape
    for r in range(rows):
        c = r % channels
        if c == 0:
            continue
        first = r - c
        for j in range(n):
            blocks[r, j].tamb_code = blocks[first, j].tamb_code


@njit(cache=True, nogil=True)
def _inputs(
    t0_s: float, duty: np.ndarray, pwm_u: np.ndarray, chamber: bool, ch_setpoint: np.ndarray,
    ch_band: np.ndarray, ch_cycle: np.ndarray, ch_phase: np.ndarray, ch_static: np.ndarray,
    ch_static_c: np.ndarray, ch_rows: np.ndarray, conv_x: np.ndarray, conv_pool: np.ndarray, conv_col: int,
    t_offsets: np.ndarray, emf: np.ndarray, fp: np.ndarray, ip: np.ndarray,
    tamb: np.ndarray, n_on: np.ndarray, h_factor: np.ndarray, heat_emf: np.ndarray,
) -> None:
    """PwmDrivers.ticks_on, AmbientRows.advance's chamber rows (tamb's other rows are filled by the
    caller), ConvectionNoiseRows.advance (conv_x in place) and FrontEndBatch.heating_emf."""
    pwm_ticks(duty, pwm_u, ip[I_TICKS], ip[I_DITHER] != 0, fp[F_GOLDEN], n_on)
    if chamber:
        chamber_rows(t0_s, ch_setpoint, ch_band, ch_cycle, ch_phase, ch_static, ch_static_c, ch_rows, tamb)
    if ip[I_CONVECTION] != 0:
        a, c = fp[F_CONV_A], fp[F_CONV_C]
        for i in range(conv_x.size):
            # numpy's a * x + (std sqrt(1 - a^2)) * pool, then maximum(0.2, 1 + x), element by element
            x = a * conv_x[i] + c * conv_pool[i, conv_col]
            conv_x[i] = x
            h = 1.0 + x
            h_factor[i] = h if h > 0.2 else 0.2
    else:
        h_factor[:] = 1.0
    heating_emf_rows(t0_s, t_offsets, fp[F_RIPPLE_W], fp[F_RIPPLE_V], n_on, emf, heat_emf)


@njit(cache=True, nogil=True)
def _outputs(
    t0_s: float, first_seq: int, n_on: np.ndarray, r: np.ndarray, emf: np.ndarray, t_offsets: np.ndarray,
    noise: np.ndarray, offsets: np.ndarray, r_mode: np.ndarray, vs_div: np.ndarray, tc_open: np.ndarray,
    tc_reading: np.ndarray, length0: np.ndarray, length: np.ndarray, chain_p: np.ndarray,
    transient_weight: np.ndarray, ip: np.ndarray, blocks: np.ndarray, displacement: np.ndarray,
) -> None:
    """The board's stamps, the encoder ((length0 - length) * 1000 mm) and FrontEndBatch.sample into
    blocks (SAMPLE_DTYPE), in one pass over the samples."""
    for i in range(length.size):
        displacement[i] = (length0[i] - length[i]) * 1000.0
    sample_period(n_on, r, emf, t0_s, t_offsets, noise, offsets, r_mode, vs_div, tc_open, tc_reading, displacement,
                  chain_p, transient_weight, ip[I_FULL_SCALE], blocks, first_seq, ip[I_T_US_STEP])
    channels = ip[I_TC_CHANNELS]
    if channels > 1:
        copy_thermocouple(blocks, channels)


@njit(cache=True, nogil=True)
def play_heat(
    t0_s: float, duty: np.ndarray, pwm_u: np.ndarray, chamber: bool, ch_setpoint: np.ndarray,
    ch_band: np.ndarray, ch_cycle: np.ndarray, ch_phase: np.ndarray, ch_static: np.ndarray,
    ch_static_c: np.ndarray, ch_rows: np.ndarray, conv_x: np.ndarray, conv_pool: np.ndarray, conv_col: int,
    t_offsets: np.ndarray, emf: np.ndarray, fp: np.ndarray, ip: np.ndarray,
    tamb: np.ndarray, n_on: np.ndarray, h_factor: np.ndarray, heat_emf: np.ndarray,
    t0: np.ndarray, xi0: np.ndarray, sigma: np.ndarray, conducting: np.ndarray, lp: np.ndarray, rp: np.ndarray,
    temp: np.ndarray, arg: np.ndarray, power_on: np.ndarray, heating: np.ndarray, t_end: np.ndarray,
) -> int:
    """The period's inputs and the play wire's heat_grid; returns how many tanh arguments it packed."""
    _inputs(t0_s, duty, pwm_u, chamber, ch_setpoint, ch_band, ch_cycle, ch_phase, ch_static, ch_static_c,
            ch_rows, conv_x, conv_pool, conv_col, t_offsets, emf, fp, ip, tamb, n_on, h_factor, heat_emf)
    return heat_grid(
        t0, xi0, sigma, n_on, conducting, heat_emf, tamb, h_factor, fp[F_SERIES_OHM], fp[F_DT_S],
        lp[L_CONDUCTANCE], lp[L_HEAT_CAPACITY], lp[L_HALF_A], lp[L_B], lp[L_B_COOL], lp[L_C], lp[L_SHIFT], rp,
        temp, arg, power_on, heating, t_end,
    )


@njit(cache=True, nogil=True)
def play_finish(
    t0_s: float, first_seq: int, xi0: np.ndarray, sigma: np.ndarray, n_on: np.ndarray, tamb: np.ndarray,
    temp: np.ndarray, tanh_arg: np.ndarray, power_on: np.ndarray, heating: np.ndarray, t_end: np.ndarray,
    lp: np.ndarray, rp: np.ndarray, r: np.ndarray, xi_end: np.ndarray, strain: np.ndarray, length: np.ndarray,
    r_end: np.ndarray, power_w: np.ndarray,
    emf: np.ndarray, t_offsets: np.ndarray, noise: np.ndarray, offsets: np.ndarray, r_mode: np.ndarray,
    vs_div: np.ndarray, tc_open: np.ndarray, tc_reading: np.ndarray, length0: np.ndarray, chain_p: np.ndarray,
    transient_weight: np.ndarray, ip: np.ndarray, blocks: np.ndarray, displacement: np.ndarray,
) -> None:
    """The play wire's finish_period (tanh_arg: numpy's tanh of play_heat's arguments), then the samples."""
    finish_period(
        xi0, sigma, n_on, tamb, temp, tanh_arg, power_on, heating, t_end, lp[L_LATENT], lp[L_HEAT_CAPACITY], rp,
        lp[L_STRAIN0], lp[L_STRAIN1], lp[L_MODULUS], lp[L_LENGTH], r, xi_end, strain, length, r_end, power_w,
    )
    _outputs(t0_s, first_seq, n_on, r, emf, t_offsets, noise, offsets, r_mode, vs_div, tc_open, tc_reading,
             length0, length, chain_p, transient_weight, ip, blocks, displacement)


@njit(cache=True, nogil=True)
def loops_period(
    t0_s: float, first_seq: int, duty: np.ndarray, pwm_u: np.ndarray, chamber: bool, ch_setpoint: np.ndarray,
    ch_band: np.ndarray, ch_cycle: np.ndarray, ch_phase: np.ndarray, ch_static: np.ndarray,
    ch_static_c: np.ndarray, ch_rows: np.ndarray, conv_x: np.ndarray, conv_pool: np.ndarray, conv_col: int,
    t_offsets: np.ndarray, emf: np.ndarray, fp: np.ndarray, ip: np.ndarray,
    tamb: np.ndarray, n_on: np.ndarray, h_factor: np.ndarray, heat_emf: np.ndarray,
    t0: np.ndarray, xi0: np.ndarray, sigma: np.ndarray, conducting: np.ndarray, lp: np.ndarray, rp: np.ndarray,
    stack_u: np.ndarray, stack_xi: np.ndarray, depth: np.ndarray, extreme_u: np.ndarray,
    r: np.ndarray, t_end: np.ndarray, xi_end: np.ndarray, strain: np.ndarray, length: np.ndarray,
    r_end: np.ndarray, power_w: np.ndarray,
    noise: np.ndarray, offsets: np.ndarray, r_mode: np.ndarray, vs_div: np.ndarray, tc_open: np.ndarray,
    tc_reading: np.ndarray, length0: np.ndarray, chain_p: np.ndarray, transient_weight: np.ndarray,
    blocks: np.ndarray, displacement: np.ndarray,
) -> None:
    """A whole period of lumped madill-wang wires. tc_reading is what the thermocouple conditioner
    outputs: tamb itself (the fused path is not taken with the 7.2 staircase on)."""
    _inputs(t0_s, duty, pwm_u, chamber, ch_setpoint, ch_band, ch_cycle, ch_phase, ch_static, ch_static_c,
            ch_rows, conv_x, conv_pool, conv_col, t_offsets, emf, fp, ip, tamb, n_on, h_factor, heat_emf)
    advance_lumped(
        t0, xi0, sigma, n_on, conducting, heat_emf, tamb, h_factor, fp[F_SERIES_OHM], fp[F_DT_S],
        lp[L_CONDUCTANCE], lp[L_HEAT_CAPACITY], lp[L_A], lp[L_B], lp[L_B_COOL], lp[L_C], lp[L_SHIFT], rp,
        lp[L_LATENT], lp[L_STRAIN0], lp[L_STRAIN1], lp[L_MODULUS], lp[L_LENGTH],
        stack_u, stack_xi, depth, extreme_u, r, t_end, xi_end, strain, length, r_end, power_w,
    )
    _outputs(t0_s, first_seq, n_on, r, emf, t_offsets, noise, offsets, r_mode, vs_div, tc_open, tc_reading,
             length0, length, chain_p, transient_weight, ip, blocks, displacement)


@njit(cache=True, nogil=True)
def segments_period(
    t0_s: float, first_seq: int, duty: np.ndarray, pwm_u: np.ndarray, chamber: bool, ch_setpoint: np.ndarray,
    ch_band: np.ndarray, ch_cycle: np.ndarray, ch_phase: np.ndarray, ch_static: np.ndarray,
    ch_static_c: np.ndarray, ch_rows: np.ndarray, conv_x: np.ndarray, conv_pool: np.ndarray, conv_col: int,
    t_offsets: np.ndarray, emf: np.ndarray, fp: np.ndarray, ip: np.ndarray,
    tamb: np.ndarray, n_on: np.ndarray, h_factor: np.ndarray, heat_emf: np.ndarray,
    seg_temp: np.ndarray, seg_xi: np.ndarray, sigma: np.ndarray, conducting: np.ndarray, seg_p: np.ndarray,
    rp: np.ndarray, model: int, stack_u: np.ndarray, stack_xi: np.ndarray, depth: np.ndarray, extreme_u: np.ndarray,
    r: np.ndarray, t_end: np.ndarray, xi_end: np.ndarray, strain: np.ndarray, length: np.ndarray,
    r_end: np.ndarray, power_w: np.ndarray,
    noise: np.ndarray, offsets: np.ndarray, r_mode: np.ndarray, vs_div: np.ndarray, tc_open: np.ndarray,
    tc_reading: np.ndarray, length0: np.ndarray, chain_p: np.ndarray, transient_weight: np.ndarray,
    blocks: np.ndarray, displacement: np.ndarray,
) -> None:
    """A whole period of segmented wires (either hysteresis model)."""
    _inputs(t0_s, duty, pwm_u, chamber, ch_setpoint, ch_band, ch_cycle, ch_phase, ch_static, ch_static_c,
            ch_rows, conv_x, conv_pool, conv_col, t_offsets, emf, fp, ip, tamb, n_on, h_factor, heat_emf)
    advance_segments(
        seg_temp, seg_xi, sigma, n_on, conducting, heat_emf, tamb, h_factor, fp[F_SERIES_OHM], fp[F_DT_S], seg_p,
        rp, model, stack_u, stack_xi, depth, extreme_u, r, t_end, xi_end, strain, length, r_end, power_w,
    )
    _outputs(t0_s, first_seq, n_on, r, emf, t_offsets, noise, offsets, r_mode, vs_div, tc_open, tc_reading,
             length0, length, chain_p, transient_weight, ip, blocks, displacement)

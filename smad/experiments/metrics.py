"""Performance metrics of thesis 7.4, on plain numpy arrays (one value per 25 Hz PWM period).

Measured metrics use only what the bench recorded (the 25 Hz resistance record, the encoder);
ground-truth metrics use the plant's true state, which the thesis could not see. The definitions,
with the reasoning behind each choice, are in docs/experiments.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from smad.plant.material import WireModel

PERIOD_S = 0.04                 # the controller's sampling time: t_AD is quantised to this (7.5.1.1)
# A.2.2.4: the thesis's controller had a period's ON-window mean of R_sma one period later, so its
# t_AD ends a period after the start of the period whose R was the peak (smad's t_AD ends there).
THESIS_LAG_PERIODS = 1
NOMINAL_LENGTH_MM = 283.0       # strain is referred to the nominal 28.3 cm wire (Fig. 7.2)
# A resistance maximum counts as "the peak" once R has fallen this far below it before rising
# above it again: tens of times the per-record noise of the 25 Hz R_sma (~0.2 mOhm rms), ~1.6 C
# of martensite slope, and far less than the ~0.8 ohm the transformation takes off R.
PEAK_PROMINENCE_OHM = 0.01
# Fig. 7.30: the thesis's wire's fully actuated strain differs by this much between 277 and 101 MPa;
# the thesis adds it to (or subtracts it from) the SM of the regime not at the actuation stress
# (7.5.2.3). Trials use the simulated wire's own figure instead (trial.plant_zero_shift_pct).
ZERO_SHIFT_PCT = 0.417
ZERO_SHIFT_STRESSES_MPA = (101.0, 277.0)
# The zero-strain displacement is the steady-state of the actuation segment: its last seconds.
ZERO_WINDOW_S = 2.0
# unintended actuation: xi_M more than this far below xi_M at the true R peak (~0.1 % strain).
UNINTENDED_XI_MARGIN = 0.03
# "xi_M has started to fall" for the true actuation delay; ~0.15 C of transformation near the peak.
XI_ONSET_EPS = 1e-3
# C regimes: skip the load ramp itself and this long after it before a regime's strain counts.
REGIME_SETTLE_S = 1.0
# Stroke timing from the encoder (issue 15): the delay ends at 2 % of the stroke, the stroke time
# at 90 %; the same two fractions time the wire's return after RELEASE.
STROKE_START_FRACTION = 0.02
STROKE_DONE_FRACTION = 0.90
# the displacement before the command (and before RELEASE) is the median of this last stretch
STROKE_REST_WINDOW_S = 0.4


def quantise_s(t_s: float, period_s: float = PERIOD_S) -> float:
    """Round a delay to the controller's sampling grid (Fig. 7.7: all t_AD are multiples of 0.04 s)."""
    if not math.isfinite(t_s):
        return t_s
    return round(round(t_s / period_s) * period_s, 6)


def first_resistance_peak_index(
    resistance_ohm: np.ndarray, start: int, stop: int | None = None,
    prominence_ohm: float = PEAK_PROMINENCE_OHM,
) -> int | None:
    """Index of the first resistance peak in resistance_ohm[start:stop] (Fig. 7.4).

    A candidate is a new running maximum; it is the peak if R then drops by prominence_ohm before
    it climbs above the candidate. NaN records (no usable ON sample) are skipped. None if the
    record never turns over (the wire did not reach its peak before `stop`).
    """
    r = np.asarray(resistance_ohm, dtype=np.float64)
    stop = len(r) if stop is None else min(stop, len(r))
    best_i: int | None = None
    best_r = -math.inf
    for i in range(start, stop):
        value = r[i]
        if not math.isfinite(value):
            continue
        if value > best_r:
            best_i, best_r = i, value
        elif value < best_r - prominence_ohm:
            return best_i
    return None


def actuation_delay_s(
    t_s: np.ndarray, resistance_ohm: np.ndarray, t_command_s: float, t_stop_s: float | None = None,
    period_s: float = PERIOD_S, prominence_ohm: float = PEAK_PROMINENCE_OHM, lag_periods: int = 0,
) -> float:
    """t_AD from the 25 Hz resistance record: record time of the first R peak at or after the
    actuation command, minus the command time, on the 40 ms grid. NaN if no peak is found.

    lag_periods stamps the peak that many periods after the start of the period it was measured in:
    THESIS_LAG_PERIODS gives t_AD as the thesis measured it (its controller received a period's
    R_sma at the start of the next one, A.2.2.4)."""
    t = np.asarray(t_s, dtype=np.float64)
    start = int(np.searchsorted(t, t_command_s - 1e-9, side="left"))
    stop = None if t_stop_s is None else int(np.searchsorted(t, t_stop_s, side="right"))
    i = first_resistance_peak_index(resistance_ohm, start, stop, prominence_ohm)
    if i is None:
        return math.nan
    return quantise_s(float(t[i]) + lag_periods * period_s - t_command_s, period_s)


def xi_at_peak(wire: WireModel, stress_mpa: np.ndarray | float) -> np.ndarray:
    """xi_M of the heating branch at the resistance peak T_peak(sigma), for each stress.

    T_peak is nearly linear in sigma, so it is evaluated at a handful of stresses spanning the
    array and interpolated (peak() is a grid search; per-sample calls would dominate a trial)."""
    s = np.atleast_1d(np.asarray(stress_mpa, dtype=np.float64))
    lo, hi = float(np.min(s)), float(np.max(s))
    if hi - lo < 1e-6:
        t_peak = wire.peak(lo)[0]
        return np.full_like(s, float(wire.martensite_fraction(t_peak, lo)))
    grid = np.linspace(lo, hi, 9)
    xi_grid = np.array([float(wire.martensite_fraction(wire.peak(g)[0], g)) for g in grid])
    return np.interp(s, grid, xi_grid)


def actuation_delay_true_s(
    t_s: np.ndarray, xi_m: np.ndarray, stress_mpa: np.ndarray, t_command_s: float, wire: WireModel,
    eps: float = XI_ONSET_EPS,
) -> float:
    """t_AD from the plant's truth: the instant the true resistance turns over, not quantised.

    R peaks where the transformation starts to outweigh the metal's temperature coefficient. On a
    wire still above xi_peak (the static peak's xi_M) that is where xi_M reaches xi_peak(sigma); on a
    wire already transformed past it (xi_M is latched by the hysteresis after an overshoot) R turns
    over as soon as xi_M moves again. Both cases: the first time, at or after the command, that
    xi_M < min(xi_peak(sigma), xi_M(t_cmd) - eps), linearly interpolated between periods.
    t_s are the times the truth values belong to. NaN if it never happens.
    """
    t = np.asarray(t_s, dtype=np.float64)
    xi = np.asarray(xi_m, dtype=np.float64)
    start = int(np.searchsorted(t, t_command_s, side="left"))
    if start >= len(t):
        return math.nan
    xi_cmd = float(np.interp(t_command_s, t, xi)) if start > 0 else float(xi[0])
    threshold = np.minimum(xi_at_peak(wire, np.asarray(stress_mpa)[start:]), xi_cmd - eps)
    below = np.flatnonzero(xi[start:] < threshold)
    if below.size == 0:
        return math.nan
    i = start + int(below[0])
    if i == 0 or t[i - 1] < t_command_s:
        return max(float(t[i]) - t_command_s, 0.0)
    # crossing between i-1 and i, on the threshold at i (it moves slowly with sigma)
    thr = float(threshold[i - start])
    x0, x1 = xi[i - 1], xi[i]
    frac = (x0 - thr) / (x0 - x1) if x0 != x1 else 1.0
    return float(t[i - 1] + min(max(frac, 0.0), 1.0) * (t[i] - t[i - 1]) - t_command_s)


def actuated_zero_mm(
    t_s: np.ndarray, displacement_mm: np.ndarray, t_release_s: float, window_s: float = ZERO_WINDOW_S
) -> float:
    """Zero-strain displacement: the steady state at the end of the actuation segment (Fig. 7.2).
    The median of the last window_s before RELEASE, robust to an encoder count flicker."""
    t = np.asarray(t_s, dtype=np.float64)
    sel = (t >= t_release_s - window_s) & (t < t_release_s)
    d = np.asarray(displacement_mm, dtype=np.float64)[sel]
    d = d[np.isfinite(d)]
    return float(np.median(d)) if d.size else math.nan


def strain_pct(
    displacement_mm: np.ndarray, zero_mm: float, length_mm: float = NOMINAL_LENGTH_MM,
    contraction_positive: bool = True,
) -> np.ndarray:
    """Strain relative to the actuated wire, positive when longer (martensite), as Fig. 7.1.

    The encoder counts contraction positive (smad.protocol.samples), so the longer wire reads less."""
    d = np.asarray(displacement_mm, dtype=np.float64)
    elongation_mm = (zero_mm - d) if contraction_positive else (d - zero_mm)
    return 100.0 * elongation_mm / length_mm


@dataclass(frozen=True)
class StrainStats:
    sm_pct: float          # mean strain (SM)
    sv_min_pct: float      # lowest strain minus SM (the lower SV bar, <= 0)
    sv_max_pct: float      # highest strain minus SM (the upper SV bar, >= 0)
    n: int                 # records averaged

    @property
    def sv_pct(self) -> float:
        """Total strain variation (range), = sv_max - sv_min."""
        return self.sv_max_pct - self.sv_min_pct

    def adjusted(self, shift_pct: float) -> StrainStats:
        return StrainStats(self.sm_pct + shift_pct, self.sv_min_pct, self.sv_max_pct, self.n)


NAN_STATS = StrainStats(math.nan, math.nan, math.nan, 0)


def strain_stats(strain: np.ndarray, mask: np.ndarray) -> StrainStats:
    """SM and SV (Fig. 7.5) of strain over the selected records."""
    s = np.asarray(strain, dtype=np.float64)[np.asarray(mask, dtype=bool)]
    s = s[np.isfinite(s)]
    if s.size == 0:
        return NAN_STATS
    sm = float(np.mean(s))
    return StrainStats(sm, float(np.min(s)) - sm, float(np.max(s)) - sm, int(s.size))


def maintenance_mask(state: Sequence[str] | np.ndarray, name: str = "MAINTAIN") -> np.ndarray:
    codes = getattr(state, "state_codes", None)
    if codes is not None and len(codes) == len(state):   # a simulated trial's column (StateColumn), coded
        names = state.state_names   # type: ignore[union-attr]
        return np.array([s == name or s.endswith("." + name) for s in names], dtype=bool)[codes]
    # a trial has a handful of distinct states over thousands of records: test each one once
    hit = {s: str(s) == name or str(s).endswith("." + name) for s in set(state)}
    return np.fromiter(map(hit.__getitem__, state), dtype=bool, count=len(state))


def regime_masks(
    t_s: np.ndarray, maintain: np.ndarray, t_change_s: float, ramp_s: float, settle_s: float = REGIME_SETTLE_S
) -> tuple[np.ndarray, np.ndarray]:
    """Condition C: maintenance records before the load change and after it has settled (Fig. 7.6)."""
    t = np.asarray(t_s, dtype=np.float64)
    before = maintain & (t < t_change_s)
    after = maintain & (t >= t_change_s + ramp_s + settle_s)
    return before, after


def zero_shift_adjustment_pct(
    regime_stress_mpa: float, actuation_stress_mpa: float, shift_pct: float = ZERO_SHIFT_PCT,
    shift_stresses_mpa: tuple[float, float] = ZERO_SHIFT_STRESSES_MPA,
) -> float:
    """What 7.5.2.3 adds to a regime's SM to refer it to its own stress's actuated length.

    The zero-strain reference is the actuated length at the actuation stress; the actuated length
    at the regime's stress differs by shift_pct per (277 - 101) MPa (Fig. 7.30; the elastic stretch
    is linear in sigma). l2h low regime: +0.417 %; h2l high regime: -0.417 %; same stress: 0.
    """
    lo, hi = shift_stresses_mpa
    return shift_pct * (actuation_stress_mpa - regime_stress_mpa) / (hi - lo)


def unintended_actuation(
    maintain: np.ndarray, xi_m: np.ndarray, stress_mpa: np.ndarray, wire: WireModel,
    margin: float = UNINTENDED_XI_MARGIN, period_s: float = PERIOD_S,
) -> tuple[bool, float, float]:
    """(flag, worst xi_M deficit, seconds) of maintenance spent transformed past the peak.

    Deficit = xi_peak(sigma) - xi_M; flagged where it exceeds `margin` (~0.1 % strain): priming has
    started the actuation it was meant to hold off. "Transformed past the peak" is judged at the
    stress the transformation happened at as well as at the current one: xi_M only falls when the
    wire is heated onto its heating branch, so a deficit that appears because sigma rose (an l2h
    load change lifts xi_peak by ~0.02 while xi_M stays put, or even rises by stress-induced
    martensite) is not an actuation. The deficit is min(xi_peak(sigma now), xi_peak(sigma at the
    last fall of xi_M)) - xi_M; with sigma constant both are the same number.
    """
    m = np.asarray(maintain, dtype=bool)
    if not m.any():
        return False, math.nan, 0.0
    xi = np.asarray(xi_m, dtype=np.float64)
    s = np.asarray(stress_mpa, dtype=np.float64)
    falling = np.zeros(len(xi), dtype=bool)
    falling[0] = True
    falling[1:] = xi[1:] < xi[:-1] - 1e-9
    last_fall = np.maximum.accumulate(np.where(falling, np.arange(len(xi)), 0))
    ref = np.minimum(xi_at_peak(wire, s[m]), xi_at_peak(wire, s[last_fall][m]))
    deficit = ref - xi[m]
    over = deficit > margin
    return bool(over.any()), float(np.max(deficit)), float(np.count_nonzero(over) * period_s)


def load_on_strain_pct(
    t_s: np.ndarray, xi_m: np.ndarray, primed: np.ndarray, maintain: np.ndarray, t_change_s: float, ramp_s: float,
    strain_per_xi_pct: float,
) -> tuple[float, float]:
    """(worst transformation strain %, seconds until primed again) of a load going on (issue 13).

    The window runs from the start of the load ramp to the first record at or after the ramp's end
    where the controller holds primed (`primed`: MAINTAIN in a hold, not re-searching the peak or
    following the load), or leaves MAINTAIN (a command: the next actuation); the strain is
    max |xi(t) - xi(ramp start)| x strain_per_xi_pct, the transformation alone (the elastic stretch
    under the added load is not the controller's). NaN if the ramp does not end inside the record.
    """
    t = np.asarray(t_s, dtype=np.float64)
    i0 = int(np.searchsorted(t, t_change_s))
    i1 = int(np.searchsorted(t, t_change_s + ramp_s))
    if i1 >= len(t) or i0 >= i1:
        return math.nan, math.nan
    maintain = np.asarray(maintain, dtype=bool)
    stop = np.asarray(primed, dtype=bool)[i1:] | ~maintain[i1:]
    hit = np.flatnonzero(stop)
    end = i1 + int(hit[0]) if hit.size else len(t) - 1
    if not maintain[end] and end > i1:
        end -= 1                          # the command's own period belongs to the actuation
    xi = np.asarray(xi_m, dtype=np.float64)
    return float(np.max(np.abs(xi[i0:end + 1] - xi[i0])) * strain_per_xi_pct), float(t[end] - t_change_s)


def energy_j(power_w: np.ndarray, mask: np.ndarray, period_s: float = PERIOD_S) -> float:
    """Electrical energy over the selected periods (mean power per period x period)."""
    p = np.asarray(power_w, dtype=np.float64)[np.asarray(mask, dtype=bool)]
    p = p[np.isfinite(p)]
    return float(np.sum(p) * period_s)


def crossing_time_s(t_s: np.ndarray, x: np.ndarray, t_from_s: float, t_to_s: float, level: float,
                    rising: bool) -> float:
    """First time in [t_from_s, t_to_s] at which x reaches `level` (upward if rising), linearly
    interpolated between records; NaN if it does not. NaN records are skipped."""
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(x, dtype=np.float64)
    sel = (t >= t_from_s) & (t <= t_to_s) & np.isfinite(v)
    tt, vv = t[sel], v[sel]
    hit = np.flatnonzero(vv >= level if rising else vv <= level)
    if hit.size == 0:
        return math.nan
    i = int(hit[0])
    if i == 0:
        return float(tt[0])
    v0, v1 = vv[i - 1], vv[i]
    frac = (level - v0) / (v1 - v0) if v1 != v0 else 1.0
    return float(tt[i - 1] + frac * (tt[i] - tt[i - 1]))


@dataclass(frozen=True)
class StrokeTimes:
    """One movement of the wire timed from the encoder: from `start_mm` toward `end_mm`."""

    start_mm: float
    end_mm: float
    delay_s: float         # event to STROKE_START_FRACTION of the way
    done_s: float          # event to STROKE_DONE_FRACTION of the way

    @property
    def stroke_mm(self) -> float:
        return self.end_mm - self.start_mm


def _median_between(t: np.ndarray, x: np.ndarray, lo_s: float, hi_s: float) -> float:
    sel = (t >= lo_s) & (t < hi_s) & np.isfinite(x)
    return float(np.median(x[sel])) if sel.any() else math.nan


def stroke_times(
    t_s: np.ndarray, displacement_mm: np.ndarray, t_event_s: float, t_stop_s: float, end_mm: float,
    min_stroke_mm: float = 0.1, rest_window_s: float = STROKE_REST_WINDOW_S,
) -> StrokeTimes:
    """Delay and 90 % time of the move that starts at t_event_s (ACTUATE or RELEASE) and ends at
    end_mm (the actuated displacement, or the cold one after the cool-down), searched up to t_stop_s.

    The start is the median displacement over the rest window before the event; a move smaller than
    min_stroke_mm (about 7 encoder counts) is not timed. Either direction (contraction or return)."""
    t = np.asarray(t_s, dtype=np.float64)
    d = np.asarray(displacement_mm, dtype=np.float64)
    start = _median_between(t, d, t_event_s - rest_window_s, t_event_s)
    stroke = end_mm - start
    if not (math.isfinite(stroke) and abs(stroke) >= min_stroke_mm):
        return StrokeTimes(start, end_mm, math.nan, math.nan)
    rising = stroke > 0.0
    delay = crossing_time_s(t, d, t_event_s, t_stop_s, start + STROKE_START_FRACTION * stroke, rising)
    done = crossing_time_s(t, d, t_event_s, t_stop_s, start + STROKE_DONE_FRACTION * stroke, rising)
    return StrokeTimes(start, end_mm, delay - t_event_s, done - t_event_s)


def estimated_power_w(duty: np.ndarray, supply_v: np.ndarray, resistance_ohm: np.ndarray) -> np.ndarray:
    """The bench's view of the heating power: duty * V_s^2 / R_sma, as (6.4) assumes.

    V_s is measured across the sense resistor R_o and the wire in series, so the wire's own power is
    (V_s R/(R + R_o))^2 / R: this estimate overstates it by (1 + R_o/R)^2 (~1.2 % with R_o = 0.0366 ohm
    on a 5.5-6 ohm wire; docs/experiments.md gives the campaign's measured figure)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(duty) * np.asarray(supply_v) ** 2 / np.asarray(resistance_ohm)


__all__ = [
    "NAN_STATS",
    "NOMINAL_LENGTH_MM",
    "PEAK_PROMINENCE_OHM",
    "PERIOD_S",
    "STROKE_DONE_FRACTION",
    "STROKE_START_FRACTION",
    "THESIS_LAG_PERIODS",
    "UNINTENDED_XI_MARGIN",
    "ZERO_SHIFT_PCT",
    "StrainStats",
    "StrokeTimes",
    "actuated_zero_mm",
    "actuation_delay_s",
    "actuation_delay_true_s",
    "crossing_time_s",
    "energy_j",
    "estimated_power_w",
    "first_resistance_peak_index",
    "maintenance_mask",
    "quantise_s",
    "regime_masks",
    "strain_pct",
    "strain_stats",
    "stroke_times",
    "unintended_actuation",
    "xi_at_peak",
]

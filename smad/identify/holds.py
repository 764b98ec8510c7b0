"""Holds as paths: the records and estimated temperatures of every trial, and the branch-model fit.

A steady displacement is not a function of the steady *mean* temperature: the fraction of a hold
is set by the path the wire took (smad.identify.branches) and the wire's temperature wanders around
the thermal model's estimate (smad.identify.wander). The fit here predicts each trial's mean
normalised displacement over the steady window by running the branch model along the estimated
path plus `realisations` draws of the identified wander, and fits the branch parameters to it;
each stress set's two plateaus (displacement at ξ = 1 and ξ = 0) are solved in closed form for
every candidate (variable projection), so the optimiser only sees the branch parameters.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.optimize import least_squares
from scipy.signal import lfilter

from smad.identify.branches import mean_xi
from smad.identify.store import ResistanceTrial, group_sets
from smad.identify.thermal import PhaseAStack, ThermalModel
from smad.identify.wander import Wander, identify_wander

REALISATIONS = 96          # wander paths per trial (24 observed holds, four draws each)
WANDER_SEED = 20261218     # fixed: the fit is a deterministic function of the data
# pure-phase holds for the wander fit: the hold's u this far outside the heating branch's 0.5 %/99.5 % points
PURE_MARGIN_C = 25.0


@dataclass(frozen=True)
class Holds:
    """Every trial's phase A as (trials, periods) arrays, with its set and stress."""

    set_index: np.ndarray
    stress_mpa: np.ndarray
    duty: np.ndarray
    on_end_c: np.ndarray        # estimated, the ON end (each period's hottest instant)
    end_c: np.ndarray           # estimated, the period end (where ξ and the displacement are read)
    on_mid_c: np.ndarray        # estimated, at the usable ON samples (what R sees)
    tamb_c: np.ndarray
    resistance_ohm: np.ndarray
    displacement_mm: np.ndarray
    steady_from: int            # first period of the steady window
    hold_from: int              # first period of the hold that is measured (after any preheat)
    settled_from: int           # first period of the part of the hold where the wander is stationary
    period_s: float
    wire_tau_s: float

    @property
    def periods(self) -> int:
        return self.on_end_c.shape[1]

    def steady_mean(self, x: np.ndarray) -> np.ndarray:
        """Per trial, the mean over the steady window; NaN where it has no value (R of a 0 % hold)."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmean(x[:, self.steady_from:], axis=1)


def holds_of(trials: Sequence[ResistanceTrial], thermal: ThermalModel, h_w_m2c: float, steady_s: float,
             settle_from_s: float = 0.0) -> Holds:
    """Estimated temperatures of every trial at h; the steady window is the last steady_s of phase
    A; the wander's stationary part starts 8 wire time constants after `settle_from_s` (the start
    of the hold that is measured: after any preheat)."""
    sets = group_sets(trials)
    n = min(tr.on_periods for tr in trials)
    parts = []
    for set_trials in sets:
        stack = PhaseAStack.of(set_trials)
        tr = stack.temperature(thermal, h_w_m2c)
        parts.append((set_trials, stack, tr))

    def cat(f: Callable) -> np.ndarray:
        return np.concatenate([f(p)[:, :n] for p in parts])

    tau_w = thermal.heat_capacity_j_c / (h_w_m2c * thermal.surface_m2)
    steady = max(1, round(steady_s / thermal.period_s))
    if steady >= n:
        raise ValueError(f"steady_s = {steady_s:g} s is not shorter than phase A ({n * thermal.period_s:g} s)")
    settled = min(n - steady, round((settle_from_s + 8.0 * tau_w) / thermal.period_s))
    return Holds(
        set_index=np.concatenate([[t.set_index for t in p[0]] for p in parts]),
        stress_mpa=np.concatenate([p[1].stress_mpa for p in parts]),
        duty=np.concatenate([p[1].duty for p in parts]),
        on_end_c=cat(lambda p: p[2].on_end_c), end_c=cat(lambda p: p[2].end_c), on_mid_c=cat(lambda p: p[2].on_mid_c),
        tamb_c=cat(lambda p: np.asarray(p[1].tamb_c)), resistance_ohm=cat(lambda p: np.asarray(p[1].resistance_ohm)),
        displacement_mm=cat(lambda p: np.asarray(p[1].displacement_mm)),
        steady_from=n - steady, hold_from=min(n - steady, round(settle_from_s / thermal.period_s)),
        settled_from=settled, period_s=thermal.period_s, wire_tau_s=tau_w,
    )


def observed_wander(holds: Holds, martensite: np.ndarray, min_rise_c: float = 20.0) -> tuple[Wander, np.ndarray]:
    """The wander seen in the holds in pure martensite (mask): its parametric fit and the observed
    paths themselves, (holds, periods), from 4 wire time constants into the hold (after any preheat) on.

    Per set a line R(T̂) through the steady means of those holds gives dR/dT (martensite is linear
    in T at fixed σ); each path is the wire's relative deviation from the estimate,
    w = (T − T̂) / (T̂ − T_amb) = (R − line(T̂)) / (dR/dT (T̂ − T_amb)), positive where the wire is
    hotter than T̂, smoothed over 3 periods against the measurement's white noise (the wander's
    time scales are ~1.5 s). w is taken as measured, not linearised: a drop of h heats the wire
    by more than the same rise of h cools it (T − T_amb ∝ 1/h), and the fraction follows the
    hottest (heating) or coldest (cooling) excursion, so that asymmetry moves c and the shift.
    Before 4 τ_w each path holds its first value. Austenite is not used: its dR/dT (~0.8 mΩ/°C)
    is too small for the steady means to give it, the wander of each mean being ~3 mΩ."""
    first = min(holds.steady_from, holds.hold_from + round(4.0 * holds.wire_tau_s / holds.period_s))
    t_ss = holds.steady_mean(holds.on_mid_c)
    r_ss = holds.steady_mean(holds.resistance_ohm)
    paths, settled, rises = [], [], []
    for s in np.unique(holds.set_index):
        idx = np.flatnonzero(martensite & (holds.set_index == s) & np.isfinite(r_ss) & np.isfinite(t_ss))
        if len(idx) < 4 or np.ptp(t_ss[idx]) < 20.0:
            continue
        coef, cov = np.polyfit(t_ss[idx], r_ss[idx], 1, cov="unscaled")
        slope = float(coef[0])
        resid = r_ss[idx] - np.polyval(coef, t_ss[idx])
        se = float(np.sqrt(cov[0, 0] * np.sum(resid**2) / max(1, len(idx) - 2)))
        if slope <= 0.0 or se > 0.05 * slope:     # not a clean martensite line: leave the set out
            continue
        for i in idx:
            r = holds.resistance_ohm[i]
            rise = holds.on_mid_c[i] - holds.tamb_c[i]
            if not np.all(np.isfinite(r[first:])) or np.nanmin(rise[first:]) < min_rise_c:
                continue
            w = (r - np.polyval(coef, holds.on_mid_c[i])) / (slope * rise)
            w = uniform_filter1d(w[first:], 3, mode="nearest")
            paths.append(np.concatenate([np.full(first, w[0]), w]))
            rises.append(float(np.mean(rise[holds.steady_from:])))
            # the OU fit is of h's fluctuation x seen through the wire's lag: y = 1/(1 + w) − 1
            y = 1.0 / (1.0 + paths[-1][holds.settled_from:]) - 1.0
            settled.append(y - np.mean(y))
    if not paths:
        raise ValueError("no hold in pure martensite to see the temperature wander in: the plan needs low duties "
                         "(the wire at least 20 C above ambient, well below the transformation; four at a stress)")
    order = np.argsort(rises)[::-1]          # the hottest first: the nearest to the transformation's rise
    return identify_wander(settled, holds.period_s, holds.wire_tau_s), _augmented(np.stack(paths)[order], first)


def _augmented(paths: np.ndarray, first: int) -> np.ndarray:
    """Four draws per observed path: itself, its mirror in h (y → −y, y = 1/(1 + w) − 1 being h's
    fluctuation through the wire's lag), and both reversed in time after `first`.

    A hold's fraction is set by its one hottest (or coldest) excursion, so a prediction from a few
    dozen paths carries their sampling noise (~1 C in c on the thesis plan, whichever of two equally
    likely signs the paths had). Both copies are draws of the same process if h's fluctuation is
    symmetric and stationary (a stationary Gaussian process is also reversible in time)."""
    y = 1.0 / (1.0 + paths) - 1.0
    mirror = 1.0 / (1.0 - y) - 1.0
    out = np.empty((4 * len(paths), paths.shape[1]))
    out[0::4], out[1::4] = paths, mirror
    for k, src in ((2, paths), (3, mirror)):
        rev = src[:, first:][:, ::-1]
        out[k::4] = np.concatenate([np.repeat(rev[:, :1], first, axis=1), rev], axis=1)
    return out


@dataclass(frozen=True)
class ResistanceSlopes:
    """What the electrothermal feedback on T̂ needs of the R model: dR/dT of martensite and of
    austenite at a fixed fraction, and the sense resistor inside the V_s measurement (the
    controller's model; docs/identify.md)."""

    dr_dt_martensite_ohm_c: float
    dr_dt_austenite_ohm_c: float
    sense_ohm: float
    # R_M − R_A = step[0] + step[1] T + step[2] σ: how far R falls as martensite turns to austenite
    step_ohm: tuple[float, float, float] = (0.0, 0.0, 0.0)


def electrothermal_gain(holds: Holds, xi: np.ndarray, slopes: ResistanceSlopes) -> np.ndarray:
    """Per hold, how far T̂ itself moves against the wire's deviation δ = T − T̂, per unit δ, in
    steady state: T̂ is (5.9) driven by the measured power V_s² R/(R_o + R)², and R follows the true
    temperature (dR/dT at the hold's fraction ξ), so a hotter wire draws less power and T̂ drops by
    g δ (through the wire's lag), g = rise · (R − R_o)/(R (R_o + R)) · dR/dT. 0.03-0.14 on the thesis
    plan: the true wire's T = T̂ + δ carries its own share, a draw of another hold's wander does not."""
    x = np.clip(np.nan_to_num(xi, nan=1.0), 0.0, 1.0)
    dr_dt = x * slopes.dr_dt_martensite_ohm_c + (1.0 - x) * slopes.dr_dt_austenite_ohm_c
    g = _rise_per_ohm(holds, slopes.sense_ohm) * dr_dt
    return np.where(np.isfinite(g), np.clip(g, 0.0, 1.0), 0.0)


def own_fraction(holds: Holds, stresses_mpa: Sequence[float], plateaus_mm: Sequence[tuple[float, float]]
                 ) -> np.ndarray:
    """Per hold and period, the fraction the displacement shows against its set's plateaus
    (d at ξ = 1, d at ξ = 0; a fit's), clipped to 0...1: the fraction whose power T̂ holds."""
    lo = np.empty(len(holds.stress_mpa))
    hi = np.empty_like(lo)
    for s, (d_m, d_a) in zip(stresses_mpa, plateaus_mm, strict=True):
        sel = np.isclose(holds.stress_mpa, s)
        lo[sel], hi[sel] = d_m, d_a
    return np.clip((holds.displacement_mm - hi[:, None]) / (lo - hi)[:, None], 0.0, 1.0)


def transformation_gain(holds: Holds, slopes: ResistanceSlopes, gain: np.ndarray | None) -> np.ndarray:
    """Per hold, κ: how far a path runs hotter (°C) per unit of ξ it has less than the hold's own
    fraction, in steady state. T̂ is driven by the measured power, i.e. by the R of the hold's own
    fraction; a path whose fraction is lower has R lower by (R_M − R_A) Δξ and draws more power:
    κ = rise · (R − R_o)/(R (R_o + R)) · (R_M − R_A), divided by 1 + g (the wire's own fixed-fraction
    feedback on that extra rise). 16-57 °C per unit of ξ in the transformation on the thesis plan: a
    draw that transforms 0.02 more than the hold did runs ~0.6 °C hotter, and the hold's own hot
    excursions, which advanced its fraction, ran that much hotter than the estimate plus the wander."""
    t = holds.steady_mean(holds.on_mid_c)
    s0, s_t, s_s = slopes.step_ohm
    step = s0 + s_t * t + s_s * holds.stress_mpa
    kappa = _rise_per_ohm(holds, slopes.sense_ohm) * step
    g = np.zeros_like(kappa) if gain is None else np.asarray(gain)
    kappa = kappa / (1.0 + g)
    return np.where(np.isfinite(kappa), kappa, 0.0)


def _rise_per_ohm(holds: Holds, sense_ohm: float) -> np.ndarray:
    """Per hold, how far the steady rise falls per Ω the wire's R rises at fixed V_s (°C/Ω):
    rise · (R − R_o)/(R (R_o + R)) = −rise · d ln P/dR, from P = V_s² R/(R_o + R)²."""
    r = holds.steady_mean(holds.resistance_ohm)
    rise = holds.steady_mean(holds.on_mid_c - holds.tamb_c)
    return rise * (r - sense_ohm) / (r * (sense_ohm + r))


def feedback_terms(holds: Holds, slopes: ResistanceSlopes | None, start_normalised: np.ndarray,
                   stresses_mpa: Sequence[float], plateaus_mm: Sequence[tuple[float, float]]
                   ) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """PathModel.build's gain, xi_own and kappa_c from a steady start fit (its normalised 1 − ξ, its
    sets' plateaus); all None without slopes (no feedback)."""
    if slopes is None:
        return None, None, None
    gain = electrothermal_gain(holds, 1.0 - start_normalised, slopes)
    return gain, own_fraction(holds, stresses_mpa, plateaus_mm), transformation_gain(holds, slopes, gain)


def with_feedback(w: np.ndarray, gain: float, period_s: float, wire_tau_s: float) -> np.ndarray:
    """Draws w of the deviation plus T̂'s response to them: θ' = −(θ + g (δ + θ))/τ_w (relative to the
    rise), so the path a draw gives is T̂ + (w + θ) rise, as the wire's own would be."""
    if gain <= 0.0:
        return w
    alpha = math.exp(-period_s / wire_tau_s)
    pole = alpha - (1.0 - alpha) * gain
    return w + lfilter([0.0, -(1.0 - alpha) * gain], [1.0, -pole], w, axis=-1)


BLOCK_PERIODS = 5           # madill-wang paths: each 0.2 s block's hottest ON end, then its coldest period end


@dataclass(frozen=True)
class PathModel:
    """Temperature paths of every trial (the estimate plus draws of the wander), reduced to what
    the branch models need, ready for repeated predictions.

    play: on heating ξ is ξ_h of the hottest u so far, so only the running maximum of the ON-end
    temperature over the steady window is kept (b σ shifts it as a whole; the play cooling branch,
    30 °C below, is never reached by the wander). madill-wang: the path in blocks of BLOCK_PERIODS
    periods, each block's hottest ON end then its coldest period end (the minor loops inside a block
    are nested in that envelope; the wander moves ~0.5 °C in a block)."""

    holds: Holds
    wander: Wander
    runmax_c: list[np.ndarray]      # per trial: (draws, steady periods) running max of the ON-end T
    block_peak_c: list[np.ndarray]  # per trial: (draws, blocks)
    block_trough_c: list[np.ndarray]
    read_block: int
    block_xi_own: np.ndarray | None = None     # (trials, blocks): the hold's own fraction, block means
    kappa_c: np.ndarray | None = None          # per trial: transformation_gain
    block_alpha: np.ndarray | None = None      # per trial: the wire's lag over a block, exp(−Δt (1 + g)/τ_w)

    @classmethod
    def build(cls, holds: Holds, wander: Wander, observed: np.ndarray | None = None,
              realisations: int = REALISATIONS, gain: np.ndarray | None = None,
              xi_own: np.ndarray | None = None, kappa_c: np.ndarray | None = None) -> PathModel:
        """observed: paths of the relative deviation w = (T − T̂)/(T̂ − T_amb) seen in pure-phase
        holds (observed_wander), used as the draws of every trial (the `realisations` with the
        largest rise); None: draws of the fitted `wander` (h's fluctuation x through the wire's lag,
        y), as w = 1/(1 + y) − 1 (T − T_amb ∝ 1/h). gain: per trial, the electrothermal feedback on
        T̂ (electrothermal_gain), applied to every draw; None: none. xi_own (trials, periods) and
        kappa_c (per trial): the feedback of the path's fraction on its power (own_fraction,
        transformation_gain), run along each path inside the branch model; None: none."""
        k = realisations if wander.relative_std > 0.0 else 0
        if observed is not None:
            observed = observed[:realisations]
            k = len(observed)
        n = holds.periods
        nb = n // BLOCK_PERIODS
        lead = n - nb * BLOCK_PERIODS      # whole blocks aligned to the end of the hold
        runmax, bpk, btr = [], [], []
        for i in range(len(holds.stress_mpa)):
            peak, trough, amb = holds.on_end_c[i], holds.end_c[i], holds.tamb_c[i]
            if k:
                if observed is not None:
                    w = observed
                else:
                    y = wander.realisations(k, n, holds.period_s, WANDER_SEED + i)
                    w = 1.0 / (1.0 + y) - 1.0
                if gain is not None:
                    w = with_feedback(w, float(gain[i]), holds.period_s, holds.wire_tau_s)
                # w is the deviation over the rise R saw (the ON samples'): the deviation itself moves
                # with τ_w, so it is the same at the period's hottest and coldest instants
                dev = (holds.on_mid_c[i] - amb) * w
                tpk, ttr = peak + dev, trough + dev
            else:
                tpk, ttr = peak[None, :], trough[None, :]
            runmax.append(np.maximum.accumulate(tpk, axis=1)[:, holds.steady_from:])
            first_pk = tpk[:, :lead].max(axis=1, initial=-np.inf)
            pk = tpk[:, lead:].reshape(len(tpk), nb, BLOCK_PERIODS).max(axis=2)
            pk[:, 0] = np.maximum(pk[:, 0], first_pk)
            bpk.append(np.ascontiguousarray(pk))
            btr.append(np.ascontiguousarray(ttr[:, lead:].reshape(len(ttr), nb, BLOCK_PERIODS).min(axis=2)))
        read_block = max(0, (holds.steady_from - lead) // BLOCK_PERIODS)
        own = alpha = None
        if xi_own is not None and kappa_c is not None:
            own = xi_own[:, lead:].reshape(len(xi_own), nb, BLOCK_PERIODS).mean(axis=2)
            g = np.zeros(len(kappa_c)) if gain is None else np.asarray(gain)
            alpha = np.exp(-BLOCK_PERIODS * holds.period_s * (1.0 + g) / holds.wire_tau_s)
        return cls(holds, wander, runmax, bpk, btr, min(read_block, nb - 1), own,
                   None if own is None else np.asarray(kappa_c, dtype=np.float64), alpha)

    def mean_xi(self, kind: str, rows: np.ndarray, a: float, b: float, c: float, cool_offset_c: np.ndarray,
                heating_only: bool = True, spread: bool = False) -> np.ndarray:
        """Per trial in rows: the predicted mean ξ of its steady window (mean over the draws);
        spread: instead, the std of that mean across the draws (how far one hold scatters).
        Every path starts cold (martensite); heating_only: the plan only heats (play then needs
        just the running maximum), else (a cooling plan) the whole path runs through the model."""
        h = self.holds
        out = np.empty(len(rows))
        for q, i in enumerate(rows):
            bs = b * h.stress_mpa[i]
            if kind == "play" and heating_only:
                x = a * (self.runmax_c[i] - bs - c)
                per_draw = np.mean(0.5 - 0.5 * np.tanh(0.5 * x), axis=1)
            else:
                pk = self.block_peak_c[i] - bs
                off = np.full(pk.shape[0], cool_offset_c[q])
                fb = {} if self.block_xi_own is None else {
                    "xi_own": self.block_xi_own[i], "kappa_c": self.kappa_c[i], "alpha": self.block_alpha[i]}
                per_draw = mean_xi(kind, pk, self.block_trough_c[i] - bs, self.read_block, a, c, off, **fb)
            out[q] = float(np.std(per_draw) if spread else np.mean(per_draw))
        return out


@dataclass(frozen=True)
class BranchFit:
    params: np.ndarray
    stderr: np.ndarray
    cov: np.ndarray               # of params (the plateaus solved out), from the Jacobian at the fit
    xi: np.ndarray                # per trial, predicted mean ξ at the fit
    normalised: np.ndarray        # per trial, 1 − ξ from the displacement against the fitted plateaus
    plateaus_mm: list[tuple[float, float]]
    residual_rms: float


# the scatter of a hold's steady ξ besides the wander's (displacement noise, model error), in ξ
XI_FLOOR = 0.005


def fit_branch(
    holds: Holds, predict_xi: Callable[[np.ndarray], np.ndarray], p0: Sequence[float], x_scale: Sequence[float],
    xi_spread: np.ndarray | None = None,
) -> BranchFit:
    """Weighted least squares of the steady displacement against plateaus + (1 − ξ) (plateau
    span), with ξ from predict_xi(params) and the plateaus of each set solved for every candidate.
    xi_spread: per trial, how far one hold's ξ scatters around the prediction (the wander's draws):
    a hold in the middle of the transformation, where the hottest excursion moves ξ most, counts
    less than one on its shoulders; XI_FLOOR is added in quadrature."""
    d = holds.steady_mean(holds.displacement_mm)
    sets = np.unique(holds.set_index)
    spread = np.zeros_like(d) if xi_spread is None else np.asarray(xi_spread)
    w = 1.0 / np.sqrt(spread**2 + XI_FLOOR**2)

    def project(xi: np.ndarray) -> tuple[np.ndarray, list[tuple[float, float]]]:
        pred = np.empty_like(d)
        plateaus = []
        for s in sets:
            sel = holds.set_index == s
            design = np.stack([xi[sel], 1.0 - xi[sel]], axis=1)     # d = d_M ξ + d_A (1 − ξ)
            coef, *_ = np.linalg.lstsq(design * w[sel, None], d[sel] * w[sel], rcond=None)
            pred[sel] = design @ coef
            plateaus.append((float(coef[0]), float(coef[1])))
        return pred, plateaus

    scale = max(float(np.ptp(d)), 1e-9)

    def resid(p: np.ndarray) -> np.ndarray:
        pred, _ = project(predict_xi(p))
        return (pred - d) / scale * w * XI_FLOOR

    fit = least_squares(resid, np.asarray(p0, dtype=np.float64), x_scale=np.asarray(x_scale), diff_step=1e-4,
                        xtol=1e-10, ftol=1e-12)
    xi = predict_xi(fit.x)
    _, plateaus = project(xi)
    jac = fit.jac
    dof = max(1, len(d) - len(fit.x) - 2 * len(sets))
    sigma2 = float(np.sum(fit.fun**2)) / dof
    try:
        cov = np.linalg.inv(jac.T @ jac) * sigma2
        stderr = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        cov = np.full((len(fit.x), len(fit.x)), np.nan)
        stderr = np.full(len(fit.x), np.nan)
    lo = np.array([plateaus[list(sets).index(s)][0] for s in holds.set_index])
    hi = np.array([plateaus[list(sets).index(s)][1] for s in holds.set_index])
    normalised = (d - lo) / (hi - lo)
    return BranchFit(params=fit.x, stderr=stderr, cov=cov, xi=xi, normalised=normalised, plateaus_mm=plateaus,
                     residual_rms=float(np.sqrt(np.mean((normalised - (1.0 - xi)) ** 2))))


__all__ = [
    "PURE_MARGIN_C", "REALISATIONS", "BranchFit", "Holds", "PathModel", "ResistanceSlopes", "electrothermal_gain",
    "fit_branch", "holds_of", "observed_wander", "own_fraction", "transformation_gain", "with_feedback",
]

"""Phase-fraction parameters a, b, c (5.3.2) from the steady-state displacement.

The strain-temperature curve has the shape of ξ_M(T) (5.3.2), so the steady-state displacement of
every trial, normalised per stress set to 0 (cold, martensite) ... 1 (hot, austenite), is 1 - ξ_M.
All sets together are fitted with (5.12) in the corrected sign (docs/model.md, "Phase fraction"),

    ξ_M = 1 / (1 + exp(a (T - b σ - c))).

The thesis normalised each set by its own minimum and maximum; at 266 MPa the hottest trial
(~230 C) is still 0.4 % short of full austenite, which would pull c down. Here each set's two
plateaus (d at ξ = 1 and at ξ = 0) are fitted together with a, b, c, and the normalised data are
reported against those plateaus. Only heating steady states enter: every trial starts from a cold,
fully martensitic wire and heats, so the wire is on the heating branch of its loop.

Two estimators:
- `steady` (fit_phase, the thesis's): each trial's steady displacement against the steady mean of
  the estimated temperature at each PWM cycle's hottest instant (the ON end). Right without wander;
  with the chamber's turbulence the fraction follows the hottest excursion of a hold, not the mean,
  and c comes out several °C low on 60 s holds.
- `paths` (fit_phase_paths, the default): the steady fit is the starting point; the temperature
  wander is read off R in the pure-martensite holds (smad.identify.holds.observed_wander), and each
  trial's displacement is predicted by the branch model (play or madill-wang,
  smad.identify.branches) run along the estimated path plus those observed wander paths
  (docs/identify.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import curve_fit

from smad.identify.branches import BRANCH_MODELS
from smad.identify.choices import ESTIMATORS
from smad.identify.holds import (
    Holds,
    PathModel,
    ResistanceSlopes,
    feedback_terms,
    fit_branch,
    observed_wander,
)
from smad.identify.steady import SteadyPoints
from smad.identify.wander import NO_WANDER, Wander


def xi_heating(temp_c: np.ndarray, stress_mpa: np.ndarray, a: float, b: float, c: float) -> np.ndarray:
    x = a * (np.asarray(temp_c) - b * np.asarray(stress_mpa) - c)
    return 1.0 / (1.0 + np.exp(np.clip(x, -60.0, 60.0)))


@dataclass
class PhaseResult:
    a_per_c: float
    b_c_per_mpa: float
    c_c: float
    stderr: tuple[float, float, float]
    stresses_mpa: list[float]
    plateaus_mm: list[tuple[float, float]]      # per set: (d at ξ = 1, d at ξ = 0)
    normalised: np.ndarray                      # per point: 1 - ξ from the displacement
    points: SteadyPoints
    residual_rms: float                         # of the normalised data against the fit
    estimator: str = "steady"
    branch_model: str = "none"                  # paths: the branch model the prediction ran
    wander: Wander | None = None                # paths: the identified temperature wander
    steady_start: tuple[float, float, float] | None = None   # paths: a, b, c of the steady fit it started from
    note: str = ""                              # what the fit could not do as designed (no wander seen)
    cov: np.ndarray | None = None               # of (a, b, c)

    @property
    def mean_stress_mpa(self) -> float:
        """The plan's mean stress over its trials: where the data pin the branch down best."""
        return float(np.mean(self.points.stress_mpa))

    def branch_at_mean_stress(self) -> tuple[float, float]:
        """c + b σ̄ (the branch's midpoint where the data are) and its standard error; c is its
        extrapolation to σ = 0 and carries b's error times σ̄ (their correlation is reported)."""
        s = self.mean_stress_mpa
        value = self.c_c + self.b_c_per_mpa * s
        if self.cov is None:
            return value, float("nan")
        g = np.array([0.0, s, 1.0])
        return value, float(np.sqrt(max(0.0, g @ self.cov @ g)))

    def correlation_b_c(self) -> float:
        if self.cov is None:
            return float("nan")
        return float(self.cov[1, 2] / np.sqrt(self.cov[1, 1] * self.cov[2, 2]))

    def to_json(self) -> dict:
        extra: dict = {"estimator": self.estimator}
        if self.estimator == "paths":
            extra["branch_model"] = self.branch_model
            extra["wander"] = self.wander.to_json() if self.wander is not None else None
            extra["steady_fit"] = dict(zip(("a_per_c", "b_c_per_mpa", "c_c"), self.steady_start or (), strict=True))
            if self.note:
                extra["note"] = self.note
        return {**extra,
            "a_per_c": self.a_per_c, "b_c_per_mpa": self.b_c_per_mpa, "c_c": self.c_c,
            "stderr": {"a_per_c": self.stderr[0], "b_c_per_mpa": self.stderr[1], "c_c": self.stderr[2]},
            "sets": [
                {"stress_mpa": s, "d_martensite_mm": p[0], "d_austenite_mm": p[1]}
                for s, p in zip(self.stresses_mpa, self.plateaus_mm, strict=True)
            ],
            "normalised_residual_rms": self.residual_rms,
            "points": len(self.normalised),
            "branch_at_mean_stress": dict(zip(("stress_mpa", "c_plus_b_sigma_c", "stderr_c"),
                                              (self.mean_stress_mpa, *self.branch_at_mean_stress()), strict=True)),
            "correlation_b_c": self.correlation_b_c(),
        }


def _initial_guess(points: SteadyPoints, stresses: list[float]) -> tuple[float, float, float, list[float]]:
    """a, b, c and plateaus from the data alone: each set's half-way temperature by interpolation,
    a line through those over σ, and the 12...88 % width of the steepest set."""
    halves, widths, plateaus = [], [], []
    for s in stresses:
        sel = points.stress_mpa == s
        t, d = points.temp_peak_c[sel], points.displacement_mm[sel]
        o = np.argsort(t)
        t, d = t[o], d[o]
        lo, hi = float(np.min(d)), float(np.max(d))
        plateaus += [lo, hi]
        y = (d - lo) / max(hi - lo, 1e-12)
        y = np.maximum.accumulate(y)    # monotone for interpolation
        halves.append(float(np.interp(0.5, y, t)))
        widths.append(float(np.interp(0.88, y, t) - np.interp(0.12, y, t)))
    if len(stresses) > 1:
        b0, c0 = np.polyfit(stresses, halves, 1)
    else:
        b0, c0 = 0.0, halves[0]
    width = max(float(np.median(widths)), 1.0)
    return 2.0 * np.log(0.88 / 0.12) / width, float(b0), float(c0), plateaus


def fit_phase(points: SteadyPoints) -> PhaseResult:
    stresses = sorted({float(s) for s in points.stress_mpa})
    if len(stresses) < 2:
        raise ValueError("the phase fit needs at least two stress sets to separate b from c")
    set_of = np.array([stresses.index(float(s)) for s in points.stress_mpa])
    a0, b0, c0, plateaus0 = _initial_guess(points, stresses)

    def model(_x: np.ndarray, a: float, b: float, c: float, *plateaus: float) -> np.ndarray:
        p = np.asarray(plateaus).reshape(-1, 2)
        lo, hi = p[set_of, 0], p[set_of, 1]
        return lo + (hi - lo) * (1.0 - xi_heating(points.temp_peak_c, points.stress_mpa, a, b, c))

    p0 = [a0, b0, c0, *plateaus0]
    popt, pcov = curve_fit(model, np.zeros(len(set_of)), points.displacement_mm, p0=p0, maxfev=20000)
    a, b, c = (float(v) for v in popt[:3])
    perr = np.sqrt(np.clip(np.diag(pcov)[:3], 0.0, None))
    cov3 = np.asarray(pcov)[:3, :3]
    pl = np.asarray(popt[3:]).reshape(-1, 2)
    lo, hi = pl[set_of, 0], pl[set_of, 1]
    normalised = (points.displacement_mm - lo) / (hi - lo)
    resid = normalised - (1.0 - xi_heating(points.temp_peak_c, points.stress_mpa, a, b, c))
    return PhaseResult(
        a_per_c=a, b_c_per_mpa=b, c_c=c, stderr=(float(perr[0]), float(perr[1]), float(perr[2])),
        stresses_mpa=stresses, plateaus_mm=[(float(x), float(y)) for x, y in pl],
        normalised=normalised, points=points, residual_rms=float(np.sqrt(np.mean(resid**2))), cov=cov3,
    )


def steady_points_of(holds: Holds) -> SteadyPoints:
    return SteadyPoints(
        stress_mpa=holds.stress_mpa.copy(), duty=holds.duty.copy(), temp_c=holds.steady_mean(holds.on_mid_c),
        temp_peak_c=holds.steady_mean(holds.on_end_c), resistance_ohm=holds.steady_mean(holds.resistance_ohm),
        displacement_mm=holds.steady_mean(holds.displacement_mm), tamb_c=holds.steady_mean(holds.tamb_c),
    )


# ξ_h is within 0.5 % of 1 or 0 beyond ±ln(199)/a of c
_PURE_WIDTHS = float(np.log(199.0))


def pure_regions(u_c: np.ndarray, a: float, c: float, margin_c: float) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the holds in pure martensite and pure austenite: their u (T − b σ) at least margin_c
    beyond the heating branch's 0.5 % / 99.5 % points (room for the wander's excursions)."""
    half = _PURE_WIDTHS / a
    return u_c < c - half - margin_c, u_c > c + half + margin_c


def fit_phase_paths(
    holds: Holds, branch_model: str, cooling_shift_c: float, cooling_b_c_per_mpa: float, *,
    realisations: int | None = None, wander: Wander | None = None, slopes: ResistanceSlopes | None = None,
) -> PhaseResult:
    """a, b, c with each trial predicted along its path (see the module docstring).

    The cooling branch (shift, slope) is what the madill-wang minor loops under the hottest
    excursion follow; it comes from the controller's model (a cooling fit, or Flexinol's nominal
    values). `wander` given: use it instead of identifying it (NO_WANDER: the estimated path alone).
    `slopes`: the R model's dR/dT for the electrothermal feedback on T̂ that each draw carries
    (holds.electrothermal_gain, at each hold's fraction from its displacement); None: no feedback."""
    from smad.identify.holds import PURE_MARGIN_C, REALISATIONS

    if branch_model not in BRANCH_MODELS:
        raise ValueError(f"branch model {branch_model!r} is not one of {BRANCH_MODELS}")
    start = fit_phase(steady_points_of(holds))
    a0, b0, c0 = start.a_per_c, start.b_c_per_mpa, start.c_c
    u_ss = holds.steady_mean(holds.on_end_c) - b0 * holds.stress_mpa
    observed = None
    note = ""
    if wander is None:
        try:
            wander, observed = observed_wander(holds, pure_regions(u_ss, a0, c0, PURE_MARGIN_C)[0])
        except ValueError as exc:
            # without the wander the path model is the steady fit's (the ON-end estimate is the
            # hottest instant): keep that, and say so
            start.note = f"{exc}; this is the steady fit (no wander modelled)"
            return start
    feedback = feedback_terms(holds, slopes, start.normalised, start.stresses_mpa, start.plateaus_mm)
    paths = PathModel.build(holds, wander, observed, REALISATIONS if realisations is None else realisations,
                            *feedback)
    # trials far outside the transformation stay on a plateau whatever the candidate: ξ from u alone
    active = np.abs(a0 * (u_ss - c0)) < _PURE_WIDTHS + a0 * 2.0 * PURE_MARGIN_C
    rows = np.flatnonzero(active)

    def predictor(kind: str) -> Callable[[np.ndarray], np.ndarray]:
        def predict(p: np.ndarray) -> np.ndarray:
            a, b, c = p
            xi = xi_heating(holds.steady_mean(holds.on_end_c), holds.stress_mpa, a, b, c)
            off = cooling_shift_c + (b - cooling_b_c_per_mpa) * holds.stress_mpa[rows]
            xi[rows] = paths.mean_xi(kind, rows, a, b, c, off)
            return xi
        return predict

    # play first (cheap: no loop stack), then the branch model from there; each hold weighted by
    # how far the wander scatters it (the draws' spread at the play fit)
    fit = fit_branch(holds, predictor("play"), (a0, b0, c0), (0.01, 0.01, 1.0))
    spread = np.zeros(len(holds.stress_mpa))
    a1, b1, c1 = fit.params
    off = cooling_shift_c + (b1 - cooling_b_c_per_mpa) * holds.stress_mpa[rows]
    spread[rows] = paths.mean_xi(branch_model, rows, a1, b1, c1, off, spread=True)
    fit = fit_branch(holds, predictor(branch_model), fit.params, (0.01, 0.01, 1.0), spread)
    a, b, c = (float(v) for v in fit.params)
    return PhaseResult(
        a_per_c=a, b_c_per_mpa=b, c_c=c, stderr=tuple(float(v) for v in fit.stderr),
        stresses_mpa=start.stresses_mpa, plateaus_mm=fit.plateaus_mm, normalised=fit.normalised,
        points=start.points, residual_rms=fit.residual_rms, estimator="paths", branch_model=branch_model,
        wander=wander, steady_start=(a0, b0, c0), note=note, cov=fit.cov,
    )


__all__ = ["ESTIMATORS", "NO_WANDER", "PhaseResult", "fit_phase", "fit_phase_paths", "pure_regions",
           "steady_points_of", "xi_heating"]

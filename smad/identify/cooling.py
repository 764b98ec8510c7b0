"""The cooling (A→M) branch: cooling_shift_c and cooling_b_c_per_mpa from a cooling plan.

Every trial of `identify plan cooling` heats the wire past the transformation (preheat_duty for
preheat_s: austenite), then holds a lower dc_high: a cooling step from the hot end. Its steady
displacement is on the cooling branch,

    ξ_c = 1 / (1 + exp(a (T − b_c σ − (c − shift))))       (u = T − b σ: a (u − c + shift + (b − b_c) σ))

with a, b, c of the heating branch (the model has one width a for both branches). As on heating,
the fraction does not follow the mean temperature: on cooling it follows the coldest excursion
(play) or the minor loops above it (madill-wang), and the wire's temperature wanders. So the fit
runs the branch model along each trial's whole estimated path, preheat included, plus the wander
seen in R in the holds that ended in pure martensite (smad.identify.holds), with a, b, c fixed at
the heating fit's values. It starts from the thesis-style steady fit of (5.12) to the period-end
(coldest) temperatures, which gives b_c and c − shift directly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from smad.identify.branches import BRANCH_MODELS
from smad.identify.holds import (
    PURE_MARGIN_C,
    REALISATIONS,
    Holds,
    PathModel,
    ResistanceSlopes,
    feedback_terms,
    fit_branch,
    observed_wander,
)
from smad.identify.phase import _PURE_WIDTHS, fit_phase, steady_points_of, xi_heating
from smad.identify.steady import SteadyPoints
from smad.identify.wander import NO_WANDER, Wander


@dataclass
class CoolingResult:
    cooling_shift_c: float
    cooling_b_c_per_mpa: float
    stderr: tuple[float, float]
    heating: tuple[float, float, float]          # a, b, c the fit held fixed
    stresses_mpa: list[float]
    plateaus_mm: list[tuple[float, float]]
    normalised: np.ndarray
    points: SteadyPoints                          # temp_peak_c here: the steady period-end T
    residual_rms: float
    branch_model: str
    wander: Wander
    steady_start: tuple[float, float]             # shift, b_c of the steady fit it started from
    note: str = ""                                # what the fit could not do as designed (no wander seen)

    def to_json(self) -> dict:
        a, b, c = self.heating
        return {
            "cooling_shift_c": self.cooling_shift_c, "cooling_b_c_per_mpa": self.cooling_b_c_per_mpa,
            "stderr": {"cooling_shift_c": self.stderr[0], "cooling_b_c_per_mpa": self.stderr[1]},
            "heating_branch": {"a_per_c": a, "b_c_per_mpa": b, "c_c": c},
            "branch_model": self.branch_model, "wander": self.wander.to_json(),
            "steady_fit": {"cooling_shift_c": self.steady_start[0], "cooling_b_c_per_mpa": self.steady_start[1]},
            "sets": [{"stress_mpa": s, "d_martensite_mm": p[0], "d_austenite_mm": p[1]}
                     for s, p in zip(self.stresses_mpa, self.plateaus_mm, strict=True)],
            "normalised_residual_rms": self.residual_rms, "points": len(self.normalised),
            **({"note": self.note} if self.note else {}),
        }


def fit_cooling(holds: Holds, branch_model: str, a_per_c: float, b_c_per_mpa: float, c_c: float, *,
                realisations: int = REALISATIONS, slopes: ResistanceSlopes | None = None) -> CoolingResult:
    """cooling_shift_c and cooling_b_c_per_mpa of a cooling plan's holds (see the module docstring);
    slopes: the electrothermal feedback on T̂ each draw carries (as fit_phase_paths)."""
    if branch_model not in BRANCH_MODELS:
        raise ValueError(f"branch model {branch_model!r} is not one of {BRANCH_MODELS}")
    a, b, c = a_per_c, b_c_per_mpa, c_c
    pts = steady_points_of(holds)
    # on cooling the coldest instant of a period (its end) is the one the fraction follows
    cold = SteadyPoints(pts.stress_mpa, pts.duty, pts.temp_c, holds.steady_mean(holds.end_c),
                        pts.resistance_ohm, pts.displacement_mm, pts.tamb_c)
    start = fit_phase(cold)
    shift0, bc0 = c - start.c_c, start.b_c_per_mpa
    u_cool = cold.temp_peak_c - bc0 * holds.stress_mpa - start.c_c     # 0 at the cooling branch's middle
    # pure martensite: 0.5 % short of the cold end of the cooling branch, and 10 C beyond (the holds
    # are colder than on heating, where room for the hottest excursion is needed, PURE_MARGIN_C)
    martensite = u_cool < -_PURE_WIDTHS / start.a_per_c - 10.0
    note = ""
    try:
        wander, observed = observed_wander(holds, martensite)
    except ValueError as exc:
        # no wander to model: the steady fit, and say so
        return CoolingResult(
            cooling_shift_c=shift0, cooling_b_c_per_mpa=bc0, stderr=(float(start.stderr[2]), float(start.stderr[1])),
            heating=(a, b, c), stresses_mpa=start.stresses_mpa, plateaus_mm=start.plateaus_mm,
            normalised=start.normalised, points=cold, residual_rms=start.residual_rms, branch_model=branch_model,
            wander=NO_WANDER, steady_start=(shift0, bc0), note=f"{exc}; this is the steady fit (no wander modelled)",
        )
    feedback = feedback_terms(holds, slopes, start.normalised, start.stresses_mpa, start.plateaus_mm)
    paths = PathModel.build(holds, wander, observed, realisations, *feedback)
    rows = np.flatnonzero(np.abs(start.a_per_c * u_cool) < _PURE_WIDTHS + start.a_per_c * 2.0 * PURE_MARGIN_C)

    def predict(p: np.ndarray) -> np.ndarray:
        shift, bc = p
        xi = xi_heating(cold.temp_peak_c, holds.stress_mpa, a, bc, c - shift)
        off = shift + (b - bc) * holds.stress_mpa[rows]
        xi[rows] = paths.mean_xi(branch_model, rows, a, b, c, off, heating_only=False)
        return xi

    def spread_at(p: np.ndarray) -> np.ndarray:
        out = np.zeros(len(holds.stress_mpa))
        off = p[0] + (b - p[1]) * holds.stress_mpa[rows]
        out[rows] = paths.mean_xi(branch_model, rows, a, b, c, off, heating_only=False, spread=True)
        return out

    fit: Callable = fit_branch
    first = fit(holds, predict, (shift0, bc0), (1.0, 0.01))
    result = fit(holds, predict, first.params, (1.0, 0.01), spread_at(first.params))
    shift, bc = (float(v) for v in result.params)
    return CoolingResult(
        cooling_shift_c=shift, cooling_b_c_per_mpa=bc, stderr=(float(result.stderr[0]), float(result.stderr[1])),
        heating=(a, b, c), stresses_mpa=start.stresses_mpa, plateaus_mm=result.plateaus_mm,
        normalised=result.normalised, points=cold, residual_rms=result.residual_rms, branch_model=branch_model,
        wander=wander, steady_start=(shift0, bc0), note=note,
    )


__all__ = ["CoolingResult", "fit_cooling"]

"""Resistance-model parameters (5.4): R0M, R0A and the four slopes from the linear M and A regions.

The regions are chosen from the identified phase fraction: M where ξ̂_M >= 0.99, A where ξ̂_M <= 0.01
(relaxed step by step if a region would hold too few points or stresses). They are "linear" only
approximately: with a = 0.073 /C the logistic tail is wide, and at 1 % fraction the other phase
still adds ~8 mΩ (at 266 MPa the hottest trial, ~230 C, is only 99.6 % austenite: 7 mΩ). A straight
line through either region alone would carry that bias into R0M/R0A, so both regions are fitted
together with (5.6)-(5.8) and ξ̂, which is linear in the six unknowns:

    R / scale = ξ̂ (R0M + (T - T0M) dRM/dT + σ dRM/dσ) + (1 - ξ̂) (R0A + (T - T0A) dRA/dT + σ dRA/dσ)

Points inside the transformation are left out on purpose: there R depends on ξ̂ steeply, and
any mismatch of the phase model (the thesis saw one at 266 MPa) would leak into the resistances.
T0M and T0A are reference temperatures, not fitted (Table 5.5). The fit is robust (soft-L1), so
one trial spoilt by a burst of turbulence does not move the line.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from smad.identify.phase import xi_heating
from smad.identify.steady import SteadyPoints

PARAMS = ("r0m_ohm", "drm_dt_ohm_c", "drm_dstress_ohm_mpa", "r0a_ohm", "dra_dt_ohm_c", "dra_dstress_ohm_mpa")
# (M threshold on ξ from 1, A threshold on ξ from 0), tried in order until both regions qualify
_REGION_STEPS = (0.01, 0.02, 0.05, 0.1)
_MIN_POINTS = 4


@dataclass
class ResistanceResult:
    params: dict[str, float]
    stderr: dict[str, float]
    t0m_c: float
    t0a_c: float
    xi_threshold: float
    region: np.ndarray            # per point: "M", "A" or "" (transformation, not fitted)
    residual_ohm: np.ndarray      # per point, against the fitted model (all points)
    points: SteadyPoints
    xi: np.ndarray

    def rms_mohm(self, region: str) -> float:
        sel = self.region == region
        return float(1e3 * np.sqrt(np.mean(self.residual_ohm[sel] ** 2))) if sel.any() else float("nan")

    def to_json(self) -> dict:
        return {
            **self.params,
            "t0m_c": self.t0m_c,
            "t0a_c": self.t0a_c,
            "stderr": self.stderr,
            "xi_threshold": self.xi_threshold,
            "points_m": int(np.count_nonzero(self.region == "M")),
            "points_a": int(np.count_nonzero(self.region == "A")),
            "residual_rms_m_mohm": self.rms_mohm("M"),
            "residual_rms_a_mohm": self.rms_mohm("A"),
        }


def _design(points: SteadyPoints, xi: np.ndarray, t0m_c: float, t0a_c: float) -> np.ndarray:
    t, s = points.temp_c, points.stress_mpa
    return np.column_stack([xi, xi * (t - t0m_c), xi * s, 1 - xi, (1 - xi) * (t - t0a_c), (1 - xi) * s])


def choose_regions(points: SteadyPoints, xi: np.ndarray) -> tuple[np.ndarray, float]:
    """Label each point M, A or '' with the tightest threshold at which both regions hold enough
    points at two or more stresses (the σ slopes need them)."""
    for eps in _REGION_STEPS:
        m = xi >= 1.0 - eps
        a = xi <= eps
        ok = all(
            np.count_nonzero(sel) >= _MIN_POINTS and len(set(points.stress_mpa[sel].tolist())) >= 2
            for sel in (m, a)
        )
        if ok:
            region = np.where(m, "M", np.where(a, "A", ""))
            return region, eps
    raise ValueError(
        "not enough steady points in the pure martensite or austenite region (need "
        f"{_MIN_POINTS} at two stresses each, even at ξ within {_REGION_STEPS[-1]} of 0/1): "
        "extend the duty range"
    )


def fit_resistance(
    points: SteadyPoints, a_per_c: float, b_c_per_mpa: float, c_c: float, *, t0m_c: float, t0a_c: float,
    resistance_scale: float = 1.0,
) -> ResistanceResult:
    # ξ_M is set by each PWM cycle's hottest instant, R_M and R_A by the temperature at the ON
    # samples (1-2 C lower at high duty): the two temperatures of a steady point
    xi = xi_heating(points.temp_peak_c, points.stress_mpa, a_per_c, b_c_per_mpa, c_c)
    region, eps = choose_regions(points, xi)
    use = region != ""
    X = _design(points, xi, t0m_c, t0a_c)
    y = points.resistance_ohm / resistance_scale
    x0, *_ = np.linalg.lstsq(X[use], y[use], rcond=None)
    r0 = y[use] - X[use] @ x0
    # soft-L1 scale: the robust spread of the plain fit's residuals (1.4826 MAD)
    scale = max(1.4826 * float(np.median(np.abs(r0 - np.median(r0)))), 1e-5)
    sol = least_squares(lambda p: X[use] @ p - y[use], x0, loss="soft_l1", f_scale=scale)
    p = sol.x
    resid = y - X @ p
    # covariance from the robust fit's Jacobian and the residual variance
    dof = max(int(np.count_nonzero(use)) - len(p), 1)
    sigma2 = float(np.sum(resid[use] ** 2)) / dof
    try:
        cov = np.linalg.inv(X[use].T @ X[use]) * sigma2
        err = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        err = np.full(len(p), np.nan)
    return ResistanceResult(
        params={k: float(v) for k, v in zip(PARAMS, p, strict=True)},
        stderr={k: float(v) for k, v in zip(PARAMS, err, strict=True)},
        t0m_c=t0m_c, t0a_c=t0a_c, xi_threshold=eps, region=region, residual_ohm=resid * resistance_scale,
        points=points, xi=xi,
    )


__all__ = ["PARAMS", "ResistanceResult", "choose_regions", "fit_resistance"]

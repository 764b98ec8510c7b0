"""Steady-state points (5.3): per trial, means over the last seconds of phase A, and the smooth
R_ss(T) / d_ss(T) interpolant of Fig. 5.6 (not the model: a smoothing spline through the points)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import make_smoothing_spline

from smad.identify.thermal import PhaseAStack, ThermalTrace


@dataclass(frozen=True)
class SteadyPoints:
    """One row per trial: the steady-state regime means of Fig. 5.5."""

    stress_mpa: np.ndarray
    duty: np.ndarray
    temp_c: np.ndarray             # estimated, at the ON samples (what R_sma sees)
    temp_peak_c: np.ndarray        # estimated, the PWM cycle's hottest instant (sets ξ_M and strain)
    resistance_ohm: np.ndarray     # measured
    displacement_mm: np.ndarray    # measured
    tamb_c: np.ndarray             # measured

    def take(self, mask: np.ndarray) -> SteadyPoints:
        return SteadyPoints(*(getattr(self, f)[mask] for f in self.__dataclass_fields__))

    @staticmethod
    def concat(parts: list[SteadyPoints]) -> SteadyPoints:
        fields = SteadyPoints.__dataclass_fields__
        return SteadyPoints(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))


def steady_points(stack: PhaseAStack, trace: ThermalTrace, steady_periods: int) -> SteadyPoints:
    """Means over the last `steady_periods` records of phase A of every trial in the stack."""
    sl = slice(stack.periods - steady_periods, stack.periods)
    return SteadyPoints(
        stress_mpa=stack.stress_mpa.copy(),
        duty=stack.duty.copy(),
        temp_c=np.nanmean(trace.on_mid_c[:, sl], axis=1),
        temp_peak_c=np.nanmean(trace.on_end_c[:, sl], axis=1),
        resistance_ohm=np.nanmean(stack.resistance_ohm[:, sl], axis=1),
        displacement_mm=np.nanmean(stack.displacement_mm[:, sl], axis=1),
        tamb_c=np.nanmean(stack.tamb_c[:, sl], axis=1),
    )


def smooth_curve(x: np.ndarray, y: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """A cubic smoothing spline through (x, y), smoothing chosen by generalised cross-validation,
    continued linearly beyond the data (below the coldest steady point the wire is martensite and
    R is linear in T; a cubic continuation would swing). GCV is equivariant under an affine change
    of x, so changing h (which only rescales the steady T axis, Fig. 5.8) re-fits the same curve."""
    ok = np.isfinite(x) & np.isfinite(y)
    order = np.argsort(x[ok])
    xs, ys = x[ok][order], y[ok][order]
    keep = np.concatenate(([True], np.diff(xs) > 1e-9 * max(1.0, float(np.ptp(xs)))))
    xs, ys = xs[keep], ys[keep]
    if len(xs) < 5:
        raise ValueError(f"a smoothing spline needs at least 5 distinct steady points, got {len(xs)}")
    spline = make_smoothing_spline(xs, ys)
    deriv = spline.derivative()
    x0, x1 = float(xs[0]), float(xs[-1])
    y0, y1 = float(spline(x0)), float(spline(x1))
    d0, d1 = float(deriv(x0)), float(deriv(x1))

    def curve(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        inside = spline(np.clip(t, x0, x1))
        return np.where(t < x0, y0 + d0 * (t - x0), np.where(t > x1, y1 + d1 * (t - x1), inside))

    return curve


__all__ = ["SteadyPoints", "smooth_curve", "steady_points"]

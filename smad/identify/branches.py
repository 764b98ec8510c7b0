"""What the martensite fraction of a hold is, given a temperature path: the branch models the fits assume.

The fits of `identify phase` and `identify cooling` predict each trial's steady displacement by
running a hysteresis model along temperature paths (smad.identify.wander: the estimated path plus
realisations of the wire's temperature wander), and reading ξ where the displacement is read, at
the end of each period. Two models (docs/plant-hysteresis.md):

    play         ξ only moves when the temperature passes the branch it moves toward: on heating
                 ξ = ξ_h of the hottest u so far, on cooling ξ_c of the coldest (u = T − b σ)
    madill-wang  minor loops with return-point memory (smad.plant.hysteresis, the plant's own rule)

Each path is two points per period: the ON end (the period's hottest instant) and the period end
(its coldest, where ξ is read).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from smad.identify.choices import BRANCH_MODELS
from smad.plant.hysteresis import DEPTH, _move, branch_ends, branch_value, quiet

_PLAY, _MADILL_WANG = 0, 1


@njit(cache=True, nogil=True, inline="always")
def _logistic(x: float) -> float:
    return 0.5 - 0.5 * math.tanh(0.5 * x)


@njit(cache=True, nogil=True)
def _mean_xi(u_peak: np.ndarray, u_trough: np.ndarray, read_from: int, kind: int, start_cold: bool,
             a: float, c: float, cool_offset: np.ndarray, xi_own: np.ndarray, kappa: float, alpha: float,
             out: np.ndarray) -> None:
    rows, n = u_peak.shape
    stack_u = np.zeros((1, DEPTH))
    stack_xi = np.zeros((1, DEPTH))
    depth = np.zeros(1, dtype=np.int64)
    extreme = np.zeros(1)
    for i in range(rows):
        off = cool_offset[i]
        if start_cold:     # a wire that starts cold (martensite) on its heating branch
            x = 1.0
            stack_u[0, 0], stack_xi[0, 0] = math.inf, 0.0
            stack_u[0, 1], stack_xi[0, 1] = -math.inf, 1.0
        else:              # one that starts hot (austenite) on its cooling branch
            x = 0.0
            stack_u[0, 0], stack_xi[0, 0] = -math.inf, 1.0
            stack_u[0, 1], stack_xi[0, 1] = math.inf, 0.0
        depth[0] = 2
        extreme[0] = u_trough[i, 0]
        total = 0.0
        d_branch = -1
        heating = False
        fs = fg = xs = xg = 0.0
        theta = 0.0     # the estimate's response to this path's fraction differing from the hold's own
        for j in range(n):
            if kind == _PLAY:
                x = min(x, _logistic(a * (u_peak[i, j] + theta - c)))
                x = max(x, _logistic(a * (u_trough[i, j] + theta - c + off)))
            else:
                # the plant's branch_xi, with the branch's end values kept while the stack stands
                # still: only while both moves are quiet. The depth alone does not say so: a period
                # that wipes out the last loop (−2) and reverses twice (+2) ends at the same depth
                # with a new reversal point on top (every period whose peak passes the last one)
                moved = False
                for u in (u_peak[i, j] + theta, u_trough[i, j] + theta):
                    d = depth[0]
                    if quiet(u, d, stack_u[0, d - 1], stack_u[0, d - 2], extreme[0]):
                        extreme[0] = u
                    else:
                        _move(0, u, stack_u, stack_xi, depth, extreme, a, c, off)
                        moved = True
                u = u_trough[i, j] + theta
                d = depth[0]
                if moved or d_branch < 0:
                    d_branch = d
                    heating, fs, fg, xs, xg = branch_ends(stack_u, stack_xi, 0, d, a, c, off)
                x = branch_value(u, heating, fs, fg, xs, xg, a, c, off)
            if kappa != 0.0:
                theta = alpha * theta + (1.0 - alpha) * kappa * (xi_own[j] - x)
            if j >= read_from:
                total += x
        out[i] = total / (n - read_from)


def mean_xi(
    kind: str, u_peak: np.ndarray, u_trough: np.ndarray, read_from: int, a_per_c: float, c_c: float,
    cool_offset_c: np.ndarray, start_cold: bool = True, xi_own: np.ndarray | None = None, kappa_c: float = 0.0,
    alpha: float = 0.0,
) -> np.ndarray:
    """Per path (row), the mean ξ at the period ends from period `read_from` on.

    u_peak, u_trough: (paths, periods) of T − b σ at the ON ends and the period ends;
    cool_offset_c: per path, how far the cooling branch lies below the heating one in u
    (cooling_shift_c + (b − cooling_b) σ).
    xi_own (periods,), kappa_c, alpha: the transformation's electrothermal feedback. The paths are
    one hold's estimate plus draws; the estimate holds the power of that hold's own fraction xi_own.
    A path whose fraction x differs draws more power where it is lower (R_A < R_M), so it runs hotter
    by θ, θ ← α θ + (1 − α) κ (xi_own − x) per step (κ: °C per unit of ξ, α: the wire's lag over a
    step); kappa_c = 0: none."""
    if kind not in BRANCH_MODELS:
        raise ValueError(f"branch model {kind!r} is not one of {BRANCH_MODELS}")
    u_peak = np.ascontiguousarray(u_peak, dtype=np.float64)
    u_trough = np.ascontiguousarray(u_trough, dtype=np.float64)
    if u_peak.shape != u_trough.shape or not 0 <= read_from < u_peak.shape[1]:
        raise ValueError("u_peak and u_trough must have one shape, read_from inside it")
    own = np.zeros(u_peak.shape[1]) if xi_own is None else np.ascontiguousarray(xi_own, dtype=np.float64)
    if own.shape != (u_peak.shape[1],):
        raise ValueError("xi_own must have one value per period of the paths")
    out = np.empty(u_peak.shape[0])
    _mean_xi(u_peak, u_trough, int(read_from), _PLAY if kind == "play" else _MADILL_WANG, bool(start_cold),
             float(a_per_c), float(c_c), np.ascontiguousarray(cool_offset_c, dtype=np.float64), own,
             float(kappa_c) if xi_own is not None else 0.0, float(alpha), out)
    return out


__all__ = ["BRANCH_MODELS", "mean_xi"]

"""The inner system (6.3.1): estimator, C_inner, dc, and the Table 6.1 reproduction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smad.config import load_config
from smad.control.inner import InnerLoop, PiReference
from smad.plant.material import WireModel

CFG = load_config()
MODEL = WireModel.from_config(CFG["controller"]["model"])
DT_S = 1.0 / CFG["rates"]["pwm_hz"]

# Thesis Table 6.1: 2 % settling time of a 100 °C step, and steady-state error of ramps.
THESIS_SETTLING_S = {0: 5.6, 1: 2.72, 2: 1.76, 10: 0.35, 8: 0.47}
THESIS_RAMP_ERROR_C = {  # K_e -> {ramp rate °C/s: e_ss °C}
    0: {0.5: 0.75, 1.0: 1.5, 2.0: 2.99, 10.0: 14.9},
    1: {0.5: 0.37, 1.0: 0.75, 2.0: 1.49, 10.0: 7.5},
    2: {0.5: 0.25, 1.0: 0.5, 2.0: 1.0, 10.0: 5.0},
    10: {0.5: 0.07, 1.0: 0.14, 2.0: 0.27, 10.0: 1.36},
    8: {1.0: 0.17},
}
# Table 6.1 is the linear design: no power limit (a 100 °C step at K_e = 10 asks for 32 W).
UNLIMITED_W = 1000.0


def run_reference(k_e: float, theta_ref: np.ndarray, power_limit_w: float = UNLIMITED_W) -> np.ndarray:
    """θ̃ at the start of each period when θ_ref[k] is the reference for period k (T_amb = 0)."""
    loop = InnerLoop(MODEL, k_e, DT_S, power_limit_w)
    loop.reset(0.0)
    theta = np.empty(len(theta_ref))
    for k, ref in enumerate(theta_ref):
        theta[k] = loop.temp_c
        loop.advance(loop.power_w(float(ref), 0.0), 0.0)
    return theta


def settling_time_s(k_e: float, step_c: float = 100.0, band: float = 0.02) -> float:
    n = 400
    theta = run_reference(k_e, np.full(n, step_c))
    outside = np.flatnonzero(np.abs(theta - step_c) > band * step_c)
    return (outside[-1] + 1) * DT_S


def ramp_error_c(k_e: float, rate_c_s: float) -> float:
    n = 1500    # 60 s: 40 open-loop time constants
    ref = rate_c_s * DT_S * np.arange(n)
    theta = run_reference(k_e, ref)
    err = ref - theta
    assert abs(err[-1] - err[-50]) < 1e-9 * max(1.0, err[-1])   # settled to a constant error
    return float(err[-1])


def test_table_6_1_ramp_errors_within_5_percent() -> None:
    rows = []
    for k_e, cells in THESIS_RAMP_ERROR_C.items():
        for rate, thesis in cells.items():
            ours = ramp_error_c(k_e, rate)
            rows.append((k_e, rate, ours, thesis))
            assert ours == pytest.approx(thesis, rel=0.05), (k_e, rate, ours, thesis)
    print("\nTable 6.1 ramp e_ss (discrete 25 Hz): K_e, rate, smad, thesis")
    for k_e, rate, ours, thesis in rows:
        print(f"  K_e={k_e:<3g} {rate:5.1f} C/s  {ours:6.3f}  {thesis:6.2f}")


def test_table_6_1_step_settling() -> None:
    """K_e = 0, 1, 2 match the thesis within 8 %. K_e = 8 and 10 cannot: the thesis's 0.47 and 0.35 s
    are not reachable by any first-order loop that also has its ramp errors (0.17 and 0.14 °C at
    1 °C/s mean closed-loop time constants of 0.17 and 0.14 s, so 2 % settling after ln 50 · τ =
    0.66 and 0.55 s). Everywhere the settling time must be the one the discrete closed-loop pole
    p = 1 − (1 + K_e)(1 − a) predicts, and lie within 15 % of the continuous design ln 50 · τ/(1 + K_e).
    """
    tau_s = MODEL.time_constant_s
    a = math.exp(-DT_S / tau_s)
    print("\nTable 6.1 2 % settling of a 100 C step: K_e, smad, thesis, continuous ln50*tau/(1+K_e)")
    for k_e, thesis in THESIS_SETTLING_S.items():
        ours = settling_time_s(k_e)
        continuous = math.log(50.0) * tau_s / (1.0 + k_e)
        pole = 1.0 - (1.0 + k_e) * (1.0 - a)
        predicted = math.ceil(math.log(0.02) / math.log(pole)) * DT_S
        print(f"  K_e={k_e:<3g} {ours:5.2f} s  {thesis:5.2f} s  {continuous:5.2f} s")
        assert ours == pytest.approx(predicted, abs=1e-9)
        assert ours == pytest.approx(continuous, rel=0.15)
        if k_e <= 2:
            assert ours == pytest.approx(thesis, rel=0.08)


def test_step_has_no_overshoot_and_zero_steady_state_error() -> None:
    theta = run_reference(8.0, np.full(300, 100.0))
    assert theta.max() <= 100.0 + 1e-9
    assert theta[-1] == pytest.approx(100.0, abs=1e-6)


def test_closed_form_equals_textbook_pi_with_back_calculation() -> None:
    """InnerLoop's P = hA·θ̃ + K·e is C(z) = K(z − a)/(z − 1) with tracking anti-windup: drive both
    with the same references, saturating on the way, and compare every P."""
    loop = InnerLoop(MODEL, 8.0, DT_S, 20.0)
    loop.reset(0.0)
    ref = PiReference(loop, theta0_c=0.0)
    rng = np.random.default_rng(3)
    theta_refs = np.concatenate([np.full(50, 120.0), np.full(50, 40.0), 60 + 5 * rng.standard_normal(100)])
    for theta_ref in theta_refs:
        p_closed = loop.power_w(float(theta_ref), 0.0)
        p_textbook = ref.power_w(float(theta_ref) - loop.temp_c)
        assert p_closed == pytest.approx(p_textbook, rel=1e-9, abs=1e-12)
        loop.advance(p_closed, 0.0)
    assert ref.integral_w == pytest.approx(loop.conductance_w_c * loop.temp_c, rel=1e-9)


def test_anti_windup_no_overshoot_after_long_saturation() -> None:
    """A 200 °C step needs far more than P_max: the loop saturates for seconds and still settles
    without overshoot (the integrator is the estimator, so it cannot wind up)."""
    loop = InnerLoop(MODEL, 8.0, DT_S, 5.0)
    loop.reset(0.0)
    temps = []
    powers = []
    for _ in range(500):
        p = loop.power_w(200.0, 0.0)
        powers.append(p)
        loop.advance(p, 0.0)
        temps.append(loop.temp_c)
    assert max(powers) == pytest.approx(5.0)
    assert max(temps) <= 5.0 / loop.conductance_w_c + 1e-6      # cannot exceed the P_max equilibrium
    assert min(powers) >= 0.0


def test_estimator_is_the_exact_first_order_solution() -> None:
    loop = InnerLoop(MODEL, 8.0, DT_S, 20.0)
    loop.reset(10.0)
    p_w, tamb = 3.0, -5.0
    for _ in range(100):
        loop.advance(p_w, tamb)
    t = 100 * DT_S
    theta_inf = p_w / MODEL.conductance_w_c
    expected = tamb + theta_inf + (10.0 - tamb - theta_inf) * math.exp(-t / MODEL.time_constant_s)
    assert loop.temp_c == pytest.approx(expected, rel=1e-12)


def test_ambient_change_is_compensated_at_once() -> None:
    """With the integrator held at hA·θ̃, a measured T_amb step changes P in the same period by hA·ΔT_amb
    (the thesis's "changes in T_amb can be compensated effectively", 6.3.2.2)."""
    loop = InnerLoop(MODEL, 8.0, DT_S, 20.0)
    loop.reset(100.0)
    p0 = loop.power_w(100.0, 20.0)
    p1 = loop.power_w(100.0, 10.0)
    assert p0 == pytest.approx(MODEL.conductance_w_c * 80.0)
    assert p1 - p0 == pytest.approx(MODEL.conductance_w_c * 10.0)


def test_duty_formula_and_saturation() -> None:
    assert InnerLoop.duty_for(2.0, 5.5, 10.5) == pytest.approx(5.5 * 2.0 / 10.5**2)
    assert InnerLoop.duty_for(500.0, 5.5, 10.5) == 1.0
    assert InnerLoop.duty_for(0.0, 5.5, 10.5) == 0.0
    assert InnerLoop.duty_for(-1.0, 5.5, 10.5) == 0.0

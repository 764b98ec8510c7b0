"""Ψ, f, g, q (6.6-6.9, 6.16) against the forward model they invert."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from smad.config import load_config
from smad.control.inverse_model import inverse_model
from smad.plant.material import WireModel

CFG = load_config()
MODEL = WireModel.from_config(CFG["controller"]["model"])
INV = inverse_model(MODEL, 0.0, 400.0, 1.0, 0.01)


def test_f_and_g_are_the_forward_models_peak() -> None:
    for stress in (0.0, 37.5, 101.0, 189.0, 277.0, 399.0):
        t_peak, r_peak = MODEL.peak(stress)
        assert INV.t_peak_c(stress) == pytest.approx(t_peak, abs=0.02)
        assert INV.r_peak_ohm(stress) == pytest.approx(r_peak, abs=1e-5)
        assert INV.stress_from_t_peak(t_peak) == pytest.approx(stress, abs=0.1)
        assert INV.stress_from_r_peak(r_peak) == pytest.approx(stress, abs=0.1)
        assert INV.q(r_peak) == pytest.approx(t_peak, abs=0.03)          # (6.8)
        assert INV.q_inverse(t_peak) == pytest.approx(r_peak, abs=2e-5)  # (6.16)


def test_f_is_nearly_linear_as_the_thesis_observed() -> None:
    slope, _, max_residual = INV.f_linear_fit()
    assert slope == pytest.approx(MODEL.b_c_per_mpa, rel=0.15)   # the peak moves with the phase curve
    assert max_residual < 1.0                                     # "f(σ) is a linear function"


def test_psi_inverts_the_heating_branch() -> None:
    rng = np.random.default_rng(0)
    stress = rng.uniform(5.0, 395.0, 3000)
    temp = rng.uniform(-20.0, 170.0, 3000)
    r = MODEL.heating_resistance_ohm(temp, stress)
    est = INV.psi_array(temp, r)
    # bilinear on the 1 °C x 0.01 ohm table of 6.3.2.2
    assert np.max(np.abs(est - stress)) < 0.5
    # every point a wire can be at on the way to its peak
    near = INV.psi_array(temp * 0 + 100.0, MODEL.heating_resistance_ohm(100.0, stress))
    assert np.max(np.abs(near - stress)) < 0.5


def test_psi_clips_to_the_stress_range() -> None:
    assert INV.psi(100.0, 4.0) == 0.0
    assert INV.psi(100.0, 9.0) == 400.0
    assert INV.psi(-500.0, 5.5) in (0.0, 400.0) or 0.0 <= INV.psi(-500.0, 5.5) <= 400.0


def test_frozen_branch_inversion() -> None:
    """After the peak the fraction is frozen; psi_hysteresis finds σ from R with that fraction and
    falls back to Ψ where the point lies on the heating branch."""
    for stress in (101.0, 189.0, 277.0):
        t_peak, _ = MODEL.peak(stress)
        xi = float(MODEL.martensite_fraction(t_peak + 3.0, stress))      # overshot 3 °C, then cooled
        for temp in (t_peak - 15.0, t_peak - 5.0, t_peak):
            r = float(MODEL.resistance_ohm(temp, stress, xi))
            est, on_heating = INV.psi_hysteresis(temp, r, xi)
            assert not on_heating
            assert est == pytest.approx(stress, abs=1e-6)
            # the thesis's Ψ reads the same point as far less stress: the bias smad removes
            assert INV.psi(temp, r) < stress - 5.0
        hot = t_peak + 8.0                                             # beyond: heating branch again
        r = float(MODEL.heating_resistance_ohm(hot, stress))
        est, on_heating = INV.psi_hysteresis(hot, r, xi)
        assert on_heating
        assert est == pytest.approx(stress, abs=0.5)


def test_tables_are_cached_per_model() -> None:
    again = inverse_model(WireModel.from_config(load_config()["controller"]["model"]), 0.0, 400.0, 1.0, 0.01)
    assert again is INV
    longer = dataclasses.replace(MODEL, length_m=0.29)
    other = inverse_model(longer, 0.0, 400.0, 1.0, 0.01)
    assert other is not INV
    # a longer wire of the same alloy: same peak temperatures, resistances scaled by L
    assert other.t_peak_c(189.0) == pytest.approx(INV.t_peak_c(189.0), abs=1e-9)
    assert other.r_peak_ohm(189.0) == pytest.approx(INV.r_peak_ohm(189.0) * 0.29 / 0.283, rel=1e-9)


def test_invalid_stress_range_is_refused() -> None:
    with pytest.raises(ValueError):
        inverse_model(MODEL, 100.0, 100.0)

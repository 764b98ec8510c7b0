"""The SMA wire: lumped thermal model (5.9) with Joule heating, major-loop phase fraction with
hysteresis, resistance (5.6-5.8) and strain. Advances one PWM period per call.

Within a period the gate is ON for the first n_on ticks and OFF after, so the temperature follows
two exponentials with piecewise-constant power; each is evaluated in closed form on the sample grid
(numpy, no per-sample loop). The heating power uses the resistance at the start of the period: R
moves by < 0.5 % in 40 ms even at an 80 C/s ramp.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from smad.plant.material import WireModel


@dataclass(frozen=True, slots=True)
class WireTruth:
    """Ground truth at the end of a period: for metrics and tests, never for a controller."""

    temp_c: float
    xi_m: float
    stress_mpa: float
    strain_pct: float          # relative to the fully actuated wire at the same stress
    length_m: float            # absolute length, including elastic stretch
    resistance_ohm: float
    power_w: float             # mean electrical power into the wire over the period


class WirePlant:
    def __init__(self, plant_cfg: Mapping[str, Any], initial_temp_c: float, stress_mpa: float) -> None:
        self.model = WireModel.from_config(plant_cfg)
        phase, strain = plant_cfg["phase"], plant_cfg["strain"]
        self.cooling_shift_c = phase["cooling_shift_c"]
        self.latent_j = plant_cfg["latent_heat_j_kg"] * self.model.mass_kg
        self.strain_pct0 = strain["martensite_strain_pct"]
        self.strain_pct_per_mpa = strain["martensite_strain_pct_per_mpa"]
        self.austenite_modulus_mpa = strain["austenite_modulus_gpa"] * 1e3
        self.temp_c = initial_temp_c
        self.stress_mpa = stress_mpa
        # A wire that starts cold sits on the cooling branch: fully martensitic below M_f.
        self.xi_m = max(
            self.model.martensite_fraction_scalar(initial_temp_c, stress_mpa, self.cooling_shift_c),
            self.model.martensite_fraction_scalar(initial_temp_c, stress_mpa),
        )
        self.last_power_w = 0.0
        self._ticks = np.arange(4096, dtype=np.float64)

    # the major loop: heating (M->A) branch and the cooling (A->M) branch shifted down
    def _xi_heat(self, temp_c: Any, stress_mpa: float) -> Any:
        return self.model.martensite_fraction(temp_c, stress_mpa)

    def _xi_cool(self, temp_c: Any, stress_mpa: float) -> Any:
        return self.model.martensite_fraction(temp_c, stress_mpa, shift_c=self.cooling_shift_c)

    def _clamp_xi_scalar(self, xi: float, temp_c: float, stress_mpa: float) -> float:
        m = self.model
        cool = m.martensite_fraction_scalar(temp_c, stress_mpa, self.cooling_shift_c)
        return min(max(xi, cool), m.martensite_fraction_scalar(temp_c, stress_mpa))

    def _resistance_array(self, temp_c: np.ndarray, stress_mpa: float, xi_m: np.ndarray) -> np.ndarray:
        # (5.6)-(5.8) regrouped as R_A(T) + xi (R_M(T) - R_A(T)), both linear in T: fewer array ops
        m = self.model
        k = m.resistance_scale
        a0 = k * (m.r0a_ohm - m.t0a_c * m.dra_dt_ohm_c + stress_mpa * m.dra_dstress_ohm_mpa)
        m0 = k * (m.r0m_ohm - m.t0m_c * m.drm_dt_ohm_c + stress_mpa * m.drm_dstress_ohm_mpa)
        a1, m1 = k * m.dra_dt_ohm_c, k * m.drm_dt_ohm_c
        diff = temp_c * (m1 - a1)
        diff += m0 - a0
        diff *= xi_m
        out = temp_c * a1
        out += a0
        out += diff
        return out

    def _resistance_scalar(self, temp_c: float, stress_mpa: float, xi_m: float) -> float:
        m = self.model
        rm = m.r0m_ohm + (temp_c - m.t0m_c) * m.drm_dt_ohm_c + stress_mpa * m.drm_dstress_ohm_mpa
        ra = m.r0a_ohm + (temp_c - m.t0a_c) * m.dra_dt_ohm_c + stress_mpa * m.dra_dstress_ohm_mpa
        return m.resistance_scale * (ra + xi_m * (rm - ra))

    def resistance_ohm(self) -> float:
        return self._resistance_scalar(self.temp_c, self.stress_mpa, self.xi_m)

    def strain_pct(self, xi_m: float, stress_mpa: float) -> float:
        return xi_m * (self.strain_pct0 + self.strain_pct_per_mpa * stress_mpa)

    def length_m(self, xi_m: float, stress_mpa: float) -> float:
        elastic = stress_mpa / self.austenite_modulus_mpa
        return self.model.length_m * (1.0 + elastic + self.strain_pct(xi_m, stress_mpa) / 100.0)

    def advance(
        self,
        n_on: int,
        n_samples: int,
        dt_s: float,
        supply_emf_v: float,
        series_ohm: float,
        tamb_c: float,
        stress_mpa: float,
        h_factor: float,
        conducting: bool = True,
    ) -> tuple[np.ndarray, np.ndarray, WireTruth]:
        """Run one period. Returns (T at each ON sample, R at each ON sample, truth at period end)."""
        m = self.model
        self.stress_mpa = stress_mpa
        t0, xi0 = self.temp_c, self.xi_m
        r0 = self._resistance_scalar(t0, stress_mpa, xi0)
        conductance = m.conductance_w_c * h_factor
        current_a = supply_emf_v / (series_ohm + r0) if conducting and n_on > 0 else 0.0
        power_on_w = current_a * current_a * r0
        t_inf = tamb_c + power_on_w / conductance

        capacity = m.heat_capacity_j_c
        rate = dt_s * conductance / capacity

        if n_on > 0:
            temp_on = np.exp(self._ticks[:n_on] * -rate)
            temp_on *= t0 - t_inf
            temp_on += t_inf
            # T is monotonic over the ON window, so only one branch of the loop can move xi
            if t_inf >= t0:
                xi_on = np.minimum(self._xi_heat(temp_on, stress_mpa), xi0)
            else:
                xi_on = np.maximum(self._xi_cool(temp_on, stress_mpa), xi0)
            r_on = self._resistance_array(temp_on, stress_mpa, xi_on)
            t_off = t_inf + (t0 - t_inf) * math.exp(-rate * n_on)
            xi_off = self._clamp_xi_scalar(xi0, t_off, stress_mpa)
        else:
            temp_on = r_on = np.empty(0)
            t_off, xi_off = t0, xi0
        t_end = tamb_c + (t_off - tamb_c) * math.exp(-rate * (n_samples - n_on))
        xi_end = self._clamp_xi_scalar(xi_off, t_end, stress_mpa)
        if self.latent_j > 0.0:
            # Operator splitting: the transformation of this period absorbs (M->A) or releases
            # (A->M) L*m*dxi, taken from the sensible heat. dxi per period is small (< 0.05).
            t_end -= self.latent_j * (xi0 - xi_end) / capacity
        self.temp_c = t_end
        self.xi_m = xi_end
        self.last_power_w = power_on_w * n_on / n_samples
        truth = WireTruth(
            temp_c=t_end,
            xi_m=self.xi_m,
            stress_mpa=stress_mpa,
            strain_pct=self.strain_pct(self.xi_m, stress_mpa),
            length_m=self.length_m(self.xi_m, stress_mpa),
            resistance_ohm=self._resistance_scalar(t_end, stress_mpa, self.xi_m),
            power_w=self.last_power_w,
        )
        return temp_on, r_on, truth

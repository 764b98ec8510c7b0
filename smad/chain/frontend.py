"""The analogue front end of Appendix A, one PWM period of 5 kHz samples per call.

Per sample, all vectorised: supply EMF with ripple and droop through the source resistance, the
bridge (A.1), the V_d differential amplifier x220 with single-supply clipping at 0 and the 12 V rail
followed by the 0.793 divider, the V_s/2 buffer, the thermocouple conditioner (A.3), the MOSFET
turn-on transient on the first ON samples, sensor noise, the ADC. The encoder is read once a period.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from smad.chain.adc import Adc
from smad.chain.bridge import known_leg_ratio
from smad.chain.faults import OPEN_WIRE_OHM, SAG_FRACTION, SHORT_RESIDUAL_OHM

_NOISE_PERIODS = 64
_THERMOCOUPLE_OPEN_V = 11.0  # up-scale burnout drive, beyond the ADC's range


class FrontEnd:
    def __init__(self, chain: Mapping[str, Any], env: Mapping[str, Any], n_samples: int,
                 sample_hz: float, rng: np.random.Generator) -> None:
        self.n = n_samples
        self.dt_s = 1.0 / sample_hz
        bridge = chain["bridge"]
        self.r_o = bridge["r_o_ohm"]
        self.b = known_leg_ratio(bridge["r_sm_ohm"], bridge["r_om_ohm"])
        self.supply_v = chain["supply_v"]
        self.source_ohm = chain["supply_source_ohm"]
        self.ripple_v = chain["supply_ripple_v"]
        self.ripple_w = 2.0 * math.pi * chain["supply_ripple_hz"]
        self.vd_gain = chain["vd_amp_gain"]
        self.vd_div = chain["vd_divider_ratio"]
        self.vd_rail = chain["vd_rail_v"]
        self.vd_noise = chain["vd_noise_v"]
        self.vs_div = chain["vs_divider_ratio"]
        self.vs_noise = chain["vs_noise_v"]
        tc = chain["thermocouple"]
        self.tc_offset = tc["offset_c"]
        self.tc_c_per_v = tc["c_per_v"]
        self.tc_noise_v = tc["noise_c"] / tc["c_per_v"]
        self.counts_per_mm = chain["encoder_counts_per_mm"]
        mos = chain["mosfet"]
        k = min(mos["transient_samples"], n_samples)
        # The transient decays over the corrupted samples and is gone after them (Fig. A.14).
        self.transient_weight = np.array([0.35**j for j in range(k)])
        self.vs_sag = mos["transient_vs_sag"]
        self.vd_kick = mos["transient_vd_kick_v"]
        self.staircase_c = env["thermocouple_staircase_c"]
        self.adc = Adc(chain["adc"])
        self.rng = rng
        self.idx = np.arange(n_samples)
        self.t_offsets = self.idx * self.dt_s
        self._noise = np.empty((0, 3, n_samples))
        self._noise_scale = np.array([self.vs_noise, self.vd_noise, self.tc_noise_v])[:, None]
        self._noise_i = 0
        self._tc_held: float | None = None
        self.analog = np.zeros((3, n_samples))

    def series_ohm(self) -> float:
        """Resistance in series with the wire in the heating path: supply source + sense resistor."""
        return self.source_ohm + self.r_o

    def supply_emf(self, faults: frozenset[str]) -> float:
        if "supply_loss" in faults:
            return 0.0
        return self.supply_v * (SAG_FRACTION if "supply_sag" in faults else 1.0)

    def _next_noise(self) -> np.ndarray:
        """Per-sample noise of (V_s at the ADC, V_d at the amplifier input, thermocouple output)."""
        if self._noise_i >= len(self._noise):
            self._noise = self.rng.standard_normal((_NOISE_PERIODS, 3, self.n))
            self._noise *= self._noise_scale
            self._noise_i = 0
        out = self._noise[self._noise_i]
        self._noise_i += 1
        return out

    def thermocouple_reading_c(self, tamb_c: float) -> float:
        """What the conditioner outputs for the true T_amb: optionally the 7.2 staircase."""
        if self.staircase_c <= 0.0:
            return tamb_c
        if self._tc_held is None or abs(tamb_c - self._tc_held) >= self.staircase_c:
            self._tc_held = tamb_c
        return self._tc_held

    def sample(
        self,
        block: np.ndarray,
        t0_s: float,
        n_on: int,
        r_on_ohm: np.ndarray,
        tamb_c: float,
        displacement_mm: float,
        faults: frozenset[str],
    ) -> None:
        """Fill block's gate/code/encoder fields for one period (seq and t_us are the board's)."""
        emf = self.supply_emf(faults)
        analog = self.analog
        np.copyto(analog, self._next_noise())
        vs, vd, tc = analog[0], analog[1], analog[2]
        if n_on > 0 and emf > 0.0:
            r = r_on_ohm
            if "wire_break" in faults:
                r = np.full(n_on, OPEN_WIRE_OHM)
            elif "wire_short" in faults:
                r = np.full(n_on, SHORT_RESIDUAL_OHM)
            e: np.ndarray | float = emf
            if self.ripple_v > 0.0:
                e = np.sin(self.t_offsets[:n_on] * self.ripple_w + t0_s * self.ripple_w)
                e *= self.ripple_v
                e += emf
            leg = r + self.r_o
            # an open wire leaves only the 26 kohm known leg conducting: no droop
            droop = np.ones(n_on) if "wire_break" in faults else leg / (leg + self.source_ohm)
            v_bridge = droop * e
            v_d = r / leg
            v_d -= self.b
            v_d *= v_bridge
            k = min(len(self.transient_weight), n_on)
            if k:
                w = self.transient_weight[:k]
                v_bridge[:k] *= 1.0 - self.vs_sag * w
                v_d[:k] *= 1.0 - self.vs_sag * w
                v_d[:k] += self.vd_kick * w
            vs[:n_on] += v_bridge * (1.0 if "adc_saturation" in faults else self.vs_div)
            vd[:n_on] += v_d
        # single-supply amplifier: clips at 0 V and at the rail, then the fail-safe divider
        vd *= self.vd_gain
        np.maximum(vd, 0.0, out=vd)
        np.minimum(vd, self.vd_rail, out=vd)
        vd *= self.vd_div
        if "thermocouple_open" in faults:
            tc.fill(_THERMOCOUPLE_OPEN_V)
        else:
            tc += (self.thermocouple_reading_c(tamb_c) + self.tc_offset) / self.tc_c_per_v
        codes = self.adc.convert(analog)
        block["vs_code"] = codes[0]
        block["vd_code"] = codes[1]
        block["tamb_code"] = codes[2]
        gate = block["gate"]
        gate[:n_on] = 1
        gate[n_on:] = 0
        block["enc_count"] = round(displacement_mm * self.counts_per_mm)

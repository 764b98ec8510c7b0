"""The emulated board: PWM + MOSFET + wire plant + environment + analogue chain + ADC + encoder.

Everything a real board and its wire would do, producing the same raw sample stream. The virtual
backend (in-process) and the mock board process both drive this class, so simulated time and the
wall clock share one implementation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from smad.board.samples import SAMPLE_DTYPE
from smad.chain.faults import ActiveFaults
from smad.chain.frontend import FrontEnd
from smad.plant.environment import Ambient, ConvectionNoise, Load
from smad.plant.material import GRAVITY_M_S2, WireModel
from smad.plant.wire import WirePlant, WireTruth
from smad.processing.pwm import PwmDriver
from smad.sim.scenario import Scenario


@dataclass(frozen=True, slots=True)
class PeriodTruth:
    wire: WireTruth
    tamb_c: float
    ticks_on: int
    faults: frozenset[str]


THESIS_WIRE_DIAMETER_M = 0.000254


def nominal_stress_to_mass_kg(stress_mpa: float) -> float:
    """The hanging mass that gives this stress on the thesis's 0.254 mm wire (7.3)."""
    return stress_mpa * 1e6 * (math.pi * THESIS_WIRE_DIAMETER_M**2 / 4.0) / GRAVITY_M_S2


class EmulatedBoard:
    def __init__(self, cfg: Mapping[str, Any], scenario: Scenario, seed: int) -> None:
        rates = cfg["rates"]
        self.samples_per_period = rates["sample_hz"] // rates["pwm_hz"]
        self.period_s = 1.0 / rates["pwm_hz"]
        self.dt_s = 1.0 / rates["sample_hz"]
        streams = np.random.SeedSequence(seed).spawn(3)
        env_rng, chain_rng, pwm_rng = (np.random.default_rng(s) for s in streams)
        self.ambient = Ambient(
            cfg["environment"], scenario.tamb_c, scenario.chamber_phase, scenario.door_openings,
            scenario.ambient_ramp_c_s,
        )
        plant_cfg = cfg["plant"]
        # The scenario names stresses as the thesis does; the load is a mass, so a thicker or
        # thinner true wire sees a different stress from the same weights.
        wire = WireModel.from_config(plant_cfg)
        to_true = wire.stress_mpa(nominal_stress_to_mass_kg(1.0))
        self.load = Load(
            scenario.stress_mpa * to_true,
            [(t, s * to_true) for t, s in scenario.stress_changes],
            plant_cfg["load"]["change_duration_s"],
        )
        noise = plant_cfg["convection_noise"]
        self.convection = ConvectionNoise(noise["relative_std"], noise["correlation_time_s"], env_rng)
        t_init = plant_cfg["initial_temp_c"]
        t_init = self.ambient.temp_c if math.isnan(t_init) else t_init
        self.plant = WirePlant(plant_cfg, t_init, self.load.stress_mpa(0.0))
        self.front = FrontEnd(
            cfg["chain"], cfg["environment"], self.samples_per_period, rates["sample_hz"], chain_rng
        )
        self.pwm = PwmDriver(self.samples_per_period, rates["dither"], float(pwm_rng.random()))
        self.faults = ActiveFaults(scenario.faults)
        self.period_index = 0
        self.length0_m = self.plant.length_m(self.plant.xi_m, self.plant.stress_mpa)
        self._sample_idx = np.arange(self.samples_per_period, dtype=np.uint64)
        self._t_us_step = np.uint64(round(self.dt_s * 1e6))

    @property
    def t_s(self) -> float:
        """Start time of the next period."""
        return self.period_index * self.period_s

    def run_period(self, duty: float) -> tuple[np.ndarray, PeriodTruth]:
        """Run one PWM period at this reference duty; return its raw samples and the truth."""
        n = self.samples_per_period
        t0 = self.t_s
        faults = self.faults.update(t0)
        tamb_c = self.ambient.advance(t0, self.period_s)
        stress = self.load.stress_mpa(t0 + 0.5 * self.period_s)
        h_factor = self.convection.advance(self.period_s)
        ticks_on = self.pwm.ticks_on(duty)
        front = self.front
        conducting = not ({"wire_break", "wire_short"} & faults)
        _, r_on, wire = self.plant.advance(
            ticks_on, n, self.dt_s, front.supply_emf(faults), front.series_ohm(), tamb_c, stress,
            h_factor, conducting,
        )
        block = np.empty(n, dtype=SAMPLE_DTYPE)
        seq0 = self.period_index * n
        block["seq"] = self._sample_idx + np.uint64(seq0)
        block["t_us"] = (self._sample_idx + np.uint64(seq0)) * self._t_us_step
        displacement_mm = (self.length0_m - wire.length_m) * 1000.0
        front.sample(block, t0, ticks_on, r_on, tamb_c, displacement_mm, faults)
        self.period_index += 1
        return block, PeriodTruth(wire, tamb_c, ticks_on, faults)

"""allston: fast-heat, then a hold at the onset of the reverse transformation (Allston et al.,
thesis ref. [2], US 6,019,113; docs/fast-heating.md).

The burst is fast-heat's (the same threshold and worst-case bound). After it the wire is not held
hot but pre-cooled, so that a release finds it already at the start of its way back:

FINISH   the threshold may fire with 10-15 % of the wire still to go (it is set for the low end of
         σ̂'s uncertainty): C_inner first takes T̃ to fast-heat's hold temperature (a period or two),
         so the pre-cool starts from a wire as fully transformed as fast-heat's.
PRECOOL  duty `allston.measure_duty` (just enough ON time to measure R) while the austenite wire
         cools. Its R falls slowly (austenite: +0.8 mΩ/°C). The reverse (A→M) transformation
         announces itself by R turning up: each share of martensite adds R_M − R_A ≈ 1.6 Ω. Once
         R_sma exceeds its running minimum by δ = reverse_detect_fraction · c_scaling ·
         (R_M − R_A)(T̃, σ̂), the onset is reached: the hold starts at T_ref = T̃ + reapply_step_c.
HOLD     C_inner holds that T_ref. The re-apply rule: whenever R rises δ above its running minimum
         again (the wire is transforming back: the model's h was too high, the ambient fell...),
         T_ref steps up by reapply_step_c; after each step the rule waits settle_s for the wire to
         follow. T_ref never exceeds fast-heat's hold, so a false detection cannot heat the wire
         past what fast-heat would hold it at. A wire that cools to its peak temperature f(σ̂)
         without any R signature (no reverse onset found) is held there the same way.

The hysteresis is what makes this pay: the reverse transformation starts tens of °C below the
temperature at which the forward one ended, so a wire held just above that onset is still fully
actuated, and on release it starts back at once instead of first cooling through the gap.
`ReverseOnsetDetector` is the rule for one wire, so a pair's controller can run one per wire.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from smad.control.base import Command, State, Transition
from smad.control.fast_heat import ACT_FINISH, ACT_HOLD, ACT_PRECOOL, FastHeatController

# FINISH ends once T̃ is this close to the hold temperature, or after FINISH_MAX_S at most
FINISH_BAND_C = 2.0
FINISH_MAX_S = 0.4


class ReverseOnsetDetector:
    """R rising δ above its running minimum: the A→M transformation has begun."""

    __slots__ = ("delta_ohm", "r_min_ohm", "wait")

    def __init__(self) -> None:
        self.delta_ohm = math.nan
        self.r_min_ohm = math.inf
        self.wait = 0

    def restart(self, delta_ohm: float, wait_periods: int = 0) -> None:
        self.delta_ohm = delta_ohm
        self.r_min_ohm = math.inf
        self.wait = wait_periods

    def update(self, r_ohm: float) -> bool:
        """Feed one record's R_sma (NaN: no sample, skipped); True at the onset."""
        if not r_ohm > 0.0:
            return False
        if self.wait > 0:
            self.wait -= 1
            return False
        if r_ohm < self.r_min_ohm:
            self.r_min_ohm = r_ohm
            return False
        return r_ohm - self.r_min_ohm > self.delta_ohm


class AllstonController(FastHeatController):
    name = "allston"
    OBSERVABLES = (*FastHeatController.OBSERVABLES, "reapplies", "r_onset_delta_ohm")

    def _configure(self, cfg: Mapping[str, Any]) -> None:
        super()._configure(cfg)
        a = cfg["controller"]["allston"]
        self.detect_fraction = float(a["reverse_detect_fraction"])
        self.reapply_step_c = float(a["reapply_step_c"])
        self.reapply_settle_periods = round(float(a["settle_s"]) / self.dt_s)
        self.measure_duty = max(float(a["measure_duty"]), self.min_duty)

    def _reset_outer(self) -> None:
        super()._reset_outer()
        self.onset = ReverseOnsetDetector()
        self.reapplies = 0
        self.finish_periods = 0
        self.t_ref_cap_c = math.nan

    def _command(self, command: Command, k: int, transitions: list[Transition]) -> None:
        super()._command(command, k, transitions)
        if command is Command.ACTUATE:
            self.reapplies = 0

    def _phase_after_burst(self) -> int:
        return ACT_FINISH

    def _after_burst_entry(self) -> None:
        # the re-applies' cap: fast-heat's hold at σ̂; on a pair at σ_max, since a pair's contracted wire carries
        # what its partner and the joint put on it, not the stress it was primed at (traced, tuning seed 101, C at
        # -25 °C: primed at σ̂ ≈ 8 MPa, held at 250 MPa; the cap at σ̂, 154 °C, lay below the reverse onset just
        # found at T̃ 157-166 °C, every re-apply was clipped while ξ went 0.08 -> 0.18). At σ_max (230 °C with
        # the default range) it still bounds what a false detection can heat the wire to, below the supervisor's.
        self.t_ref_cap_c = self.t_hold_c
        if self.on_pair:
            self.t_ref_cap_c = max(self.t_hold_c, self.burst.hold_temp_c(self.stress_hi_mpa))
        self.t_ref_c = self.t_hold_c
        self.finish_periods = 0

    def _start_precool(self, k: int, transitions: list[Transition]) -> None:
        self._set_act_phase(ACT_PRECOOL, k, transitions, "transformation finished, heat off to the reverse onset",
                            {"t_est_c": self.inner.temp_c, "r_ohm": self.r_ohm})
        self.t_ref_c = math.nan          # open loop at the measuring duty
        self.onset.restart(self._delta_ohm())

    def _delta_ohm(self) -> float:
        """δ: the R that reverse_detect_fraction of the wire turning back to martensite adds, here."""
        m, t, s = self.model, self.inner.temp_c, self.stress_est_mpa
        if not math.isfinite(s):
            s = self.stress_hi_mpa
        gap = float(m.martensite_resistance_ohm(t, s) - m.austenite_resistance_ohm(t, s))
        return self.detect_fraction * self.c_scaling * gap

    def _after_burst(self, k: int, transitions: list[Transition]) -> None:
        onset = self.onset.update(self.r_ohm)
        values = {"r_ohm": self.r_ohm, "r_min_ohm": self.onset.r_min_ohm, "delta_ohm": self.onset.delta_ohm,
                  "t_est_c": self.inner.temp_c}
        if self.act_phase == ACT_FINISH:
            self.finish_periods += 1
            if (self.inner.temp_c >= self.t_hold_c - FINISH_BAND_C
                    or self.finish_periods * self.dt_s >= FINISH_MAX_S):
                self._start_precool(k, transitions)
            return
        if self.act_phase == ACT_PRECOOL:
            floor_c = self.inverse.t_peak_c(self.stress_est_mpa) if math.isfinite(self.stress_est_mpa) \
                else self.peak_window_c[0]
            if onset or self.inner.temp_c <= floor_c:
                reason = ("reverse onset: R rose above its minimum, power re-applied" if onset
                          else "cooled to f(σ̂) without a reverse onset: held there")
                self.t_ref_c = min(self.inner.temp_c + (self.reapply_step_c if onset else 0.0), self.t_ref_cap_c)
                self._set_act_phase(ACT_HOLD, k, transitions, reason, values | {"t_ref_c": self.t_ref_c})
                self.onset.restart(self._delta_ohm(), self.reapply_settle_periods)
            return
        if onset:
            self.reapplies += 1
            self.t_ref_c = min(self.t_ref_c + self.reapply_step_c, self.t_ref_cap_c)
            transitions.append(self._transition_at(
                k, self.last_t_s + self.dt_s, self.state, "hold: R shows the wire transforming back, power re-applied",
                values | {"t_ref_c": self.t_ref_c, "reapplies": float(self.reapplies)}))
            self.onset.restart(self._delta_ohm(), self.reapply_settle_periods)

    def _open_loop_duty(self) -> float | None:
        if self.state is State.ACTUATE and self.act_phase == ACT_PRECOOL:
            return self.measure_duty
        return super()._open_loop_duty()

    def _observables(self) -> dict[str, float]:
        obs = super()._observables()
        in_act = self.state is State.ACTUATE
        obs["reapplies"] = float(self.reapplies) if in_act else math.nan
        obs["r_onset_delta_ohm"] = self.onset.delta_ohm if in_act else math.nan
        return obs


__all__ = ["AllstonController", "ReverseOnsetDetector"]

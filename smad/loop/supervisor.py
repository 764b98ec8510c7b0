"""The safety supervisor: runs every control period, independent of the controller.

It looks only at measured signals, the controller's published observables and the runtime's own
health figures, and answers one question: is it safe to heat in the next period? On any fault the
runtime drives duty 0 in the same period, latches FAULT with the reason, logs and records it.
`still_present` re-checks a fault's condition so fault-clear succeeds only once it is gone.
The I2t governor is not a fault: it caps the duty so the mean power over a window stays bounded.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from smad.config import as_config
from smad.control.base import State
from smad.processing.record import PeriodRecord

# enum members bound once: State.X goes through EnumType's __getattr__ hook, ~1 us a lookup on 3.11
_MAINTAIN = State.MAINTAIN

# name -> what clears it (shown by `smad status`)
CLEAR_HINTS: dict[str, str] = {
    "wire_break": "check the wire and its terminals; fault-clear once R_sma reads in range again",
    "wire_short": "check for a short across the wire; fault-clear once R_sma reads in range again",
    "adc_saturation": "a channel is pinned at ADC full scale: check the V_s divider/amplifier wiring",
    "supply_out_of_range": "check the heating supply; fault-clear once V_s is back in range",
    "thermocouple": "check the thermocouple and its conditioner; fault-clear once T_amb reads sane",
    "overtemperature": "the wire-temperature estimate exceeded its limit; let it cool, then fault-clear",
    "sample_loss": "the link lost the ON samples of too many periods in a row: check the cable, the link's "
    "error counters and its rate; fault-clear once most samples arrive again",
    "deadline_miss": "the control loop missed deadlines: check CPU load / RT settings, then fault-clear",
    "board_failsafe": "the board latched its fail-safe; fault-clear re-arms it",
    "comm_lost": "no samples from the board: check the link/cable; fault-clear once samples flow",
}

# how a fault reason names the link the samples come over (board.backend)
LINK_NAMES: dict[str, str] = {
    "serial": "the serial link to the board", "can": "the CAN link to the board",
    "virtual": "the virtual board's sample stream",
    "unintended_actuation": "R_sma fell while T_ref was steady (the wire started to actuate); "
    "check load/ambient, then fault-clear",
    "controller": "the controller faulted itself; see the reason, then fault-clear",
    "group_fault": "another channel of this group faulted and cut it; fault-clear that channel (or the "
    "whole group at once), then this one",
}


@dataclass(frozen=True)
class Fault:
    name: str
    reason: str
    values: dict[str, float] = field(default_factory=dict)

    @property
    def clear_hint(self) -> str:
        return CLEAR_HINTS.get(self.name, "fault-clear once the condition is gone")


@dataclass(frozen=True)
class LoopHealth:
    lost_samples: int            # samples lost (sequence gaps) since the previous period (counted, not a fault)
    missed_in_row: int           # consecutive control periods that started late beyond tolerance
    board_failsafe: bool
    board_failsafe_reason: str
    since_last_sample_ms: float


HEALTHY = LoopHealth(0, 0, False, "", 0.0)   # a period the runtime has nothing to report about


class Supervisor:
    def __init__(self, cfg: Mapping[str, Any]) -> None:
        cfg = as_config(cfg)
        sup = cfg.supervisor
        wire = cfg.controller.model.wire
        res = cfg.controller.model.resistance
        # R thresholds are for the 28.3 cm wire; scale them with the wire the model describes
        scale = (wire.length_m / res.reference_length_m) * (
            res.reference_diameter_m / wire.diameter_m
        ) ** 2
        self.r_min = sup.resistance_min_ohm * min(scale, 1.0)
        self.r_max = sup.resistance_max_ohm * max(scale, 1.0)
        self.v_min, self.v_max = sup.supply_min_v, sup.supply_max_v
        self.tamb_min, self.tamb_max = sup.tamb_min_c, sup.tamb_max_c
        self.t_max = sup.wire_temp_max_c
        self.max_unmeasured = sup.max_unmeasured_periods
        self.link = LINK_NAMES.get(cfg.board.backend, f"the {cfg.board.backend} link to the board")
        self.unmeasured_in_row = 0        # consecutive periods whose ON samples the link lost
        self._unmeasured_lost = 0         # samples those periods' windows missed
        self.max_missed = cfg.runtime.max_missed_deadlines
        self.comm_timeout_ms = cfg.board.comm_timeout_ms
        period_s = cfg.timing.period_s
        self.fall_ohm = sup.unintended_fall_ohm
        self.tref_steady_c = sup.unintended_tref_steady_c
        self.settle_periods = round(sup.unintended_settle_s / period_s)
        self._maintain_periods = 0
        n_window = max(2, round(sup.unintended_window_s / period_s) + 1)
        self._window: deque[tuple[float, float, float]] = deque(maxlen=n_window)
        self.period_s = period_s
        n_energy = max(1, round(sup.energy_window_s / period_s))
        # the window's energies as a ring (a list and the index of its oldest entry): a deque's
        # maxlen bookkeeping costs more than the governor's arithmetic, every period of every trial
        self._n_energy = n_energy
        self._energy_ring: list[float] = []
        self._energy_oldest = 0
        self._energy_sum_j = 0.0
        self.p_sustained_w = sup.sustained_power_max_w
        self.governor_active = False
        self._last_rv = (math.nan, math.nan)
        # check()'s fast path: a healthy period can only fault on its signals, T~ and the window
        self._missed_ok = self.max_missed > 0 and self.comm_timeout_ms >= 0.0

    @property
    def last_measured(self) -> tuple[float, float]:
        """(R_sma, V_s) of the last period that measured them (NaN before any): what the governor
        predicts the next period's power with, and what a duty-hold's power is checked against."""
        return self._last_rv

    def reset(self) -> None:
        self._window.clear()
        self._maintain_periods = 0
        self.unmeasured_in_row = 0
        self._unmeasured_lost = 0

    def check(
        self, record: PeriodRecord, state: State, observables: Mapping[str, float], health: LoopHealth
    ) -> Fault | None:
        """The first fault present in this period, or None."""
        if health is HEALTHY and not record.samples_lost and self._missed_ok:
            # the checks below, for a healthy period that lost nothing: none of the runtime's can fire
            if self.unmeasured_in_row:
                self.unmeasured_in_row = self._unmeasured_lost = 0
            if record.samples_total == 0:
                return None
            return self._measured_fault(record, state, observables)
        if health.board_failsafe:
            return Fault("board_failsafe", f"board fail-safe: {health.board_failsafe_reason}")
        if health.since_last_sample_ms > self.comm_timeout_ms:
            return Fault("comm_lost", f"no samples over {self.link} for {health.since_last_sample_ms:.0f} ms "
                         f"(board.comm_timeout_ms = {self.comm_timeout_ms:g})",
                         {"since_last_sample_ms": health.since_last_sample_ms})
        fault = self._count_unmeasured(record)
        if fault is not None:
            return fault
        if health.missed_in_row >= self.max_missed:
            return Fault("deadline_miss", f"{health.missed_in_row} control deadlines missed in a row",
                         {"missed_in_row": float(health.missed_in_row)})
        if record.samples_total == 0:
            return None  # no samples yet: only the silence timer above can judge this period
        return self._measured_fault(record, state, observables)

    def _measured_fault(
        self, record: PeriodRecord, state: State, observables: Mapping[str, float]
    ) -> Fault | None:
        """The faults read from a period's measurement: the signals, the estimated temperature, an
        unintended actuation."""
        fault = self.signal_fault(record)
        if fault is not None:
            return fault
        t_est = observables.get("t_est_c", math.nan)
        if t_est > self.t_max:
            return Fault("overtemperature", f"estimated wire temperature {t_est:.0f} C > {self.t_max:.0f} C",
                         {"t_est_c": t_est})
        return self._unintended(record, state, observables)

    def _count_unmeasured(self, record: PeriodRecord) -> Fault | None:
        """sample_loss: more than max_unmeasured_periods periods in a row without a measurement because
        the link lost their ON samples. A period that measured (or lost nothing) ends the run."""
        lost = record.samples_lost
        if not lost:
            if self.unmeasured_in_row:
                self.unmeasured_in_row = self._unmeasured_lost = 0
            return None
        if record.unmeasured:
            self.unmeasured_in_row += 1
            self._unmeasured_lost += lost
        elif record.samples_used > 0:
            self.unmeasured_in_row = 0
            self._unmeasured_lost = 0
        n = self.unmeasured_in_row
        if n <= self.max_unmeasured:
            return None
        expected = n * (lost + record.samples_total)
        return Fault(
            "sample_loss",
            f"{self.link} lost the ON samples of {n} periods in a row ({self._unmeasured_lost} of their "
            f"{expected} samples missing); supervisor.max_unmeasured_periods = {self.max_unmeasured}",
            {"unmeasured_periods": float(n), "samples_lost": float(self._unmeasured_lost),
             "samples_expected": float(expected)},
        )

    def signal_fault(self, record: PeriodRecord) -> Fault | None:
        sat = record.adc_saturated
        r, v = record.resistance_ohm, record.supply_v
        if sat & 4 or not (self.tamb_min <= record.tamb_c <= self.tamb_max):
            return Fault("thermocouple", f"T_amb reads {record.tamb_c:.1f} C (open or out of range)",
                         {"tamb_c": record.tamb_c})
        if record.samples_used == 0:
            return None  # nothing measured this period (duty 0): R and V_s have nothing to say
        if sat & 2:
            return Fault("adc_saturation", "the V_s channel is at ADC full scale", {"supply_v": v})
        if math.isnan(r):
            return Fault("supply_out_of_range", f"V_s = {v:.2f} V: no heating supply to measure with",
                         {"supply_v": v})
        # a short also collapses V_s through the supply's source resistance: name the cause
        if sat & 1 or r > self.r_max:
            return Fault("wire_break", f"R_sma = {r:.3f} ohm above {self.r_max:.2f} ohm or V_d saturated",
                         {"resistance_ohm": r})
        if r < self.r_min:
            return Fault("wire_short", f"R_sma = {r:.3f} ohm below {self.r_min:.2f} ohm",
                         {"resistance_ohm": r, "supply_v": v})
        if not (self.v_min <= v <= self.v_max):
            return Fault("supply_out_of_range", f"V_s = {v:.2f} V outside [{self.v_min}, {self.v_max}] V",
                         {"supply_v": v})
        return None

    def _unintended(self, record: PeriodRecord, state: State, obs: Mapping[str, float]) -> Fault | None:
        """R_sma falling while the controller holds T_ref and T~ steady: the wire is transforming.

        Cooling toward a lower T_ref, a stress drop (T_ref follows T_peak down) and the settling of
        the preheat overshoot all lower R legitimately; none of them keeps both temperatures still.
        """
        t_ref = obs.get("t_ref_c", math.nan)
        t_est = obs.get("t_est_c", math.nan)
        r = record.resistance_ohm
        if state is not _MAINTAIN or math.isnan(r) or math.isnan(t_ref) or math.isnan(t_est):
            self._window.clear()
            self._maintain_periods = 0 if state is not _MAINTAIN else self._maintain_periods
            return None
        self._maintain_periods += 1
        if self._maintain_periods <= self.settle_periods:
            return None
        self._window.append((r, t_ref, t_est))
        if len(self._window) < self._window.maxlen:
            return None
        r0 = self._window[0][0]
        if not r0 - r > self.fall_ohm:
            return None   # the cheap half first: the window's spread is only needed when R fell
        refs = [w[1] for w in self._window]
        ests = [w[2] for w in self._window]
        steady = max(refs) - min(refs) <= self.tref_steady_c and max(ests) - min(ests) <= self.tref_steady_c
        if steady:
            return Fault(
                "unintended_actuation",
                f"R_sma fell {1e3 * (r0 - r):.0f} mOhm in {len(self._window) * self.period_s:.1f} s "
                f"with T_ref steady at {t_ref:.1f} C",
                {"r_fall_ohm": r0 - r, "t_ref_c": t_ref, "t_est_c": t_est},
            )
        return None

    def still_present(self, fault: Fault, record: PeriodRecord | None, health: LoopHealth) -> bool:
        """Whether the condition behind `fault` still shows in this record / these health figures.

        Signal faults need a measuring record: the runtime gets one from a single minimum-duty probe
        period that fault-clear requests, so a wire that is still broken is never declared clear.
        """
        if fault.name == "comm_lost":
            return health.since_last_sample_ms > self.comm_timeout_ms
        if fault.name == "sample_loss":
            # still mostly lost: more than half of this period's window did not arrive
            return record is None or 2 * record.samples_lost > record.samples_lost + record.samples_total
        if fault.name in ("board_failsafe", "deadline_miss", "unintended_actuation", "controller",
                          "overtemperature", "group_fault"):   # group_fault: its origin is judged (loop/group.py)
            return False  # events, not conditions: clearing re-arms and restarts from IDLE
        if record is None:
            return True
        again = self.signal_fault(record)
        if fault.name == "thermocouple" or record.samples_used > 0:
            return again is not None
        return True

    def govern(self, duty: float, record: PeriodRecord) -> float:
        """The I2t governor: the duty allowed for the next period so that the energy delivered over
        the window, as measured (duty run x V_s^2/R_sma of each period), stays within the cap."""
        r, v = record.resistance_ohm, record.supply_v
        measured = r > 0.0 and v > 0.0
        self._push_energy(record.duty_applied * v * v / r * self.period_s if measured else 0.0)
        if measured:
            self._last_rv = (r, v)
        else:  # a period without ON samples ran at duty 0: predict with the last measurement
            r, v = self._last_rv
        self.governor_active = False
        if duty <= 0.0 or not (r > 0.0 and v > 0.0) or self.p_sustained_w <= 0.0:
            return max(duty, 0.0)
        # the next period joins the window as its oldest period leaves it
        ring = self._energy_ring
        full = len(ring) == self._n_energy
        used_j = self._energy_sum_j - (ring[self._energy_oldest] if full else 0.0)
        allowed = max(0.0, self.p_sustained_w * self.period_s * self._n_energy - used_j) / (v * v / r * self.period_s)
        if allowed < duty:
            self.governor_active = True
            return allowed
        return duty

    def _push_energy(self, energy_j: float) -> None:
        ring = self._energy_ring
        if len(ring) == self._n_energy:
            oldest = self._energy_oldest
            self._energy_sum_j -= ring[oldest]
            ring[oldest] = energy_j
            self._energy_oldest = oldest + 1 if oldest + 1 < self._n_energy else 0
        else:
            ring.append(energy_j)
        self._energy_sum_j += energy_j

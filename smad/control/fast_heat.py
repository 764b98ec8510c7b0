"""fast-heat: over-current actuation until R shows the M→A transformation complete, then a hold
(Featherstone & Teh, thesis ref. [5]; the equations and their derivation: docs/fast-heating.md).

    IDLE --ARM--> PREHEAT --trg.R--> MAINTAIN --ACTUATE--> ACTUATE --RELEASE--> COOLDOWN --cold--> IDLE
    IDLE --ACTUATE--> ACTUATE (the published method: from a cold wire, no priming)

Priming (ARM, PREHEAT, MAINTAIN) is priming-v2's, so "from the same primed state" compares the
actuation strategies alone. ACTUATE has sub-phases (observable `act_phase_code`, each change
logged as an ACTUATE -> ACTUATE transition):

BURST  open-loop power `fast_heat.power_w` (far above what holding the wire needs) until
       R_sma <= R_thr. The threshold is the measured peak resistance (c_scaling · g(σ̂)) times the
       model's ratio R(T_done, σ, 1 − complete_fraction) / R_peak(σ), where T_done(σ) is where that
       share of the wire has transformed, taken at σ = σ̂ − stress_uncertainty_mpa so that a σ̂ read
       too high cannot put the threshold below the branch's minimum. If R turns up past that minimum
       first, the transformation is over all the same and the burst ends there. A wire not yet anchored
       (cold start, or mid re-prime) first finds its resistance peak on the way up (the priming
       controllers' detector) for c_scaling and σ̂; until then no threshold is armed.
       The burst can never overheat the wire: a worst-case temperature T_w runs beside T̃ with the
       same measured power but the lowest convection it allows (convection_floor · hA), no latent
       heat, and starts, for a primed wire, at the lower of its peak temperature at the top of the stress
       range and the same model run from its last peak (both + start_uncertainty_c; never below T̃):
       no start that rests on h. Each period's power is capped so that T_w
       stays below wire_temp_max_c − limit_margin_c. Once the cap binds, a primed burst goes on at the
       capped power (what keeps T_w at that limit) for up to BOUND_CAPPED_MAX_S, until R's threshold or
       turn-up; any other burst, or one whose capped time runs out, ends there.
       T̃ (the supervisor's reading) is bounded by T_w, so the supervisor's limit cannot trip.
HOLD   at the threshold T̃ is re-anchored on the heating branch's R→T inverse (the measured R at
       σ̂ gives the wire's temperature; latent heat makes the open-loop T̃ read tens of °C high),
       then C_inner holds T_ref = T_done(σ̂) + hold_margin_c (the "holding power").

`FastHeatBurst` holds the burst's design and state for one wire, so a controller of a pair can run
one per wire.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from smad.control.base import Command, State, Transition
from smad.control.common import PeakDetector
from smad.control.priming_v2 import HOLD as V2_HOLD
from smad.control.priming_v2 import PrimingV2Controller
from smad.plant.material import WireModel
from smad.processing.record import PeriodRecord

ACT_BURST, ACT_HOLD, ACT_PRECOOL, ACT_FINISH = 0, 1, 2, 3
ACT_PHASE_NAMES = {ACT_BURST: "burst", ACT_HOLD: "hold", ACT_PRECOOL: "precool", ACT_FINISH: "finish"}
# The threshold must sit at least this far above the heating branch's resistance minimum (where R
# turns up again with the austenite's temperature coefficient) at every stress: 25x the ~0.4 mΩ
# noise of a 25 Hz R_sma record (measured), so noise cannot decide whether it is ever crossed.
THRESHOLD_GAP_MIN_OHM = 0.01
# R above its lowest value in the burst by this much: the minimum is behind (5x the record noise)
TURN_UP_OHM = 0.002
# Once the bound binds, the burst goes on at the power that keeps T_w at the limit (h_w A (T_lim - T_amb),
# ~4.5 W) for at most this long, so R, not the bound, says when the transformation is over (a light wire
# in a cold chamber reaches the bound with 4-11 % of it to go: docs/fast-heating.md)
BOUND_CAPPED_MAX_S = 1.0


# ---------------------------------------------------------------- the threshold (pure model functions)

def done_temp_c(model: WireModel, stress_mpa: float, complete_fraction: float) -> float:
    """T at which the heating branch has transformed `complete_fraction` of the wire: ξ_M = 1 − that.
    (5.12) inverted: ξ = 1/(1 + e^{a(T − bσ − c)})  ⇒  T = bσ + c + ln(1/ξ − 1)/a."""
    xi = 1.0 - complete_fraction
    return model.b_c_per_mpa * stress_mpa + model.c_c + math.log(1.0 / xi - 1.0) / model.a_per_c


def heating_resistance_scalar(model: WireModel, temp_c: float, stress_mpa: float) -> float:
    """R on the heating branch (5.6-5.8 with 5.12) for plain floats."""
    xi = model.martensite_fraction_scalar(temp_c, stress_mpa)
    return float(model.resistance_ohm(temp_c, stress_mpa, xi))


def done_resistance_ohm(model: WireModel, stress_mpa: float, complete_fraction: float) -> float:
    """The model's R (its own wire length, c_scaling = 1) where the transformation is complete."""
    t = done_temp_c(model, stress_mpa, complete_fraction)
    return float(model.resistance_ohm(t, stress_mpa, 1.0 - complete_fraction))


def branch_minimum(model: WireModel, stress_mpa: float) -> tuple[float, float]:
    """(T, R) of the heating branch's resistance minimum above the peak: past it R rises again
    (austenite's +0.8 mΩ/°C outweighs the last of the transformation), so a threshold below it is
    never crossed. Golden-section search: R is unimodal between the peak and 250 °C above it."""
    lo = model.peak(stress_mpa)[0]
    hi = lo + 250.0
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo, hi
    for _ in range(80):
        c, d = b - g * (b - a), a + g * (b - a)
        if heating_resistance_scalar(model, c, stress_mpa) < heating_resistance_scalar(model, d, stress_mpa):
            b = d
        else:
            a = c
    t = 0.5 * (a + b)
    return t, heating_resistance_scalar(model, t, stress_mpa)


def branch_temp_c(model: WireModel, stress_mpa: float, r_model_ohm: float) -> float:
    """The heating-branch temperature between the peak and the minimum whose R is r_model_ohm
    (R falls monotonically there): the wire's thermometer at the end of the transformation.
    Clamped to the peak / the minimum outside that range."""
    lo = model.peak(stress_mpa)[0]
    hi = branch_minimum(model, stress_mpa)[0]
    if r_model_ohm >= heating_resistance_scalar(model, lo, stress_mpa):
        return lo
    if r_model_ohm <= heating_resistance_scalar(model, hi, stress_mpa):
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if heating_resistance_scalar(model, mid, stress_mpa) > r_model_ohm:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class ThresholdCheck:
    """The threshold's derivation at one stress (for reports and tests)."""

    stress_mpa: float
    t_peak_c: float
    r_peak_ohm: float
    t_done_c: float
    r_done_ohm: float        # the threshold at c_scaling = 1
    t_min_c: float
    r_min_ohm: float

    @property
    def gap_ohm(self) -> float:
        return self.r_done_ohm - self.r_min_ohm


def threshold_check(model: WireModel, stress_mpa: float, complete_fraction: float) -> ThresholdCheck:
    t_peak, r_peak = model.peak(stress_mpa)
    t_min, r_min = branch_minimum(model, stress_mpa)
    return ThresholdCheck(stress_mpa, t_peak, r_peak, done_temp_c(model, stress_mpa, complete_fraction),
                          done_resistance_ohm(model, stress_mpa, complete_fraction), t_min, r_min)


# ---------------------------------------------------------------- one wire's burst

class FastHeatBurst:
    """The over-current phase of one wire: its threshold, its worst-case temperature bound, its power.

    Plain floats; the owner feeds it every record (`advance` with the period's measured mean power,
    then `power_cap_w`) and arms the threshold once it knows c_scaling and σ̂.
    """

    def __init__(self, model: WireModel, section: Mapping[str, Any], dt_s: float, power_limit_w: float,
                 wire_temp_max_c: float, stress_range_mpa: tuple[float, float]) -> None:
        self.model = model
        self.dt_s = dt_s
        self.complete_fraction = float(section["complete_fraction"])
        self.power_w = min(float(section["power_w"]), power_limit_w)
        self.hold_margin_c = float(section["hold_margin_c"])
        self.stress_uncertainty_mpa = float(section["stress_uncertainty_mpa"])
        self.stress_range_mpa = stress_range_mpa
        self.start_uncertainty_c = float(section["start_uncertainty_c"])
        floor = float(section["convection_floor"])
        self.conductance_floor_w_c = floor * model.conductance_w_c
        self.a_floor = math.exp(-dt_s * self.conductance_floor_w_c / model.heat_capacity_j_c)
        self.temp_limit_c = wire_temp_max_c - float(section["limit_margin_c"])
        lo, hi = stress_range_mpa
        # the hottest a wire at or below its resistance peak can be, whatever its convection: the model's
        # peak temperature f(σ) at the top of the stress range the controller is declared for
        self.peak_bound_c = model.peak(hi)[0]
        # the design must hold over the whole stress range: a threshold that can be crossed, and a hold
        # and the stopping point of the bound below the limit
        self.checks = tuple(threshold_check(model, lo + i * (hi - lo) / 8, self.complete_fraction) for i in range(9))
        worst_gap = min(self.checks, key=lambda c: c.gap_ohm)
        if worst_gap.gap_ohm < THRESHOLD_GAP_MIN_OHM * model.resistance_scale:
            raise ValueError(
                f"controller.fast_heat.complete_fraction {self.complete_fraction}: the threshold lies only "
                f"{1e3 * worst_gap.gap_ohm:.1f} mOhm above the heating branch's minimum at "
                f"{worst_gap.stress_mpa:.0f} MPa (need {1e3 * THRESHOLD_GAP_MIN_OHM:.0f}): R might never cross it")
        hold_top_c = self.hold_temp_c(hi)
        if hold_top_c >= self.temp_limit_c:
            raise ValueError(
                f"controller.fast_heat: the hold at {hi:.0f} MPa ({hold_top_c:.0f} C) is not below "
                f"supervisor.wire_temp_max_c - limit_margin_c ({self.temp_limit_c:.0f} C)")
        self.reset()

    def reset(self) -> None:
        self.active = False
        self.threshold_ohm = math.nan
        self.r_peak_ohm = math.nan
        self.r_low_ohm = math.inf
        self.stress_mpa = math.nan
        self.t_worst_c = math.nan
        self.energy_j = 0.0
        self.periods = 0
        self.capped_periods = 0      # periods run at the bound's capped power (0: the bound has not bound)

    def hold_temp_c(self, stress_mpa: float) -> float:
        return done_temp_c(self.model, stress_mpa, self.complete_fraction) + self.hold_margin_c

    def start_bound_c(self, t_est_c: float, primed: bool = True, t_peak_c: float = math.nan) -> float:
        """T_w at the command. A primed wire is held at or below its resistance peak (priming re-finds the
        peak when it goes past), so no hotter than f(σ_max): that rests on R and the stress range, not on
        h; T̃, or `t_peak_c` (the model's temperature at the peak last found: above f(σ_max) when σ̂ is
        above the range), counts if hotter. A wire not primed (a cold start, a two-way wire re-actuated
        mid-return) starts from T̃: that start still rests on the model's h (docs/fast-heating.md)."""
        if not primed:
            return t_est_c + self.start_uncertainty_c
        return max(t_est_c, self.peak_floor_c(t_peak_c)) + self.start_uncertainty_c

    def peak_floor_c(self, t_peak_c: float) -> float:
        """The hottest a wire at its resistance peak can be: f(σ_max), or the peak's own model
        temperature if that is hotter."""
        return max(self.peak_bound_c, t_peak_c) if math.isfinite(t_peak_c) else self.peak_bound_c

    def start(
        self, t_est_c: float, primed: bool = True, since_peak_c: float = math.inf, t_peak_c: float = math.nan
    ) -> None:
        """`since_peak_c`: the same worst-case lumped model run from the last resistance peak (at f(σ_max) +
        the margin) with every period's power since: also an upper bound on the wire, lower than f(σ_max)
        for a light wire held cool. T_w takes the lower of the two, never below T̃."""
        self.reset()
        self.active = True
        bound = self.start_bound_c(t_est_c, primed, t_peak_c)
        if primed:
            bound = max(t_est_c, min(bound, since_peak_c))
        self.t_worst_c = bound

    def peak_start_c(self, t_peak_c: float = math.nan) -> float:
        """T_w at a resistance peak just passed: the wire is at f(σ) ≤ f(σ_max), or at the peak's model
        temperature `t_peak_c` if that is hotter."""
        return self.peak_floor_c(t_peak_c) + self.start_uncertainty_c

    def propagate_c(self, t_c: float, power_w: float, tamb_c: float) -> float:
        """One period of the worst-case lumped model (the floor convection, no latent heat)."""
        a = self.a_floor
        return tamb_c + a * (t_c - tamb_c) + (1.0 - a) * power_w / self.conductance_floor_w_c

    def threshold_ratio(self, stress_mpa: float) -> float:
        """R_thr / R_peak at σ̂ = stress_mpa: the model's ratio at σ̂ − stress_uncertainty_mpa.

        The ratio falls with σ (0.885 at 0 MPa, 0.817 at 400 MPa: ≈ −1 mΩ per MPa on a 5.8 Ω peak),
        and the gap above the branch minimum is only 30-50 mΩ; a σ̂ read too high by the peak's
        T̃ (7 °C ≈ 40 MPa, measured) would put the threshold below the minimum. Taken at the low end
        of σ̂'s uncertainty it is crossed for any σ in σ̂ ± the uncertainty: at the designed
        completion or up to that much early (the hold then finishes the heating)."""
        s = max(self.stress_range_mpa[0], stress_mpa - self.stress_uncertainty_mpa)
        return done_resistance_ohm(self.model, s, self.complete_fraction) / self.model.peak(s)[1]

    def arm(self, c_scaling: float, stress_mpa: float) -> None:
        """The threshold for this wire: its peak resistance (c_scaling · g(σ̂), the measured R_peak at
        the anchoring) times the model's ratio."""
        self.stress_mpa = stress_mpa
        r_peak = c_scaling * self.model.peak(stress_mpa)[1]
        self.r_peak_ohm = r_peak
        self.threshold_ohm = r_peak * self.threshold_ratio(stress_mpa)
        self.r_low_ohm = math.inf

    @property
    def armed(self) -> bool:
        return math.isfinite(self.threshold_ohm)

    def advance(self, power_w: float, tamb_c: float) -> None:
        """T_w through one period that received `power_w` (mean, measured or planned)."""
        a = self.a_floor
        self.t_worst_c = tamb_c + a * (self.t_worst_c - tamb_c) + (1.0 - a) * power_w / self.conductance_floor_w_c
        self.energy_j += power_w * self.dt_s
        self.periods += 1

    def power_cap_w(self, tamb_c: float) -> float:
        """The most power the next period may take so that T_w ends it at or below the limit."""
        a = self.a_floor
        room = self.temp_limit_c - tamb_c - a * (self.t_worst_c - tamb_c)
        return max(0.0, self.conductance_floor_w_c * room / (1.0 - a))

    def crossed(self, r_ohm: float) -> bool:
        return self.armed and r_ohm > 0.0 and r_ohm <= self.threshold_ohm

    def turned_up(self, r_ohm: float) -> bool:
        """R rose again after falling most of the way to the threshold: the heating branch's minimum
        has been passed, so the transformation is over even though R never reached R_thr."""
        if not (self.armed and r_ohm > 0.0):
            return False
        deep = self.r_low_ohm < self.threshold_ohm + 0.25 * (self.r_peak_ohm - self.threshold_ohm)
        up = deep and r_ohm > self.r_low_ohm + TURN_UP_OHM * self.model.resistance_scale
        self.r_low_ohm = min(self.r_low_ohm, r_ohm)
        return up


class FastHeatController(PrimingV2Controller):
    name = "fast-heat"
    OBSERVABLES = (*PrimingV2Controller.OBSERVABLES, "act_phase_code", "r_threshold_ohm", "t_worst_c",
                   "burst_energy_j")

    def _configure(self, cfg: Mapping[str, Any]) -> None:
        super()._configure(cfg)
        self.burst = FastHeatBurst(
            self.model, cfg["controller"]["fast_heat"], self.dt_s, self.power_limit_w,
            float(cfg["supervisor"]["wire_temp_max_c"]), (self.stress_lo_mpa, self.stress_hi_mpa))
        # R_thr as armed on a wire of the model's length whose σ̂ is exact, per stress
        self.derived["fast_heat_threshold_ohm_at"] = {
            f"{c.stress_mpa:.0f}": c.r_peak_ohm * self.burst.threshold_ratio(c.stress_mpa) for c in self.burst.checks}
        self.derived["fast_heat_temp_limit_c"] = self.burst.temp_limit_c
        # one wire of an antagonistic pair: its stress changes during the burst (it stretches its partner)
        self.on_pair = str((cfg.get("mechanics") or {}).get("coupling", "none")) == "pair"

    def _reset_outer(self) -> None:
        super()._reset_outer()
        self._since_peak_c = math.inf     # the worst-case model run from the last resistance peak (see start)
        self.act_phase = ACT_BURST
        self._burst_primed = False
        self.t_hold_c = math.nan
        # at ~15 °C between records a vertex ahead of the last sample is an extrapolation (8 °C off
        # measured at 277 MPa, 45 MPa of σ̂): only a vertex the samples bracket counts here
        self.burst_detector = PeakDetector(self.peak_window_c[0], predictive=True, lookahead=0.0)
        if hasattr(self, "burst"):
            self.burst.reset()

    # ------------------------------------------------------------------ commands
    def _allowed(self, command: Command) -> str | None:
        if command is Command.ACTUATE and self.state is State.IDLE:
            return None    # the published method: straight from a cold wire
        return super()._allowed(command)

    def _command(self, command: Command, k: int, transitions: list[Transition]) -> None:
        if command is not Command.ACTUATE:
            super()._command(command, k, transitions)
            return
        anchored = self.state is State.MAINTAIN and self.phase == V2_HOLD and math.isfinite(self.stress_est_mpa)
        if self.state is State.IDLE:
            self.c_scaling = self.t_peak_c = self.stress_est_mpa = math.nan
            self._go(State.ACTUATE, k, transitions, "actuate command (fast heating from cold)",
                     {"t_est_c": self.inner.temp_c, "tamb_c": self.tamb_c})
        else:
            super()._command(command, k, transitions)
        # P_d was learned on the martensite branch near the peak; it says nothing at 200 °C
        self.inner.disturbance_w = 0.0
        self.burst.start(self.inner.temp_c, primed=anchored, since_peak_c=self._since_peak_c, t_peak_c=self.t_peak_c)
        self._burst_primed = anchored
        self.act_phase = ACT_BURST
        self.burst_detector.arm()
        if anchored:
            self.burst.arm(self.c_scaling, self.stress_est_mpa)
        self.t_hold_c = math.nan

    # ------------------------------------------------------------------ ACTUATE
    def _enter_maintain(self, k: int, transitions: list[Transition]) -> None:
        super()._enter_maintain(k, transitions)
        self._since_peak_c = self.burst.peak_start_c(self.t_peak_c)

    def _measure(self, record: PeriodRecord) -> None:
        lost = 0 if self.last_period_index is None else max(0, record.period_index - self.last_period_index - 1)
        planned_w = self.power_cmd_w
        super()._measure(record)
        r, v, duty = record.resistance_ohm, record.supply_v, record.duty_applied
        measured = duty * v * v / r if (r > 0.0 and v > 0.0 and math.isfinite(duty)) else 0.0
        if math.isfinite(self._since_peak_c):
            for _ in range(lost + 1):
                self._since_peak_c = self.burst.propagate_c(self._since_peak_c, max(measured, planned_w), self.tamb_c)
        if self.state is not State.ACTUATE or self.act_phase != ACT_BURST or not self.burst.active:
            return
        for _ in range(lost):
            self.burst.advance(planned_w, self.tamb_c)
        # the larger of what was measured and what was planned: V_s²/R (V_s across the sense
        # resistor too) already overstates the wire's share
        self.burst.advance(max(measured, planned_w), self.tamb_c)

    def _outer(self, k: int, transitions: list[Transition]) -> None:
        if self.state is not State.ACTUATE:
            super()._outer(k, transitions)
            return
        if self.act_phase == ACT_BURST:
            self._burst_step(k, transitions)
        else:
            self._after_burst(k, transitions)

    def _burst_step(self, k: int, transitions: list[Transition]) -> None:
        burst = self.burst
        if self.t_top_c > self.t_top_max_c:
            self.t_top_max_c = self.t_top_c
        if not burst.armed and self.burst_detector.update(self.r_ohm, self.t_on_c):
            self._anchor_on_burst_peak(k, transitions)
        if burst.crossed(self.r_ohm):
            self._reanchor_at_threshold()
            self._end_burst(k, transitions, "threshold: R_sma below R_thr, M->A complete")
            return
        if burst.turned_up(self.r_ohm):
            self._end_burst(k, transitions, "R_sma turned up past the branch minimum before R_thr: M->A complete")
            return
        if burst.power_cap_w(self.tamb_c) < burst.power_w:
            # the bound binds: the power is capped at what keeps T_w at the limit (safe for any power below the
            # cap: T_true <= T_w <= T_lim as before) and the burst goes on, so R's own signatures (threshold,
            # turn-up) end it; only if they do not come within BOUND_CAPPED_MAX_S does the bound end it
            if burst.capped_periods == 0:
                transitions.append(self._transition_at(
                    k, self.last_t_s + self.dt_s, self.state, "burst: worst-case bound reached, power capped there",
                    {"t_worst_c": burst.t_worst_c, "r_ohm": self.r_ohm, "burst_energy_j": burst.energy_j,
                     "power_cap_w": burst.power_cap_w(self.tamb_c)}))
            burst.capped_periods += 1
            # only a primed burst: its T_w started at f(σ_max) + ε, tens of °C above a light wire, so the bound binds
            # on a wire still transforming. A burst from T̃ + ε (a cold start, a wire re-actuated mid-return) has a
            # tight start: its bound binds on a wire that is hot indeed (1 s toggles, tuning seeds 101-103: going
            # on at the cap kept those wires hot and cut full strokes from 165 to 8 of 183)
            if self._burst_primed and burst.capped_periods * self.dt_s < BOUND_CAPPED_MAX_S:
                self.t_ref_c = math.nan
                return
            if self._burst_primed and 0.0 < self.r_ohm <= burst.r_low_ohm:
                # a primed wire (anchored on a real peak) whose R is still falling through its transformation:
                # R says where it is. The bound starts it at f(σ_max) whatever its stress, so it binds early on
                # a light wire with latent heat, which also leaves the open-loop T̃ reading high, and the hold
                # would take that T̃ for done (traced, tuning seed 101, R: ξ 0.12 left, a 6.6 mm stroke of
                # 8.5). Not for a burst anchored on the way up: a hot wire mid-return shows a false peak there
                # (0.5 s toggles: the flank's inverse read it 80 °C cool and its hold heated it to 355 °C).
                self._reanchor_on_branch()
            self._end_burst(k, transitions, "worst-case temperature bound reached before the threshold")
            return
        self.t_ref_c = math.nan    # the duty is open loop (t_worst_c is the bound it obeys)

    def _anchor_on_burst_peak(self, k: int, transitions: list[Transition]) -> None:
        """A wire not primed: the peak passed on the way up gives c_scaling and σ̂ as trg.R does."""
        inv = self.inverse
        t_peak0, r_peak = self.burst_detector.peak_t_c, self.burst_detector.peak_r_ohm
        self.c_scaling = r_peak / inv.q_inverse(t_peak0)
        self.t_peak_c = t_peak0
        self.stress_est_mpa = inv.stress_from_t_peak(t_peak0)
        self.burst.arm(self.c_scaling, self.stress_est_mpa)
        transitions.append(self._transition_at(
            k, self.last_t_s + self.dt_s, self.state, "burst: resistance peak passed, threshold armed",
            {"t_peak0_c": t_peak0, "r_peak_ohm": r_peak, "c_scaling": self.c_scaling,
             "stress_est_mpa": self.stress_est_mpa, "r_threshold_ohm": self.burst.threshold_ohm}))

    def _reanchor_at_threshold(self) -> None:
        """At the threshold crossing R says where the wire is, on the heating branch read at σ̂. Not on a pair:
        a pair's contracting wire is not at σ̂ by the end of its burst: it stretches its partner, which is still
        austenite, so its stress rises ~2.5x (traced, tuning seed 101, B: 83 -> 213 MPa). R at the threshold then
        reads ~50 °C cool (153 °C for a wire at 205 °C with ξ 0.01), the hold takes T̃ that far low (fast-heat
        holds it below T_done, allston's hold converges below the reverse onset) and the held wire transforms
        back. The open-loop T̃ is kept there (it read 195 °C). The re-anchor at the bound's end stays (a burst
        still transforming when the bound's capped time runs out, the latent-heat case it was made for)."""
        if not self.on_pair:
            self._reanchor_on_branch()

    def _reanchor_on_branch(self) -> None:
        """At the threshold R says where the wire is: move T̃ to the heating branch's reading."""
        r_model = self.r_ohm / self.c_scaling
        t_r = branch_temp_c(self.model, self.stress_est_mpa, r_model)
        self.inner.temp_c += t_r - self.t_on_c

    def _end_burst(self, k: int, transitions: list[Transition], reason: str) -> None:
        stress = self.stress_est_mpa if math.isfinite(self.stress_est_mpa) else self.stress_hi_mpa
        self.t_hold_c = self.burst.hold_temp_c(stress)
        values = {"r_ohm": self.r_ohm, "r_threshold_ohm": self.burst.threshold_ohm,
                  "t_worst_c": self.burst.t_worst_c, "burst_energy_j": self.burst.energy_j,
                  "burst_periods": float(self.burst.periods), "t_est_c": self.inner.temp_c,
                  "t_hold_c": self.t_hold_c}
        self.burst.active = False
        self._set_act_phase(self._phase_after_burst(), k, transitions, reason, values)
        self._after_burst_entry()

    def _phase_after_burst(self) -> int:
        return ACT_HOLD

    def _after_burst_entry(self) -> None:
        self.t_ref_c = self.t_hold_c

    def _after_burst(self, k: int, transitions: list[Transition]) -> None:
        self.t_ref_c = self.t_hold_c

    def _set_act_phase(self, phase: int, k: int, transitions: list[Transition], reason: str,
                       values: dict[str, float]) -> None:
        transitions.append(self._transition_at(k, self.last_t_s + self.dt_s, self.state,
                                               f"{ACT_PHASE_NAMES[phase]}: {reason}",
                                               {"act_phase_from": float(self.act_phase),
                                                "act_phase_to": float(phase)} | values))
        self.act_phase = phase

    def _open_loop_duty(self) -> float | None:
        if self.state is State.ACTUATE and self.act_phase == ACT_BURST:
            r, v = self.last_r_ohm, self.last_supply_v
            p_w = min(self.burst.power_w, self.burst.power_cap_w(self.tamb_c))
            if not (r > 0.0 and v > 0.0):
                return self.min_duty     # one measuring period first (a cold start after IDLE)
            return self.inner.duty_for(p_w, r, v)
        return super()._open_loop_duty()

    def _observables(self) -> dict[str, float]:
        obs = super()._observables()
        in_act = self.state is State.ACTUATE
        obs["act_phase_code"] = float(self.act_phase) if in_act else math.nan
        obs["r_threshold_ohm"] = self.burst.threshold_ohm if in_act else math.nan
        obs["t_worst_c"] = self.burst.t_worst_c if in_act and self.act_phase == ACT_BURST else math.nan
        obs["burst_energy_j"] = self.burst.energy_j if in_act else math.nan
        return obs


__all__ = [
    "ACT_BURST", "ACT_FINISH", "ACT_HOLD", "ACT_PHASE_NAMES", "ACT_PRECOOL", "THRESHOLD_GAP_MIN_OHM", "TURN_UP_OHM",
    "FastHeatBurst", "FastHeatController", "ThresholdCheck", "branch_minimum", "branch_temp_c", "done_resistance_ohm",
    "done_temp_c", "threshold_check",
]

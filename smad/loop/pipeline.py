"""One control period, the same in simulated time and on the wall clock:

window of samples -> data processor -> supervisor -> controller -> I2t governor -> duty.

It knows nothing of clocks or threads: the sim loop and the daemon's control thread both call
`period()` once per PWM period with the samples of that period and the runtime's health figures.
Faults latch here: the controller is put in FAULT and the duty is 0 in the same call. fault-clear
asks for a single minimum-duty probe period when the fault's condition can only be seen while
measuring (wire break/short, supply), so a wire that is still broken is never declared clear.

A link that loses samples degrades the period, it does not end it (docs/degraded-periods.md): the
processor measures a window with holes from the samples that arrived when enough of its ON samples
did; a period it cannot measure is ridden through with the controller's estimate propagated open
loop and the duty held or lowered, never raised, until the supervisor's max_unmeasured_periods.
Counters of both, and their rate over the last minute, are `counters()`; a warning is logged at most
once a minute of board time while the link loses samples.

duty-hold is an override of the controller's duty, not a controller: from IDLE it runs a fixed duty
open loop for a number of periods, then 0 (the identification trials of thesis 5.3 on the bench).
The controller keeps stepping in IDLE, so its estimate T~ follows the heating and the supervisor's
overtemperature check still sees it; the supervisor and the I2t governor act on the held duty as on
any other, and a fault ends the hold in the period it latches.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from smad.config import as_config
from smad.control.base import Command, Controller, State, Transition
from smad.logging import get_logger
from smad.loop.results import BAD_VALUE, WRONG_STATE
from smad.loop.supervisor import HEALTHY, Fault, LoopHealth, Supervisor
from smad.processing.processor import DataProcessor
from smad.processing.record import PeriodRecord

# enum members bound once: State.X goes through EnumType's __getattr__ hook, ~1 us a lookup on 3.11
_FAULT = State.FAULT

FAULT_CLEAR = "fault-clear"
DUTY_HOLD = "duty-hold"
RELEASE = "release"
# An open-loop duty is a bench tool: a longer hold is far more often a typo than a trial (5.3's
# phase A is 60 s). The supervisor watches it regardless.
MAX_HOLD_S = 600.0
_PROBED = frozenset({"wire_break", "wire_short", "supply_out_of_range", "adc_saturation"})

FAULTS_KEPT = 64    # faults_seen keeps the latest ones only: a daemon runs for weeks
LINK_WINDOW_S = 60.0   # the counters' rate window, and the shortest time between two link warnings

# what the data processor made of a period's window (PeriodOutcome.measurement)
WHOLE, DEGRADED, UNMEASURED = "whole", "degraded", "unmeasured"

log = get_logger("smad.loop")


@dataclass
class CommandResult:
    command: str
    ok: bool
    message: str
    period_index: int
    code: str = ""                    # for a refusal: WRONG_STATE or BAD_VALUE (smad.daemon.core)
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class HoldCommand:
    """duty-hold: run `duty` (0..1) open loop for `seconds`, then 0. Queued like a command name."""

    duty: float
    seconds: float
    name: str = DUTY_HOLD


def command_name(command: str | HoldCommand) -> str:
    return command if isinstance(command, str) else command.name


@dataclass
class DutyHold:
    """A running (or the last) duty-hold, in PWM periods on the board clock."""

    duty: float
    seconds: float                    # as asked
    first_period: int                 # the first period that runs `duty`
    periods: int                      # how many periods run it
    t0_s: float                       # board time of first_period: a recording's /periods t_s
    period_s: float
    governed_periods: int = 0         # periods the I2t governor cut below `duty`
    ended: str | None = None          # "done", "release" or "fault: NAME"
    ended_t_s: float = math.nan       # board time of the first period back at 0

    @property
    def end_t_s(self) -> float:
        """Board time of the first period after the hold (as planned)."""
        return self.t0_s + self.periods * self.period_s

    def info(self, next_t_s: float | None = None) -> dict[str, Any]:
        """JSON-able summary; `next_t_s` (the period about to run) gives the time left."""
        # board times are k * period: rounded to 1 us they read as such and still pick the same rows
        out: dict[str, Any] = {
            "duty": self.duty, "seconds": self.seconds, "periods": self.periods, "t0_s": round(self.t0_s, 6),
            "end_t_s": round(self.end_t_s, 6), "governed_periods": self.governed_periods,
        }
        if next_t_s is not None:
            out["remaining_s"] = round(max(0.0, self.end_t_s - next_t_s), 3)
        if self.ended is not None:
            out["ended"] = self.ended
            out["ended_t_s"] = round(self.ended_t_s, 6)
        return out


@dataclass(frozen=True)
class PipelineEvent:
    """Something the runtime should log and record that is not a controller transition."""

    kind: str                         # <= 16 characters (a recording's event kind)
    t_s: float
    data: dict[str, Any]


@dataclass(slots=True)   # one per channel per period: slots make it and its reads cheaper
class PeriodOutcome:
    record: PeriodRecord
    duty: float                       # for the next period
    state: State
    observables: dict[str, float]
    transitions: tuple[Transition, ...]
    new_fault: Fault | None
    results: list[CommandResult] = field(default_factory=list)
    governor_active: bool = False
    events: list[PipelineEvent] = field(default_factory=list)
    measurement: str = WHOLE          # WHOLE, DEGRADED (holes, measured from the rest) or UNMEASURED


class LinkCounters:
    """Per channel: periods degraded and unmeasured and samples lost, in total and over the last minute.

    `window_samples_lost` counts the control windows' holes (what measurement lost); `link_samples_lost`
    the runtime's sequence gaps over the whole stream (LoopHealth.lost_samples), the periods' tails too.
    Only periods that lost something are kept for the last minute: a whole period costs an increment.
    The control thread updates it; `as_dict` only reads, so a status thread may call it any time."""

    def __init__(self, period_s: float, window_samples: int) -> None:
        self.period_s = period_s
        self.window_samples = window_samples
        self.window_periods = max(1, round(LINK_WINDOW_S / period_s))
        self.periods = 0
        self.periods_degraded = 0
        self.periods_unmeasured = 0
        self.window_samples_lost = 0
        self.link_samples_lost = 0
        self._recent: deque[tuple[int, int, int, int, int]] = deque()   # (period, degraded, unmeasured, ...)
        self._sums = [0, 0, 0, 0]

    def whole(self) -> None:
        """A period that lost nothing."""
        self.periods += 1
        if self._recent and self._recent[0][0] <= self.periods - self.window_periods:
            self._expire()

    def add(self, measurement: str, window_lost: int, link_lost: int) -> None:
        row = (int(measurement == DEGRADED), int(measurement == UNMEASURED), window_lost, max(0, link_lost))
        self.periods += 1
        self.periods_degraded += row[0]
        self.periods_unmeasured += row[1]
        self.window_samples_lost += row[2]
        self.link_samples_lost += row[3]
        self._recent.append((self.periods, *row))
        for i, v in enumerate(row):
            self._sums[i] += v
        self._expire()

    def _expire(self) -> None:
        recent, sums, oldest = self._recent, self._sums, self.periods - self.window_periods
        while recent and recent[0][0] <= oldest:
            for i, v in enumerate(recent.popleft()[1:]):
                sums[i] -= v

    def as_dict(self) -> dict[str, Any]:
        """JSON-able: totals, and the last minute's counts with the share of window samples lost."""
        periods = min(self.periods, self.window_periods)
        degraded, unmeasured, lost, link = self._sums
        expected = periods * self.window_samples
        return {
            "periods_degraded": self.periods_degraded,
            "periods_unmeasured": self.periods_unmeasured,
            "window_samples_lost": self.window_samples_lost,
            "link_samples_lost": self.link_samples_lost,
            "last_minute": {
                "seconds": round(periods * self.period_s, 2),
                "periods_degraded": degraded,
                "periods_unmeasured": unmeasured,
                "window_samples_lost": lost,
                "link_samples_lost": link,
                "window_loss_pct": round(100.0 * lost / expected, 3) if expected else 0.0,
            },
        }


class ControlPipeline:
    def __init__(self, cfg: Mapping[str, Any], controller: Controller, *, channel: int = 1) -> None:
        cfg = as_config(cfg)
        self.controller = controller
        self.channel = channel            # as users count them (1 = the first): in warnings
        self.processor = DataProcessor(cfg)
        self.supervisor = Supervisor(cfg)
        self.min_duty = float(cfg.rates.min_duty)
        self.period_s = 1.0 / float(cfg.rates.pwm_hz)
        timing = cfg.timing
        self.samples_per_period = timing.samples_per_period
        self.window_samples = timing.cutoff_samples     # the control window: seq k*n .. k*n + cutoff - 1
        self.link = LinkCounters(self.period_s, self.window_samples)
        self._warned_t_s = -math.inf
        self._warned_counts = (0, 0, 0)
        self._samples_seen = False        # before the first sample only the silence timer judges
        self._duty_sent = 0.0             # the duty of the period now running (its window's duty hint)
        self.power_limit_w = float(cfg.controller.power_limit_w)
        self.energy_window_s = float(cfg.supervisor.energy_window_s)
        self.hold: DutyHold | None = None
        self.last_hold: DutyHold | None = None
        self._events: list[PipelineEvent] = []
        self.fault: Fault | None = None
        self.fault_t_s = math.nan
        self.faults_seen: deque[tuple[float, Fault]] = deque(maxlen=FAULTS_KEPT)   # (t_s, fault), latest
        self.faults_total = 0
        self._probe_pending = False        # a probe period was requested by fault-clear
        self._probe_running = False        # the current period is the probe
        self.on_fault: Callable[[Fault], None] | None = None

    @property
    def probing(self) -> bool:
        """A fault-clear's probe period is pending or running: its answer comes in a later period."""
        return self._probe_pending or self._probe_running

    @property
    def state(self) -> State:
        return State.FAULT if self.fault is not None else self.controller.state

    def refusal(self, command: str) -> str | None:
        """Why `command` would be refused right now (None = it would be accepted)."""
        if command == FAULT_CLEAR:
            return None if self.fault is not None else "fault-clear refused: there is no fault"
        if self.fault is not None:
            latched = f"{self.fault.name}: {self.fault.reason}"
            return f"{command} refused: FAULT latched ({latched}); fault-clear first"
        hold = self.hold
        if hold is not None:
            # release ends the hold; anything else would fight it for the duty
            if command == RELEASE:
                return None
            return (f"{command} refused: a duty-hold of {100 * hold.duty:.2f} % is running until "
                    f"t = {hold.end_t_s:.2f} s; release ends it")
        return self.controller.accepts(Command(command))

    def hold_refusal(self, duty: float, seconds: float) -> tuple[str, str] | None:
        """(code, why) a duty-hold of `duty` for `seconds` would be refused now, else None.

        The power checks predict from the last V_s and R_sma the supervisor measured; before any
        ON period there is nothing to predict from, and the governor alone bounds the energy."""
        if not (math.isfinite(duty) and 0.0 <= duty <= 1.0):
            return BAD_VALUE, f"duty-hold: duty {duty!r} outside [0, 1] (a fraction: 12 % is 0.12)"
        if duty < self.min_duty:
            return BAD_VALUE, (f"duty-hold: duty {duty:g} below rates.min_duty = {self.min_duty:g}, the "
                               "shortest pulse that still measures R_sma; release ends a running hold")
        if not (math.isfinite(seconds) and self.period_s <= seconds <= MAX_HOLD_S):
            return BAD_VALUE, f"duty-hold: seconds {seconds!r} outside [{self.period_s:g}, {MAX_HOLD_S:g}]"
        if self.fault is not None:
            return WRONG_STATE, (f"duty-hold refused: FAULT latched ({self.fault.name}: {self.fault.reason}); "
                                 "fault-clear first")
        if self.hold is not None:
            return WRONG_STATE, (f"duty-hold refused: a duty-hold of {100 * self.hold.duty:.2f} % is already "
                                 f"running until t = {self.hold.end_t_s:.2f} s; release ends it")
        state = self.controller.state
        if state is not State.IDLE:
            return WRONG_STATE, f"duty-hold refused: only from IDLE, state is {state.value}"
        r, v = self.supervisor.last_measured
        if r > 0.0 and v > 0.0:
            power_w = duty * v * v / r
            seen = f"V_s {v:.2f} V and R_sma {r:.3f} ohm as last measured"
            if power_w > self.power_limit_w:
                return BAD_VALUE, (f"duty-hold: duty {duty:g} would deliver {power_w:.1f} W ({seen}), above "
                                   f"controller.power_limit_w = {self.power_limit_w:g} W")
            cap_w = self.supervisor.p_sustained_w
            window_s = self.energy_window_s
            if cap_w > 0.0 and power_w * min(seconds, window_s) > cap_w * window_s * (1.0 + 1e-9):
                return BAD_VALUE, (
                    f"duty-hold: {power_w:.1f} W ({seen}) for {seconds:g} s exceeds the I2t budget of "
                    f"supervisor.sustained_power_max_w = {cap_w:g} W over {window_s:g} s: the governor would "
                    "cut the duty. Lower the duty, shorten the hold, or raise the cap "
                    "(smad set supervisor.sustained_power_max_w=W)")
        return None

    def period(
        self,
        window: np.ndarray,
        period_index: int,
        t_s: float,
        commands: Sequence[str | HoldCommand] = (),
        health: LoopHealth = HEALTHY,
    ) -> PeriodOutcome:
        """One period from the samples of its control window (seq k*n .. k*n + cutoff - 1) that arrived."""
        return self.step(self.measure(window, period_index, t_s), commands, health)

    def measure(self, window: np.ndarray, period_index: int, t_s: float) -> PeriodRecord:
        """The record of period k's control window from the samples of it that arrived, in order."""
        if len(window):
            self._samples_seen = True
        elif not self._samples_seen:   # start-up: nothing lost yet, the board has not begun
            return self.processor.process(window, period_index, t_s)
        return self.processor.measure(window, period_index, t_s, period_index * self.samples_per_period,
                                      self.window_samples, self._duty_sent)

    def counters(self) -> dict[str, Any]:
        """The link's toll on measurement (status, recordings' metadata): see LinkCounters."""
        out = self.link.as_dict()
        out["unmeasured_in_row"] = self.supervisor.unmeasured_in_row
        out["max_unmeasured_periods"] = self.supervisor.max_unmeasured
        return out

    def step(
        self, record: PeriodRecord, commands: Sequence[str | HoldCommand] = (), health: LoopHealth = HEALTHY
    ) -> PeriodOutcome:
        """The pipeline after the data processor: for callers that process windows in batches."""
        if commands or self.fault is not None or self._probe_running or self.hold is not None:
            out = self._step(record, commands, health)
        else:
            out = self._plain(record, health)
        self._duty_sent = out.duty
        if record.samples_total:
            self._samples_seen = True
        lost = record.samples_lost
        if lost or health.lost_samples > 0:
            if lost:
                out.measurement = UNMEASURED if record.unmeasured else DEGRADED
            self.link.add(out.measurement, lost, health.lost_samples)
            self._warn_link(record.t_s)
        else:   # LinkCounters.whole(), written out: this runs every period of every trial
            link = self.link
            link.periods += 1
            if link._recent and link._recent[0][0] <= link.periods - link.window_periods:
                link._expire()
        return out

    def _plain(self, record: PeriodRecord, health: LoopHealth) -> PeriodOutcome:
        """_step for a period with no command, no fault latched, no probe and no hold: the same
        operations without the branches that cannot apply (most periods of every trial)."""
        self._events = events = []
        out = self.controller.step(record, ())
        supervisor = self.supervisor
        fault = supervisor.check(record, out.state, out.observables, health)
        if fault is None and out.state is _FAULT:
            reason = self.controller.fault_reason or "controller fault"
            fault = Fault("controller", str(reason))
        if fault is not None:
            self._latch(fault, record.t_s)
            return PeriodOutcome(record, 0.0, _FAULT, out.observables, out.transitions, fault, [],
                                 events=events)
        duty = out.duty
        if record.samples_lost and record.unmeasured:
            duty = min(duty, self._duty_sent)
        duty = supervisor.govern(duty, record)
        return PeriodOutcome(record, duty, out.state, out.observables, out.transitions, None, [],
                             supervisor.governor_active, events)

    def _warn_link(self, t_s: float) -> None:
        """At most one warning a minute of board time while samples are being lost."""
        if t_s - self._warned_t_s < LINK_WINDOW_S:
            return
        c = self.link
        since = (c.periods_degraded - self._warned_counts[0], c.periods_unmeasured - self._warned_counts[1],
                 c.window_samples_lost - self._warned_counts[2])
        self._warned_t_s = t_s
        self._warned_counts = (c.periods_degraded, c.periods_unmeasured, c.window_samples_lost)
        recent = c.as_dict()["last_minute"]
        log.warning(
            "link losing samples", channel=self.channel, link=self.supervisor.link, t_s=round(t_s, 3),
            periods_degraded=since[0], periods_unmeasured=since[1], window_samples_lost=since[2],
            window_loss_pct_last_minute=recent["window_loss_pct"],
            link_samples_lost_last_minute=recent["link_samples_lost"],
        )

    def _step(
        self, record: PeriodRecord, commands: Sequence[str | HoldCommand], health: LoopHealth
    ) -> PeriodOutcome:
        period_index, t_s = record.period_index, record.t_s
        results: list[CommandResult] = []
        controller_cmds: list[Command] = []
        events = self._events = []
        for command in commands:
            if isinstance(command, HoldCommand):
                results.append(self._start_hold(command, record))
                continue
            if command == RELEASE and self.hold is not None:
                self._end_hold("release", t_s + self.period_s)
                results.append(CommandResult(command, True, "duty-hold ended; duty 0 from the next period",
                                             period_index))
                continue
            refusal = self.refusal(command)
            if refusal is not None:
                results.append(CommandResult(command, False, refusal, period_index))
            elif command == FAULT_CLEAR:
                results.extend(self._fault_clear(record, health, period_index))
            else:
                controller_cmds.append(Command(command))
                results.append(CommandResult(command, True, "accepted", period_index))

        if self._probe_running:
            self._probe_running = False
            results.extend(self._finish_probe(record, health, period_index))

        if self.fault is not None:
            out = self.controller.step(record, ())
            duty = self.min_duty if self._probe_pending else 0.0
            if self._probe_pending:
                self._probe_pending = False
                self._probe_running = True
            return PeriodOutcome(record, duty, State.FAULT, out.observables, out.transitions, None, results,
                                 events=events)

        out = self.controller.step(record, tuple(controller_cmds))
        fault = self.supervisor.check(record, out.state, out.observables, health)
        if fault is None and out.state is _FAULT:
            reason = self.controller.fault_reason or "controller fault"
            fault = Fault("controller", str(reason))
        if fault is not None:
            self._latch(fault, t_s)
            return PeriodOutcome(record, 0.0, State.FAULT, out.observables, out.transitions, fault, results,
                                 events=events)
        duty = out.duty
        if record.samples_lost and record.unmeasured:
            # blind: the controller's estimate ran open loop; hold its duty or lower it, never raise it
            duty = min(duty, self._duty_sent)
        hold = self.hold
        if hold is not None:
            if period_index + 1 < hold.first_period + hold.periods:
                duty = hold.duty   # the controller is IDLE (duty 0): the hold replaces its output
            else:
                self._end_hold("done", t_s + self.period_s)
                hold = None
        duty = self.supervisor.govern(duty, record)
        if hold is not None and self.supervisor.governor_active:
            hold.governed_periods += 1
        return PeriodOutcome(
            record, duty, out.state, out.observables, out.transitions, None, results,
            self.supervisor.governor_active, events,
        )

    def _start_hold(self, command: HoldCommand, record: PeriodRecord) -> CommandResult:
        k = record.period_index
        refusal = self.hold_refusal(command.duty, command.seconds)
        if refusal is not None:
            return CommandResult(DUTY_HOLD, False, refusal[1], k, code=refusal[0])
        periods = max(1, round(command.seconds / self.period_s))
        # this step sends the duty of period k+1: the hold's first period
        hold = DutyHold(command.duty, command.seconds, k + 1, periods, record.t_s + self.period_s, self.period_s)
        self.hold = hold
        self._events.append(PipelineEvent("hold-start", hold.t0_s, hold.info()))
        message = (f"holding {100 * hold.duty:.2f} % for {hold.periods * self.period_s:g} s "
                   f"(t = {hold.t0_s:.2f} .. {hold.end_t_s:.2f} s on the board clock)")
        return CommandResult(DUTY_HOLD, True, message, k, data=hold.info(hold.t0_s))

    def _end_hold(self, why: str, t_s: float) -> None:
        hold = self.hold
        if hold is None:
            return
        hold.ended, hold.ended_t_s = why, t_s
        self.hold, self.last_hold = None, hold
        self._events.append(PipelineEvent("hold-end", t_s, hold.info()))

    def latch(self, fault: Fault, t_s: float) -> None:
        """Latch a fault found outside this pipeline (a partner channel's, by the group policy:
        smad.loop.group): FAULT and duty 0 from the next step on."""
        if self.fault is None:
            self._latch(fault, t_s)
            self._duty_sent = 0.0   # the group sends 0 for this channel in place of its step's duty

    def _latch(self, fault: Fault, t_s: float) -> None:
        self._end_hold(f"fault: {fault.name}", t_s + self.period_s)
        self.fault = fault
        self.fault_t_s = t_s
        self.faults_seen.append((t_s, fault))
        self.faults_total += 1
        self.controller.fault(f"{fault.name}: {fault.reason}")
        if self.on_fault is not None:
            self.on_fault(fault)

    def _fault_clear(self, record: PeriodRecord, health: LoopHealth, k: int) -> list[CommandResult]:
        fault = self.fault
        assert fault is not None
        if fault.name in _PROBED:
            self._probe_pending = True
            return []  # answered when the probe period's record is in
        if self.supervisor.still_present(fault, record, health):
            why = f"fault-clear refused: {fault.name} still present; {fault.clear_hint}"
            return [CommandResult(FAULT_CLEAR, False, why, k)]
        self._clear()
        return [CommandResult(FAULT_CLEAR, True, f"{fault.name} cleared; now IDLE", k)]

    def _finish_probe(self, record: PeriodRecord, health: LoopHealth, k: int) -> list[CommandResult]:
        fault = self.fault
        assert fault is not None
        if record.samples_used == 0 or self.supervisor.still_present(fault, record, health):
            again = self.supervisor.signal_fault(record)
            what = again.reason if again is not None else "no usable measurement in the probe period"
            why = f"fault-clear refused: {fault.name} still present ({what}); {fault.clear_hint}"
            return [CommandResult(FAULT_CLEAR, False, why, k)]
        self._clear()
        return [CommandResult(FAULT_CLEAR, True, f"{fault.name} cleared after a probe period; now IDLE", k)]

    def _clear(self) -> None:
        self.fault = None
        self.fault_t_s = math.nan
        self.supervisor.reset()
        self.controller.reset()

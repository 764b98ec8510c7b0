"""One control period, the same in simulated time and on the wall clock:

window of samples -> data processor -> supervisor -> controller -> I2t governor -> duty.

It knows nothing of clocks or threads: the sim loop and the daemon's control thread both call
`period()` once per PWM period with the samples of that period and the runtime's health figures.
Faults latch here: the controller is put in FAULT and the duty is 0 in the same call. fault-clear
asks for a single minimum-duty probe period when the fault's condition can only be seen while
measuring (wire break/short, supply), so a wire that is still broken is never declared clear.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from smad.control.base import Command, Controller, State, Transition
from smad.processing.processor import DataProcessor
from smad.processing.record import PeriodRecord
from smad.runtime.supervisor import Fault, LoopHealth, Supervisor

FAULT_CLEAR = "fault-clear"
_PROBED = frozenset({"wire_break", "wire_short", "supply_out_of_range", "adc_saturation"})

HEALTHY = LoopHealth(0, 0, False, "", 0.0)


@dataclass
class CommandResult:
    command: str
    ok: bool
    message: str
    period_index: int


@dataclass
class PeriodOutcome:
    record: PeriodRecord
    duty: float                       # for the next period
    state: State
    observables: dict[str, float]
    transitions: tuple[Transition, ...]
    new_fault: Fault | None
    results: list[CommandResult] = field(default_factory=list)
    governor_active: bool = False


class ControlPipeline:
    def __init__(self, cfg: Mapping[str, Any], controller: Controller) -> None:
        self.controller = controller
        self.processor = DataProcessor(cfg)
        self.supervisor = Supervisor(cfg)
        self.min_duty = float(cfg["rates"]["min_duty"])
        self.fault: Fault | None = None
        self.fault_t_s = math.nan
        self.faults_seen: list[tuple[float, Fault]] = []
        self._probe_pending = False        # a probe period was requested by fault-clear
        self._probe_running = False        # the current period is the probe
        self.on_fault: Callable[[Fault], None] | None = None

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
        accepts = getattr(self.controller, "accepts", None)
        return accepts(Command(command)) if accepts is not None else None

    def period(
        self,
        window: np.ndarray,
        period_index: int,
        t_s: float,
        commands: Sequence[str] = (),
        health: LoopHealth = HEALTHY,
    ) -> PeriodOutcome:
        return self.step(self.processor.process(window, period_index, t_s), commands, health)

    def step(
        self, record: PeriodRecord, commands: Sequence[str] = (), health: LoopHealth = HEALTHY
    ) -> PeriodOutcome:
        """The pipeline after the data processor: for callers that process windows in batches."""
        period_index, t_s = record.period_index, record.t_s
        results: list[CommandResult] = []
        controller_cmds: list[Command] = []
        for command in commands:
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
            return PeriodOutcome(record, duty, State.FAULT, out.observables, out.transitions, None, results)

        out = self.controller.step(record, tuple(controller_cmds))
        fault = self.supervisor.check(record, out.state, out.observables, health)
        if fault is None and out.state is State.FAULT:
            reason = getattr(self.controller, "fault_reason", None) or "controller fault"
            fault = Fault("controller", str(reason))
        if fault is not None:
            self._latch(fault, t_s)
            return PeriodOutcome(record, 0.0, State.FAULT, out.observables, out.transitions, fault, results)
        duty = self.supervisor.govern(out.duty, record)
        return PeriodOutcome(
            record, duty, out.state, out.observables, out.transitions, None, results,
            self.supervisor.governor_active,
        )

    def _latch(self, fault: Fault, t_s: float) -> None:
        self.fault = fault
        self.fault_t_s = t_s
        self.faults_seen.append((t_s, fault))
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

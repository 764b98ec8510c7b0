"""The closed loop in simulated time: emulated board -> data processor -> controller -> board.

Timing is the daemon's: period k runs with the duty decided during period k-1. The controller runs
`rates.control_lead_ms` before the next period starts, on the samples of period k that exist by then
(the ON window of any duty below ~90 % is complete), so it sees the resistance of the period just
run, as in the thesis (A.2.2.4), and its duty is in place before the period it applies to.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from smad.control.base import Command, Controller, Transition
from smad.runtime.pipeline import CommandResult, ControlPipeline
from smad.runtime.supervisor import Fault
from smad.sim.board import EmulatedBoard
from smad.sim.scenario import Scenario


@dataclass
class SimResult:
    """One row per 25 Hz period. truth_* is ground truth: for metrics, never fed to a controller."""

    t_s: np.ndarray
    duty: np.ndarray                 # duty the board ran in this period (after dither)
    duty_cmd: np.ndarray             # duty the controller asked for the next period
    state: list[str]
    resistance_ohm: np.ndarray
    supply_v: np.ndarray
    tamb_c: np.ndarray
    displacement_mm: np.ndarray
    samples_used: np.ndarray
    observables: dict[str, np.ndarray]
    truth_temp_c: np.ndarray
    truth_xi_m: np.ndarray
    truth_stress_mpa: np.ndarray
    truth_strain_pct: np.ndarray
    truth_tamb_c: np.ndarray
    truth_power_w: np.ndarray
    transitions: list[Transition] = field(default_factory=list)
    faults: list[tuple[float, Fault]] = field(default_factory=list)    # (t_s detected, fault)
    command_results: list[CommandResult] = field(default_factory=list)
    governor_active: np.ndarray | None = None
    period_s: float = 0.04


def control_cutoff_samples(cfg: Mapping[str, Any]) -> int:
    rates = cfg["rates"]
    n = rates["sample_hz"] // rates["pwm_hz"]
    lead = round(rates["control_lead_ms"] * 1e-3 * rates["sample_hz"])
    return max(1, n - lead)


def simulate(
    cfg: Mapping[str, Any],
    controller: Controller,
    scenario: Scenario,
    *,
    seed: int,
    duration_s: float,
    commands: Sequence[tuple[float, Command | str]] = (),
    progress: Callable[[int, int], None] | None = None,
    keep_samples: bool = False,
) -> SimResult:
    board = EmulatedBoard(cfg, scenario, seed)
    pipeline = ControlPipeline(cfg, controller)
    n_periods = round(duration_s / board.period_s)
    cutoff = control_cutoff_samples(cfg)
    t_control_offset = cutoff * board.dt_s
    pending = sorted(commands, key=lambda c: c[0])
    ci = 0

    cols = {k: np.empty(n_periods) for k in (
        "t_s", "duty", "duty_cmd", "resistance_ohm", "supply_v", "tamb_c", "displacement_mm",
        "samples_used", "truth_temp_c", "truth_xi_m", "truth_stress_mpa", "truth_strain_pct",
        "truth_tamb_c", "truth_power_w",
    )}
    states: list[str] = []
    obs: dict[str, list[float]] = {}
    transitions: list[Transition] = []
    results: list[CommandResult] = []
    governor = np.zeros(n_periods, dtype=bool)
    samples: list[np.ndarray] = []
    duty = 0.0
    for k in range(n_periods):
        t0 = board.t_s
        block, truth = board.run_period(duty)
        if keep_samples:
            samples.append(block)
        t_control = t0 + t_control_offset
        due: list[str] = []
        while ci < len(pending) and pending[ci][0] <= t_control:
            cmd = pending[ci][1]
            due.append(cmd.value if isinstance(cmd, Command) else str(cmd))
            ci += 1
        out = pipeline.period(block[:cutoff], k, t0, due)
        record = out.record
        duty = out.duty
        results.extend(out.results)
        governor[k] = out.governor_active
        w = truth.wire
        cols["t_s"][k] = t0
        cols["duty"][k] = truth.ticks_on / board.samples_per_period
        cols["duty_cmd"][k] = duty
        cols["resistance_ohm"][k] = record.resistance_ohm
        cols["supply_v"][k] = record.supply_v
        cols["tamb_c"][k] = record.tamb_c
        cols["displacement_mm"][k] = record.displacement_mm
        cols["samples_used"][k] = record.samples_used
        cols["truth_temp_c"][k] = w.temp_c
        cols["truth_xi_m"][k] = w.xi_m
        cols["truth_stress_mpa"][k] = w.stress_mpa
        cols["truth_strain_pct"][k] = w.strain_pct
        cols["truth_tamb_c"][k] = truth.tamb_c
        cols["truth_power_w"][k] = w.power_w
        states.append(out.state.value)
        for name, value in out.observables.items():
            obs.setdefault(name, [np.nan] * k).append(value)
        for values in obs.values():
            if len(values) < k + 1:
                values.append(np.nan)
        transitions.extend(out.transitions)
        if progress is not None:
            progress(k + 1, n_periods)
    result = SimResult(
        state=states,
        observables={name: np.asarray(v, dtype=float) for name, v in obs.items()},
        transitions=transitions,
        faults=list(pipeline.faults_seen),
        command_results=results,
        governor_active=governor,
        period_s=board.period_s,
        **cols,
    )
    if keep_samples:
        result.samples = np.concatenate(samples) if samples else np.empty(0)  # type: ignore[attr-defined]
    return result

"""The steady step (smad/sim/steady_rows.py) gives the per-row path's results bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

import smad.sim.steady_rows as steady_rows
from smad.chain.faults import FaultSpec
from smad.config import load_config
from smad.control.base import Command
from smad.control.registry import make_controller
from smad.emulation.scenario import Scenario
from smad.experiments.metrics import maintenance_mask
from smad.loop.pipeline import HoldCommand
from smad.sim.loop import TrialInput, simulate_many

COMMANDS = ((1.0, Command.ARM), (9.0, "fault-clear"), (10.0, Command.ARM), (14.0, Command.ACTUATE),
            (17.0, Command.RELEASE), (21.0, HoldCommand(0.2, 1.0)), (23.0, Command.ARM))
FAULTS = ((FaultSpec("wire_break", 8.0, 8.5),), (), (FaultSpec("supply_sag", 15.0, 15.5),), ())


def _trials(cfg, controllers):
    return [TrialInput(make_controller(cfg.channel(i % cfg.channel_count), name),
                       Scenario(tamb_c=(0.0, 20.0, -10.0, 30.0)[i % 4], stress_mpa=189.0, faults=FAULTS[i % 4]),
                       seed=i, duration_s=27.0, commands=COMMANDS)
            for i, name in enumerate(controllers)]


def _run(cfg, controllers, steady: bool, monkeypatch):
    with monkeypatch.context() as m:
        if not steady:
            m.setattr(steady_rows, "STEADY_TYPES", ())
        return simulate_many(cfg, _trials(cfg, controllers))


def _same(a, b) -> None:
    for name in ("t_s", "duty", "duty_cmd", "resistance_ohm", "supply_v", "tamb_c", "displacement_mm",
                 "samples_used", "truth_temp_c", "governor_active", "board_failsafe"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.state == b.state
    # the steady path's coded states give the metrics' masks of the plain list (the per-row path's)
    for name in ("MAINTAIN", "PREHEAT", "IDLE", "FAULT"):
        np.testing.assert_array_equal(maintenance_mask(a.state, name), maintenance_mask(list(b.state), name),
                                      err_msg=name)
    assert list(a.observables) == list(b.observables)
    for name, column in a.observables.items():
        np.testing.assert_array_equal(column, b.observables[name], err_msg=name)
    assert a.transitions == b.transitions
    assert a.faults == b.faults
    assert [(r.command, r.ok, r.message, r.period_index) for r in a.command_results] == \
        [(r.command, r.ok, r.message, r.period_index) for r in b.command_results]


@pytest.mark.parametrize("path,sets", [(None, ()), ("config/quad.yaml", ()),
                                       # the I2t governor cutting the duty of primed wires
                                       (None, ("supervisor.sustained_power_max_w=2.5",))])
def test_steady_step_is_the_per_row_path_bit_for_bit(path, sets, monkeypatch):
    cfg = load_config([path] if path else [], sets)
    controllers = ["priming", "priming-thesis", "no-priming", "priming"]
    fast = _run(cfg, controllers, True, monkeypatch)
    slow = _run(cfg, controllers, False, monkeypatch)
    for a, b in zip(fast, slow, strict=True):
        _same(a, b)
    # and the steady step did run: a faulted, re-armed and held trial still has steady periods
    assert any(r.command == "fault-clear" and r.ok for r in fast[0].command_results)
    assert "MAINTAIN" in fast[0].state and "PREHEAT" in fast[0].state
    assert all(hasattr(r.state, "state_codes") for r in fast)   # the masks above compared the coded states
    if sets:
        assert all(r.governor_active.sum() > 20 for r in fast)


def test_the_steady_step_runs_most_periods(monkeypatch):
    cfg = load_config()
    made = []
    original = steady_rows.SteadyRows.__init__

    def keep(self, *args, **kwargs):
        original(self, *args, **kwargs)
        made.append(self)

    monkeypatch.setattr(steady_rows.SteadyRows, "__init__", keep)
    simulate_many(cfg, [TrialInput(make_controller(cfg, "priming"), Scenario(tamb_c=0.0, stress_mpa=189.0), 1, 20.0,
                                   ((1.0, Command.ARM), (12.0, Command.ACTUATE), (15.0, Command.RELEASE)))])
    (rows,) = made
    # commands, trg.R and the cooled-to-ambient transition are per-row periods; the rest is steady
    assert rows.mask[:, 0].sum() >= 500 - 10


def test_the_steady_step_runs_on_a_board_of_channels_with_mixed_durations(monkeypatch):
    # a quad board whose channels end at different times: the board still takes the steady step while
    # its rows are steady, and a channel past its end rides along without changing anyone's results
    cfg = load_config(["config/quad.yaml"])
    made = []
    original = steady_rows.SteadyRows.__init__

    def keep(self, *args, **kwargs):
        original(self, *args, **kwargs)
        made.append(self)

    def trials():
        return [TrialInput(make_controller(cfg.channel(c), "priming"), Scenario(tamb_c=0.0, stress_mpa=189.0),
                           seed=c, duration_s=(20.0, 14.0, 20.0, 17.0)[c], commands=((1.0, Command.ARM),))
                for c in range(4)]

    monkeypatch.setattr(steady_rows.SteadyRows, "__init__", keep)
    fast = simulate_many(cfg, trials())
    (rows,) = made
    assert rows.boards_mode
    steady_per_row = rows.mask.sum(axis=0)
    assert len(steady_per_row) == 4 and (steady_per_row >= 300).all(), steady_per_row
    with monkeypatch.context() as m:
        m.setattr(steady_rows, "STEADY_TYPES", ())
        slow = simulate_many(cfg, trials())
    for a, b in zip(fast, slow, strict=True):
        _same(a, b)

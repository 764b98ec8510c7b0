"""The multi-channel core without a clock (issue 14): firmware duties per channel, the emulated board's
channels, the group policy, and simulated trials on boards of several wires."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from smad.chain.faults import FaultSpec
from smad.config import load_config
from smad.control.base import Command
from smad.control.registry import make_controller
from smad.emulation.board import EmulatedBoards
from smad.emulation.channels import ChannelBoards, channel_faults
from smad.emulation.firmware import BoardFirmware
from smad.emulation.scenario import Scenario
from smad.loop.group import GROUP_FAULT, ChannelGroup
from smad.loop.host_failsafe import REARM, TRIP
from smad.loop.pipeline import FAULT_CLEAR, ControlPipeline
from smad.loop.supervisor import Fault
from smad.processing.record import PeriodRecord
from smad.protocol.messages import AckResult, BoardState
from smad.sim.loop import TrialInput, simulate, simulate_many

ROOT = Path(__file__).resolve().parent.parent
PAIR = load_config([ROOT / "config" / "two-wires.yaml"])   # uncoupled: channel 1 is the one-wire board
QUAD = load_config([ROOT / "config" / "quad.yaml"])


def test_a_duty_message_carries_every_channel_and_the_failsafe_cuts_all() -> None:
    fw = BoardFirmware(1, channels=3, armed=True)
    fw.start_period(0, 0.0)
    assert fw.set_duty(0, 1, np.array([0.1, 0.2, 0.3])) is AckResult.OK
    assert fw.set_duty(0, 2, np.array([0.1, 1.5, 0.3])) is AckResult.BAD_VALUE   # refused whole
    assert fw.set_duty(0, 2, np.array([0.1, 0.2])) is AckResult.BAD_VALUE        # one duty per channel
    assert fw.start_period(1, 0.04).duty.tolist() == [[0.1, 0.2, 0.3]]
    assert fw.start_period(2, 0.08).duty.tolist() == [[0.0, 0.0, 0.0]]            # nothing stored: all at 0
    fw.set_duty(0, 3, np.array([0.5, 0.5, 0.5]))
    fw.failsafe_request(0)
    assert fw.start_period(3, 0.12).duty.tolist() == [[0.0, 0.0, 0.0]]
    rows = BoardFirmware(2, channels=2, armed=True)                               # lockstep boards
    rows.start_period(0, 0.0)
    assert rows.set_duties(1, np.array([[0.2, 0.4], [0.6, np.nan]])).tolist() == [True, False]
    assert rows.start_period(1, 0.04).duty.tolist() == [[0.2, 0.4], [0.0, 0.0]]


def test_channel_1_of_a_board_is_the_one_channel_board_and_the_board_has_one_thermocouple() -> None:
    single = load_config()
    scenario = Scenario(tamb_c=0.0, stress_mpa=189.0, chamber_phase=0.3)
    one = EmulatedBoards(single, [scenario], [7])
    pair = ChannelBoards(PAIR, [[scenario, scenario]], [[7, [7, 1]]])
    for k in range(30):
        a, _ = one.run_period([0.3])
        b, truth = pair.run_period([0.3, 0.6 if k > 10 else 0.0])
        assert np.array_equal(a[0], b[0])                          # channel 1 bit for bit
        assert np.array_equal(b["tamb_code"][0], b["tamb_code"][1])  # one thermocouple, every row
    assert truth.ticks_on.tolist()[1] > truth.ticks_on.tolist()[0]
    assert not np.array_equal(b["vd_code"][0], b["vd_code"][1])    # two wires, two heatings
    # the shorter extensor wire of pair.yaml reads a lower resistance than the flexor
    assert truth.wire.resistance_ohm[1] < truth.wire.resistance_ohm[0]


def test_faults_land_on_their_channel_and_the_thermocouple_on_the_board() -> None:
    faults = (FaultSpec("wire_break", 1.0, channel=2), FaultSpec("thermocouple_open", 2.0, channel=3),
              FaultSpec("link_cut", 3.0, channel=2))
    assert [f.name for f in channel_faults(faults, 1)] == ["wire_break"]
    assert [f.name for f in channel_faults(faults, 0)] == ["thermocouple_open"]   # the board's thermocouple
    assert channel_faults(faults, 2) == ()                                        # link_cut: the firmware's
    assert FaultSpec.parse("wire_break:2@30..31") == FaultSpec("wire_break", 30.0, 31.0, 2)
    with pytest.raises(ValueError, match="channel number"):
        FaultSpec.parse("wire_break:0@30")


def _record(k: int, r_ohm: float = 5.5) -> PeriodRecord:
    return PeriodRecord(k, k * 0.04, 10.5, r_ohm, 20.0, 0.0, 100, 170, 0.1, 0)


def _quad_group() -> ChannelGroup:
    cfg = load_config(overrides={"channels": [{}] * 4, "groups": [[1, 2], [3, 4]]})   # four priming wires
    return ChannelGroup.from_config(cfg, [make_controller(cfg.channel(c)) for c in range(4)])


def test_a_fault_cuts_its_group_in_the_same_period_and_names_the_channel() -> None:
    group = _quad_group()
    group.step([_record(0)] * 4, [["arm"]] * 4)
    for k in range(1, 30):
        out = group.step([_record(k)] * 4)
    assert out.duties.tolist() and all(d > 0 for d in out.duties)          # all four heating
    others = [p.state for p in group.pipelines[2:]]
    out = group.step([_record(30), _record(30, 50.0), _record(30), _record(30)])   # channel 2: open wire
    assert out.duties.tolist()[:2] == [0.0, 0.0] and all(d > 0 for d in out.duties.tolist()[2:])
    faults = dict(out.new_faults)
    assert faults[1].name == "wire_break" and faults[0].name == GROUP_FAULT
    assert faults[0].values["channel"] == 2 and faults[0].reason.startswith("channel 2 faulted (wire_break")
    assert out.board_action is None                            # the other group still runs: no board trip
    # channel 1 alone cannot clear; both together can once the wire reads right (a probe period first)
    out = group.step([_record(31)] * 4, [[FAULT_CLEAR], [], [], []])
    assert not out.results(0)[0].ok and "channel 2" in out.results(0)[0].message
    out = group.step([_record(32)] * 4, [[FAULT_CLEAR], [FAULT_CLEAR], [], []])
    assert out.results(0) == [] and out.results(1) == [] and out.duties.tolist()[1] > 0   # channel 2 probes
    out = group.step([_record(33)] * 4)
    assert out.results(1)[0].ok                                 # the probe read a sane wire
    out = group.step([_record(34)] * 4)
    assert out.results(0)[0].ok and group.pipelines[0].fault is None   # then its partner
    assert [p.state.value for p in group.pipelines[:2]] == ["IDLE", "IDLE"]
    assert [p.state for p in group.pipelines[2:]] == others      # the other group never noticed


def test_the_board_failsafe_trips_only_when_every_channel_is_faulted() -> None:
    cfg = PAIR
    group = ChannelGroup.from_config(cfg, [make_controller(cfg.channel(c)) for c in range(2)])
    group.step([_record(0)] * 2, [["arm"], ["arm"]])
    out = group.step([_record(1, 50.0), _record(1)])            # one group: both cut, the board tripped
    assert out.board_action is not None and out.board_action[0] == TRIP
    assert [p.fault.name for p in group.pipelines] == ["wire_break", GROUP_FAULT]
    out = group.step([_record(2)] * 2, [[FAULT_CLEAR], [FAULT_CLEAR]])
    assert out.board_action is not None and out.board_action[0] == REARM     # the probe needs output


def test_a_pair_trial_in_simulated_time_cuts_both_wires_and_channel_1_is_the_one_wire_trial() -> None:
    single = load_config()
    commands = ((1.0, Command.ARM),)
    scenario = Scenario(tamb_c=20.0, stress_mpa=189.0, chamber_phase=0.4)
    alone = simulate(single, make_controller(single), scenario, seed=3, duration_s=8.0, commands=commands)
    broken = dataclasses.replace(scenario, faults=(FaultSpec("wire_break", 6.0),))
    trials = [TrialInput(make_controller(PAIR.channel(c)), s, seed, 8.0, commands)
              for c, (s, seed) in enumerate([(scenario, 3), (broken, [3, 1])])]
    one, two = simulate_many(PAIR, trials)
    cut = round(6.0 / 0.04)
    assert np.array_equal(one.duty[:cut], alone.duty[:cut]) and one.state[:cut] == alone.state[:cut]
    assert two.faults[0][1].name == "wire_break" and one.faults[0][1].name == GROUP_FAULT
    assert one.faults[0][0] == two.faults[0][0]                         # the same period
    after = slice(cut + 3, None)
    assert one.duty[after].max() == 0.0 and two.duty[after].max() == 0.0
    assert math.isclose(one.tamb_c[cut], two.tamb_c[cut])               # one chamber, one thermocouple


def test_a_pipeline_refuses_a_group_fault_latched_twice() -> None:
    cfg = load_config()
    p = ControlPipeline(cfg, make_controller(cfg))
    p.latch(Fault(GROUP_FAULT, "channel 2 faulted", {"channel": 2.0}), 0.0)
    p.latch(Fault("wire_break", "later"), 0.04)                         # a latched fault stays the first
    assert p.fault is not None and p.fault.name == GROUP_FAULT



def test_a_quad_boards_shared_chamber_is_each_boards_own_and_advances_once_a_period() -> None:
    # quad.yaml's channels are one kind of wire, so its boards take the fused period with the chamber and the
    # thermocouple inside (EmulatedBoards.share_chambers): channel 1 of each board must still be that board's
    # one-wire board bit for bit, a door opening and all (a door's chamber has state: advanced once a board)
    doors = [Scenario(tamb_c=0.0, stress_mpa=189.0, door_openings=((0.2, 0.6),)),
             Scenario(tamb_c=-15.0, stress_mpa=101.0, door_openings=((0.4, 0.9),))]
    seeds = [[7, 1, 2, 3], [8, 4, 5, 6]]
    quad = ChannelBoards(QUAD, [[d] * 4 for d in doors], seeds)
    ones = [EmulatedBoards(load_config(), [d], [s[0]]) for d, s in zip(doors, seeds, strict=True)]
    tamb_seen: list[set[int]] = [set(), set()]
    for k in range(40):
        b, _ = quad.run_period([0.3, 0.1, 0.2, 0.0] * 2)
        for i, one in enumerate(ones):
            a, _ = one.run_period([0.3])
            assert np.array_equal(a[0], b[4 * i]), (k, i)                   # channel 1 of board i
            assert all(np.array_equal(b["tamb_code"][4 * i], b["tamb_code"][4 * i + c]) for c in range(4))
            tamb_seen[i].update(np.unique(a[0]["tamb_code"]).tolist())
    assert all(len(seen) > 3 for seen in tamb_seen)       # the doors moved each chamber's thermocouple


def test_the_compiled_firmware_start_matches_its_python_steps() -> None:
    # start_period's latch-free steps run compiled; a firmware with a transport row takes the Python steps for
    # every row: the two must give the same duties, states and counters, latches and re-arms included
    rng = np.random.default_rng(3)
    for rows, channels in ((1, 1), (3, 1), (1, 3), (4, 2)):
        fast, slow = BoardFirmware(rows, channels=channels), BoardFirmware(rows, channels=channels)
        slow._transport_rows = [0]          # no windows: the link stays up, but the Python steps run
        for k in range(400):
            a, b = fast.start_period(k, k * 0.04), slow.start_period(k, k * 0.04)
            assert np.array_equal(a.duty, b.duty, equal_nan=True), (rows, channels, k)
            assert [x.reason for x in a.latches] == [x.reason for x in b.latches], (rows, channels, k)
            for name in ("state", "last_live", "stale_periods", "stale_duty", "failsafe_count"):
                assert np.array_equal(getattr(fast, name), getattr(slow, name)), (name, rows, channels, k)
            for r in range(rows):
                if fast.state[r] != int(BoardState.ARMED) and rng.random() < 0.3:     # re-arm now and then
                    token = int(fast.failsafe_count[r])
                    assert fast.rearm(r, token, k) == slow.rearm(r, token, k)
            if rng.random() < 0.85:        # a period without a duty now and then: the watchdog's case
                ahead = int(rng.integers(-1, 4))
                duties = rng.uniform(-0.1, 1.1, size=(rows, channels))
                duties[rng.random(size=(rows, channels)) < 0.05] = np.nan
                assert np.array_equal(fast.set_duties(k + ahead, duties), slow.set_duties(k + ahead, duties))
            if rng.random() < 0.02:
                r = int(rng.integers(rows))
                fast.failsafe_request(r)
                slow.failsafe_request(r)

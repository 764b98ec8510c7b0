"""Emulated boards with C channels: C rows of EmulatedBoards per board, boards in lockstep.

Row r = b * C + c is channel c of board b. What a channel owns: its wire (plant), its electronics
(chain: supply model, bridge, amplifiers, ADC, encoder), its load and its faults. What the board owns:
the chamber (one Ambient per board, advanced once a period) and the ambient thermocouple, whose one
reading every channel's sample carries (channel 0's chain converts it). Channels are independent wires
otherwise, unless the pair mechanics (issue 15) couple them.

Channels whose plant and chain configs are equal run as rows of one EmulatedBoards batch; a channel
with its own overrides runs in a batch of its own. A one-channel board is EmulatedBoards itself.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from smad.chain.faults import FaultSpec
from smad.config import Config, as_config
from smad.emulation.board import EmulatedBoards, PeriodTruthRows, warm_kernels
from smad.emulation.kernel import copy_thermocouple
from smad.emulation.scenario import Scenario
from smad.plant.environment import Ambient, AmbientRows
from smad.plant.wire import WireTruthRows
from smad.protocol.samples import SAMPLE_DTYPE

# faults of the board, not of one channel: they act in the firmware (transport) or on the one
# thermocouple every channel reads (converted by channel 0's chain)
TRANSPORT_FAULTS = frozenset({"link_cut", "sample_stall"})
BOARD_FAULTS = frozenset({"thermocouple_open"})


def channel_faults(faults: Sequence[FaultSpec], channel: int) -> tuple[FaultSpec, ...]:
    """The electrical faults that act on channel index `channel` (FaultSpec.channel counts from 1).
    A thermocouple fault is the board's: it lands on channel 0, whose chain reads the thermocouple."""
    out = []
    for f in faults:
        if f.name in TRANSPORT_FAULTS:
            continue
        target = 0 if f.name in BOARD_FAULTS else getattr(f, "channel", 1) - 1
        if target == channel:
            out.append(f)
    return tuple(out)


def channel_seed(seed: int, channel: int) -> Any:
    """Channel 0 keeps the board's seed (it is the one-channel board bit for bit); others derive theirs."""
    return seed if channel == 0 else [int(seed), 0x5EED, int(channel)]


def _same_hardware(a: Config, b: Config) -> bool:
    # by value as JSON: plant holds NaN defaults ("not set"), and NaN == NaN is false unless the very same
    # float object sits in both (configs rebuilt from a pickle do not share them)
    def key(cfg: Config) -> str:
        return json.dumps([cfg.plant.to_dict(), cfg.chain.to_dict()], sort_keys=True)

    return key(a) == key(b)


class ChannelBoards:
    """B boards of C channels in lockstep (module docstring). scenarios[b][c] and seeds[b][c] are
    channel c of board b; board b's chamber is the ambient of scenarios[b][0]."""

    def __init__(self, cfg: Mapping[str, Any], scenarios: Sequence[Sequence[Scenario]],
                 seeds: Sequence[Sequence[Any]], *, live_chamber: bool = False) -> None:
        cfg = as_config(cfg)
        self.channels = c_count = cfg.channel_count
        self.boards = len(scenarios)
        shapes = [len(s) for s in scenarios] + [len(s) for s in seeds]
        if not scenarios or len(seeds) != len(scenarios) or any(n != c_count for n in shapes):
            raise ValueError(f"ChannelBoards: every board needs one scenario and one seed per channel ({c_count})")
        self.rows = self.boards * c_count
        self.samples_per_period = cfg.timing.samples_per_period
        self.period_s = cfg.timing.period_s
        self.dt_s = cfg.timing.sample_s
        # channels with equal hardware share a batch: (config, channel indices)
        kinds: list[tuple[Config, list[int]]] = []
        for c in range(c_count):
            ch = cfg.channel(c)
            for kind_cfg, members in kinds:
                if _same_hardware(kind_cfg, ch):
                    members.append(c)
                    break
            else:
                kinds.append((ch, [c]))
        pair = cfg.mechanics.coupling == "pair"
        if pair:   # the two wires of a pair pull on one joint: every channel in one batch (issue 15)
            kinds = _pair_kinds(cfg)
        self.batches: list[tuple[EmulatedBoards, np.ndarray]] = []   # (batch, its rows in board-row order)
        for kind_cfg, members in kinds:
            rows = [b * c_count + c for b in range(self.boards) for c in members]
            self.batches.append((
                EmulatedBoards(kind_cfg, [scenarios[r // c_count][r % c_count] for r in rows],
                               [seeds[r // c_count][r % c_count] for r in rows],
                               pair_plants=[cfg.channel(r % c_count).plant for r in rows] if pair else None),
                np.array(rows, dtype=np.intp),
            ))
        self._one_batch = len(self.batches) == 1 and c_count == 1
        self._in_order = len(self.batches) == 1 and np.array_equal(self.batches[0][1], np.arange(self.rows))
        # where a batch's samples go in the board's (boards, C, n) block: a slice of channels when its
        # channels are consecutive (a strided copy), else its rows (a fancy-indexed scatter, far slower)
        self._channel_slices = [_channel_slice(rows, self.boards, c_count) for _, rows in self.batches]
        # the boards' chambers: one each, whatever the channel count
        self.ambients = [Ambient(cfg.environment, s[0].tamb_c, s[0].chamber_phase, s[0].door_openings,
                                 s[0].ambient_ramps) for s in scenarios]
        self.ambient_rows = AmbientRows(self.ambients, vectorize=not live_chamber and self.boards > 1)
        # one kind of channel: its batch's fused period computes the boards' chambers and shares their
        # thermocouples itself (EmulatedBoards.share_chambers); this board's own steps stay for the rest
        self._shared = (c_count > 1 and self._in_order and not pair
                        and self.batches[0][0].share_chambers(self.ambients, c_count, vectorize=not live_chamber))
        self.period_index = 0
        if c_count > 1:
            for kind_cfg, _ in kinds:
                warm_kernels(kind_cfg)
            # and the thermocouple's copy, here rather than in a wall-clock board's first period
            copy_thermocouple(np.zeros((c_count, self.samples_per_period), dtype=SAMPLE_DTYPE), c_count)

    @property
    def t_s(self) -> float:
        return self.period_index * self.period_s

    def run_period(self, duties: Sequence[float] | np.ndarray) -> tuple[np.ndarray, PeriodTruthRows]:
        """One PWM period on every row (duties in row order); (rows, n) samples and truth, row order."""
        if self._one_batch:   # one channel: the board is its EmulatedBoards, bit for bit
            batch = self.batches[0][0]
            self.period_index += 1
            return batch.run_period(duties)
        if self._shared:
            batch = self.batches[0][0]
            if batch._fused is not None and not batch.any_faults:
                self.period_index += 1
                return batch.run_period(duties)
        t0 = self.t_s
        tamb_boards = self.ambient_rows.advance(t0, self.period_s)
        tamb_rows = np.repeat(tamb_boards, self.channels)
        d = np.asarray(duties, dtype=np.float64)
        parts: list[tuple[np.ndarray, PeriodTruthRows]] = []
        if self._in_order:   # one kind of channel: the batch's rows are the board rows
            blocks, truth = self.batches[0][0].run_period(d, tamb_c=tamb_rows)
            self.period_index += 1
            _share_thermocouple(blocks, self.boards, self.channels)
            return blocks, truth
        n = self.samples_per_period
        blocks = np.empty((self.rows, n), dtype=SAMPLE_DTYPE)
        by_channel = blocks.reshape(self.boards, self.channels, n)
        for (batch, rows), where in zip(self.batches, self._channel_slices, strict=True):
            b_blocks, truth = batch.run_period(d[rows], tamb_c=tamb_rows[rows])
            if where is not None:
                by_channel[:, where] = b_blocks.reshape(self.boards, -1, n)
            else:
                blocks[rows] = b_blocks
            parts.append((rows, truth))
        if self.channels > 1:
            _share_thermocouple(blocks, self.boards, self.channels)
        self.period_index += 1
        return blocks, _merge_truth(parts, self.rows)

    def faults_of(self, row: int) -> Any:
        """The ActiveFaults of a row (live injection appends to its specs)."""
        for batch, rows in self.batches:
            hit = np.flatnonzero(rows == row)
            if hit.size:
                return batch, int(hit[0])
        raise IndexError(row)

    def inject(self, row: int, spec: FaultSpec) -> None:
        """A fault from spec.t_s on (a live injection): on `row`'s channel, or the board's thermocouple."""
        if spec.name in BOARD_FAULTS:
            row = (row // self.channels) * self.channels
        batch, i = self.faults_of(row)
        batch.faults[i].specs.append(spec)
        batch.faults[i].specs.sort(key=lambda s: s.t_s)
        batch.any_faults = True

    def chamber(self, board: int = 0) -> Ambient:
        """Board b's chamber (its setpoint is a live parameter on the virtual board)."""
        return self.batches[0][0].ambients[board] if self._one_batch else self.ambients[board]


def _pair_kinds(cfg: Config) -> list[tuple[Config, list[int]]]:
    """mechanics.coupling: pair: channels 2i and 2i + 1 (0-based) are a pair's wires A and B; their
    wires may differ, their electronics (one batch) may not."""
    count = cfg.channel_count
    if count % 2:
        raise ValueError(f"mechanics.coupling: pair couples channels two by two (1 with 2, 3 with 4 ...): "
                         f"this config has {count} channel(s)")
    chain = json.dumps(cfg.channel(0).chain.to_dict(), sort_keys=True)     # by value (see _same_hardware)
    for c in range(1, count):
        if json.dumps(cfg.channel(c).chain.to_dict(), sort_keys=True) != chain:
            raise ValueError(f"mechanics.coupling: pair runs every channel in one batch, so their 'chain' sections "
                             f"must be equal; channel {c + 1}'s differs from channel 1's")
    return [(cfg.channel(0), list(range(count)))]


def _channel_slice(rows: np.ndarray, boards: int, channels: int) -> slice | None:
    """The channels c0..c1 of every board, as a slice, when `rows` are exactly those (board by board)."""
    first = rows[: len(rows) // boards] if boards else rows
    c0, count = int(first[0]) if len(first) else 0, len(first)
    expected = (np.arange(boards)[:, None] * channels + np.arange(c0, c0 + count)[None, :]).ravel()
    return slice(c0, c0 + count) if len(rows) == boards * count and np.array_equal(rows, expected) else None


def _share_thermocouple(blocks: np.ndarray, boards: int, channels: int) -> None:
    """One thermocouple per board: every channel's sample carries channel 0's reading (its chain converts it)."""
    if blocks.flags.c_contiguous:
        copy_thermocouple(blocks, channels)
    else:
        tc = blocks["tamb_code"].reshape(boards, channels, -1)
        tc[:, 1:] = tc[:, :1]


def _merge_truth(parts: Sequence[tuple[np.ndarray, PeriodTruthRows]], rows: int) -> PeriodTruthRows:
    if len(parts) == 1 and np.array_equal(parts[0][0], np.arange(rows)):
        return parts[0][1]
    names = ("temp_c", "xi_m", "stress_mpa", "strain_pct", "length_m", "resistance_ohm", "power_w")
    wire = {k: np.empty(rows) for k in names}
    tamb = np.empty(rows)
    ticks = np.empty(rows, dtype=np.int64)
    faults: list[frozenset[str]] = [frozenset()] * rows
    for idx, truth in parts:
        for k in names:
            wire[k][idx] = getattr(truth.wire, k)
        tamb[idx] = truth.tamb_c
        ticks[idx] = truth.ticks_on
        for j, r in enumerate(idx.tolist()):
            faults[r] = truth.faults[j]
    return PeriodTruthRows(WireTruthRows(**wire), tamb, ticks, faults)


def board_scenarios(cfg: Mapping[str, Any], faults: Sequence[FaultSpec] = ()) -> list[Scenario]:
    """The steady conditions a config describes, one scenario per channel: the chamber, the load each
    channel's own config hangs on its wire, and the faults that act on that channel."""
    from smad.emulation.scenario import scenario_from_config

    cfg = as_config(cfg)
    return [replace(scenario_from_config(cfg.channel(c)), faults=channel_faults(faults, c))
            for c in range(cfg.channel_count)]


def split_scenario(cfg: Mapping[str, Any], scenario: Scenario) -> list[Scenario]:
    """`scenario` on every channel of cfg's board, each channel with its own faults."""
    return [replace(scenario, faults=channel_faults(scenario.faults, c)) for c in range(as_config(cfg).channel_count)]


__all__ = ["BOARD_FAULTS", "TRANSPORT_FAULTS", "ChannelBoards", "board_scenarios", "channel_faults", "channel_seed",
           "split_scenario"]

"""The closed loop in simulated time: emulated board -> data processor -> controller -> board.

Timing is the daemon's: period k runs with the duty decided during period k-1. The controller runs
`rates.control_lead_ms` before the next period starts, on the samples of period k that exist by then
(the ON window of any duty below ~90 % is complete), so it sees the resistance of the period just
run, as in the thesis (A.2.2.4), and its duty is in place before the period it applies to.

`simulate_many` runs independent trials in lockstep, one numpy batch per period for the plant,
chain and processor; each trial's result depends only on its own scenario, seed and commands.

With a multi-channel config (cfg.channel_count = C > 1) the trials are the channels of boards: trials
b*C .. b*C + C-1 are channels 1..C of board b, which share its chamber (the first channel's ambient),
its thermocouple, its firmware (one fail-safe for all) and the group policy (smad.loop.group). A
channel's result depends on its own scenario, seed and commands and on what its board shares.

The board's firmware is smad.emulation.firmware, as on the virtual and the mock board: the duty sent
during period k is applied in k+1 unless the link is cut, a board the host stops reaching latches its
fail-safe after board.max_stale_periods periods, and the host trips and re-arms it as the daemon does
(smad.loop.host_failsafe).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from smad.config import as_config
from smad.control.base import Command, Controller, Transition
from smad.emulation.channels import ChannelBoards
from smad.emulation.firmware import FAILSAFE as BOARD_FAILSAFE
from smad.emulation.firmware import BoardFirmware, transport_windows
from smad.emulation.scenario import Scenario
from smad.loop.group import ChannelGroup
from smad.loop.host_failsafe import TRIP, HostFailsafe
from smad.loop.pipeline import HEALTHY, CommandResult, ControlPipeline, HoldCommand
from smad.loop.supervisor import Fault, LoopHealth
from smad.processing.processor import DataProcessor
from smad.protocol.samples import SAMPLE_DTYPE
from smad.sim.link_loss import sample_loss_process
from smad.sim.steady_rows import OBS_NAMES, STATE_NAMES, SteadyRows
from smad.timing import PeriodTiming

# a board's pair coordination: (group, period index, control time s, per-channel commands to add to)
BoardHook = Callable[[ChannelGroup, int, float, list[list[str | HoldCommand]]], None]

# a trial's own columns, one tuple a period (what its pipeline decided and measured) ...
_COLUMNS = ("duty_cmd", "resistance_ohm", "supply_v", "tamb_c", "displacement_mm", "samples_used")
# ... and the board's, one (rows, 7) array a period for the whole batch (_BatchHistory)
_BATCH_COLUMNS = ("duty", "truth_temp_c", "truth_xi_m", "truth_stress_mpa", "truth_strain_pct",
                  "truth_tamb_c", "truth_power_w")


class StateColumn(list):
    """SimResult.state where the steady step ran: the states as str, as ever, and also as int8 codes into
    `state_names`, so a mask over one state costs no per-period Python (metrics.maintenance_mask)."""

    state_codes: np.ndarray
    state_names: tuple[str, ...]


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
    board_failsafe: np.ndarray | None = None     # the board's fail-safe was latched in this period
    board_latches: list[tuple[float, str]] = field(default_factory=list)   # (t_s, FaultReason name)
    samples: np.ndarray | None = None


@dataclass(frozen=True)
class TrialInput:
    controller: Controller
    scenario: Scenario
    seed: int
    duration_s: float
    commands: Sequence[tuple[float, Command | str | HoldCommand]] = ()


def _command(c: Command | str | HoldCommand) -> str | HoldCommand:
    # a HoldCommand (duty-hold) passes as itself: it carries its duty and seconds
    return c.value if isinstance(c, Command) else c if isinstance(c, HoldCommand) else str(c)


class _Trial:
    """Bookkeeping of one trial inside a lockstep batch."""

    def __init__(self, cfg: Mapping[str, Any], trial: TrialInput, n_periods: int, keep_samples: bool) -> None:
        self.pipeline = ControlPipeline(cfg, trial.controller)
        self.host = HostFailsafe()
        self.board_reason = ""           # why the board latched, as the virtual board words it
        self.n_periods = n_periods
        self.pending = sorted(((t, _command(c)) for t, c in trial.commands), key=lambda x: x[0])
        self.ci = 0
        self.next_command_t_s = self.pending[0][0] if self.pending else math.inf   # when due() has work
        self.loss: Any = None   # the link's lost frames (smad.sim.link_loss), single-channel batches
        self.rows: list[tuple[float, ...]] = []
        self.states: list[str] = []
        self.obs_rows: list[dict[str, float]] = []
        self.transitions: list[Transition] = []
        self.faults: list[tuple[float, Fault]] = []
        self.results: list[CommandResult] = []
        self.governor = np.zeros(n_periods, dtype=bool)
        self.board_failsafe = np.zeros(n_periods, dtype=bool)
        self.board_latches: list[tuple[float, str]] = []
        self.samples: list[np.ndarray] | None = [] if keep_samples else None

    def due(self, t_control: float) -> list[str | HoldCommand]:
        out = []
        while self.ci < len(self.pending) and self.pending[self.ci][0] <= t_control:
            out.append(self.pending[self.ci][1])
            self.ci += 1
        self.next_command_t_s = self.pending[self.ci][0] if self.ci < len(self.pending) else math.inf
        return out

    def result(self, period_s: float, history: _BatchHistory, row: int, steady: SteadyRows | None = None) -> SimResult:
        # fromiter over the flat values: np.array on a list of tuples spends most of its time on the shape
        width = len(_COLUMNS)
        slow = np.fromiter(itertools.chain.from_iterable(self.rows), dtype=np.float64,
                           count=len(self.rows) * width).reshape(-1, width)
        states: list[str] = self.states
        obs_rows: Sequence[dict[str, float]] = self.obs_rows
        governor = self.governor
        mask = steady.mask[:self.n_periods, row] if steady is not None else None
        if mask is None or not mask.any():
            table = slow
            observables = _observable_columns(obs_rows)
        else:   # the steady periods' records (smad.sim.steady_rows) and the per-row path's, in period order
            n = self.n_periods
            assert int(mask.sum()) + len(self.rows) == n
            others = ~mask
            table = np.empty((n, width))
            table[mask] = steady.cols[:n, row][mask]
            table[others] = slow
            codes = steady.state[:n, row]
            merged = np.empty(n, dtype=object)
            merged[mask] = STATE_NAMES[codes[mask]]
            merged[others] = states
            names = STATE_NAMES.tolist()
            index = {name: j for j, name in enumerate(names)}
            slow_codes = []
            for name in states:     # the per-row path's few periods
                j = index.get(name)
                if j is None:
                    j = index[name] = len(names)
                    names.append(name)
                slow_codes.append(j)
            column = StateColumn(merged.tolist())
            if len(names) > np.iinfo(np.int8).max:
                raise ValueError(f"{len(names)} state names do not fit the steady step's int8 codes")
            column.state_codes = np.empty(n, dtype=np.int8)
            column.state_codes[mask] = codes[mask]
            column.state_codes[others] = slow_codes
            column.state_names = tuple(names)
            states = column
            names = OBS_NAMES[:steady.obs_count(row)]
            fast_obs = steady.obs[:n, row, :len(names)]
            if all(tuple(o) == names for o in obs_rows):
                flat = np.empty((n, len(names)))
                flat[mask] = fast_obs[mask]
                flat[others] = np.fromiter(itertools.chain.from_iterable(o.values() for o in obs_rows),
                                           dtype=np.float64, count=len(obs_rows) * len(names)
                                           ).reshape(-1, len(names))
                observables = {name: flat[:, j].copy() for j, name in enumerate(names)}
            else:
                rows_iter = iter(obs_rows)
                observables = _observable_columns([
                    dict(zip(names, fast_obs[j].tolist(), strict=True)) if mask[j] else next(rows_iter)
                    for j in range(n)])
            governor = governor | (steady.governor[:n, row] & mask)
        cols = dict(zip(_COLUMNS, table.T, strict=True)) | history.columns(row, len(table))
        return SimResult(
            state=states, observables=observables, transitions=self.transitions,
            faults=self.faults, command_results=self.results,
            governor_active=governor, period_s=period_s,
            board_failsafe=self.board_failsafe, board_latches=self.board_latches,
            samples=np.concatenate(self.samples) if self.samples else None,
            **cols,
        )


class _BatchHistory:
    """What the board reports for every row of a batch, written into one (periods, rows, 7) array:
    per-row tuples of these cost the per-row Python twice (building them, and turning them into
    columns), and a stack of per-period arrays a copy more."""

    def __init__(self, n_samples: int, n_periods: int, rows: int) -> None:
        self.n_samples = n_samples
        self.t_s = np.empty(n_periods, dtype=np.float64)
        self._table = np.empty((n_periods, rows, len(_BATCH_COLUMNS)), dtype=np.float64)
        self._k = 0

    def add(self, t_s: float, truth: Any) -> None:
        wire = truth.wire
        k = self._k
        self.t_s[k] = t_s
        row = self._table[k].T      # (7, rows): each column one contiguous-enough write
        # ticks / n in numpy is the same correctly rounded division as on Python ints
        np.divide(truth.ticks_on, self.n_samples, out=row[0])
        row[1], row[2], row[3], row[4], row[5], row[6] = (wire.temp_c, wire.xi_m, wire.stress_mpa, wire.strain_pct,
                                                          truth.tamb_c, wire.power_w)
        self._k = k + 1

    def columns(self, row: int, n_periods: int) -> dict[str, np.ndarray]:
        own = self._table[:n_periods, row, :].T.copy() if n_periods else np.empty((len(_BATCH_COLUMNS), 0))
        out = dict(zip(_BATCH_COLUMNS, own, strict=True))
        out["t_s"] = self.t_s[:n_periods].copy()
        return out


def _observable_columns(obs_rows: Sequence[dict[str, float]]) -> dict[str, np.ndarray]:
    """One array per observable name; NaN in the periods whose dict lacks it."""
    if not obs_rows:
        return {}
    first = list(obs_rows[0])
    if all(list(row) == first for row in obs_rows):
        # the usual case (one controller, the same dict every period): one pass over all the values
        flat = np.fromiter(itertools.chain.from_iterable(row.values() for row in obs_rows), dtype=np.float64,
                           count=len(obs_rows) * len(first)).reshape(len(obs_rows), len(first))
        return {name: flat[:, j].copy() for j, name in enumerate(first)}
    names = dict.fromkeys(name for row in obs_rows for name in row)
    nan = np.nan
    return {name: np.array([row.get(name, nan) for row in obs_rows]) for name in names}


def simulate_many(
    cfg: Mapping[str, Any],
    trials: Sequence[TrialInput],
    *,
    progress: Callable[[int, int], None] | None = None,
    keep_samples: bool = False,
    coordinators: Sequence[BoardHook | None] | None = None,
) -> list[SimResult]:
    """Run independent closed-loop trials in lockstep; results in input order. With C channels, trials
    b*C + c is channel c of board b (module docstring). `coordinators` (multi-channel only): per board,
    a hook called each period with (group, k, t_control_s, commands) that may add to the channels'
    commands (a pair's toggles: smad.loop.group.PairCoordinator)."""
    cfg = as_config(cfg)
    channels = cfg.channel_count
    if len(trials) % channels:
        raise ValueError(f"a {channels}-channel config runs whole boards: {len(trials)} trials is not a multiple")
    if channels > 1:
        return _simulate_boards(cfg, trials, channels, progress=progress, keep_samples=keep_samples,
                                coordinators=coordinators)
    if coordinators is not None:
        raise ValueError("coordinators need a multi-channel config")
    boards = ChannelBoards(cfg, [[t.scenario] for t in trials], [[t.seed] for t in trials])
    fw = BoardFirmware(
        len(trials), max_stale_periods=cfg["board"]["max_stale_periods"], duty_max=1.0, armed=True,
        link_cut=[transport_windows(t.scenario.faults, "link_cut") for t in trials],
        sample_stall=[transport_windows(t.scenario.faults, "sample_stall") for t in trials],
    )
    processor = DataProcessor(cfg)
    period_s = boards.period_s
    n_periods = [round(t.duration_s / period_s) for t in trials]
    total = max(n_periods)
    cutoff = PeriodTiming.from_config(cfg).cutoff_samples
    t_control_offset = cutoff * boards.dt_s
    n_samples = boards.samples_per_period
    state = [_Trial(cfg, t, n, keep_samples) for t, n in zip(trials, n_periods, strict=True)]
    for s, t in zip(state, trials, strict=True):
        s.loss = sample_loss_process(t.scenario.faults, cfg)   # the link's lost frames
    empty = np.empty(0, dtype=SAMPLE_DTYPE)
    none_latched = [False] * len(trials)
    history = _BatchHistory(n_samples, total, len(trials))
    make_record = processor.record
    records_kept = keep_samples
    # rows the steady step may run (never those with a link-loss process)
    steady = SteadyRows([s.pipeline for s in state], np.arange(len(state)), total,
                        np.array([s.loss is None for s in state], dtype=bool))
    use_steady = bool(steady.steady_ok.any())
    next_command_t_s = np.array([s.next_command_t_s for s in state])
    n_periods_arr = np.array(n_periods)
    all_rows = range(len(state))
    last_sample_t_s = np.zeros(len(state))    # when each row's samples last arrived (its silence timer)
    unblocked = np.zeros(len(state), dtype=bool)
    for k in range(total):
        t0 = boards.t_s
        start = fw.start_period(k, t0)
        for latch in start.latches:
            s = state[latch.row]
            s.board_reason = f"link timeout: no valid duty for {latch.detail} periods"
            s.board_latches.append((t0, latch.reason.name))
        # after a link cut or a sample stall the host gets no samples
        silent = (~start.samples_out).tolist() if fw.any_transport_faults and not start.samples_out.all() else None
        latched = none_latched if fw.all_armed else (fw.state == BOARD_FAILSAFE).tolist()
        blocks, truth = boards.run_period(start.duty.tolist())
        next_duty = np.zeros(len(state))
        rows = processor.reduce(blocks[:, :cutoff])
        history.add(t0, truth)
        t_control = t0 + t_control_offset
        t_next = t0 + period_s
        todo: Any = all_rows
        if use_steady:
            if silent is None and fw.all_armed:
                blocked = unblocked
            else:   # no samples (a link cut, a stall) or a latched board: the per-row path
                blocked = ~start.samples_out | (fw.state == BOARD_FAILSAFE)
            todo = steady.period(rows, k, t0, cutoff, t_control, next_command_t_s, n_periods_arr, blocked,
                                 next_duty, last_sample_t_s, t_next)
            if records_kept:
                for i in np.flatnonzero(steady.mask[k]).tolist():
                    state[i].samples.append(blocks[i])
        for i in todo:
            s = state[i]
            if k >= s.n_periods:
                continue  # a shorter trial in the batch is done: its row idles at duty 0
            if records_kept:
                s.samples.append(blocks[i])
            health = HEALTHY
            board_failsafe = latched[i] and s.host.board_failsafe(True)
            if silent is not None and silent[i]:
                record = processor.process(empty, k, t0)
                health = LoopHealth(0, 0, board_failsafe, s.board_reason if board_failsafe else "",
                                    (t_control - float(last_sample_t_s[i])) * 1e3)
            elif s.loss is not None and (taken := s.loss.take(blocks[i], k, t0, t_control_offset)):
                window, lost, since_ms = taken
                record = s.pipeline.measure(window, k, t0)
                last_sample_t_s[i] = t_next
                health = LoopHealth(lost, 0, board_failsafe, s.board_reason if board_failsafe else "", since_ms)
            else:
                record = make_record(rows, i, k, t0, cutoff)
                last_sample_t_s[i] = t_next  # the rest of the period arrives after the step
                if board_failsafe:
                    health = LoopHealth(0, 0, True, s.board_reason, 0.0)
            pipeline = s.pipeline
            was_faulted = pipeline.fault is not None
            if s.next_command_t_s <= t_control:
                due = s.due(t_control)
                next_command_t_s[i] = s.next_command_t_s
            else:
                due = ()
            out = pipeline.step(record, due, health)
            # the host's messages to the board, as the daemon's control loop sends them (none while
            # nothing is or was latched and the host has not tripped the board: HostFailsafe.after)
            if out.new_fault is not None or was_faulted or pipeline.fault is not None or s.host.tripped:
                action = s.host.after(out, pipeline.fault is not None, was_faulted)
                if action is not None:
                    if action[0] == TRIP:
                        latch = fw.failsafe_request(i)
                        if latch is not None:
                            s.board_reason = f"host request: {action[1]}"
                            s.board_latches.append((t0, latch.reason.name))
                    else:
                        fw.rearm(i, int(fw.failsafe_count[i]))
            next_duty[i] = duty_out = out.duty
            s.rows.append((duty_out, record.resistance_ohm, record.supply_v, record.tamb_c,
                           record.displacement_mm, record.samples_used))
            s.states.append(out.state._value_)   # Enum.value is a Python-level property: ~1 us a call
            s.obs_rows.append(out.observables)
            if out.transitions:
                s.transitions.extend(out.transitions)
            if out.results:
                s.results.extend(out.results)
            if out.new_fault is not None:
                s.faults.append((record.t_s, out.new_fault))
            if out.governor_active:
                s.governor[k] = True
            if latched[i]:
                s.board_failsafe[k] = True
        if use_steady and todo:
            steady.enter(todo, k + 1)
        fw.set_duties(k + 1, next_duty)   # a finished trial's host keeps its board idle at 0
        if progress is not None:
            progress(k + 1, total)
    for i in np.flatnonzero(steady.fast):
        steady.store(i)   # the objects hold the final state, as after the per-row path
    return [s.result(period_s, history, i, steady) for i, s in enumerate(state)]


def _simulate_boards(
    cfg: Any,
    trials: Sequence[TrialInput],
    channels: int,
    *,
    progress: Callable[[int, int], None] | None = None,
    keep_samples: bool = False,
    coordinators: Sequence[BoardHook | None] | None = None,
) -> list[SimResult]:
    """simulate_many for boards of C > 1 channels: one firmware row and one ChannelGroup per board."""
    n_boards = len(trials) // channels
    per_board = [list(trials[b * channels:(b + 1) * channels]) for b in range(n_boards)]
    boards = ChannelBoards(cfg, [[t.scenario for t in bt] for bt in per_board],
                           [[t.seed for t in bt] for bt in per_board])

    def windows(name: str) -> list[list[tuple[float, float]]]:   # transport faults are the board's
        return [[w for t in bt for w in transport_windows(t.scenario.faults, name)] for bt in per_board]

    fw = BoardFirmware(
        n_boards, channels=channels, max_stale_periods=cfg.board.max_stale_periods, duty_max=1.0, armed=True,
        link_cut=windows("link_cut"), sample_stall=windows("sample_stall"),
    )
    # one data processor per kind of channel electronics; each reduces its channels' rows at once
    kinds: list[tuple[DataProcessor, np.ndarray]] = []
    seen: list[tuple[Any, list[int]]] = []
    for c in range(channels):
        ch = cfg.channel(c)
        for key, members in seen:
            if key == (ch.processing, ch.chain):
                members.append(c)
                break
        else:
            seen.append(((ch.processing, ch.chain), [c]))
    where: list[tuple[int, int]] = [(0, 0)] * len(trials)      # row -> (kind, index in the kind's rows)
    for kind, (_, members) in enumerate(seen):
        rows_of = [b * channels + c for b in range(n_boards) for c in members]
        kinds.append((DataProcessor(cfg.channel(members[0])), np.array(rows_of, dtype=np.intp)))
        for j, r in enumerate(rows_of):
            where[r] = (kind, j)
    period_s = boards.period_s
    n_periods = [round(t.duration_s / period_s) for t in trials]
    total = max(n_periods)
    cutoff = cfg.timing.cutoff_samples
    t_control_offset = cutoff * boards.dt_s
    n_samples = boards.samples_per_period
    state = [_Trial(cfg.channel(i % channels), t, n, keep_samples)
             for i, (t, n) in enumerate(zip(trials, n_periods, strict=True))]
    groups = [ChannelGroup([s.pipeline for s in state[b * channels:(b + 1) * channels]], cfg.groups,
                           cfg.channel_names) for b in range(n_boards)]
    board_reason = [""] * n_boards
    history = _BatchHistory(n_samples, total, len(trials))
    empty = np.empty(0, dtype=SAMPLE_DTYPE)
    rows_total = n_boards * channels
    # a board with a pair coordinator adds commands every period: never on the steady path
    coordinated = np.array([coordinators is not None and coordinators[i // channels] is not None
                            for i in range(rows_total)], dtype=bool)
    steady = SteadyRows([s.pipeline for s in state], np.arange(rows_total) // channels, total, ~coordinated,
                        boards_mode=True,
                        board_check=lambda b: not groups[b]._clear_after and not groups[b].host.tripped)
    use_steady = bool(steady.steady_ok.any())
    next_command_t_s = np.array([s.next_command_t_s for s in state])
    n_periods_arr = np.array(n_periods)
    last_sample_t_s = np.zeros(rows_total)     # per channel, the same for a board's channels
    unblocked = np.zeros(rows_total, dtype=bool)
    every_board = range(n_boards)
    for k in range(total):
        t0 = boards.t_s
        start = fw.start_period(k, t0)
        for latch in start.latches:
            board_reason[latch.row] = f"link timeout: no valid duty for {latch.detail} periods"
            for s in state[latch.row * channels:(latch.row + 1) * channels]:
                s.board_latches.append((t0, latch.reason.name))
        samples_out = start.samples_out.tolist()
        latched = (fw.state == BOARD_FAILSAFE).tolist()
        blocks, truth = boards.run_period(start.duty.ravel())
        reduced = ([kinds[0][0].reduce(blocks[:, :cutoff])] if len(kinds) == 1 else
                   [proc.reduce(blocks[rows, :cutoff]) for proc, rows in kinds])
        history.add(t0, truth)
        next_duty = np.zeros(rows_total)   # board by board, channel by channel
        todo: Any = every_board
        if use_steady:
            if all(samples_out) and not any(latched):
                blocked = unblocked
            else:
                blocked = np.repeat(~start.samples_out | (fw.state == BOARD_FAILSAFE), channels)
            slow_rows = steady.period(reduced[0] if len(kinds) == 1 else list(zip(reduced, [r for _, r in kinds],
                                                                                   strict=True)),
                                      k, t0, cutoff, t0 + t_control_offset, next_command_t_s, n_periods_arr,
                                      blocked, next_duty, last_sample_t_s, t0 + period_s)
            todo = sorted({i // channels for i in slow_rows})
            if keep_samples:
                for i in np.flatnonzero(steady.mask[k]).tolist():
                    if k < state[i].n_periods:
                        state[i].samples.append(blocks[i])
        for b in todo:
            group = groups[b]
            board_failsafe = group.host.board_failsafe(latched[b])
            records = []
            health = HEALTHY
            if not samples_out[b]:
                health = LoopHealth(0, 0, board_failsafe, board_reason[b] if board_failsafe else "",
                                    (t0 + t_control_offset - float(last_sample_t_s[b * channels])) * 1e3)
                records = [kinds[where[b * channels + c][0]][0].process(empty, k, t0) for c in range(channels)]
            else:
                for c in range(channels):
                    kind, j = where[b * channels + c]
                    records.append(kinds[kind][0].record(reduced[kind], j, k, t0, cutoff))
                last_sample_t_s[b * channels:(b + 1) * channels] = t0 + period_s
                if board_failsafe:
                    health = LoopHealth(0, 0, True, board_reason[b], 0.0)
            mine = state[b * channels:(b + 1) * channels]
            t_control = t0 + t_control_offset
            commands = [s.due(t_control) if k < s.n_periods and s.next_command_t_s <= t_control else []
                        for s in mine]
            next_command_t_s[b * channels:(b + 1) * channels] = [s.next_command_t_s for s in mine]
            if coordinators is not None and coordinators[b] is not None:
                coordinators[b](group, k, t0 + t_control_offset, commands)
            out = group.step(records, commands, health)
            if out.board_action is not None:
                if out.board_action[0] == TRIP:
                    latch = fw.failsafe_request(b)
                    if latch is not None:
                        board_reason[b] = f"host request: {out.board_action[1]}"
                        for s in mine:
                            s.board_latches.append((t0, latch.reason.name))
                else:
                    fw.rearm(b, int(fw.failsafe_count[b]))
            for c, (s, o) in enumerate(zip(mine, out.outcomes, strict=True)):
                if k >= s.n_periods:
                    continue  # this channel's trial is done: the host keeps it at 0
                i = b * channels + c
                record = records[c]
                next_duty[i] = o.duty
                if s.samples is not None:
                    s.samples.append(blocks[i])
                s.rows.append((o.duty, record.resistance_ohm, record.supply_v, record.tamb_c,
                               record.displacement_mm, record.samples_used))
                s.states.append(o.state._value_)   # Enum.value is a Python-level property: ~1 us a call
                s.obs_rows.append(o.observables)
                if o.transitions:
                    s.transitions.extend(o.transitions)
                if o.results:
                    s.results.extend(o.results)
                if o.new_fault is not None:
                    s.faults.append((record.t_s, o.new_fault))
                if o.governor_active:
                    s.governor[k] = True
                if latched[b]:
                    s.board_failsafe[k] = True
        if use_steady and todo:
            steady.enter([b * channels for b in todo], k + 1)
        fw.set_duties(k + 1, next_duty)
        if progress is not None:
            progress(k + 1, total)
    for i in np.flatnonzero(steady.fast):
        steady.store(i)
    return [s.result(period_s, history, i, steady) for i, s in enumerate(state)]


def simulate(
    cfg: Mapping[str, Any],
    controller: Controller,
    scenario: Scenario,
    *,
    seed: int,
    duration_s: float,
    commands: Sequence[tuple[float, Command | str | HoldCommand]] = (),
    progress: Callable[[int, int], None] | None = None,
    keep_samples: bool = False,
) -> SimResult:
    """One closed-loop trial in simulated time."""
    trial = TrialInput(controller, scenario, seed, duration_s, tuple(commands))
    return simulate_many(cfg, [trial], progress=progress, keep_samples=keep_samples)[0]

"""The board firmware's rules of firmware_proto/PROTOCOL.md (§2.2-2.5), one model for every emulated board.

The virtual board, the mock board process and the simulated loop all drive this model; what differs
between them is only the clock around it and (the mock) the wire protocol: tokens, CONFIGURE, STATUS.

Rows: one model holds several independent boards in lockstep (the simulated loop's batch of trials);
they share the period counter, nothing else. A single board is rows = 1.

Channels: a board drives C channels (wires). A duty message carries every channel's duty for one
period (a (C,) array, all in range or the message is refused whole); the state, the watchdog and the
fail-safe are the board's, so a latch cuts every channel. With channels = 1 (the default) duties are
plain numbers and PeriodStart.duty has one element per row; with C > 1 it is (rows, C).

The rules, per row:
- duty window: a duty for period k is stored only if it arrives while k-1 or k-2 runs; at the start
  of k it is applied and dropped; a period with no duty stored for it runs at 0 (never the last one);
- liveness: an accepted duty, or a valid heartbeat, received in period p makes the row alive at p; at
  the start of period j an ARMED row last alive before j - N latches FAILSAFE (LINK_TIMEOUT, detail N);
- a latch (watchdog, host request, hardware) discards every stored duty and counts failsafe_count;
  only REARM quoting the current count (mod 2^16) leaves FAILSAFE, with liveness counted from then;
- transport faults: from the first period that starts in a link_cut window no host message arrives
  (the row's watchdog then latches it); from the first period in a sample_stall window the samples
  stop while the board still obeys the host.

Duty units are the caller's (a fraction for the virtual board and the simulation, PWM ticks for the
mock); the model only checks 0 <= duty <= duty_max.

Messages are judged against the period the board is in when they arrive: the model's current period,
or `now` when the caller's emulation runs behind the board's clock (the virtual board under load).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from smad.protocol.messages import AckResult, BoardState, FaultReason

_NONE = np.int64(-(1 << 62))     # an empty duty slot: older than any period
# Duty slots per row: period p is stored in slot p % _SLOTS, tagged with p. The window needs 2; the
# rest let an emulation that runs a few periods behind its own clock (the virtual board's thread on a
# loaded machine) keep what arrived in time by the clock, as a board's hardware timer would.
_SLOTS = 8
_M16 = 0xFFFF

IDLE, ARMED, FAILSAFE = int(BoardState.IDLE), int(BoardState.ARMED), int(BoardState.FAILSAFE)
Windows = Sequence[tuple[float, float]]   # [start_s, until_s) intervals, board seconds


@dataclass(frozen=True, slots=True)
class Latch:
    """One FAILSAFE latch: what a board reports in its FAULT message."""

    row: int
    reason: FaultReason
    detail: int
    state_before: BoardState
    period: int
    failsafe_count: int      # including this latch: the token a REARM must quote


@dataclass(frozen=True, slots=True)
class PeriodStart:
    """What the board does at the start of a period, per row."""

    duty: np.ndarray         # applied duty (0 where none was stored, or not ARMED)
    latches: list[Latch]     # watchdog latches at this period start
    link_up: np.ndarray      # bool: host messages arrive during this period
    samples_out: np.ndarray  # bool: this period's samples leave the board


def transport_windows(faults: Iterable[object], name: str) -> list[tuple[float, float]]:
    """The [t_s, until_s) windows of the faults called `name` (chain.faults.FaultSpec-like objects)."""
    return [(float(f.t_s), float(getattr(f, "until_s", math.inf))) for f in faults if getattr(f, "name", None) == name]


class BoardFirmware:
    """The firmware rules for `rows` boards; see the module docstring."""

    def __init__(
        self,
        rows: int = 1,
        *,
        channels: int = 1,
        max_stale_periods: int = 3,
        duty_max: float = 1.0,
        armed: bool = False,
        link_cut: Sequence[Windows] | None = None,
        sample_stall: Sequence[Windows] | None = None,
    ) -> None:
        if rows < 1:
            raise ValueError(f"BoardFirmware needs at least one row, got {rows}")
        if channels < 1:
            raise ValueError(f"BoardFirmware needs at least one channel, got {channels}")
        if max_stale_periods < 1:
            raise ValueError(f"max_stale_periods must be >= 1, got {max_stale_periods}")
        self.rows = rows
        self.channels = int(channels)
        self.max_stale_periods = int(max_stale_periods)
        self.duty_max = float(duty_max)
        self.period = -1                                  # the period running now (-1: none yet)
        # armed: a board that powers up ARMED (virtual, simulated) counts liveness from period 0
        self.state = np.full(rows, ARMED if armed else IDLE, dtype=np.int8)
        self._not_armed = 0 if armed else rows             # rows not ARMED: the fast path needs none
        self.reason = np.zeros(rows, dtype=np.int8)       # FaultReason of the latch, while FAILSAFE
        self.failsafe_count = np.zeros(rows, dtype=np.int64)
        self.last_live = np.zeros(rows, dtype=np.int64)   # period in which the last liveness arrived
        self.stale_duty = np.zeros(rows, dtype=np.int64)  # ARMED periods started without a duty (ran at 0)
        self.stale_periods = np.zeros(rows, dtype=np.int64)   # ... of them in a row, up to now
        self._slot_period = np.full((rows, _SLOTS), _NONE, dtype=np.int64)
        self._slot_duty = np.zeros((rows, _SLOTS) if channels == 1 else (rows, _SLOTS, channels), dtype=np.float64)
        self._cut = [list(w) for w in link_cut] if link_cut is not None else [[] for _ in range(rows)]
        self._stall = [list(w) for w in sample_stall] if sample_stall is not None else [[] for _ in range(rows)]
        if len(self._cut) != rows or len(self._stall) != rows:
            raise ValueError("BoardFirmware: one list of link_cut / sample_stall windows per row")
        self._transport_rows = [i for i in range(rows) if self._cut[i] or self._stall[i]]
        self.link_up = np.ones(rows, dtype=bool)
        self.samples_out = np.ones(rows, dtype=bool)
        # the duty slots as (rows, slots, C) whatever C (a view): the compiled steps take one layout
        self._slot_duty_3d = self._slot_duty.reshape(rows, _SLOTS, self.channels)
        _warm()

    # ------------------------------------------------------------------ host → board
    def add_transport_fault(self, row: int, name: str, t_s: float, until_s: float = math.inf) -> None:
        """A link_cut or sample_stall from board time t_s (a live injection: `smad bench faults --wall`)."""
        windows = {"link_cut": self._cut, "sample_stall": self._stall}[name]
        windows[row].append((float(t_s), float(until_s)))
        self._transport_rows = [i for i in range(self.rows) if self._cut[i] or self._stall[i]]

    def _now(self, now: int | None) -> int:
        return self.period if now is None or now < self.period else now

    def set_duty(self, row: int, period: int, duty: float | np.ndarray, now: int | None = None) -> AckResult | None:
        """A duty for `period` (absolute) arrives now: a number, or every channel's as a (C,) array.
        None: it never arrived (link cut)."""
        if not self.link_up[row]:
            return None
        if self.state[row] != ARMED:
            return AckResult.BAD_STATE
        if self.channels == 1:
            if not 0.0 <= duty <= self.duty_max:     # NaN too
                return AckResult.BAD_VALUE
        else:
            d = np.asarray(duty, dtype=np.float64)
            if d.shape != (self.channels,) or not bool(np.all((d >= 0.0) & (d <= self.duty_max))):
                return AckResult.BAD_VALUE
            duty = d
        j = self._now(now)
        ahead = period - j
        if ahead <= 0:
            return AckResult.LATE                # this or a past period: never applied, not even partly
        if ahead > 2:
            return AckResult.OUT_OF_WINDOW
        slot = period % _SLOTS
        self._slot_period[row, slot] = period    # a later duty for the same period replaces it
        self._slot_duty[row, slot] = duty
        self.last_live[row] = max(int(self.last_live[row]), j)
        return AckResult.OK

    def set_duties(self, period: int, duties: Sequence[float] | np.ndarray) -> np.ndarray:
        """Every row's host sends a duty for `period` now (set_duty for all rows at once: (rows,), or
        (rows, C) with channels); True where accepted."""
        period = int(period)     # one compiled signature: a numpy integer would compile a second one mid-loop
        if not 0 < period - self.period <= 2:
            return np.zeros(self.rows, dtype=bool)
        d = np.asarray(duties, dtype=np.float64)
        if d.size != self.rows * self.channels:
            raise ValueError(f"set_duties: {self.rows} row(s) of {self.channels} channel(s), got {d.shape}")
        ok = np.empty(self.rows, dtype=np.bool_)
        # compiled: with C channels the numpy steps (a range test, a reshape, an all over channels, two
        # masked copies) cost ~8.5 us a period more than one channel's (docs/experiments.md, "fourth round")
        _store_duties(np.ascontiguousarray(d).reshape(-1), self.channels, self.duty_max, self.state,
                      self._not_armed > 0, self.link_up, bool(self._transport_rows), period, self.period,
                      period % _SLOTS, self._slot_period, self._slot_duty_3d, self.last_live, ok)
        return ok

    def heartbeat(self, row: int, period: int, now: int | None = None) -> bool | None:
        """A heartbeat naming `period` arrives now: valid (counts as liveness) if fewer than N periods old."""
        if not self.link_up[row]:
            return None
        j = self._now(now)
        valid = self.state[row] == ARMED and 0 <= j - period < self.max_stale_periods
        if valid:
            self.last_live[row] = max(int(self.last_live[row]), j)
        return bool(valid)

    def failsafe_request(self, row: int, detail: int = 0) -> Latch | None:
        """The host's FAILSAFE_REQ (in any state: latched again if already FAILSAFE). None: lost."""
        if not self.link_up[row]:
            return None
        return self.latch(row, FaultReason.HOST_REQUEST, detail)

    def rearm(self, row: int, failsafe_count: int, now: int | None = None) -> AckResult | None:
        """REARM quoting `failsafe_count` (compared mod 2^16, as on the wire). None: lost."""
        if not self.link_up[row]:
            return None
        if self.state[row] == ARMED:
            return AckResult.BAD_STATE
        if (failsafe_count & _M16) != (int(self.failsafe_count[row]) & _M16):
            return AckResult.STALE_TOKEN
        self.state[row] = ARMED
        self._not_armed -= 1
        self.reason[row] = FaultReason.NONE
        self._slot_period[row] = _NONE
        self.last_live[row] = max(self._now(now), 0)   # duty 0 until a fresh duty for a later period
        self.stale_periods[row] = 0
        return AckResult.OK

    # ------------------------------------------------------------------ the board itself
    def latch(self, row: int, reason: FaultReason, detail: int = 0) -> Latch:
        """Latch FAILSAFE now (the gate goes off at once: the caller's emulation cuts the ON window)."""
        before = BoardState(int(self.state[row]))
        if before is BoardState.ARMED:
            self._not_armed += 1
        self.state[row] = FAILSAFE
        self.reason[row] = reason
        self._slot_period[row] = _NONE
        self.failsafe_count[row] += 1
        return Latch(row, reason, int(detail), before, self.period, int(self.failsafe_count[row]))

    def restart_stream(self) -> None:
        """An accepted CONFIGURE (only in IDLE or FAILSAFE): the stream restarts at period 0."""
        self.period = 0
        self._slot_period[:] = _NONE

    def start_period(self, period: int, t_s: float) -> PeriodStart:
        """The start of `period` at board time `t_s` (PROTOCOL.md §2.3 steps 1-3, every row).

        Called once per period for all rows: few numpy operations, whatever the number of rows."""
        period = int(period)
        self.period = period
        for i in self._transport_rows:
            self.link_up[i] = not _inside(self._cut[i], t_s)
            self.samples_out[i] = self.link_up[i] and not _inside(self._stall[i], t_s)
        latches: list[Latch] = []
        if not self._transport_rows:
            # steps 1-3 compiled, unless the watchdog latches a row (then all of it here, below)
            duty = np.empty((self.rows, self.channels))
            if _start_steps(period, self.max_stale_periods, self._not_armed > 0, self.state, self.last_live,
                            self._slot_period, self._slot_duty_3d, self.stale_duty, self.stale_periods, duty):
                return PeriodStart(duty if self.channels > 1 else duty.reshape(self.rows), latches, self.link_up,
                                   self.samples_out)
        # 1: the link watchdog
        late = self.last_live < period - self.max_stale_periods
        if late.any():
            latches = [self.latch(int(i), FaultReason.LINK_TIMEOUT, self.max_stale_periods)
                       for i in np.flatnonzero(late & (self.state == ARMED))]
        # 2: the duty stored for this period, else 0 (stored duties are finite and >= 0)
        slot = period % _SLOTS
        hit = self._slot_period[:, slot] == period
        if self._not_armed:
            armed = self.state == ARMED
            hit &= armed
            stale = armed ^ hit
        else:
            stale = ~hit
        duty = self._slot_duty[:, slot] * (hit if self.channels == 1 else hit[:, None])
        if stale.any():
            self.stale_duty += stale
            self.stale_periods += stale
        self.stale_periods[hit] = 0
        # 3: discard it (and anything older there); other slots hold later periods, or older ones no later
        # period takes for its own
        column = self._slot_period[:, slot]
        column[column <= period] = _NONE
        if self._transport_rows:
            return PeriodStart(duty, latches, self.link_up.copy(), self.samples_out.copy())
        return PeriodStart(duty, latches, self.link_up, self.samples_out)   # all True, never written

    # ------------------------------------------------------------------ views
    @property
    def all_armed(self) -> bool:
        return self._not_armed == 0

    @property
    def any_transport_faults(self) -> bool:
        return bool(self._transport_rows)

    def state_of(self, row: int = 0) -> BoardState:
        return BoardState(int(self.state[row]))

    def reason_of(self, row: int = 0) -> FaultReason:
        return FaultReason(int(self.reason[row]))

    def stored(self, row: int = 0) -> dict[int, Any]:
        """The duties stored for coming periods: {period: duty} (a list of every channel's with channels)."""
        return {int(p): float(d) if self.channels == 1 else [float(x) for x in d]
                for p, d in zip(self._slot_period[row], self._slot_duty[row], strict=True) if p > self.period}


@njit(cache=True, nogil=True)
def _store_duties(d: np.ndarray, channels: int, duty_max: float, state: np.ndarray, check_armed: bool,
                  link_up: np.ndarray, check_link: bool, period: int, now: int, slot: int, slot_period: np.ndarray,
                  slot_duty: np.ndarray, last_live: np.ndarray, ok: np.ndarray) -> None:
    """BoardFirmware.set_duties' numpy steps, row by row: the same tests, the same doubles stored."""
    for row in range(ok.size):
        good = True
        for c in range(channels):
            x = d[row * channels + c]
            if not (x >= 0.0 and x <= duty_max):      # NaN too
                good = False
        if check_armed and state[row] != ARMED:
            good = False
        if check_link and not link_up[row]:
            good = False
        ok[row] = good
        if good:
            slot_period[row, slot] = period
            for c in range(channels):
                slot_duty[row, slot, c] = d[row * channels + c]
            if now > last_live[row]:
                last_live[row] = now


@njit(cache=True, nogil=True)
def _start_steps(period: int, max_stale: int, check_armed: bool, state: np.ndarray, last_live: np.ndarray,
                 slot_period: np.ndarray, slot_duty: np.ndarray, stale_duty: np.ndarray, stale_periods: np.ndarray,
                 duty: np.ndarray) -> bool:
    """start_period's steps 1-3 for boards without transport faults; False (nothing changed) when the
    watchdog latches a row, which start_period's own steps then do."""
    rows, channels = duty.shape
    for row in range(rows):
        if last_live[row] < period - max_stale and state[row] == ARMED:
            return False
    slot = period % slot_period.shape[1]
    for row in range(rows):
        hit = slot_period[row, slot] == period
        if check_armed:
            armed = state[row] == ARMED
            hit = hit and armed
            stale = armed != hit
        else:
            stale = not hit
        factor = 1.0 if hit else 0.0      # numpy's duty * hit: a product with the bool as a double
        for c in range(channels):
            duty[row, c] = slot_duty[row, slot, c] * factor
        if stale:
            stale_duty[row] += 1
            stale_periods[row] += 1
        if hit:
            stale_periods[row] = 0
        if slot_period[row, slot] <= period:
            slot_period[row, slot] = _NONE
    return True


_WARMED = False


def _warm() -> None:
    """Load the compiled steps once per process, at a firmware's construction, not in a board's first
    period on the wall clock (numba's cache load there costs a missed 25 Hz period)."""
    global _WARMED
    if _WARMED:
        return
    _WARMED = True
    for channels in (1, 2):
        state = np.full(1, ARMED, dtype=np.int8)
        slots = np.full((1, _SLOTS), _NONE, dtype=np.int64)
        duties = np.zeros((1, _SLOTS, channels))
        live = np.zeros(1, dtype=np.int64)
        _store_duties(np.zeros(channels), channels, 1.0, state, True, np.ones(1, dtype=bool), True, 1, 0, 1,
                      slots, duties, live, np.empty(1, dtype=np.bool_))
        _start_steps(1, 3, True, state, live, slots, duties, np.zeros(1, dtype=np.int64),
                     np.zeros(1, dtype=np.int64), np.empty((1, channels)))


def _inside(windows: Windows, t_s: float) -> bool:
    return any(a <= t_s < b for a, b in windows)

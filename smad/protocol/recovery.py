"""Host side of protocol v2's sample retransmission (firmware_proto/PROTOCOL.md §7): NAKs and ordering.

Sample frames arrive in seq order except where the link lost one; a lost frame is asked for again with
RESEND_REQ and comes back later, out of order. `Recovery` takes every frame as it arrives and hands
the samples on **in seq order, all channels together** ((C, n) arrays, the Board.read contract), so the
layers above never see a resend: a sample is delivered once, in order, or counted as unrecovered.

Time is passed in (host monotonic ns), so the rules are tested without a clock:

* frames are *slots* of `block_samples` samples (a serial batch, a CAN FD frame): slot = seq // block;
* a slot is **missing** once a later slot has arrived (a gap), or when nothing at all has arrived
  `block_ns + overdue_ns` after the newest frame (the frame carrying the last samples of a control
  window must not wait for the next one to be noticed); a missing slot is requested at once, and again
  every RTO (Klipper's host–MCU scheme: smoothed RTT + 4 × its deviation, with a floor) until it comes;
* samples after a missing slot are **held** (never delivered ahead of it) until it is filled, the board
  answers RESEND_MISS, it is older than the board's history, or it has been missing for `hold_ns`:
  then it is given up (unrecovered) and the held samples go on;
* counters per channel: frames lost (= recovered + unrecovered + outstanding), recovered (filled by a
  resend), unrecovered (given up), and samples likewise. A frame that was only late (it arrives by the
  normal stream, not flagged RESENT) is not lost.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from smad.protocol.messages import SampleFrame
from smad.protocol.samples import SAMPLE_DTYPE

BACKLOG_HOLD_FACTOR = 4   # the longest hold while unread data waits: 100 ms at the default 25 ms
COUNTER_NAMES = ("frames_lost", "frames_recovered", "frames_unrecovered", "samples_recovered",
                 "samples_unrecovered", "late_samples", "duplicate_samples")


@dataclass
class _Slot:
    data: np.ndarray                 # (C, block) SAMPLE_DTYPE
    have: np.ndarray                 # (C,) bool
    missing_ns: int = 0              # when it was found missing (0: not missing)
    missing_mask: int = 0            # channels absent then
    req_ns: int = 0                  # last RESEND_REQ for it
    tries: int = 0
    overdue: bool = False            # found missing by time alone (nothing after it yet)
    resent: np.ndarray | None = None  # (C,) bool: channel filled by a resend


@dataclass
class RecoveryCounters:
    per_channel: list[dict[str, int]] = field(default_factory=list)
    requests_sent: int = 0
    ranges_requested: int = 0
    misses: int = 0                  # samples the board said it no longer holds
    misaligned: int = 0              # frames not on slot boundaries (dropped)
    implausible: int = 0             # frames far ahead of the stream (an older stream's stragglers)
    srtt_us: float = 0.0
    max_hold_us: float = 0.0         # the longest a missing frame held the samples after it
    # why frames were given up (what limits a link that loses samples): RESEND_MISS / no retransmission,
    # older than the board's history, or still missing after hold_ns (a slow link, or a host not scheduled)
    gave_up_miss: int = 0
    gave_up_history: int = 0
    gave_up_hold: int = 0


class Recovery:
    def __init__(self, n_channels: int, block_samples: int, sample_period_us: int, *,
                 history_samples: int = 0, rto_min_ns: int = 3_000_000, hold_ns: int = 25_000_000,
                 overdue_ns: int = 2_000_000, overdue_tries: int = 2) -> None:
        if n_channels < 1 or block_samples < 1 or sample_period_us < 1:
            raise ValueError("Recovery needs >= 1 channel, block and sample period")
        self.c = n_channels
        self.block = block_samples
        self.block_ns = block_samples * sample_period_us * 1000
        self.history = history_samples      # 0: the board cannot resend: a gap is given up at once
        self.rto_min_ns = rto_min_ns
        self.hold_ns = hold_ns
        self.overdue_ns = overdue_ns
        self.overdue_tries = overdue_tries
        # a first frame this far (2 s) past the stream's start is an older stream's straggler
        self._max_ahead = 2_000_000 // max(1, sample_period_us * block_samples)
        self._hist_slots = -(-history_samples // block_samples) if history_samples else 0
        self.counters = RecoveryCounters([dict.fromkeys(COUNTER_NAMES, 0) for _ in range(n_channels)])
        self._srtt_ns = 0.0
        self._rttvar_ns = 0.0
        self.reset(0)

    @property
    def retransmit(self) -> bool:
        return self.history > 0

    def reset(self, start_seq: int | None = 0) -> None:
        """A new stream: seq restarts at start_seq (None: at the first frame that arrives)."""
        self._slots: dict[int, _Slot] = {}
        self._given_up: set[int] = set()
        self._flush_before = -1            # slots below this that are absent were given up in bulk
        self._got_any = False
        self._next: int | None = None if start_seq is None else start_seq // self.block
        self._hi = -1 if self._next is None else self._next - 1    # highest slot with data
        self._hi_ns = 0

    def rto_ns(self) -> int:
        """Klipper's / TCP's RTO, floored at rto_min and capped at a quarter of the hold (at least four
        tries before a frame is given up, however slow the link has looked: a resend too many is cheap)."""
        if self._srtt_ns == 0.0:
            return self.rto_min_ns
        rto = max(self.rto_min_ns, round(self._srtt_ns + 4.0 * self._rttvar_ns))
        return min(rto, max(self.rto_min_ns, self.hold_ns // 4))

    # ------------------------------------------------------------------ frames in
    def add(self, frame: SampleFrame, now_ns: int) -> bool:
        """Take one frame; True if it is the newest the stream has produced (use it for the clock)."""
        resent = frame.resent
        s = frame.samples
        n = s.shape[1]
        first = frame.first_seq
        b = self.block
        if first % b or n % b:
            self.counters.misaligned += 1
            return False
        if self._next is None:
            self._next = first // b
            self._hi = self._next - 1
        if not self._got_any and first // b > self._next + self._max_ahead:
            # nothing of this stream yet, and far beyond its start: a straggler of an older stream
            self.counters.implausible += 1
            return False
        if self._hist_slots and first // b - self._hi > self._hist_slots + 1:
            self._jump(first // b - self._hist_slots)
        self._got_any = True
        newest = False
        chans = list(frame.channels)
        for k in range(n // b):
            slot = first // b + k
            part = s[:, k * b:(k + 1) * b]
            if slot < self._next:
                key = "duplicate_samples" if not self._was_given_up(slot) else "late_samples"
                for ch in chans:
                    self.counters.per_channel[ch][key] += b
                continue
            st = self._slots.get(slot)
            if st is None:
                st = _Slot(np.zeros((self.c, b), dtype=SAMPLE_DTYPE), np.zeros(self.c, dtype=bool))
                self._slots[slot] = st
            for row, ch in enumerate(chans):
                if ch >= self.c:
                    continue
                if st.have[ch]:
                    self.counters.per_channel[ch]["duplicate_samples"] += b
                    continue
                st.data[ch] = part[row]
                st.have[ch] = True
                if resent:
                    if st.resent is None:
                        st.resent = np.zeros(self.c, dtype=bool)
                    st.resent[ch] = True
            if st.req_ns and st.have.all():
                rtt = now_ns - st.req_ns
                if self._srtt_ns == 0.0:
                    self._srtt_ns, self._rttvar_ns = float(rtt), rtt / 2.0
                else:
                    self._rttvar_ns = 0.75 * self._rttvar_ns + 0.25 * abs(self._srtt_ns - rtt)
                    self._srtt_ns = 0.875 * self._srtt_ns + 0.125 * rtt
                self.counters.srtt_us = self._srtt_ns / 1000.0
            if slot > self._hi:
                # a gap: every slot between the newest and this one is missing now
                for g in range(self._hi + 1, slot):
                    self._mark(g, now_ns)
                self._hi, self._hi_ns = slot, now_ns
                newest = True
            elif slot == self._hi:
                self._hi_ns = now_ns
        # an older slot still incomplete once a later one arrived: a channel frame went missing (CAN FD)
        for slot in range(self._next, self._hi):
            st = self._slots.get(slot)
            if st is not None and not st.have.all() and not st.missing_ns:
                self._mark(slot, now_ns)
            elif st is not None and st.overdue:
                # asked for by time alone (maybe before the board had sent it), now confirmed lost by a
                # later slot: the hold starts over from here, the requests go on at the RTO
                st.overdue, st.missing_ns = False, now_ns
                st.tries = min(st.tries, 0)   # a RESEND_MISS meanwhile stands
        return newest

    def _jump(self, new_next: int) -> None:
        """The stream resumed after an outage longer than the board's history: what is older than that
        can never come. Give it up in bulk (complete frames before it still go on, in order)."""
        b = self.block
        absent = sum(1 for slot in range(max(self._next, self._hi + 1), new_next) if slot not in self._slots)
        for pc in self.counters.per_channel:
            pc["frames_lost"] += absent
            pc["frames_unrecovered"] += absent
            pc["samples_unrecovered"] += absent * b
        for slot in [s for s, st in self._slots.items() if s < new_next and not st.have.all()]:
            self._give_up(slot, self._slots[slot])
        self._flush_before = new_next
        self._hi = max(self._hi, new_next - 1)

    def _was_given_up(self, slot: int) -> bool:
        return slot in self._given_up

    def _mark(self, slot: int, now_ns: int, overdue: bool = False) -> None:
        st = self._slots.get(slot)
        if st is None:
            st = _Slot(np.zeros((self.c, self.block), dtype=SAMPLE_DTYPE), np.zeros(self.c, dtype=bool))
            self._slots[slot] = st
        if st.missing_ns:
            return
        st.missing_ns = now_ns
        st.overdue = overdue
        st.missing_mask = int(sum(1 << c for c in range(self.c) if not st.have[c]))

    def unwrap_seq(self, seq16: int) -> int:
        """A 16-bit seq from the board (RESEND_MISS) as the stream's seq nearest the newest frame."""
        ref = (self._hi + 1) * self.block if self._next is not None else 0
        return ref + ((((seq16 - ref) & 0xFFFF) + 0x8000) & 0xFFFF) - 0x8000

    def miss(self, first_seq: int, count: int) -> None:
        """RESEND_MISS: the board no longer holds [first_seq, first_seq + count): give those slots up."""
        self.counters.misses += count
        for slot in range(first_seq // self.block, -(-(first_seq + count) // self.block)):
            st = self._slots.get(slot)
            if st is not None and not st.have.all():
                st.tries = -1   # given up at the next ready()

    # ------------------------------------------------------------------ out
    def ready(self, now_ns: int, backlog: bool = False) -> list[np.ndarray]:
        """The samples that can go on now, in order: (C, n) arrays.

        backlog: the receive path has more data waiting (its last read came back full), e.g. after the
        host was not scheduled for a while. The resend a missing frame waits for may be in it: its hold
        then runs to BACKLOG_HOLD_FACTOR × hold_ns before the frame is given up (a host that was away for
        100 ms found its fills still unread and gave them up: the limit of `smad bench link
        --corrupt-pct 1` at normal priority on a loaded machine)."""
        if self._next is None:
            return []
        out: list[np.ndarray] = []
        run: list[np.ndarray] = []
        newest_seq = (self._hi + 1) * self.block
        while self._next <= self._hi:
            slot = self._next
            st = self._slots.get(slot)
            if st is not None and st.have.all():
                del self._slots[slot]
                if st.missing_ns and slot < self._hi:
                    self.counters.max_hold_us = max(self.counters.max_hold_us, (now_ns - st.missing_ns) / 1000.0)
                self._count_filled(st)
                run.append(st.data)
                self._next += 1
                continue
            if st is None and slot < self._flush_before:
                self._next += 1  # given up in bulk (an outage longer than the history)
                continue
            if st is None:       # cannot happen (every slot up to hi is marked), but never stall on it
                self._mark(slot, now_ns)
                st = self._slots[slot]
            if not st.missing_ns:
                break            # the newest slot, its other channels' frames still on their way
            too_old = self.history and newest_seq - slot * self.block > self.history
            if (not self.retransmit or st.tries < 0 or too_old
                    or now_ns - st.missing_ns >= (self.hold_ns * BACKLOG_HOLD_FACTOR if backlog else self.hold_ns)):
                self.counters.max_hold_us = max(self.counters.max_hold_us, (now_ns - st.missing_ns) / 1000.0)
                if not self.retransmit or st.tries < 0:
                    self.counters.gave_up_miss += 1
                elif too_old:
                    self.counters.gave_up_history += 1
                else:
                    self.counters.gave_up_hold += 1
                self._give_up(slot, st)
                if run:
                    out.append(np.concatenate(run, axis=1) if len(run) > 1 else run[0])
                    run = []
                self._next += 1
                continue
            break   # hold what comes after it
        if run:
            out.append(np.concatenate(run, axis=1) if len(run) > 1 else run[0])
        return out

    def _count_filled(self, st: _Slot) -> None:
        if st.resent is None:
            return
        b = self.block
        for ch in np.flatnonzero(st.resent):
            pc = self.counters.per_channel[int(ch)]
            pc["frames_lost"] += 1
            pc["frames_recovered"] += 1
            pc["samples_recovered"] += b

    def _give_up(self, slot: int, st: _Slot) -> None:
        del self._slots[slot]
        self._given_up.add(slot)
        if len(self._given_up) > 4096:
            self._given_up = {s for s in self._given_up if s > slot - 2048}
        b = self.block
        for ch in range(self.c):
            pc = self.counters.per_channel[ch]
            if not st.have[ch]:
                pc["frames_lost"] += 1
                pc["frames_unrecovered"] += 1
                pc["samples_unrecovered"] += b
            else:
                # it arrived, but a partner channel's frame of the same samples did not: not delivered
                pc["samples_unrecovered"] += b
                if st.resent is not None and st.resent[ch]:
                    pc["frames_lost"] += 1
                    pc["frames_recovered"] += 1
                    pc["samples_recovered"] += b

    def requests(self, now_ns: int, max_ranges: int = 8) -> list[tuple[int, int, int]]:
        """RESEND_REQs due now: (first_seq, count, channel_mask), consecutive slots with the same missing
        channels merged; at most max_ranges of them (the rest stay due for the next call)."""
        if not self.retransmit or self._next is None:
            return []
        # nothing after the newest frame for longer than a frame should take: ask for the next one
        if self._hi_ns and now_ns - self._hi_ns > self.block_ns + self.overdue_ns:
            nxt = self._slots.get(self._hi + 1)
            if nxt is None or not nxt.missing_ns:
                self._mark(self._hi + 1, now_ns, overdue=True)
        rto = self.rto_ns()
        out: list[tuple[int, int, int]] = []
        for slot in sorted(self._slots):
            st = self._slots[slot]
            if not st.missing_ns or st.tries < 0 or st.have.all():
                continue
            if st.overdue and st.tries >= self.overdue_tries:
                continue
            if st.req_ns and now_ns - st.req_ns < rto:
                continue
            mask = int(sum(1 << c for c in range(self.c) if not st.have[c]))
            first = slot * self.block
            if out and out[-1][2] == mask and out[-1][0] + out[-1][1] == first \
                    and out[-1][1] + self.block <= 0xFFFF:
                f, cnt, m = out[-1]
                out[-1] = (f, cnt + self.block, m)
            elif len(out) >= max_ranges:
                break
            else:
                out.append((first, self.block, mask))
            st.req_ns, st.tries = now_ns, st.tries + 1
        if out:
            self.counters.requests_sent += 1
            self.counters.ranges_requested += len(out)
        return out

    def next_deadline_ns(self) -> int | None:
        """The soonest time requests() or ready() may have something new to do without a frame arriving
        (None: nothing is due until a frame arrives)."""
        if self._next is None or not self.retransmit:
            return None
        times: list[int] = []
        nxt = self._slots.get(self._hi + 1)
        if self._hi_ns and (nxt is None or not nxt.missing_ns):
            times.append(self._hi_ns + self.block_ns + self.overdue_ns + 1)
        rto = self.rto_ns()
        for slot, st in self._slots.items():
            if not st.missing_ns or st.tries < 0 or st.have.all():
                continue
            if slot < self._hi:
                times.append(st.missing_ns + self.hold_ns)   # a give-up only matters with data after it
            if not (st.overdue and st.tries >= self.overdue_tries):
                times.append(st.req_ns + rto if st.req_ns else st.missing_ns)
        return min(times) if times else None

    @property
    def held_samples(self) -> int:
        """Samples that arrived and wait behind a missing frame (per channel)."""
        return self.block * sum(1 for slot, st in self._slots.items() if st.have.all())

    @property
    def newest_seq(self) -> int:
        """The last seq of the newest frame of this stream that arrived (-1: none yet)."""
        if self._next is None or not self._got_any:
            return -1
        return (self._hi + 1) * self.block - 1

    @property
    def waiting_for(self) -> int:
        """The seq the in-order delivery waits for (-1: none)."""
        return -1 if self._next is None else self._next * self.block

    @property
    def outstanding(self) -> int:
        """Missing slots not yet filled or given up."""
        return sum(1 for st in self._slots.values() if st.missing_ns and not st.have.all())

    def channel_counters(self) -> list[dict[str, int]]:
        return [dict(pc) for pc in self.counters.per_channel]

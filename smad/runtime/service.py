"""The daemon's runtime: board + acquisition thread + control loop + supervisors, as a DaemonCore.

Owns the wires. The API server calls status()/command() from its worker thread; commands that
change a controller's state are applied by the control thread at the next period (<= 40 ms),
so the answer says what really happened. Every command, transition and fault is logged and
recorded. stop() leaves the wires safe first (board fail-safe, duty 0), then closes files.

Channels (issue 14): a command's args may carry `channel`, an int from 1, a list of them, or "all".
A one-channel daemon without it behaves as it always did; a multi-channel daemon asks which. A command
to several channels is applied to all of them in the same period, and refused whole (nothing done)
when any of them would refuse it. status() keeps channel 1's fields at the top and lists every
channel under `channels`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smad import __version__
from smad.board.base import Board, BoardError
from smad.config import as_config, bounds
from smad.control.base import ESTIMATES_VALID_IN, Controller
from smad.loop.group import PAIR_SIDES, ChannelGroup, GroupOutcome
from smad.loop.pipeline import (
    DUTY_HOLD,
    FAULT_CLEAR,
    LINK_WINDOW_S,
    CommandResult,
    ControlPipeline,
    HoldCommand,
    PeriodOutcome,
)
from smad.loop.results import BAD_VALUE, WRONG_STATE, CommandError, parse_channels
from smad.realtime import apply_process_settings, freeze_heap
from smad.runtime.acquisition import Acquisition, SampleRing
from smad.runtime.control_loop import ControlLoop, LoopTiming

COMMAND_TIMEOUT_S = 2.0
BOARD_KEYS = frozenset({"environment.chamber.setpoint_c"})   # live parameters of the board, not of a channel


def _num(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _held_power_w(record: Any) -> float:
    r, v = record.resistance_ohm, record.supply_v
    return record.duty_applied * v * v / r if r > 0.0 and v > 0.0 else math.nan


class Runtime:
    def __init__(
        self,
        cfg: Mapping[str, Any],
        board: Board,
        controller: Controller | Sequence[Controller],
        *,
        log: Any = None,
        notifier: Any = None,
        recorder_factory: Callable[[str | None], Any] | None = None,
    ) -> None:
        cfg = as_config(cfg)
        self.cfg = cfg
        self.board = board
        self.channel_count = c_count = cfg.channel_count
        self.controllers = _controllers(cfg, controller)
        self.controller = self.controllers[0]
        self.log = log
        self.notifier = notifier
        self.recorder_factory = recorder_factory
        self.recorder: Any = None
        self.server: Any = None
        self.group = ChannelGroup(
            [ControlPipeline(cfg.channel(c), ctl, channel=c + 1) for c, ctl in enumerate(self.controllers)],
            cfg.groups, cfg.channel_names,
        )
        self.group.share_processors([(cfg.channel(c).processing, cfg.channel(c).chain) for c in range(c_count)])
        self.pipeline = self.group.pipelines[0]      # channel 1's (one-channel callers)
        rates = cfg["rates"]
        ring = SampleRing(round(cfg["runtime"]["ring_seconds"] * rates["sample_hz"]), c_count)
        self.acq = Acquisition(board, ring, on_batch=self._on_batch)
        self.acq.rt_priority = cfg["runtime"]["rt_priority"]
        self.loop = ControlLoop(cfg, board, self.acq, self.group, on_period=self._on_period)
        self._state: dict[str, Any] = {"state": "STARTING", "controller": self.controller.name}
        self._state_lock = threading.Lock()
        self._ready = False
        self.stopped = threading.Event()
        self.shutdown_requested = threading.Event()
        self.process_settings: dict[str, str] = {}
        self.started_wall = time.time()
        self.board_info: Any = None
        self._stopping = False
        self._duty_sent = 0.0                       # the duty sent for the period being measured now (channel 1)
        self._duty_sent_by = [0.0] * c_count        # ... of every channel
        self._zero_counters: dict[str, int] = {}    # board counters at the last zero-duty period
        self._zero_seen: tuple[int, list[str]] = (-1, [])   # (period, counters that grew): once per period
        # "period ran at 0" is logged at most once a LINK_WINDOW_S per channel (a lossy link makes one every
        # few seconds); the periods in between are counted into the next warning, and each is in the recording
        self._zero_warned_t_s = [-math.inf] * c_count
        self._zero_quiet: list[dict[str, int]] = [{} for _ in range(c_count)]

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if not self.process_settings:  # `smad run` applies them before any thread exists
            self.process_settings = apply_process_settings(self.cfg["runtime"])
        self.board_info = self.board.open()
        board_channels = getattr(self.board_info, "channels", 1)
        if board_channels != self.channel_count:
            self.board.close()
            raise BoardError(f"{self.board_info.name}: the board drives {board_channels} channel(s), the config lists "
                             f"{self.channel_count} (the `channels` list): they must match")
        # before the stream starts: its gc.collect() holds the GIL for tens of ms, which must not fall
        # into the first periods (a serial/CAN board's samples already flow when start() returns)
        freeze_heap(self.cfg["runtime"])
        epoch_ns = self.board.start()
        self.acq.start()
        self.loop.start(epoch_ns)
        self._log("info", "runtime started", board=self.board_info.name,
                  controller=self.controller.name, settings=self.process_settings)

    def stop(self, reason: str = "stop") -> None:
        if self._stopping:
            return
        self._stopping = True
        # safe first: the PWM goes to 0 before anything else is torn down
        try:
            self.loop.note_host_failsafe()
            self.board.failsafe(f"daemon {reason}")
        except Exception as exc:
            self._log("error", "board fail-safe on stop failed", error=repr(exc))
        self.loop.stop()
        board_status = self.board.status()
        if self.recorder is not None:
            self.recorder.add_event("stop", {
                "reason": reason, "board_failsafe": board_status.failsafe,
                "board_failsafe_reason": board_status.failsafe_reason,
                "last_duty_sent": float(self.loop.last_outcome.duties[0]) if self.loop.last_outcome else 0.0,
            }, channel=None)   # board-wide: the recording's /board group
        try:
            self.board.close()
        finally:
            self.acq.stop()
            self._stop_recording()
            if self.notifier is not None:
                self.notifier.stopping(reason)
            self._log("info", "runtime stopped", reason=reason)
            self.stopped.set()

    # ------------------------------------------------------------------ control-thread callbacks
    def _on_batch(self, batch: np.ndarray) -> None:
        rec = self.recorder
        if rec is not None:
            rec.add_samples(batch)      # (C, n): row c goes to the recording's /channel{c+1}/samples

    def _channel_state(self, c: int, outcome: PeriodOutcome) -> dict[str, Any]:
        """Channel c's line of the 25 Hz state (the top-level fields are channel 1's)."""
        pipeline = self.group.pipelines[c]
        record = outcome.record
        fault = pipeline.fault
        obs = outcome.observables
        hold, last_hold = pipeline.hold, pipeline.last_hold
        primed = outcome.state in ESTIMATES_VALID_IN
        return {
            "state": outcome.state.value,
            "controller": self.controllers[c].name,
            "period_index": record.period_index,
            "t_s": record.t_s,
            "tamb_c": record.tamb_c,
            "resistance_ohm": record.resistance_ohm,
            "supply_v": record.supply_v,
            "t_est_c": obs.get("t_est_c", math.nan),
            "t_ref_c": obs.get("t_ref_c", math.nan),
            # the primed wire's estimates mean something only while the controller holds or actuates it
            # (after a wire break they would freeze at their last, now false, values)
            "t_peak_c": obs.get("t_peak_c", math.nan) if primed else math.nan,
            "stress_est_mpa": obs.get("stress_est_mpa", math.nan) if primed else math.nan,
            "duty": outcome.duty,
            "duty_applied": record.duty_applied,
            # during a duty-hold the controller (IDLE) plans no power: show what the wire gets
            "power_w": obs.get("power_w", math.nan) if hold is None else _held_power_w(record),
            "displacement_mm": record.displacement_mm,
            "fault": None if fault is None else f"{fault.name}: {fault.reason}",
            "governor_active": outcome.governor_active,
            # the open-loop override of duty-hold, if one runs (the state stays IDLE meanwhile)
            "hold": None if hold is None else hold.info(record.t_s + pipeline.period_s),
            "last_hold": None if last_hold is None else last_hold.info(),
        }

    def _on_period(self, group_outcome: GroupOutcome, timing: LoopTiming) -> None:
        outcomes = group_outcome.outcomes
        lines = [self._channel_state(c, o) for c, o in enumerate(outcomes)]
        state = dict(lines[0])
        state.update({
            "recording": None if self.recorder is None else str(self.recorder.path),
            "loop": {
                "periods": timing.periods,
                "overruns": timing.missed_periods,
                "late_windows": timing.late_windows,
                "samples_lost": self.acq.stats.lost,
                "lateness_us": round(float(timing.lateness_us[(timing.periods - 1) % len(timing.lateness_us)]), 1),
                "compute_us": round(float(timing.compute_us[(timing.periods - 1) % len(timing.compute_us)]), 1),
            },
            "channels": [{
                "channel": c + 1, "name": self.group.names[c],
                # the contract's names for the two every table shows (issue 14)
                "temp_est_c": line["t_est_c"], "r_ohm": line["resistance_ohm"],
                **line,
            } for c, line in enumerate(lines)],
        })
        with self._state_lock:
            self._state = state
        if self.server is not None:
            self.server.publish(dict(state))
        rec = self.recorder
        multi = self.channel_count > 1
        for c, outcome in enumerate(outcomes):
            self._record_channel(c, outcome, rec, multi)
        if self.notifier is not None:
            record = outcomes[0].record
            if not self._ready and not group_outcome.new_faults and record.samples_total > 0:
                self._ready = True
                names = ", ".join(sorted({c.name for c in self.controllers}))
                what = "" if not multi else f" ({self.channel_count} channels)"
                self.notifier.ready(f"controlling: {names} on {self.board_info.name}{what}")
            self.notifier.watchdog()

    def _record_channel(self, c: int, outcome: PeriodOutcome, rec: Any, multi: bool) -> None:
        """Log and record one channel's period: its transitions, results, events and faults. A
        multi-channel daemon tags every line with the channel (from 1)."""
        record = outcome.record
        tag: dict[str, Any] = {"channel": c + 1} if multi else {}
        if rec is not None:
            rec.add_period(record, outcome.duty, outcome.state, outcome.observables, channel=c)
        for tr in outcome.transitions:
            info = {"from": tr.from_state.value, "to": tr.to_state.value, "reason": tr.reason,
                    "values": tr.values, "period_index": tr.period_index, **tag}
            self._log("info", "transition", t_s=tr.t_s, **info)
            if rec is not None:
                rec.add_event("transition", info, tr.t_s, channel=c)
        for res in outcome.results:
            self._log("info" if res.ok else "warning", "command result", command=res.command,
                      ok=res.ok, message=res.message, period_index=res.period_index, **tag)
        for ev in outcome.events:
            self._log("info", ev.kind, t_s=ev.t_s, **ev.data, **tag)
            if rec is not None:
                rec.add_event(ev.kind, {**ev.data, **tag}, ev.t_s, channel=c)
        zero = self._explain_zero_period(record, c)
        if zero is not None:
            quiet = self._zero_quiet[c]
            for why in zero["reasons"]:
                quiet[why] = quiet.get(why, 0) + 1
            quiet[""] = quiet.get("", 0) + 1
            if record.t_s - self._zero_warned_t_s[c] >= LINK_WINDOW_S:
                since = {"periods_at_0_since_last_warning": quiet.pop(""), "reasons_since_last_warning": dict(quiet)}
                quiet.clear()
                self._zero_warned_t_s[c] = record.t_s
                self._log("warning", "period ran at 0", t_s=record.t_s, **zero, **since, **tag)
            if rec is not None:
                rec.add_event("zero-period", {**zero, **tag}, record.t_s, channel=c)
        self._duty_sent_by[c] = outcome.duty
        if c == 0:
            self._duty_sent = outcome.duty
        if outcome.new_fault is not None:
            f = outcome.new_fault
            info = {"name": f.name, "reason": f.reason, "values": f.values, "clears_by": f.clear_hint, **tag}
            self._log("error", "fault", t_s=record.t_s, **info)
            if rec is not None:
                rec.add_event("fault", info, record.t_s, channel=c)

    def _explain_zero_period(self, record: Any, channel: int = 0) -> dict[str, Any] | None:
        """Why a period for which a duty was sent shows none in its window: the duty reached the board too late
        (or not at all), or the window's samples did not arrive by the cut-off. None when nothing is amiss."""
        duty_sent = self._duty_sent if channel == 0 else self._duty_sent_by[channel]
        if duty_sent <= 0.0 or record.duty_applied > 0.0:
            return None
        k, grew = self._zero_seen
        if k != record.period_index or channel == 0:    # the board's counters, compared once a period
            counters = dict(self.board.status().counters)
            grew = sorted(n for n in ("late_duty", "stale_duty") if counters.get(n, 0) > self._zero_counters.get(n, 0))
            self._zero_counters = counters
            self._zero_seen = (record.period_index, grew)
        reasons = [{"late_duty": "the duty for this period reached the board after it started (run at 0, by protocol)",
                    "stale_duty": "no duty for this period reached the board"}[n] for n in grew]
        if record.samples_total < self.loop.cutoff:
            reasons.append(f"{self.loop.cutoff - record.samples_total} of the window's {self.loop.cutoff} samples "
                           "had not arrived by the cut-off")
        return {"period_index": record.period_index, "duty_sent": duty_sent,
                "samples_in_window": record.samples_total, "reasons": reasons or ["unexplained"]}

    # ------------------------------------------------------------------ DaemonCore
    def _fault_detail(self, c: int) -> dict[str, Any] | None:
        pipeline = self.group.pipelines[c]
        fault = pipeline.fault
        if fault is None:
            return None
        then = "fault-clear returns to IDLE; arm to heat again"
        origin = self.group.origin(c)
        if origin is not None:
            then = (f"fault-clear {self.group.label(origin)} (or the whole group at once) returns to IDLE; "
                    "arm to heat again")
        return {"name": fault.name, "reason": fault.reason, "values": fault.values,
                "detected_at_s": pipeline.fault_t_s, "clears_by": fault.clear_hint, "then": then}

    def status(self) -> dict[str, Any]:
        with self._state_lock:
            state = dict(self._state)
        board_status = self.board.status()
        state.update({
            "version": __version__,
            "board": None if self.board_info is None else self.board_info.name,
            "board_failsafe": board_status.failsafe,
            "board_failsafe_reason": board_status.failsafe_reason,
            "board_counters": board_status.counters,
            "fault_detail": self._fault_detail(0),
            "acquisition": {
                "samples": self.acq.stats.samples, "lost": self.acq.stats.lost,
                "batches": self.acq.stats.batches, "max_batch": self.acq.stats.max_batch,
            },
            "loop_summary": self.loop.timing.summary(),
            "process_settings": self.process_settings,
            "uptime_s": round(time.time() - self.started_wall, 1),
            "groups": [[c + 1 for c in g] for g in self.group.groups],
        })
        lines = state.get("channels")
        per_channel_counters = list(board_status.channel_counters)
        channels = []
        for c in range(self.channel_count):
            line = dict(lines[c]) if lines else {"channel": c + 1, "name": self.group.names[c], "state": "STARTING",
                                                  "controller": self.controllers[c].name}
            pipeline = self.group.pipelines[c]
            line.update({
                "group": [g + 1 for g in self.group.group_of(c)],
                "fault_detail": self._fault_detail(c),
                "counters": {"faults_total": pipeline.faults_total,
                             **(per_channel_counters[c] if c < len(per_channel_counters) else {})},
                # what lost samples cost the measurement (degraded and unmeasured periods, issue 19)
                "measurement": pipeline.counters(),
            })
            channels.append({k: _num(v) for k, v in line.items()})
        state["channels"] = channels
        state["measurement"] = channels[0]["measurement"]
        # the live recorder, not the last period's copy: a client that has just had record-stop answered
        # must not read the old path for up to a period and stop it twice
        state["recording"] = None if self.recorder is None else str(self.recorder.path)
        if self.recorder is not None:
            state["recording_stats"] = self.recorder.stats()
        return {k: _num(v) for k, v in state.items()}

    # ------------------------------------------------------------------ commands
    def _channels(self, name: str, args: Mapping[str, Any]) -> tuple[list[int], bool]:
        """The channel indices a command addresses, and whether it named them; BAD_VALUE if it must and
        did not, or named one that does not exist."""
        count = self.channel_count
        raw = args.get("channel")
        if raw is None:
            if count == 1:
                return [0], False
            raise CommandError(BAD_VALUE, f"{name}: this daemon drives {count} channels: say which with --channel N, "
                                          "a list 1,2, or all")
        return parse_channels(raw, count, self.group.names, name), True

    def command(self, name: str, args: dict[str, Any]) -> dict[str, Any]:
        # the API server logs every request (with the peer's uid/pid and the outcome)
        if name == "actuate" and args.get("to") is not None:
            return self._toggle(args, to=args["to"])
        if name in ("arm", "actuate", "release", "fault-clear"):
            return self._control_command(name, *self._channels(name, args))
        if name == "toggle":
            return self._toggle(args)
        if name == DUTY_HOLD:
            return self._duty_hold(args["duty"], args["seconds"], *self._channels(name, args))
        if name == "set":
            return self._set(args["key"], args["value"], args)
        if args.get("channel") is not None:
            raise CommandError(BAD_VALUE, f"{name} is the board's, not a channel's: drop --channel")
        if name == "record-start":
            return self._start_recording(args.get("label"))
        if name == "record-stop":
            path = self._stop_recording()
            if path is None:
                raise CommandError(WRONG_STATE, "record-stop refused: not recording")
            return {"path": path}
        if name == "shutdown":
            self.shutdown_requested.set()
            return {"stopping": True}
        raise CommandError(BAD_VALUE, f"{name}: not implemented by this runtime")

    def _submit(self, command: str | HoldCommand, channels: list[int], explicit: bool) -> list[CommandResult]:
        name = command if isinstance(command, str) else command.name
        if explicit:
            fut_many = self.loop.submit_channels(command, channels)
            try:
                return fut_many.result(timeout=COMMAND_TIMEOUT_S)
            except TimeoutError:
                raise CommandError(WRONG_STATE, f"{name}: no answer from the control loop in time") from None
        fut = self.loop.submit(command, channels[0])
        try:
            return [fut.result(timeout=COMMAND_TIMEOUT_S)]
        except TimeoutError:
            raise CommandError(WRONG_STATE, f"{name}: no answer from the control loop in time") from None

    def _refuse_if_any(self, name: str, refusals: list[tuple[int, str]], channels: list[int], code: str) -> None:
        if not refusals:
            return
        if len(channels) == 1:
            raise CommandError(code, refusals[0][1])
        why = "; ".join(f"{self.group.label(c)}: {r}" for c, r in refusals)
        raise CommandError(code, f"{name} refused on {len(refusals)} of {len(channels)} channels, so on none: {why}")

    def _answer(self, name: str, channels: list[int], explicit: bool, results: list[CommandResult],
                extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
        failed = [(c, r) for c, r in zip(channels, results, strict=True) if not r.ok]
        if failed:
            code = failed[0][1].code or WRONG_STATE
            if len(channels) == 1:
                raise CommandError(code, failed[0][1].message)
            done = [self.group.label(c) for c, r in zip(channels, results, strict=True) if r.ok]
            why = "; ".join(f"{self.group.label(c)}: {r.message}" for c, r in failed)
            raise CommandError(code, f"{name}: {why}" + (f" ({', '.join(done)} accepted it)" if done else ""))
        first = results[0]
        out: dict[str, Any] = {"accepted": True, "message": first.message, "period_index": first.period_index,
                               "state": self.group.pipelines[channels[0]].state.value, **(extra or {})}
        if explicit:
            out["channel"] = channels[0] + 1
            out["channels"] = [{"channel": c + 1, "name": self.group.names[c], "message": r.message,
                                "period_index": r.period_index, "state": self.group.pipelines[c].state.value,
                                **({"hold": r.data} if r.data else {})}
                               for c, r in zip(channels, results, strict=True)]
        return out

    def _control_command(self, name: str, channels: list[int], explicit: bool) -> dict[str, Any]:
        if not self.loop.alive:
            raise CommandError(WRONG_STATE, f"{name} refused: the control loop is not running")
        if name == FAULT_CLEAR and len(channels) > 1:
            # fault-clear of several channels clears those that are faulted
            faulted = [c for c in channels if self.group.pipelines[c].fault is not None]
            if not faulted:
                raise CommandError(WRONG_STATE, "fault-clear refused: none of these channels has a fault")
            channels = faulted
        # answer obvious refusals at once; the loop re-checks when it applies the command
        refusals = [(c, r) for c in channels if (r := self.group.refusal(c, name)) is not None]
        self._refuse_if_any(name, refusals, channels, WRONG_STATE)
        return self._answer(name, channels, explicit, self._submit(name, channels, explicit))

    def _pair(self, what: str, args: Mapping[str, Any]) -> list[int]:
        """The pair a toggle or `actuate --to` addresses: channels 1,2 by default, or --channel a,b."""
        if args.get("channel") is None:
            if self.channel_count != 2:
                raise CommandError(BAD_VALUE, f"{what}: this daemon drives {self.channel_count} channel(s); "
                                              "it needs a pair: say which with --channel A,B")
            return [0, 1]
        pair = parse_channels(args["channel"], self.channel_count, self.group.names, what)
        if len(pair) != 2:
            raise CommandError(BAD_VALUE, f"{what}: a pair is two channels, got {len(pair)}")
        return pair

    def _toggle(self, args: Mapping[str, Any], to: Any = None) -> dict[str, Any]:
        """An antagonistic pair's toggle (docs/two-way.md): ACTUATE on the wire that is not contracted and
        RELEASE on the one that is (in ACTUATE), queued together so they land in the same period; the
        first toggle contracts the pair's first wire. The pair is channels 1,2 by default, or --channel a,b.
        `to` ("A" or "B": `actuate --to`): contract that side of the pair, a toggle only if it is not
        contracted already (then nothing changes and the answer says so)."""
        what = "toggle" if to is None else f"actuate --to {to}"
        side: int | None = None
        if to is not None:
            if not isinstance(to, str) or to.upper() not in PAIR_SIDES:
                raise CommandError(BAD_VALUE, f"actuate: --to {to!r:.20} is not a side of a pair: "
                                              f"{' or '.join(PAIR_SIDES)} (wire A is the pair's first channel)")
            side = PAIR_SIDES.index(to.upper())
            coupling = self.cfg["mechanics"]["coupling"]
            if coupling != "pair":
                raise CommandError(BAD_VALUE, f"{what}: --to names a side of an antagonistic pair, and this "
                                              f"daemon's channels are not one (mechanics.coupling: {coupling}); "
                                              "use actuate --channel N, or run config/pair.yaml")
        pair = self._pair(what, args)
        if not self.loop.alive:
            raise CommandError(WRONG_STATE, f"{what} refused: the control loop is not running")
        states = [self.group.pipelines[c].state.value for c in pair]
        contracted = [c for c, st in zip(pair, states, strict=True) if st == "ACTUATE"]
        if len(contracted) == 2:
            raise CommandError(WRONG_STATE, f"{what} refused: both wires of the pair are contracted (ACTUATE); "
                                            "release one first")
        if side is not None and contracted == [pair[side]]:
            label = self.group.label(pair[side])
            return {"accepted": True, "contracting": None, "releasing": None, "period_index": None,
                    "message": f"{what}: already there ({label} is contracted); nothing changed"}
        to_contract = (pair[side] if side is not None else
                       pair[0] if not contracted else next(c for c in pair if c != contracted[0]))
        refusal = self.group.refusal(to_contract, "actuate")
        if refusal is not None:
            raise CommandError(WRONG_STATE, f"{what} refused: {self.group.label(to_contract)}: {refusal}")
        futures = [(to_contract, self.loop.submit("actuate", to_contract))]
        futures += [(c, self.loop.submit("release", c)) for c in contracted]
        try:
            results = [(c, f.result(timeout=COMMAND_TIMEOUT_S)) for c, f in futures]
        except TimeoutError:
            raise CommandError(WRONG_STATE, f"{what}: no answer from the control loop in time") from None
        failed = [(c, r) for c, r in results if not r.ok]
        if failed:
            why = "; ".join(f"{self.group.label(c)}: {r.message}" for c, r in failed)
            raise CommandError(failed[0][1].code or WRONG_STATE, f"{what}: {why}")
        return {"accepted": True, "contracting": to_contract + 1,
                "releasing": contracted[0] + 1 if contracted else None,
                "period_index": results[0][1].period_index,
                "message": f"{what}: {self.group.label(to_contract)} contracts"
                           + (f", {self.group.label(contracted[0])} releases" if contracted else "")}

    def _duty_hold(self, duty: Any, seconds: Any, channels: list[int], explicit: bool) -> dict[str, Any]:
        for key, value in (("duty", duty), ("seconds", seconds)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise CommandError(BAD_VALUE, f"duty-hold: {key} must be a number, got {value!r:.40}")
        if not self.loop.alive:
            raise CommandError(WRONG_STATE, "duty-hold refused: the control loop is not running")
        # answer obvious refusals at once; the control thread checks again when it starts the hold
        refusals = []
        code = WRONG_STATE
        for c in channels:
            refusal = self.group.pipelines[c].hold_refusal(float(duty), float(seconds))
            if refusal is not None:
                code = refusal[0] if not refusals else code
                refusals.append((c, refusal[1]))
        self._refuse_if_any(DUTY_HOLD, refusals, channels, code)
        results = self._submit(HoldCommand(float(duty), float(seconds)), channels, explicit)
        out = self._answer(DUTY_HOLD, channels, explicit, results, {
            "recording": None if self.recorder is None else str(self.recorder.path)})
        out["hold"] = results[0].data
        return out

    # live parameters: key -> (min, max, setter run in the control thread)
    def _live_setters(self, channel: int = 0) -> dict[str, tuple[float, float, Callable[[float], None]]]:
        ctl, sup = self.controllers[channel], self.group.pipelines[channel].supervisor
        actions: dict[str, Callable[[float], None]] = {
            "controller.t_buffer_c": lambda v: setattr(ctl, "t_buffer_c", v),
            "supervisor.sustained_power_max_w": lambda v: setattr(sup, "p_sustained_w", v),
            "supervisor.wire_temp_max_c": lambda v: setattr(sup, "t_max", v),
        }
        ambient = self.board.chamber
        if ambient is not None:  # the virtual board's chamber: handy for demos and tests
            actions["environment.chamber.setpoint_c"] = lambda v: setattr(ambient, "setpoint_c", v)
        # the bounds are the schema's: a value `smad set` accepts is one a config file may hold
        setters = {key: (*bounds(key), action) for key, action in actions.items()}
        return setters

    def _set(self, key: str, value: Any, args: Mapping[str, Any] | None = None) -> dict[str, Any]:
        setters = self._live_setters()
        if key not in setters:
            raise CommandError(BAD_VALUE, f"set {key}: not a live parameter; live: {', '.join(sorted(setters))}")
        lo, hi, _ = setters[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise CommandError(BAD_VALUE, f"set {key}: expected a number, got {value!r:.40}")
        if not lo <= float(value) <= hi:
            raise CommandError(BAD_VALUE, f"set {key}: {value} outside [{lo}, {hi}]")
        args = args or {}
        if key in BOARD_KEYS:
            if args.get("channel") is not None:
                raise CommandError(BAD_VALUE, f"set {key}: the board's (one chamber for every channel): drop --channel")
            channels, explicit = [0], False
        else:
            channels, explicit = self._channels(f"set {key}", args)
        actions = [self._live_setters(c)[key][2] for c in channels]

        def apply() -> None:
            for action in actions:
                action(float(value))

        self.loop.call_in_loop(apply).result(timeout=COMMAND_TIMEOUT_S)
        if self.recorder is not None:
            # one channel's setting goes in its group; the chamber's, or several channels', in /board
            where = None if key in BOARD_KEYS or len(channels) != 1 else channels[0]
            self.recorder.add_event("set", {"key": key, "value": value,
                                            **({"channels": [c + 1 for c in channels]} if explicit else {})},
                                    channel=where)
        out: dict[str, Any] = {"key": key, "value": float(value)}
        if explicit:
            out["channels"] = [c + 1 for c in channels]
        return out

    def _start_recording(self, label: str | None) -> dict[str, Any]:
        if self.recorder is not None:
            raise CommandError(WRONG_STATE, f"record-start refused: already recording to {self.recorder.path}")
        if self.recorder_factory is None:
            raise CommandError(WRONG_STATE, "record-start refused: recording is not configured")
        try:
            rec = self.recorder_factory(label)
        except Exception as exc:
            raise CommandError(BAD_VALUE, f"record-start: {exc}") from None
        self.recorder = rec
        self._log("info", "recording started", path=str(rec.path))
        return {"path": str(rec.path)}

    def _stop_recording(self) -> str | None:
        rec, self.recorder = self.recorder, None
        if rec is None:
            return None
        rec.close()
        self._log("info", "recording stopped", path=str(rec.path))
        return str(rec.path)

    def start_recording(self, label: str | None = None) -> Path | None:
        if self.recorder_factory is None:
            return None
        return Path(self._start_recording(label)["path"])

    def _log(self, level: str, event: str, **kw: Any) -> None:
        if self.log is not None:
            getattr(self.log, level)(event, **kw)


def _controllers(cfg: Any, controller: Controller | Sequence[Controller]) -> list[Controller]:
    """One controller per channel: those given, or the one given for channel 1 and each other channel's
    from its own config (its controller.name)."""
    if isinstance(controller, Sequence):
        controllers = list(controller)
        if len(controllers) != cfg.channel_count:
            raise ValueError(f"{cfg.channel_count} channels need as many controllers, got {len(controllers)}")
        return controllers
    if cfg.channel_count == 1:
        return [controller]
    from smad.control.registry import make_controller

    return [controller] + [make_controller(cfg.channel(c), cfg.channel(c).controller.name)
                           for c in range(1, cfg.channel_count)]

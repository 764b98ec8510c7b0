"""The cycle protocol for an antagonistic pair (docs/two-way.md): prime, then toggle every N s.

Both wires are armed at `arm_at_s`; the first toggle (contract wire A) comes at `prime_s`, then one
toggle every `every_s` for `minute_s`. The toggles go through smad.loop.group.PairCoordinator in
simulated time: ACTUATE on the wire to contract and RELEASE on the contracted one in the same
period, retried each period while the wire to contract refuses (so a toggle's delay counts from its
request), and a wire left IDLE is armed again if its controller primes.

Metrics per toggle (encoder = channel 1's displacement, the joint's x, + toward wire A):
- delay_s: request to 2 % of the toggle's stroke (linear interpolation between 25 Hz records);
- stroke_time_s: request to 90 % of it; the stroke is x at the next request minus x at this one;
- return_delay_s: request to the releasing wire's martensite share (plant truth) rising by 0.02;
- peak_temp_c: the hottest either wire got (plant truth) between this request and the next;
- energy_j: the Joule heat of both wires over that interval;
- unintended_pct: the joint's largest excursion, in % of the pair's full stroke, from SETTLE_S after
  the stroke's 90 % to the next request: nothing is commanded then, so any motion (a hold drifting,
  the released wire's re-prime overshooting into M->A) is unintended. NaN if there is no such time.
  It counts the tail of the stroke too (the released wire returning at the cooling time constant).
- unintended_primed_pct: the same excursion from the first record at which both wires are primed (the
  contracted one in its hold, the released one re-primed and held below its peak) to the next request:
  the goal's "while primed". NaN when the next request comes before the pair is primed again.
- load_change: that while-primed window overlaps condition C's load change (its start to its end plus
  SETTLE_S). The joint then moves because the external load on it changes, not because a wire transforms;
  such windows are counted apart (summary's load_change_*), with what the wires did in them:
- wire_xi_change_pct: the larger of the two wires' ranges of martensite share (plant truth) over the
  while-primed window, in % of the wire: a wire's own transformation while primed (a full stroke is ~90 %).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smad.config import Config, load_config
from smad.control.base import Command
from smad.control.fast_heat import ACT_HOLD
from smad.control.priming_v2 import HOLD as PRIMED_HOLD
from smad.control.registry import make_controller
from smad.emulation.channels import channel_seed
from smad.emulation.scenario import Scenario
from smad.experiments.conditions import (
    ROBUST_TAMB_C,
    _door_openings,
    door_closed_tamb_c,
    robust_plant,
    stress_settings_mpa,
)
from smad.experiments.protocol import uses_priming
from smad.loop.group import GROUP_FAULT, ChannelGroup, PairCoordinator
from smad.loop.results import PAIR_SIDES
from smad.sim.loop import SimResult, TrialInput, simulate_many

PAIR_CONFIG = Path(__file__).resolve().parents[2] / "config" / "pair.yaml"
PAIR_CONDITIONS = ("A", "B", "C", "R")
# Declared seed sets: the tuning seeds chose prime_s and the defaults below; reports use the others.
TUNING_SEEDS: tuple[int, ...] = (101, 102, 103)
REPORT_SEEDS: tuple[int, ...] = (202, 203, 204)
COMPARED = ("no-priming", "fast-heat", "allston", "two-way", "priming-v2")
ONSET_FRACTION, STROKE_FRACTION, RETURN_XI = 0.02, 0.90, 0.02
UNINTENDED_LIMIT_PCT = 2.0
SETTLE_S = 0.5     # after the stroke's 90 %: the joint settles, then any motion is unintended


@dataclass(frozen=True)
class CycleSpec:
    controller: str = "two-way"
    condition: str = "A"
    tamb_c: float = 20.0
    external_load_n: float = 0.0
    seed: int = 202
    every_s: float = 2.0
    minute_s: float = 60.0
    arm_at_s: float = 1.0
    prime_s: float = 12.0
    actuation: str = "burst"       # two-way's controller.two_way.actuation
    # explicit request times (s) instead of prime_s + every_s: a daemon's toggles replayed in simulated time
    toggle_at_s: tuple[float, ...] = ()
    # `actuate --to` instead of toggles: request i contracts side to[i % len(to)] ("A" or "B"), nothing if
    # that side is contracted already
    to: tuple[str, ...] = ()


@dataclass(frozen=True)
class ToggleMetrics:
    index: int
    to_wire: int                   # 1 = A contracts, 2 = B contracts
    t_request_s: float
    t_issued_s: float
    stroke_mm: float
    delay_s: float
    stroke_time_s: float
    return_delay_s: float
    peak_temp_c: float
    energy_j: float
    unintended_pct: float
    unintended_primed_pct: float   # the same excursion, counted only once both wires are primed (below)
    load_change: bool = False      # the while-primed window overlaps condition C's load change
    wire_xi_change_pct: float = math.nan   # either wire's largest range of ξ (truth) in that window, %


def pair_config(spec: CycleSpec, extra_sets: Sequence[str] = ()) -> Config:
    """config/pair.yaml as an antagonistic pair under the spec's condition."""
    sets = ["mechanics.coupling=pair", f"controller.name={spec.controller}",
            f"mechanics.external_load_n={spec.external_load_n}", f"controller.two_way.actuation={spec.actuation}"]
    overrides: dict[str, Any] = {}
    if spec.condition == "R":
        base = load_config([PAIR_CONFIG], sets)
        overrides = dict(robust_plant(base, spec.seed))
    return load_config([PAIR_CONFIG], [*sets, *extra_sets], overrides)


def cycle_scenario(cfg: Mapping[str, Any], spec: CycleSpec) -> Scenario:
    end_s = cycle_end_s(spec)
    if spec.condition == "A":
        return Scenario(tamb_c=spec.tamb_c, chamber_phase=(spec.seed % 97) / 97.0)
    if spec.condition == "B":
        rng = np.random.default_rng([spec.seed, 0xB0])
        return Scenario(tamb_c=door_closed_tamb_c(cfg), chamber_phase=float(rng.uniform()),
                        door_openings=tuple(_door_openings(rng, spec.prime_s, end_s, 3, 3.0)))
    if spec.condition == "C":
        return c_scenario(cfg, spec, end_s)
    if spec.condition == "R":
        rng = np.random.default_rng([spec.seed, 0x9A17, 1])
        return Scenario(tamb_c=float(rng.uniform(*ROBUST_TAMB_C)), chamber_phase=float(rng.uniform()))
    raise ValueError(f"condition {spec.condition!r}: a pair's cycle runs under {', '.join(PAIR_CONDITIONS)}")


def c_scenario(cfg: Mapping[str, Any], spec: CycleSpec, end_s: float) -> Scenario:
    """Condition C on a pair: the thesis's one-time change of the hanging mass (the cage + 1 lb <-> + 3 lb,
    about 101 <-> 277 MPa on the thesis wire, over plant.load.change_duration_s) applied to the joint: the
    joint's external load moves by that mass's weight change (+ resists wire A), at a time drawn from the
    seed in the middle half of the toggling minute, with the chamber door open around it (as 7.3's C). An
    even seed adds the weight (the load rises against wire A), an odd one takes it off."""
    rng = np.random.default_rng([spec.seed, 0xC0])
    light, *_, heavy = stress_settings_mpa(cfg)
    start, final = (light, heavy) if spec.seed % 2 == 0 else (heavy, light)
    ramp_s = float(cfg["plant"]["load"]["change_duration_s"])
    first, last = toggle_times_s(spec)[0], toggle_times_s(spec)[-1]
    span_s = max(last - first, 1.0)
    t_change_s = float(first + rng.uniform(0.25, 0.75) * span_s)
    lead_s, lag_s = float(rng.uniform(0.04, 0.12) * span_s), float(rng.uniform(0.04, 0.16) * span_s)
    door = (t_change_s - lead_s, min(t_change_s + ramp_s + lag_s, end_s))
    return Scenario(tamb_c=door_closed_tamb_c(cfg), stress_mpa=float(start), chamber_phase=float(rng.uniform()),
                    door_openings=(door,), stress_changes=((t_change_s, float(final)),))


def cycle_end_s(spec: CycleSpec) -> float:
    return toggle_times_s(spec)[-1] + spec.every_s


def toggle_times_s(spec: CycleSpec) -> list[float]:
    if spec.toggle_at_s:
        return sorted(float(t) for t in spec.toggle_at_s)
    n = math.floor(spec.minute_s / spec.every_s + 1e-9) + 1
    return [spec.prime_s + i * spec.every_s for i in range(n)]


def coordinator_hook(times_s: Sequence[float], coordinator: PairCoordinator, to: Sequence[str] = ()
                     ) -> Callable[[ChannelGroup, int, float, list[list[Any]]], None]:
    """The cycle's toggles in simulated time: each request at its time, through the coordinator (a toggle,
    or with `to` the side each request contracts, cycled)."""
    pending = list(times_s)
    sides = [PAIR_SIDES.index(x) for x in to]

    def hook(group: ChannelGroup, k: int, t_s: float, commands: list[list[Any]]) -> None:
        while pending and pending[0] <= t_s:
            pending.pop(0)
            coordinator.toggle(sides[coordinator.requests % len(sides)] if sides else None)
        coordinator.commands(group, k, commands)
    return hook


@dataclass
class CycleRun:
    spec: CycleSpec
    results: tuple[SimResult, SimResult]
    requests_s: list[float]
    issued: list[tuple[int, int] | None]   # per request: (period index, side) as issued, None if dropped
    period_s: float
    already: int = 0                       # actuate --to requests whose side was contracted already
    load_change_s: float = math.inf        # when the joint's load starts to change (condition C)
    load_change_end_s: float = math.inf    # when it has finished changing


def _config_key(spec: CycleSpec) -> tuple[Any, ...]:
    return (spec.controller, spec.condition == "R" and spec.seed, spec.external_load_n, spec.actuation)


def run_cycles(specs: Sequence[CycleSpec], extra_sets: Sequence[str] = (),
               faults: Sequence[tuple[Any, ...]] | None = None,
               progress: Callable[[int, int], None] | None = None) -> list[CycleRun]:
    """One board (two channels) per spec; specs that share a config run in lockstep, one batch."""
    runs: dict[int, CycleRun] = {}
    batches: dict[tuple[Any, ...], list[int]] = {}
    for i, spec in enumerate(specs):
        batches.setdefault(_config_key(spec), []).append(i)
    for members in batches.values():
        cfg = pair_config(specs[members[0]], extra_sets)
        trials, hooks, coords = [], [], []
        duration = max(cycle_end_s(specs[i]) for i in members)
        for i in members:
            spec = specs[i]
            scenario = cycle_scenario(cfg, spec)
            primes = uses_priming(spec.controller)
            # no-priming reads ARM as ACTUATE: it is neither armed at the start nor re-armed
            coord = PairCoordinator(0, 1, rearm=primes)
            arm = ((spec.arm_at_s, Command.ARM),) if primes else ()
            for c in range(2):
                sc = scenario if faults is None or not faults[i][c] else _with_faults(scenario, faults[i][c])
                # each channel's noise seeded as a board seeds it (virtual and mock): the daemon's run replays here
                trials.append(TrialInput(make_controller(cfg.channel(c)), sc, channel_seed(spec.seed, c), duration,
                                         arm))
            hooks.append(coordinator_hook(toggle_times_s(spec), coord, spec.to))
            coords.append(coord)
        res = simulate_many(cfg, trials, coordinators=hooks, progress=progress)
        period_s = float(res[0].t_s[1] - res[0].t_s[0])
        for j, i in enumerate(members):
            changes = cycle_scenario(cfg, specs[i]).stress_changes
            t_change = min((c[0] for c in changes), default=math.inf)
            ramp_s = float(cfg["plant"]["load"]["change_duration_s"])
            t_change_end = max((c[0] + ramp_s for c in changes), default=math.inf)
            runs[i] = CycleRun(specs[i], (res[2 * j], res[2 * j + 1]), toggle_times_s(specs[i]), coords[j].issued,
                               period_s, coords[j].already, t_change, t_change_end)
    return [runs[i] for i in range(len(specs))]


def _with_faults(scenario: Scenario, faults: Any) -> Scenario:
    import dataclasses
    return dataclasses.replace(scenario, faults=tuple(faults))


def _crossing_s(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time y reaches level (y rising), linearly interpolated; NaN if never."""
    above = np.nonzero(y >= level)[0]
    if len(above) == 0:
        return math.nan
    j = int(above[0])
    if j == 0 or y[j] == y[j - 1]:
        return float(t[j])
    return float(t[j - 1] + (level - y[j - 1]) / (y[j] - y[j - 1]) * (t[j] - t[j - 1]))


def encoder_delays_s(t_s: np.ndarray, x_mm: np.ndarray, issued: Sequence[tuple[int, int]]) -> list[float]:
    """Per issued toggle (row index of the period it was issued in, side 0 = A contracts): the time from
    that period to 2 % of its stroke, read from the encoder alone (a daemon's recording has no plant
    truth). The stroke ends where the next toggle is issued, or at the end of the record."""
    out: list[float] = []
    for n, (j0, side) in enumerate(issued):
        j1 = issued[n + 1][0] if n + 1 < len(issued) else len(t_s) - 1
        y = (1.0 if side == 0 else -1.0) * (x_mm[j0:j1 + 1] - x_mm[j0])
        stroke = float(y[-1]) if len(y) else math.nan
        out.append(_crossing_s(t_s[j0:j1 + 1], y, ONSET_FRACTION * stroke) - float(t_s[j0])
                   if stroke > 0 else math.nan)
    return out


def full_stroke_mm(run: CycleRun) -> float:
    """The pair's full stroke: the joint's range once toggling began; before the load change (condition C),
    which shifts the whole range by the load's pull on the wires."""
    x = run.results[0].displacement_mm
    t = run.results[0].t_s
    late = (t >= run.requests_s[0]) & (t < run.load_change_s)
    return float(np.nanmax(x[late]) - np.nanmin(x[late])) if late.any() else math.nan


def toggle_metrics(run: CycleRun) -> list[ToggleMetrics]:
    a, b = run.results
    t = a.t_s
    x = a.displacement_mm
    full = full_stroke_mm(run)
    power = a.truth_power_w + b.truth_power_w
    out: list[ToggleMetrics] = []
    kept = [(i, run.requests_s[i], issued) for i, issued in enumerate(run.issued) if issued is not None]
    for n, (i, t_req, (k_issued, side)) in enumerate(kept):
        t_next = kept[n + 1][1] if n + 1 < len(kept) else float(t[-1])
        win = (t >= t_req) & (t < t_next)
        if not win.any():
            break
        # a toggle that waited moves from where the joint stood when it was issued
        j0 = max(int(np.nonzero(win)[0][0]), int(k_issued))
        j1 = int(np.nonzero(win)[0][-1])
        sign = 1.0 if side == 0 else -1.0
        y = sign * (x[j0:j1 + 1] - x[j0])
        tt = t[j0:j1 + 1]
        stroke = float(y[-1])
        delay = _crossing_s(tt, y, ONSET_FRACTION * stroke) - t_req if stroke > 0 else math.nan
        stroke_time = _crossing_s(tt, y, STROKE_FRACTION * stroke) - t_req if stroke > 0 else math.nan
        releasing = (b, a)[side] if n > 0 else None
        if releasing is not None:
            xi = releasing.truth_xi_m[j0:j1 + 1]
            ret = _crossing_s(tt, xi, float(xi[0]) + RETURN_XI) - t_req
        else:
            ret = math.nan
        peak = float(max(a.truth_temp_c[win].max(), b.truth_temp_c[win].max()))
        energy = float(power[win].sum() * run.period_s)
        motion = _unintended_pct(run, j1, t_req + stroke_time + SETTLE_S, full)
        j_primed = _primed_from(run, side, j0, j1)
        primed = _unintended_pct(run, j1, float(t[j_primed]), full) if j_primed is not None else math.nan
        load_change, xi_change = False, math.nan
        if j_primed is not None and j_primed < j1:
            t_from = float(t[j_primed])
            load_change = t_from <= run.load_change_end_s + SETTLE_S and t_next >= run.load_change_s
            xi_change = 100.0 * max(float(np.ptp(w.truth_xi_m[j_primed:j1 + 1])) for w in (a, b))
        out.append(ToggleMetrics(i + 1, side + 1, t_req, float(t[k_issued]), stroke, delay, stroke_time, ret, peak,
                                 energy, motion, primed, load_change, xi_change))
    return out


def _primed_from(run: CycleRun, side: int, j0: int, j1: int) -> int | None:
    """The first record of [j0, j1] from which both wires are primed, or None: the contracted wire held
    (ACTUATE in its hold phase, or ACTUATE if its controller has no phases) and the other one primed for
    M->A (MAINTAIN in its hold, not re-priming: priming-v2's COOL and SEARCH are not primed yet)."""
    held, free = run.results[side], run.results[1 - side]
    act = held.observables.get("act_phase_code")
    phase = free.observables.get("phase_code")
    for j in range(j0, j1 + 1):
        if held.state[j] != "ACTUATE" or free.state[j] != "MAINTAIN":
            continue
        if act is not None and math.isfinite(act[j]) and act[j] != ACT_HOLD:
            continue
        if phase is not None and math.isfinite(phase[j]) and phase[j] != PRIMED_HOLD:
            continue
        return j
    return None


def _unintended_pct(run: CycleRun, j1: int, t_from_s: float, full: float) -> float:
    """The joint's largest excursion from where it stood at t_from_s (the stroke done and settled) up to
    the next request, in % of the full stroke: motion nobody asked for (a hold drifting, a re-prime
    overshooting into M->A). NaN if the stroke never completed or the interval is shorter."""
    a = run.results[0]
    if not (math.isfinite(t_from_s) and full > 0):
        return math.nan
    j = int(np.searchsorted(a.t_s, t_from_s))
    if j >= j1:
        return math.nan
    x = a.displacement_mm[j:j1 + 1]
    return float(np.max(np.abs(x - x[0])) / full * 100.0)


def _stat(values: Sequence[float]) -> dict[str, float]:
    v = np.array([x for x in values if math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return {"n": 0}
    return {"n": len(v), "median": float(np.median(v)), "max": float(v.max()), "min": float(v.min())}


def summary(run: CycleRun) -> dict[str, Any]:
    rows = toggle_metrics(run)
    faults = [(f"channel {c + 1}", t_s, f.name) for c, r in enumerate(run.results) for t_s, f in r.faults]
    supervisor_trips = [f for f in faults if f[2] != GROUP_FAULT]
    full = full_stroke_mm(run)
    done = [r for r in rows if math.isfinite(r.stroke_time_s) and r.stroke_mm > 0.8 * full]
    return {
        "spec": asdict(run.spec),
        "toggles_requested": len(run.requests_s),
        "toggles_issued": sum(1 for x in run.issued if x is not None),
        "toggles_dropped": sum(1 for x in run.issued if x is None) - run.already,
        "already_there": run.already,
        "full_strokes": len(done),
        "full_stroke_mm": full,
        "delay_s": _stat([r.delay_s for r in rows]),
        "delay_s_to_A": _stat([r.delay_s for r in rows if r.to_wire == 1]),
        "delay_s_to_B": _stat([r.delay_s for r in rows if r.to_wire == 2]),
        "stroke_time_s": _stat([r.stroke_time_s for r in rows]),
        "return_delay_s": _stat([r.return_delay_s for r in rows]),
        "peak_temp_c": _stat([r.peak_temp_c for r in rows]),
        "energy_j": _stat([r.energy_j for r in rows]),
        "unintended_pct": _stat([r.unintended_pct for r in rows[1:]]),
        "unintended_over_limit": sum(1 for r in rows[1:] if r.unintended_pct > UNINTENDED_LIMIT_PCT),
        "unintended_primed_pct": _stat([r.unintended_primed_pct for r in rows[1:]]),
        "unintended_primed_over_limit": sum(1 for r in rows[1:] if r.unintended_primed_pct > UNINTENDED_LIMIT_PCT),
        # the goal's count: windows without an external load change (those are counted apart below)
        "primed_windows": sum(1 for r in rows[1:] if math.isfinite(r.unintended_primed_pct) and not r.load_change),
        "primed_over_limit_no_load_change": sum(1 for r in rows[1:] if not r.load_change
                                                and r.unintended_primed_pct > UNINTENDED_LIMIT_PCT),
        "load_change_windows": sum(1 for r in rows[1:] if r.load_change and math.isfinite(r.unintended_primed_pct)),
        "load_change_primed_pct": _stat([r.unintended_primed_pct for r in rows[1:] if r.load_change]),
        "load_change_wire_xi_change_pct": _stat([r.wire_xi_change_pct for r in rows[1:] if r.load_change]),
        "faults": faults,
        "supervisor_trips": len(supervisor_trips),
        "toggles": [asdict(r) for r in rows],
    }


def comparison_table(summaries: Sequence[Mapping[str, Any]]) -> str:
    """One markdown row per run: medians (max) of the per-toggle metrics."""
    def cell(stat: Mapping[str, Any], digits: int = 2) -> str:
        if not stat.get("n"):
            return "n/a"
        return f"{stat['median']:.{digits}f} ({stat['max']:.{digits}f})"

    head = ("| controller | cond. | seed | toggles done/asked | delay s to A | delay s to B | stroke time s "
            "| return delay s | peak T C | energy J/toggle | unintended % (over 2 %) | trips |")
    rows = [head, "|" + "---|" * 12]
    for s in summaries:
        sp = s["spec"]
        name = sp["controller"] + (" (ramp)" if sp["controller"] == "two-way" and sp["actuation"] == "ramp" else "")
        rows.append(f"| {name} | {sp['condition']} | {sp['seed']} | {s['full_strokes']}/{s['toggles_requested']} "
                    f"| {cell(s['delay_s_to_A'])} | {cell(s['delay_s_to_B'])} | {cell(s['stroke_time_s'])} "
                    f"| {cell(s['return_delay_s'])} | {cell(s['peak_temp_c'], 0)} | {cell(s['energy_j'], 1)} "
                    f"| {cell(s['unintended_pct'], 1)} ({s['unintended_over_limit']}) | {s['supervisor_trips']} |")
    return "\n".join(rows)


__all__ = [
    "COMPARED",
    "PAIR_CONDITIONS",
    "REPORT_SEEDS",
    "TUNING_SEEDS",
    "CycleRun",
    "CycleSpec",
    "ToggleMetrics",
    "comparison_table",
    "encoder_delays_s",
    "pair_config",
    "run_cycles",
    "summary",
    "toggle_metrics",
]

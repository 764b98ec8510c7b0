"""One trial end to end: spec -> scenario + command schedule -> closed-loop simulation -> metrics.

`run_trial` is a pure function of (config, spec): the same seed gives the same result on any
executor, which is what lets a campaign fan out over processes or a Dask cluster.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from smad.experiments import metrics as mx
from smad.experiments.conditions import ScenarioDraw, TrialSpec, draw_scenario
from smad.experiments.protocol import TrialPlan, plan_for_controller
from smad.jsonsafe import json_safe
from smad.plant.material import WireModel

# States that count as "primed" for energy: the controller is holding the wire at the peak.
_PRIMED_STATE = "MAINTAIN"
_PREHEAT_STATE = "PREHEAT"


@dataclass
class TrialRun:
    """Everything a trial produced: inputs, the raw simulation, and its metrics."""

    spec: TrialSpec
    plan: TrialPlan
    draw: ScenarioDraw
    sim: Any                   # smad.sim.loop.SimResult
    metrics: dict[str, Any]


def _ffill(x: np.ndarray) -> np.ndarray:
    """Carry the last finite value forward (R_sma is NaN in periods with no usable ON sample)."""
    x = np.asarray(x, dtype=np.float64).copy()
    ok = np.isfinite(x)
    if not ok.any():
        return x
    idx = np.where(ok, np.arange(len(x)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = x[idx]
    out[: int(np.argmax(ok))] = np.nan
    return out


def _last_finite_before(t_s: np.ndarray, values: np.ndarray | None, t_limit_s: float) -> float:
    if values is None:
        return math.nan
    sel = (t_s < t_limit_s) & np.isfinite(values)
    return float(values[sel][-1]) if sel.any() else math.nan


def _mean_over(mask: np.ndarray, a: np.ndarray | None, b: np.ndarray | None) -> float:
    """Mean of a - b over the masked, finite records; NaN if either is missing."""
    if a is None or b is None or not mask.any():
        return math.nan
    d = (np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))[mask]
    d = d[np.isfinite(d)]
    return float(np.mean(d)) if d.size else math.nan


def _strain_block(prefix: str, stats: mx.StrainStats) -> dict[str, float]:
    return {
        f"{prefix}sm_pct": stats.sm_pct,
        f"{prefix}sv_pct": stats.sv_pct,
        f"{prefix}sv_min_pct": stats.sv_min_pct,
        f"{prefix}sv_max_pct": stats.sv_max_pct,
    }


def evaluate(cfg: Mapping[str, Any], spec: TrialSpec, plan: TrialPlan, draw: ScenarioDraw, sim: Any) -> dict:
    """The metrics of 7.4 (and the ground-truth ones) for one simulated trial."""
    wire = WireModel.from_config(cfg["plant"])
    t = np.asarray(sim.t_s, dtype=np.float64)
    period_s = float(sim.period_s)
    t_truth = t + period_s                    # WireTruth is the state at the end of each period
    # from the list of str: numpy's str_ elements hash and compare several times slower
    maintain = mx.maintenance_mask(sim.state, _PRIMED_STATE)
    preheat = mx.maintenance_mask(sim.state, _PREHEAT_STATE)
    t_cmd = plan.actuate_at_s

    t_ad = mx.actuation_delay_s(t, sim.resistance_ohm, t_cmd, plan.release_at_s, period_s)
    t_ad_thesis = mx.actuation_delay_s(t, sim.resistance_ohm, t_cmd, plan.release_at_s, period_s,
                                       lag_periods=mx.THESIS_LAG_PERIODS)
    t_ad_true = mx.actuation_delay_true_s(t_truth, sim.truth_xi_m, sim.truth_stress_mpa, t_cmd, wire)

    # Strain (Fig. 7.2): zero at the steady actuated displacement, over the nominal length.
    zero_mm = mx.actuated_zero_mm(t, sim.displacement_mm, plan.release_at_s)
    strain = mx.strain_pct(sim.displacement_mm, zero_mm)
    out: dict[str, Any] = {}
    if spec.condition == "C" and draw.stress_changes:
        t_change_s, final_mpa = draw.stress_changes[0]
        ramp_s = float(cfg["plant"]["load"]["change_duration_s"])
        before, after = mx.regime_masks(t, maintain, t_change_s, ramp_s)
        initial_mpa = draw.stress_mpa
        # 7.5.2.3: refer each regime to the actuated length at its own stress, by this plant's shift
        shift = plant_zero_shift_pct(cfg)
        st_before = mx.strain_stats(strain, before).adjusted(
            mx.zero_shift_adjustment_pct(initial_mpa, final_mpa, shift))
        st_after = mx.strain_stats(strain, after).adjusted(
            mx.zero_shift_adjustment_pct(final_mpa, final_mpa, shift))
        low, high = (st_before, st_after) if initial_mpa < final_mpa else (st_after, st_before)
        out |= _strain_block("", st_after)      # the regime at the actuation stress
        out |= _strain_block("low_", low) | _strain_block("high_", high)
        out["stress_change_t_s"] = t_change_s
        out["zero_shift_pct"] = shift
        if final_mpa > initial_mpa:
            # issue 13: a load going on must not move the primed wire (priming-v2's sub-phases say
            # when it holds again; phase_code 0 = hold)
            phase = sim.observables.get("phase_code")
            primed = maintain if phase is None else maintain & ~(np.asarray(phase) > 0.0)
            strain_cfg = cfg["plant"]["strain"]
            per_xi = strain_cfg["martensite_strain_pct"] + strain_cfg["martensite_strain_pct_per_mpa"] * final_mpa
            out["load_on_strain_pct"], out["load_on_reprimed_s"] = mx.load_on_strain_pct(
                t_truth, sim.truth_xi_m, primed, maintain, t_change_s, ramp_s, per_xi)
    else:
        out |= _strain_block("", mx.strain_stats(strain, maintain))

    flag, deficit, over_s = mx.unintended_actuation(maintain, sim.truth_xi_m, sim.truth_stress_mpa, wire)

    power_est_w = mx.estimated_power_w(sim.duty, _ffill(sim.supply_v), _ffill(sim.resistance_ohm))
    i_cmd = min(int(np.searchsorted(t, t_cmd, side="left")), len(t) - 1)
    stress_cmd = float(sim.truth_stress_mpa[max(i_cmd - 1, 0)])
    tpeak_true = wire.peak(stress_cmd)[0]
    t_peak_obs = sim.observables.get("t_peak_c")
    # Priming: the peak estimate in use when the command came. No priming: the T~ at the peak it
    # detected during actuation (7.1), i.e. the last estimate before RELEASE.
    tpeak_est = _last_finite_before(t, t_peak_obs, t_cmd if plan.priming else plan.release_at_s)

    maintain_idx = np.flatnonzero(maintain)
    maintain_start = float(t[maintain_idx[0]]) if maintain_idx.size else math.nan
    temp_at_cmd = float(sim.truth_temp_c[max(i_cmd - 1, 0)])
    # Preheat overshoot: the hottest the wire got while the detector caught the peak and the
    # second after (thermal lag), against the true T_peak at the initial stress.
    # (the first preheat only: a controller that re-probes later is judged against another sigma)
    settle = (preheat | maintain) & (t < maintain_start + 1.0) if maintain_idx.size else preheat
    overshoot = (
        float(np.max(np.asarray(sim.truth_temp_c)[settle]) - wire.peak(draw.stress_mpa)[0])
        if settle.any() else math.nan
    )
    tamb_meas = np.asarray(sim.tamb_c)
    # Where the margin at the command comes from (docs/experiments.md, diagnostics): the
    # estimator's error, and how far below its own T_peak the controller set T_ref.
    obs = sim.observables
    t_est_err = _mean_over(maintain, obs.get("t_est_c"), np.asarray(sim.truth_temp_c))
    ref_below = _mean_over(maintain, obs.get("t_ref_c"), obs.get("t_peak_c"))
    fault_reasons = [tr.reason for tr in getattr(sim, "transitions", ()) if str(tr.to_state.value) == "FAULT"]
    out |= actuation_metrics(cfg, plan, sim, zero_mm)
    out |= {
        "t_ad_s": t_ad,
        "t_ad_thesis_s": t_ad_thesis,
        "t_ad_true_s": t_ad_true,
        "unintended_actuation": flag,
        "xi_deficit_max": deficit,
        "unintended_s": over_s,
        "energy_primed_j": mx.energy_j(sim.truth_power_w, maintain, period_s),
        "energy_primed_est_j": mx.energy_j(power_est_w, maintain, period_s),
        "energy_preheat_j": mx.energy_j(sim.truth_power_w, preheat, period_s),
        "power_primed_mean_w": (
            float(np.mean(np.asarray(sim.truth_power_w)[maintain])) if maintain.any() else math.nan
        ),
        "tpeak_est_c": tpeak_est,
        "tpeak_true_c": tpeak_true,
        # the wire's true distance below its peak at the command: what t_AD measures indirectly
        "margin_at_command_c": tpeak_true - temp_at_cmd,
        "preheat_overshoot_c": overshoot,
        "maintain_start_s": maintain_start,
        "maintain_s": float(np.count_nonzero(maintain) * period_s),
        "tamb_act_c": _last_finite_before(t, tamb_meas, t_cmd + period_s),
        "tamb_maintain_min_c": float(np.nanmin(tamb_meas[maintain])) if maintain.any() else math.nan,
        "tamb_maintain_max_c": float(np.nanmax(tamb_meas[maintain])) if maintain.any() else math.nan,
        "t_est_minus_true_c": t_est_err,
        "t_ref_minus_tpeak_est_c": ref_below,
        "zero_mm": zero_mm,
        # a membership test on the list: an array of 2250 str costs a millisecond to build
        "faulted": bool(fault_reasons) or "FAULT" in list(sim.state),
        "fault_reason": fault_reasons[0] if fault_reasons else None,
    }
    return out


def actuation_metrics(cfg: Mapping[str, Any], plan: TrialPlan, sim: Any, zero_mm: float) -> dict[str, float]:
    """Issue 15's figures of one actuation, from the encoder and the plant's truth: stroke delay and
    90 % time after ACTUATE, the return after RELEASE, peak wire temperature, energy."""
    t = np.asarray(sim.t_s, dtype=np.float64)
    period_s = float(sim.period_s)
    # the encoder is read at the last sample of the control window (smad.processing.kernel)
    t_enc = t + _window_s(cfg)
    disp = np.asarray(sim.displacement_mm, dtype=np.float64)
    t_cmd, t_rel, t_end = plan.actuate_at_s, plan.release_at_s, plan.duration_s
    stroke = mx.stroke_times(t_enc, disp, t_cmd, t_rel, zero_mm)
    cold_mm = float(np.median(disp[(t_enc >= t_end - mx.ZERO_WINDOW_S) & np.isfinite(disp)])) \
        if np.any(t_enc >= t_end - mx.ZERO_WINDOW_S) else math.nan
    back = mx.stroke_times(t_enc, disp, t_rel, t_end, cold_mm)
    power = np.asarray(sim.truth_power_w, dtype=np.float64)
    acting = (t >= t_cmd) & (t < t_rel)
    to_stroke = acting & (t < t_cmd + stroke.done_s) if math.isfinite(stroke.done_s) else np.zeros_like(acting)
    hold = acting & (t >= t_rel - mx.ZERO_WINDOW_S)
    t_truth = t + period_s
    hot = (t_truth > t_cmd) & (t_truth <= t_rel + 1.0)
    temp = np.asarray(sim.truth_temp_c, dtype=np.float64)
    t_est = sim.observables.get("t_est_c")
    # fast-heat's burst: ξ (truth) where R crossed the threshold, and whether the bound ended it instead
    signatures = {"threshold: R_sma below": "threshold", "worst-case temperature bound": "bound",
                  "R_sma turned up past": "turned-up"}
    ends = [(tr, end) for tr in getattr(sim, "transitions", ()) if tr.t_s > t_cmd
            for key, end in signatures.items() if key in tr.reason]
    xi_thr = math.nan
    if ends and ends[0][1] == "threshold":
        xi_thr = float(np.asarray(sim.truth_xi_m)[min(ends[0][0].period_index, len(t) - 1)])
    return {
        "threshold_xi": xi_thr,
        "burst_end": ends[0][1] if ends else None,
        "burst_bound_hit": bool(ends) and ends[0][1] == "bound",
        "stroke_delay_s": stroke.delay_s,
        "stroke_90_s": stroke.done_s,
        "stroke_mm": stroke.stroke_mm,
        "return_delay_s": back.delay_s,
        "return_90_s": back.done_s,
        "return_mm": -back.stroke_mm,
        "peak_temp_act_c": float(np.max(temp[hot])) if hot.any() else math.nan,
        "t_est_max_c": float(np.nanmax(t_est)) if t_est is not None and np.isfinite(t_est).any() else math.nan,
        "energy_actuation_j": mx.energy_j(power, acting, period_s),
        "energy_to_stroke_j": mx.energy_j(power, to_stroke, period_s) if to_stroke.any() else math.nan,
        "power_hold_w": float(np.mean(power[hold])) if hold.any() else math.nan,
    }


def _window_s(cfg: Mapping[str, Any]) -> float:
    from smad.config import PeriodTiming

    timing = PeriodTiming.from_config(cfg)
    return (timing.cutoff_samples - 1) * timing.sample_s


def spec_fields(spec: TrialSpec, draw: ScenarioDraw) -> dict[str, Any]:
    return {
        "controller": spec.controller,
        "condition": spec.condition,
        "setting": spec.setting,
        "c_scenario": spec.c_scenario,
        "trial": spec.trial,
        "tamb_c": spec.tamb_c,
        "stress_mpa": spec.stress_mpa,
        "final_stress_mpa": spec.final_stress_mpa,
        "seed": spec.seed,
        "chamber_phase": draw.chamber_phase,
        "door_openings": [list(d) for d in draw.door_openings],
    } | _robust_fields(spec, draw)


def _robust_fields(spec: TrialSpec, draw: ScenarioDraw) -> dict[str, Any]:
    """Condition R: the plant and events the trial drew (so a bad trial can be rerun and read)."""
    if spec.condition != "R":
        return {}
    out: dict[str, Any] = {f"true_{k.rsplit('.', 1)[-1]}": v for k, v in spec.plant_overrides}
    out["ambient_ramps"] = [list(r) for r in draw.ambient_ramps]
    out["supply_sags"] = [list(r) for r in draw.supply_steps]
    if draw.stress_changes:
        out["stress_change_t_s"] = draw.stress_changes[0][0]
    return out


def trial_config(cfg: Mapping[str, Any], spec: TrialSpec) -> Mapping[str, Any]:
    """The config a trial's plant runs on: cfg, with condition R's drawn plant (if any) over it."""
    if not spec.plant_overrides:
        return cfg
    from smad.config import with_overrides

    return with_overrides(cfg, dict(spec.plant_overrides))


def simulate_trials(cfg: Mapping[str, Any], specs: Sequence[TrialSpec]) -> list[TrialRun]:
    """Run trials in lockstep (one numpy batch per PWM period); each depends on its own spec only.

    Trials whose plant differs (condition R) cannot share a batch (the plant's parameters are the
    batch's): they run as batches of their own, in the order given.

    A multi-channel config (C channels) runs the trials as the channels of boards: C trials of the
    same condition and chamber setpoint share a board (its chamber is the first one's draw), each on
    its own wire with its own controller, load, seed and faults; the last board of a kind is filled
    up with idle copies whose results are dropped."""
    from smad.config import as_config

    if as_config(cfg).channel_count > 1:
        return _simulate_channel_trials(as_config(cfg), specs)
    groups: dict[tuple[tuple[str, float], ...], list[int]] = {}
    for i, spec in enumerate(specs):
        groups.setdefault(spec.plant_overrides, []).append(i)
    runs: list[TrialRun | None] = [None] * len(specs)
    for _overrides, idx in groups.items():
        group_cfg = trial_config(cfg, specs[idx[0]])
        for i, run in zip(idx, _simulate_batch(group_cfg, [specs[i] for i in idx]), strict=True):
            runs[i] = run
    return [r for r in runs if r is not None]


def _simulate_batch(cfg: Mapping[str, Any], specs: Sequence[TrialSpec]) -> list[TrialRun]:
    from smad.control.registry import make_controller
    from smad.sim.faults import fault_outcomes
    from smad.sim.loop import TrialInput, simulate_many

    prepared = []
    for spec in specs:
        plan = plan_for_controller(cfg, spec.controller)
        draw = draw_scenario(cfg, spec, plan)
        prepared.append((spec, plan, draw, TrialInput(
            make_controller(cfg, spec.controller), draw.to_scenario(spec.faults), spec.seed,
            plan.duration_s, tuple(plan.commands),
        )))
    sims = simulate_many(cfg, [p[3] for p in prepared])
    runs = []
    for (spec, plan, draw, _), sim in zip(prepared, sims, strict=True):
        metrics = spec_fields(spec, draw) | evaluate(cfg, spec, plan, draw, sim)
        metrics["sim_seconds"] = plan.duration_s
        if spec.faults:
            metrics["faults"] = fault_outcomes(cfg, spec.faults, sim)
        runs.append(TrialRun(spec, plan, draw, sim, metrics))
    return runs


def simulate_trial(cfg: Mapping[str, Any], spec: TrialSpec) -> TrialRun:
    return simulate_trials(cfg, [spec])[0]


# ---------------------------------------------------------------- several channels on one board (issue 14)

def pack_boards(specs: Sequence[TrialSpec], channels: int) -> list[list[int]]:
    """Which trials share a board on a C-channel config: indices into `specs`, C consecutive trials of
    one plant (condition R's draws) and one (condition, chamber setpoint), in order of first appearance;
    only a kind's last board may have fewer than C (its other channels idle). A campaign packs its
    whole spec list once (smad.experiments.campaign.campaign_chunks), so a trial's board, and with it
    its chamber and channel, is the same whatever the chunking and --jobs."""
    kinds: dict[tuple[tuple[tuple[str, float], ...], str, float], list[int]] = {}
    for i, spec in enumerate(specs):
        kinds.setdefault((spec.plant_overrides, spec.condition, spec.tamb_c), []).append(i)
    by_plant: dict[tuple[tuple[str, float], ...], list[list[int]]] = {}
    for (plant, _, _), idx in kinds.items():
        by_plant.setdefault(plant, []).extend(idx[j:j + channels] for j in range(0, len(idx), channels))
    return [board for boards in by_plant.values() for board in boards]


def _simulate_channel_trials(cfg: Any, specs: Sequence[TrialSpec]) -> list[TrialRun]:
    """simulate_trials for a C-channel config: specs packed C to a board (pack_boards), and every board of
    one plant run as one lockstep batch (boards of different chambers share a batch as single-channel
    trials do: a board's results depend on its own channels only)."""
    channels = cfg.channel_count
    plants: dict[tuple[tuple[str, float], ...], list[list[int]]] = {}
    for board in pack_boards(specs, channels):
        plants.setdefault(specs[board[0]].plant_overrides, []).append(board)
    runs: list[TrialRun | None] = [None] * len(specs)
    for boards in plants.values():
        members = [[(specs[i], specs[i].seed) for i in board] + [None] * (channels - len(board)) for board in boards]
        order = [i for board in boards for i in board]
        done = simulate_board_trials(trial_config(cfg, specs[order[0]]), members)
        for i, run in zip(order, done, strict=True):
            runs[i] = run
    return [r for r in runs if r is not None]


def simulate_board_trials(
    cfg: Any, boards: Sequence[Sequence[tuple[TrialSpec, Any] | None]], keep_samples: bool = False,
) -> list[TrialRun]:
    """Boards of C channels in lockstep: boards[b][c] = (spec, plant seed) of channel c of board b, or None
    for an idle channel (its results are dropped). Board b's chamber is its first channel's draw. Runs
    come back board by board, channel by channel, idle channels left out; each run's metrics say which
    channel (from 1) it ran on."""
    from smad.control.registry import make_controller
    from smad.sim.faults import fault_outcomes
    from smad.sim.loop import TrialInput, simulate_many

    prepared: list[tuple[TrialSpec, Any, ScenarioDraw, Any, int, bool]] = []
    for board in boards:
        real = [m for m in board if m is not None]
        if not real:
            continue
        first_draw: ScenarioDraw | None = None
        for c, member in enumerate(board):
            ch_cfg = cfg.channel(c)
            spec, seed = member if member is not None else (_idle_spec(real[-1][0]), real[-1][1])
            plan = plan_for_controller(ch_cfg, spec.controller)
            draw = draw_scenario(ch_cfg, spec, plan)
            if first_draw is None:
                first_draw = draw
            else:   # one chamber per board: every channel sees the first one's
                draw = replace(draw, tamb_c=first_draw.tamb_c, chamber_phase=first_draw.chamber_phase,
                               door_openings=first_draw.door_openings, ambient_ramps=first_draw.ambient_ramps)
            commands = tuple(plan.commands) if member is not None else ()
            trial = TrialInput(make_controller(ch_cfg, spec.controller), draw.to_scenario(spec.faults), seed,
                               plan.duration_s, commands)
            prepared.append((spec, plan, draw, trial, c, member is not None))
    sims = simulate_many(cfg, [p[3] for p in prepared], keep_samples=keep_samples)
    runs = []
    for (spec, plan, draw, _, c, real_run), sim in zip(prepared, sims, strict=True):
        if not real_run:
            continue
        ch_cfg = cfg.channel(c)
        metrics = {"channel": c + 1, "channel_name": cfg.channel_names[c]} | spec_fields(spec, draw) | \
            evaluate(ch_cfg, spec, plan, draw, sim)
        metrics["sim_seconds"] = plan.duration_s
        if spec.faults:
            metrics["faults"] = fault_outcomes(ch_cfg, spec.faults, sim)
        runs.append(TrialRun(spec, plan, draw, sim, metrics))
    return runs


def _idle_spec(spec: TrialSpec) -> TrialSpec:
    """A filler channel: the same conditions, no faults (it gets no commands: it stays IDLE)."""
    return replace(spec, faults=())


def simulate_board_trial(cfg: Any, spec: TrialSpec, controller: str | None = None) -> list[TrialRun]:
    """`smad sim trial` on a multi-channel config: the spec on every channel of one board at once, each
    channel with its own wire, its own plant noise (seed per channel) and its own controller (its config's
    controller.name, or `controller` on all), the faults of spec.faults on their FaultSpec.channel."""
    from smad.emulation.channels import TRANSPORT_FAULTS, channel_faults, channel_seed

    transport = tuple(f for f in spec.faults if f.name in TRANSPORT_FAULTS)   # the board's: on channel 1's
    members = []
    for c in range(cfg.channel_count):
        name = controller or cfg.channel(c).controller.name
        faults = channel_faults(spec.faults, c) + (transport if c == 0 else ())
        members.append((replace(spec, controller=name, faults=faults), channel_seed(spec.seed, c)))
    return simulate_board_trials(cfg, [members])


def run_trial_chunk(cfg: Mapping[str, Any], specs: Sequence[TrialSpec]) -> list[dict[str, Any]]:
    """The metrics of several trials, run as one lockstep batch."""
    return [run.metrics for run in simulate_trials(cfg, specs)]


def run_trial(cfg: Mapping[str, Any], spec: TrialSpec) -> dict[str, Any]:
    """The metrics of one trial (module-level so executors can pickle it by reference)."""
    return simulate_trial(cfg, spec).metrics


jsonable = json_safe   # NaN/inf -> None and numpy -> Python, recursively (strict JSON has no NaN)


__all__ = ["TrialRun", "evaluate", "jsonable", "run_trial", "simulate_trial", "spec_fields"]


_PLANT_ZERO_SHIFT: dict[str, float] = {}


def plant_zero_shift_pct(cfg: Mapping[str, Any]) -> float:
    """The simulated wire's own Fig. 7.30 shift of the actuated length between 277 and 101 MPa, from
    its true length (once per process and config): the condition-C adjustment in place of the
    thesis's 0.417 %, which is its wire's figure, not this plant's."""
    from smad.config import config_hash

    key = config_hash(cfg)
    if key not in _PLANT_ZERO_SHIFT:
        _PLANT_ZERO_SHIFT[key] = float(zero_shift_experiment(cfg)["zero_shift_true_pct"])
    return _PLANT_ZERO_SHIFT[key]


_ZERO_SHIFT: dict[tuple[Any, ...], dict[str, Any]] = {}


def zero_shift_experiment(
    cfg: Mapping[str, Any], seed: int = 0, low_mpa: float | None = None, high_mpa: float | None = None,
    tamb_c: float | None = None, hold_s: float = 6.0, cycles: int = 3,
) -> dict[str, Any]:
    """Fig. 7.30: actuate fully with the no-priming controller, then swap the load between the low
    and high stress every hold_s; the zero-strain shift is the mean plateau difference over 28.3 cm.

    It measures what the 0.417 % adjustment of 7.5.2.3 stands for, on the simulated wire. Memoised
    per process (config hash and arguments): a campaign's condition C and its report both need it."""
    from smad.config import config_hash

    key = (config_hash(cfg), seed, low_mpa, high_mpa, tamb_c, hold_s, cycles)
    if key not in _ZERO_SHIFT:
        _ZERO_SHIFT[key] = _zero_shift_experiment(cfg, seed, low_mpa, high_mpa, tamb_c, hold_s, cycles)
    return copy.deepcopy(_ZERO_SHIFT[key])


def _zero_shift_experiment(
    cfg: Mapping[str, Any], seed: int, low_mpa: float | None, high_mpa: float | None,
    tamb_c: float | None, hold_s: float, cycles: int,
) -> dict[str, Any]:
    from smad.control.base import Command
    from smad.control.registry import make_controller
    from smad.emulation.scenario import Scenario
    from smad.experiments.conditions import stress_settings_mpa
    from smad.sim.loop import simulate

    stresses = stress_settings_mpa(cfg)
    low = stresses[0] if low_mpa is None else low_mpa
    high = stresses[-1] if high_mpa is None else high_mpa
    tamb = float(cfg["environment"]["chamber"]["setpoint_c"]) if tamb_c is None else tamb_c
    t_act_s = float(cfg["trial"]["buffer_s"])
    t_first_s = t_act_s + 8.0          # fully actuated and settled by then (the ramp takes ~3 s)
    changes = []
    for k in range(2 * cycles):
        changes.append((t_first_s + k * hold_s, high if k % 2 == 0 else low))
    end_s = t_first_s + 2 * cycles * hold_s
    scenario = Scenario(tamb_c=tamb, stress_mpa=low, stress_changes=tuple(changes), chamber_phase=0.5)
    sim = simulate(
        cfg, make_controller(cfg, "no-priming"), scenario, seed=seed, duration_s=end_s + 0.5,
        commands=[(t_act_s, Command.ACTUATE)],
    )
    t = np.asarray(sim.t_s)
    ends = [t_first_s] + [c[0] for c in changes[1:]] + [end_s]

    def shift_pct(length_mm: np.ndarray) -> tuple[float, list[float]]:
        plateaus = [float(np.median(length_mm[(t >= t_end - 2.0) & (t < t_end)])) for t_end in ends]
        # plateau 0 and every even one are at low stress; the wire is longer at high stress
        diffs = [abs(plateaus[i] - plateaus[i + 1]) for i in range(len(plateaus) - 1)]
        return 100.0 * float(np.mean(diffs)) / mx.NOMINAL_LENGTH_MM, plateaus

    # the bench's measurement (the encoder, as Fig. 7.30) and the plant's true length, free of the
    # encoder's 1/72 mm counts and noise: what the condition-C adjustment uses
    measured_pct, plateaus = shift_pct(np.asarray(sim.displacement_mm))
    plant = cfg["plant"]
    sigma = np.asarray(sim.truth_stress_mpa)
    true_length_mm = 1000.0 * WireModel.from_config(plant).length_m * (
        1.0 + sigma / (plant["strain"]["austenite_modulus_gpa"] * 1e3) + np.asarray(sim.truth_strain_pct) / 100.0)
    true_pct, _ = shift_pct(true_length_mm)
    return {
        "zero_shift_pct": measured_pct,
        "zero_shift_true_pct": true_pct,
        "low_stress_mpa": low,
        "high_stress_mpa": high,
        "tamb_c": tamb,
        "plateaus_mm": plateaus,
        "seed": seed,
    }

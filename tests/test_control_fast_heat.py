"""fast-heat and allston (smad/control/fast_heat.py, allston.py): the threshold's derivation, the
worst-case temperature bound, the state machines, and the hold rules judged on the plant's truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smad.config import load_config, with_overrides
from smad.control.allston import ReverseOnsetDetector
from smad.control.base import Command, State
from smad.control.fast_heat import (
    FastHeatBurst,
    branch_minimum,
    branch_temp_c,
    done_resistance_ohm,
    done_temp_c,
    heating_resistance_scalar,
)
from smad.control.registry import make_controller
from smad.emulation.scenario import Scenario
from smad.plant.material import WireModel
from smad.sim.loop import simulate

CFG = load_config()
MODEL = WireModel.from_config(CFG.controller.model)
FH = CFG.controller.fast_heat
ARM_S, ACT_S, REL_S, END_S = 0.5, 6.0, 9.0, 11.0


def _run(cfg, name: str, scenario: Scenario, commands=None, seed: int = 3, end_s: float = END_S):
    commands = commands or [(ARM_S, Command.ARM), (ACT_S, Command.ACTUATE), (REL_S, Command.RELEASE)]
    ctl = make_controller(cfg, name)
    sim = simulate(cfg, ctl, scenario, seed=seed, duration_s=end_s, commands=commands)
    return ctl, sim


def _reasons(sim, t_from: float = 0.0) -> list[str]:
    return [tr.reason for tr in sim.transitions if tr.t_s >= t_from]


def _transition(sim, prefix: str):
    return next(tr for tr in sim.transitions if tr.reason.startswith(prefix))


# ---------------------------------------------------------------- the threshold (unit)

@pytest.mark.parametrize("stress_mpa", [0.0, 101.0, 189.0, 277.0, 400.0])
def test_threshold_is_the_models_resistance_where_the_transformation_is_complete(stress_mpa: float) -> None:
    frac = FH.complete_fraction
    t_done = done_temp_c(MODEL, stress_mpa, frac)
    # (5.12) inverted: the heating branch has 1 - complete_fraction martensite left there
    assert MODEL.martensite_fraction_scalar(t_done, stress_mpa) == pytest.approx(1.0 - frac, abs=1e-9)
    r_thr = done_resistance_ohm(MODEL, stress_mpa, frac)
    assert r_thr == pytest.approx(heating_resistance_scalar(MODEL, t_done, stress_mpa), rel=1e-9)
    t_peak, r_peak = MODEL.peak(stress_mpa)
    t_min, r_min = branch_minimum(MODEL, stress_mpa)
    # it lies on the falling flank: below the peak, past it in T, and clear of the minimum, where R
    # turns up again and a lower threshold would never be crossed
    assert t_peak < t_done < t_min
    assert r_min + 0.01 < r_thr < r_peak - 0.5
    grid = np.linspace(t_peak, t_min, 400)
    r_grid = np.array([heating_resistance_scalar(MODEL, float(t), stress_mpa) for t in grid])
    assert r_grid.min() >= r_min - 1e-9
    # the branch thermometer inverts R on that flank
    assert branch_temp_c(MODEL, stress_mpa, r_thr) == pytest.approx(t_done, abs=0.01)


def test_threshold_scales_with_the_wire_and_a_threshold_too_close_to_the_minimum_is_refused() -> None:
    burst = FastHeatBurst(MODEL, FH, 0.04, 20.0, 320.0, (0.0, 400.0))
    burst.arm(1.03, 189.0)
    low = 189.0 - FH.stress_uncertainty_mpa
    ratio = done_resistance_ohm(MODEL, low, FH.complete_fraction) / MODEL.peak(low)[1]
    assert burst.threshold_ohm == pytest.approx(1.03 * MODEL.peak(189.0)[1] * ratio)
    assert burst.crossed(burst.threshold_ohm - 1e-6) and not burst.crossed(burst.threshold_ohm + 1e-6)
    assert not burst.crossed(math.nan)
    # 99 % transformed is within a few mOhm of the minimum (noise would decide whether R crosses it)
    with pytest.raises(ValueError, match="complete_fraction"):
        make_controller(with_overrides(CFG, {"controller.fast_heat.complete_fraction": 0.99}), "fast-heat")
    # a hold that the limit leaves no room for
    with pytest.raises(ValueError, match="wire_temp_max_c"):
        make_controller(with_overrides(CFG, {"supervisor.wire_temp_max_c": 240.0}), "fast-heat")


@pytest.mark.parametrize("stress_mpa", [101.0, 189.0, 277.0])
@pytest.mark.parametrize("error_mpa", [-50.0, 0.0, 50.0])
def test_threshold_is_crossed_for_any_stress_within_the_estimates_uncertainty(stress_mpa: float,
                                                                              error_mpa: float) -> None:
    """σ̂ from the peak's T̃ can be tens of MPa off; the threshold is still crossed on the true wire's
    branch, at or a little before the designed completion."""
    burst = FastHeatBurst(MODEL, FH, 0.04, 20.0, 320.0, (0.0, 400.0))
    est = stress_mpa + error_mpa
    # anchoring makes c_scaling · g(σ̂) the measured peak, whatever σ̂ is
    burst.arm(MODEL.peak(stress_mpa)[1] / MODEL.peak(est)[1], est)
    r_min = branch_minimum(MODEL, stress_mpa)[1]
    assert burst.threshold_ohm > r_min + 0.01
    # where the true branch crosses it: never later than the designed completion (σ̂ read high by
    # the full uncertainty lands on it), never before 80 % has transformed (σ̂ read low)
    t_cross = branch_temp_c(MODEL, stress_mpa, burst.threshold_ohm)
    xi = MODEL.martensite_fraction_scalar(t_cross, stress_mpa)
    assert 1.0 - FH.complete_fraction - 1e-6 <= xi <= 0.2


def test_worst_case_bound_caps_the_power_so_the_bound_never_passes_the_limit() -> None:
    burst = FastHeatBurst(MODEL, FH, 0.04, 20.0, 320.0, (0.0, 400.0))
    burst.start(100.0)
    # the start rests on the stress range, not on T~: the peak temperature at 400 MPa, + the margin
    assert burst.t_worst_c == pytest.approx(MODEL.peak(400.0)[0] + FH.start_uncertainty_c)
    assert burst.start_bound_c(200.0) == pytest.approx(200.0 + FH.start_uncertainty_c)   # a T~ hotter counts
    # the worst-case model run since the last peak is a bound too: the lower of the two is taken, never below T~
    burst.start(100.0, since_peak_c=120.0)
    assert burst.t_worst_c == pytest.approx(120.0)
    burst.start(100.0, since_peak_c=60.0)
    assert burst.t_worst_c == pytest.approx(100.0)
    # a peak found above the range's top (sigma-hat above it) raises both starts: the min cannot pick f(sigma_max)
    t_hot_peak = MODEL.peak(400.0)[0] + 20.0
    burst.start(100.0, since_peak_c=burst.peak_start_c(t_hot_peak), t_peak_c=t_hot_peak)
    assert burst.t_worst_c == pytest.approx(t_hot_peak + FH.start_uncertainty_c)
    assert burst.peak_start_c(MODEL.peak(100.0)[0]) == pytest.approx(MODEL.peak(400.0)[0] + FH.start_uncertainty_c)
    burst.start(100.0, primed=False, since_peak_c=60.0)            # not primed: T~ + the margin, as before
    assert burst.t_worst_c == pytest.approx(100.0 + FH.start_uncertainty_c)
    burst.start(100.0)
    t_est, a = 100.0, math.exp(-0.04 / MODEL.time_constant_s)
    for _ in range(200):
        p = min(burst.power_w, burst.power_cap_w(20.0))
        burst.advance(p, 20.0)
        t_est = 20.0 + a * (t_est - 20.0) + (1.0 - a) * p / MODEL.conductance_w_c
        assert burst.t_worst_c <= burst.temp_limit_c + 1e-9
        assert t_est <= burst.t_worst_c         # the model's estimate (the supervisor's reading) stays below
    assert burst.power_cap_w(20.0) < burst.power_w   # at the limit: what holding it there takes


# ---------------------------------------------------------------- the state machine (closed loop)

def test_fast_heat_actuates_to_the_threshold_then_holds_and_releases() -> None:
    ctl, sim = _run(CFG, "fast-heat", Scenario(tamb_c=20.0, stress_mpa=189.0))
    t = np.asarray(sim.t_s)
    reasons = _reasons(sim, ACT_S)
    assert [r.split(":")[0] for r in reasons[:3]] == ["actuate command", "hold", "release command"]
    assert "threshold" in reasons[1]
    assert sim.state[-1] in ("COOLDOWN", "IDLE") and ctl.state in (State.COOLDOWN, State.IDLE)
    thr = _transition(sim, "hold: threshold")
    i_cmd = int(np.searchsorted(t, ACT_S))
    i_thr = thr.period_index
    # over-current from the first period after the command up to the threshold record
    duty = np.asarray(sim.duty)
    assert np.all(duty[i_cmd + 1:i_thr + 1] > 0.85)
    assert 3 <= i_thr - i_cmd <= 10
    # the threshold, checked on the truth: R crossed it where the transformation was complete
    xi = np.asarray(sim.truth_xi_m)
    assert xi[i_thr - 1] > 0.01 and xi[i_thr] < 1.0 - FH.complete_fraction + 0.01
    assert sim.resistance_ohm[i_thr] <= thr.values["r_threshold_ohm"] < sim.resistance_ohm[i_thr - 1]
    # then the hold: a holding power, the wire stays transformed and is not heated further
    hold = (t > t[i_thr] + 0.5) & (t < REL_S)
    assert np.all(duty[hold] < 0.4)
    assert np.all(xi[hold] < 0.03)
    temp = np.asarray(sim.truth_temp_c)
    assert np.max(temp[hold]) <= np.max(temp[i_thr - 1:i_thr + 3]) + 1.0
    # release: heat off
    assert np.all(duty[t > REL_S + 0.05] == 0.0)


def test_fast_heat_from_cold_finds_the_peak_on_the_way_up_then_the_threshold() -> None:
    _, sim = _run(CFG, "fast-heat", Scenario(tamb_c=20.0, stress_mpa=277.0),
                  commands=[(0.5, Command.ACTUATE), (4.0, Command.RELEASE)], end_s=5.0)
    reasons = _reasons(sim)
    assert reasons[0].startswith("actuate command (fast heating from cold)")
    assert reasons[1].startswith("burst: resistance peak passed")
    assert reasons[2].startswith("hold: threshold")
    armed = _transition(sim, "burst: resistance peak passed")
    assert armed.values["stress_est_mpa"] == pytest.approx(277.0, abs=40.0)
    i = _transition(sim, "hold: threshold").period_index
    assert sim.truth_xi_m[i] < 0.06


def test_a_burst_that_goes_past_the_branch_minimum_ends_when_r_turns_up(monkeypatch: pytest.MonkeyPatch) -> None:
    from smad.control import fast_heat

    monkeypatch.setattr(fast_heat.FastHeatBurst, "crossed", lambda self, r: False)
    _, sim = _run(CFG, "fast-heat", Scenario(tamb_c=20.0, stress_mpa=189.0), end_s=ACT_S + 1.0)
    end = _transition(sim, "hold: R_sma turned up past the branch minimum")
    i = end.period_index
    assert sim.resistance_ohm[i] > np.nanmin(np.asarray(sim.resistance_ohm)[i - 5:i])
    t_min = branch_minimum(MODEL, 189.0)[0]
    assert sim.truth_xi_m[i] < 0.01 and sim.truth_temp_c[i] < t_min + 40.0


def _burst_to_the_bound(monkeypatch: pytest.MonkeyPatch, plant: dict[str, object]) -> None:
    """Overheating impossible by construction: a wire whose R never crosses the threshold, and whose
    convection is only convection_floor x the model's, is still cut before the supervisor's limit."""
    from smad.control import fast_heat

    monkeypatch.setattr(fast_heat.FastHeatBurst, "crossed", lambda self, r: False)
    monkeypatch.setattr(fast_heat.FastHeatBurst, "turned_up", lambda self, r: False)
    cfg = with_overrides(CFG, {"plant.convection_h_w_m2c": FH.convection_floor * 131.0,
                               "plant.latent_heat_j_kg": 0.0, **plant})
    _, sim = _run(cfg, "fast-heat", Scenario(tamb_c=40.0, stress_mpa=400.0), end_s=ACT_S + 1.5)
    end = _transition(sim, "hold: worst-case temperature bound")
    # a primed burst goes on at the capped power once the bound binds, then the bound ends it: the truth is
    # judged over both
    capped = _transition(sim, "burst: worst-case bound reached, power capped")
    assert capped.t_s < end.t_s
    t = np.asarray(sim.t_s)
    burst = (t >= ACT_S) & (t <= end.t_s)            # truth at the end of each period, to the cut
    limit = CFG.supervisor.wire_temp_max_c
    assert np.max(np.asarray(sim.truth_temp_c)[burst]) < limit - FH.limit_margin_c
    # (the hold after it is C_inner on T~, as in every smad controller's ACTUATE: with half the
    # model's convection its steady state lies twice as far above ambient; docs/fast-heating.md)
    assert np.nanmax(sim.observables["t_est_c"]) < limit
    assert not sim.faults and "FAULT" not in sim.state


def test_a_threshold_never_crossed_ends_at_the_bound_without_overheating_on_the_play_plant(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _burst_to_the_bound(monkeypatch, {"plant.hysteresis": "play", "controller.psi_branch": "hysteresis",
                                      "controller.t_buffer_c": 5.0})


# With half the model's convection the primed wire runs hot of T~ (35 C low on the madill-wang default
# after three re-primes): the bound's start is the model's peak temperature at the top of the stress range
# (a primed wire is at or below its peak), not T~ + start_uncertainty_c, so this holds whatever h is.
def test_a_threshold_never_crossed_ends_at_the_bound_without_overheating_even_with_half_the_convection(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _burst_to_the_bound(monkeypatch, {})


def test_reverse_onset_detector_fires_on_a_rise_above_the_running_minimum_only() -> None:
    det = ReverseOnsetDetector()
    det.restart(0.005, wait_periods=2)
    assert not det.update(5.0) and not det.update(5.1)          # waiting
    for r in (4.90, 4.895, 4.893, math.nan, 4.894, 4.897):      # cooling austenite, noise below delta
        assert not det.update(r)
    assert det.update(4.8985)                                    # 5.5 mOhm above the minimum


def _plant_onset_c(cfg, stress_mpa: float, xi: float) -> float:
    """The plant's own reverse-transformation temperature for a wire with this martensite share."""
    ph = cfg.plant.phase
    centre = ph.cooling_b_c_per_mpa * stress_mpa + ph.c_c - ph.cooling_shift_c
    return centre + math.log(1.0 / xi - 1.0) / ph.a_per_c


def test_allston_precools_only_to_the_reverse_onset_and_returns_faster_than_fast_heat() -> None:
    scenario = Scenario(tamb_c=20.0, stress_mpa=189.0)
    _, fast = _run(CFG, "fast-heat", scenario)
    _, allston = _run(CFG, "allston", scenario)
    reasons = _reasons(allston, ACT_S)
    assert reasons[1].startswith("finish: threshold")
    assert reasons[2].startswith("precool: transformation finished")
    assert reasons[3].startswith("hold: reverse onset")
    t = np.asarray(allston.t_s)
    xi, temp = np.asarray(allston.truth_xi_m), np.asarray(allston.truth_temp_c)
    i_thr = _transition(allston, "precool: transformation finished").period_index
    i_hold = _transition(allston, "hold: reverse onset").period_index
    hold = (t > t[i_hold] + 0.5) & (t < REL_S)
    # the truth: the wire has cooled tens of degrees below fast-heat's hold ...
    fast_hold = (np.asarray(fast.t_s) > t[i_hold] + 0.5) & (np.asarray(fast.t_s) < REL_S)
    assert np.mean(temp[hold]) < np.mean(np.asarray(fast.truth_temp_c)[fast_hold]) - 25.0
    # ... only to the plant's reverse onset: within a few degrees of it, and still transformed
    onset_c = _plant_onset_c(CFG, 189.0, float(np.mean(xi[hold])))
    assert abs(float(np.mean(temp[hold])) - onset_c) < 8.0
    assert np.max(xi[hold]) - xi[i_thr] < 0.04
    # so on release it starts back at once
    rel = np.searchsorted(t, REL_S)
    back_allston = np.flatnonzero(xi[rel:] > xi[rel] + 0.05)[0]
    back_fast = np.flatnonzero(np.asarray(fast.truth_xi_m)[rel:] > fast.truth_xi_m[rel] + 0.05)[0]
    assert back_allston + 3 <= back_fast


def test_allston_reapplies_power_when_r_shows_the_wire_transforming_back() -> None:
    # convection 30 % above the model's: the hold the estimate sets lets the wire drift down into
    # its reverse transformation, and only R can tell
    cfg = with_overrides(CFG, {"plant.convection_h_w_m2c": 1.3 * 131.0})
    _, sim = _run(cfg, "allston", Scenario(tamb_c=20.0, stress_mpa=189.0), end_s=REL_S + 0.5)
    reapplied = [tr for tr in sim.transitions if tr.reason.startswith("hold: R shows the wire transforming back")]
    assert reapplied, _reasons(sim)
    t = np.asarray(sim.t_s)
    t_ref = np.asarray(sim.observables["t_ref_c"])
    power = np.asarray(sim.truth_power_w)
    for tr in reapplied:
        i = tr.period_index
        # R had risen: the detection's values say so, and T_ref steps up, so the power goes up
        assert tr.values["r_ohm"] - tr.values["r_min_ohm"] > tr.values["delta_ohm"]
        assert t_ref[i] > t_ref[i - 1] + 0.5 * CFG.controller.allston.reapply_step_c
        assert power[i + 1] > power[i - 1]
    # each re-apply stops the drift: the wire stays well transformed over the hold
    hold = (t > reapplied[0].t_s) & (t < REL_S)
    assert np.max(np.asarray(sim.truth_xi_m)[hold]) < 0.12


# ---------------------------------------------------------------- a campaign of conditions

SHORT = {"trial.actuate_at_s": 20.0, "trial.actuate_s": 3.0, "trial.cooldown_s": 3.0}


def test_no_supervisor_trip_over_a_campaign_of_conditions() -> None:
    """One trial of every condition's extreme settings (coldest/hottest chamber, heaviest load, fridge
    door, both load changes, the robustness suite's drawn plants) per controller: none faults, and
    the wire is never near the supervisor's limit, by the truth or by T̃."""
    from smad.experiments.campaign import run_specs
    from smad.experiments.conditions import campaign_specs

    cfg = with_overrides(CFG, SHORT)
    keep = {"A/-30C/277MPa", "A/+30C/101MPa", "B/277MPa", "C/h2l", "C/l2h", "R/277MPa", "R/drop"}
    specs = [s for s in campaign_specs(cfg, ["A", "B", "C", "R"], ["fast-heat", "allston"], 1, base_seed=7)
             if s.setting in keep]
    assert len(specs) == 2 * len(keep)
    rows = run_specs(cfg, specs, jobs=1, executor="serial", progress=False)
    limit = CFG.supervisor.wire_temp_max_c
    for r in rows:
        where = f"{r['controller']} {r['setting']} seed {r['seed']}"
        assert "error" not in r, where
        assert not r["faulted"], f"{where}: {r['fault_reason']}"
        assert r["t_est_max_c"] < limit - FH.limit_margin_c, where
        assert r["peak_temp_act_c"] < limit - FH.limit_margin_c, where
        assert 0.0 < r["stroke_90_s"] < 0.6, where
        # the bound starts a primed wire at f(400 MPa) + 10 C whatever its stress (it may not trust T~):
        # with the latent heat it ignores, a heavy R wire's burst can end at it; then the hold finishes
        if not r["setting"].startswith("R/"):
            assert not r["burst_bound_hit"], where


# ---------------------------------------------------------------- the stroke metrics

def test_stroke_times_interpolate_the_2_and_90_percent_crossings_either_way() -> None:
    from smad.experiments.metrics import stroke_times

    t = np.arange(0.0, 3.0, 0.04)
    rise = np.clip((t - 1.0) / 0.5, 0.0, 1.0) * 10.0 + 1.0          # 1 mm -> 11 mm from 1.0 s to 1.5 s
    s = stroke_times(t, rise, 1.0, 3.0, 11.0)
    assert s.stroke_mm == pytest.approx(10.0)
    assert s.delay_s == pytest.approx(0.02 * 0.5, abs=1e-9) and s.done_s == pytest.approx(0.9 * 0.5, abs=1e-9)
    fall = 12.0 - rise                                              # the return: 11 mm -> 1 mm
    back = stroke_times(t, fall, 1.0, 3.0, 1.0)
    assert back.done_s == pytest.approx(0.45, abs=1e-9)
    # a move of a few encoder counts is not timed; nor one that never gets there
    assert math.isnan(stroke_times(t, np.full_like(t, 5.0), 1.0, 3.0, 5.05).done_s)
    assert math.isnan(stroke_times(t, rise, 1.0, 1.3, 11.0).done_s)

"""The fits end to end, from a data directory to calibration overlays (used by the CLI and tests).

Order on a bench: bridge (calibrates R_sma) -> resistance plan recorded with that calibration ->
convection (h) -> phase (a, b, c, needs h) -> resistance (R0M, R0A, slopes, needs h and a, b, c).
The model fits also carry the processing calibration that was in force while the trials were
recorded: an R-T model only means something together with the R_sma it was identified from.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from smad.config import as_config
from smad.identify.bridge import BridgeResult, fit_bridge
from smad.identify.convection import ConvectionResult, ConvectionSettings, fit_convection
from smad.identify.cooling import CoolingResult, fit_cooling
from smad.identify.holds import ResistanceSlopes, holds_of
from smad.identify.model import PROCESSING_CALIBRATION_KEYS
from smad.identify.phase import ESTIMATORS, PhaseResult, fit_phase, fit_phase_paths
from smad.identify.resistance_fit import ResistanceResult, fit_resistance
from smad.identify.steady import SteadyPoints, steady_points
from smad.identify.store import (
    DataSet,
    ResistanceTrial,
    bridge_trials,
    group_sets,
    open_dataset,
    resistance_trials,
)
from smad.identify.thermal import PhaseAStack, ThermalModel
from smad.plant.material import WireModel


def thermal_model(data: DataSet, cfg: Mapping[str, Any], power_model: str = "sense-corrected") -> ThermalModel:
    return ThermalModel.from_config(as_config(cfg).controller.model, data.rates, data.processing, power_model)


def steady_all(
    trials: Sequence[ResistanceTrial], thermal: ThermalModel, h_w_m2c: float, steady_s: float
) -> SteadyPoints:
    """Steady-state points of every trial of every set at this h."""
    n = max(1, round(steady_s / thermal.period_s))
    parts = []
    for set_trials in group_sets(trials):
        stack = PhaseAStack.of(set_trials)
        parts.append(steady_points(stack, stack.temperature(thermal, h_w_m2c), n))
    return SteadyPoints.concat(parts)


def bridge_fit(directory: str | Path, method: str = "auto") -> BridgeResult:
    data = open_dataset(directory, "bridge")
    return fit_bridge(bridge_trials(data), data.processing, method)


def convection_fit(
    directory: str | Path, cfg: Mapping[str, Any], settings: ConvectionSettings | None = None,
    power_model: str = "sense-corrected",
) -> ConvectionResult:
    data = open_dataset(directory, "resistance")
    return fit_convection(resistance_trials(data), thermal_model(data, cfg, power_model),
                          settings or ConvectionSettings(), power_model)


def resistance_slopes(cfg: Mapping[str, Any], thermal: ThermalModel) -> ResistanceSlopes:
    """dR/dT of both phases from the controller's R model (scaled to its wire), R_o from the records'
    processor: what the electrothermal feedback on T̂ needs (holds.electrothermal_gain)."""
    model_cfg = as_config(cfg).controller.model
    wire = WireModel.from_config(model_cfg)
    step0 = float(wire.martensite_resistance_ohm(0.0, 0.0) - wire.austenite_resistance_ohm(0.0, 0.0))
    step = (step0, wire.resistance_scale * (wire.drm_dt_ohm_c - wire.dra_dt_ohm_c),
            wire.resistance_scale * (wire.drm_dstress_ohm_mpa - wire.dra_dstress_ohm_mpa))
    return ResistanceSlopes(wire.resistance_scale * wire.drm_dt_ohm_c, wire.resistance_scale * wire.dra_dt_ohm_c,
                            thermal.sense_ohm, step)


def default_branch_model(cfg: Mapping[str, Any]) -> str:
    """The branch model the controller believes: minor loops (psi_branch: minor-loops) or play."""
    return "madill-wang" if as_config(cfg).controller.psi_branch == "minor-loops" else "play"


def phase_fit(
    directory: str | Path, cfg: Mapping[str, Any], h_w_m2c: float, steady_s: float = 10.0,
    power_model: str = "sense-corrected", estimator: str = "paths", branch_model: str | None = None,
    feedback: bool = True,
) -> PhaseResult:
    """a, b, c from a resistance data set; `paths` models the hold's path and the temperature
    wander along the branch model (default: the controller's, default_branch_model), `steady` is
    the thesis's fit against the steady mean temperature."""
    data = open_dataset(directory, "resistance")
    trials = resistance_trials(data)
    thermal = thermal_model(data, cfg, power_model)
    if estimator == "steady":
        return fit_phase(steady_all(trials, thermal, h_w_m2c, steady_s))
    if estimator != "paths":
        raise ValueError(f"phase estimator {estimator!r} is not one of {ESTIMATORS}")
    phase = as_config(cfg).controller.model.phase
    return fit_phase_paths(holds_of(trials, thermal, h_w_m2c, steady_s), branch_model or default_branch_model(cfg),
                           float(phase.cooling_shift_c), float(phase.cooling_b_c_per_mpa),
                           slopes=resistance_slopes(cfg, thermal) if feedback else None)


def resistance_fit(
    directory: str | Path, cfg: Mapping[str, Any], h_w_m2c: float, abc: tuple[float, float, float],
    steady_s: float = 10.0, power_model: str = "sense-corrected",
) -> ResistanceResult:
    data = open_dataset(directory, "resistance")
    trials = resistance_trials(data)
    model_cfg = as_config(cfg).controller.model
    res = model_cfg.resistance
    pts = steady_all(trials, thermal_model(data, cfg, power_model), h_w_m2c, steady_s)
    return fit_resistance(
        pts, *abc, t0m_c=float(res.t0m_c), t0a_c=float(res.t0a_c),
        resistance_scale=WireModel.from_config(model_cfg).resistance_scale,
    )


def cooling_fit(
    directory: str | Path, cfg: Mapping[str, Any], h_w_m2c: float, abc: tuple[float, float, float],
    steady_s: float = 10.0, power_model: str = "sense-corrected", branch_model: str | None = None,
    feedback: bool = True,
) -> CoolingResult:
    """cooling_shift_c, cooling_b_c_per_mpa from a cooling data set, the heating branch a, b, c fixed."""
    data = open_dataset(directory, "cooling")
    trials = resistance_trials(data)
    preheat_s = float(data.manifest["plan"].get("preheat_s", 0.0))
    thermal = thermal_model(data, cfg, power_model)
    holds = holds_of(trials, thermal, h_w_m2c, steady_s, settle_from_s=preheat_s)
    return fit_cooling(holds, branch_model or default_branch_model(cfg), *abc,
                       slopes=resistance_slopes(cfg, thermal) if feedback else None)


# ------------------------------------------------------------------------------- overlays


def recorded_processing(directory: str | Path) -> dict[str, Any]:
    """processing.* calibration keys in force while a data set was recorded."""
    proc = open_dataset(directory).processing
    return {"processing": {k: proc[k] for k in PROCESSING_CALIBRATION_KEYS}}


def convection_overlay(result: ConvectionResult) -> dict[str, Any]:
    return {"controller": {"model": {"convection_h_w_m2c": round(result.h_six_point_w_m2c, 4)}}}


def phase_overlay(result: PhaseResult) -> dict[str, Any]:
    return {"controller": {"model": {"phase": {
        "a_per_c": float(result.a_per_c), "b_c_per_mpa": float(result.b_c_per_mpa), "c_c": float(result.c_c),
    }}}}


def cooling_overlay(result: CoolingResult) -> dict[str, Any]:
    return {"controller": {"model": {"phase": {
        "cooling_shift_c": float(result.cooling_shift_c), "cooling_b_c_per_mpa": float(result.cooling_b_c_per_mpa),
    }}}}


def resistance_overlay(result: ResistanceResult) -> dict[str, Any]:
    return {"controller": {"model": {"resistance": {k: float(v) for k, v in result.params.items()}}}}


def merge(*overlays: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for ov in overlays:
        _merge_into(out, ov)
    return out


def _merge_into(base: dict[str, Any], new: Mapping[str, Any]) -> None:
    for k, v in new.items():
        if isinstance(v, Mapping):
            _merge_into(base.setdefault(k, {}), v)
        else:
            base[k] = v


__all__ = [
    "bridge_fit",
    "convection_fit",
    "convection_overlay",
    "cooling_fit",
    "cooling_overlay",
    "default_branch_model",
    "merge",
    "phase_fit",
    "phase_overlay",
    "recorded_processing",
    "resistance_fit",
    "resistance_overlay",
    "resistance_slopes",
    "steady_all",
    "thermal_model",
]

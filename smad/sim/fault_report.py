"""Fault injection in simulated time: when each injected fault was detected and what followed."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from smad.chain.faults import FAULT_NAMES, FaultSpec
from smad.sim.loop import SimResult, control_cutoff_samples


def fault_outcomes(cfg: Mapping[str, Any], specs: Sequence[FaultSpec], sim: SimResult) -> list[dict[str, Any]]:
    """One entry per injected fault: {name, injected_at_s, detected_at_s, detected_as, latency_ms,
    state_after, max_duty_after}. detected_at_s is when the control step that latched it ran.

    The emulated board applies a fault from the first PWM period that starts at or after its
    time, so latency_ms counts from that onset (within a period, the fault is not there yet).
    """
    control_offset_s = control_cutoff_samples(cfg) / cfg["rates"]["sample_hz"]
    period_s = 1.0 / cfg["rates"]["pwm_hz"]
    out = []
    for spec in specs:
        onset_s = math.ceil(spec.t_s / period_s - 1e-9) * period_s
        hit = next(((t, f) for t, f in sim.faults if t + control_offset_s >= spec.t_s), None)
        if hit is None:
            out.append({"name": spec.name, "injected_at_s": spec.t_s, "detected_at_s": None,
                        "detected_as": None, "latency_ms": None, "state_after": sim.state[-1] if sim.state else None,
                        "max_duty_after": _max_after(sim, spec.t_s)})
            continue
        t_detect = hit[0] + control_offset_s
        k = int(np.searchsorted(sim.t_s, hit[0]))
        out.append({
            "name": spec.name,
            "injected_at_s": spec.t_s,
            "onset_s": round(onset_s, 4),
            "detected_at_s": round(t_detect, 4),
            "detected_as": hit[1].name,
            "latency_ms": round((t_detect - onset_s) * 1e3, 1),
            "state_after": sim.state[min(k, len(sim.state) - 1)],
            # the duty the board ran in every period after the one in which it was detected
            "max_duty_after": float(np.max(sim.duty[k + 1:])) if k + 1 < len(sim.duty) else 0.0,
        })
    return out


def _max_after(sim: SimResult, t_s: float) -> float:
    k = int(np.searchsorted(sim.t_s, t_s))
    return float(np.max(sim.duty[k:])) if k < len(sim.duty) else math.nan


def bench_faults(cfg: Mapping[str, Any], seeds: Sequence[int] = (1, 2, 3)) -> dict[str, Any]:
    """Inject every fault while the wire is primed, at several phases of the PWM period."""
    from smad.control.base import Command
    from smad.control.registry import make_controller
    from smad.sim.loop import TrialInput, simulate_many
    from smad.sim.scenario import Scenario

    trials, specs = [], []
    for name in FAULT_NAMES:
        for j, seed in enumerate(seeds):
            # spread the onsets over the PWM period: before, inside and after the ON window
            spec = FaultSpec(name, 15.0 + 0.001 + 0.04 * j / len(seeds))
            specs.append(spec)
            trials.append(TrialInput(
                make_controller(cfg, "priming"), Scenario(tamb_c=0.0, stress_mpa=189.0, faults=(spec,)),
                seed, 17.0, ((2.0, Command.ARM),),
            ))
    results = simulate_many(cfg, trials)
    per_fault: dict[str, Any] = {}
    for spec, sim in zip(specs, results, strict=True):
        (row,) = fault_outcomes(cfg, [spec], sim)
        entry = per_fault.setdefault(spec.name, {"latency_ms": [], "detected_as": set(), "max_duty_after": 0.0})
        entry["latency_ms"].append(row["latency_ms"])
        entry["detected_as"].add(row["detected_as"])
        entry["max_duty_after"] = max(entry["max_duty_after"], row["max_duty_after"])
    summary = {}
    for name, e in per_fault.items():
        lat = [x for x in e["latency_ms"] if x is not None]
        summary[name] = {
            "detected": len(lat) == len(e["latency_ms"]),
            "detected_as": sorted(x for x in e["detected_as"] if x),
            "latency_ms_max": max(lat) if lat else None,
            "latency_ms_mean": round(sum(lat) / len(lat), 1) if lat else None,
            "max_duty_after": e["max_duty_after"],
        }
    return {"clock": "simulated", "control_period_ms": 1e3 / cfg["rates"]["pwm_hz"], "goal_latency_ms": 80.0,
            "faults": summary}


def bench_faults_wall(cfg: Mapping[str, Any], onset_s: float = 4.013) -> dict[str, Any]:
    """The same faults on the wall clock: the daemon's runtime on the virtual board, in-process."""
    import time

    from smad.board.virtual import VirtualBoard
    from smad.control.registry import make_controller
    from smad.runtime.service import Runtime
    from smad.sim.scenario import Scenario, scenario_from_config

    period_s = 1.0 / cfg["rates"]["pwm_hz"]
    control_offset_s = control_cutoff_samples(cfg) / cfg["rates"]["sample_hz"]
    base = scenario_from_config(cfg)
    out = {}
    for name in FAULT_NAMES:
        scenario = Scenario(tamb_c=base.tamb_c, stress_mpa=base.stress_mpa, faults=(FaultSpec(name, onset_s),))
        board = VirtualBoard(cfg, scenario)
        runtime = Runtime(cfg, board, make_controller(cfg, "priming"))
        runtime.start()
        time.sleep(0.3)
        runtime.command("arm", {})
        deadline = time.monotonic() + onset_s + 2.0
        while runtime.pipeline.fault is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.2)
        fault, t_fault = runtime.pipeline.fault, runtime.pipeline.fault_t_s
        duty_after = max(board.duty_log[round((t_fault + period_s) / period_s) + 1:] or [0.0]) if fault else None
        runtime.stop("bench")
        onset = math.ceil(onset_s / period_s - 1e-9) * period_s
        out[name] = {
            "detected_as": None if fault is None else fault.name,
            "latency_ms": None if fault is None else round((t_fault + control_offset_s - onset) * 1e3, 1),
            "max_duty_after": duty_after,
        }
    return {"clock": "wall (virtual board)", "faults": out}

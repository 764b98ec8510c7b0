"""What happens around the wire during a run: ambient, load, door openings, injected faults."""

from __future__ import annotations

from dataclasses import dataclass, field

from smad.chain.faults import FaultSpec


@dataclass(frozen=True)
class Scenario:
    tamb_c: float = 20.0                                   # chamber setpoint
    stress_mpa: float = 189.0                              # initial wire stress (the hanging mass)
    stress_changes: tuple[tuple[float, float], ...] = ()   # (t_start_s, new_stress_mpa), ramped
    door_openings: tuple[tuple[float, float], ...] = ()    # (t_open_s, t_close_s)
    chamber_phase: float = 0.0                             # bang-bang phase, 0..1
    ambient_ramp_c_s: float = 0.0                          # a steady drift on top (robustness runs)
    faults: tuple[FaultSpec, ...] = field(default_factory=tuple)

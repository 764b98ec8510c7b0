"""The trial protocol of thesis 7.2 (priming) and 7.2.1 (no priming), as a command schedule.

A trial is a fixed list of operator commands at fixed times; everything else (when preheat ends,
when the peak is reached) is up to the controller and the plant. All durations come from
cfg["trial"], so a shortened protocol (tests, quick looks) is a config override, not a code path.

Priming (Fig. 7.1):     buffer | ARM -> preheat -> maintain | ACTUATE (at 60 s) 10 s | RELEASE, cool 20 s
No priming (Fig. 7.3):  buffer | ACTUATE right after the buffer, 20 s             | RELEASE, cool 20 s
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from smad.control.base import Command

# The controllers that skip preheat and maintenance (7.1); every other registered controller
# (the priming controller and El Dib's probing baselines) primes before the actuation command.
NON_PRIMING_CONTROLLERS: frozenset[str] = frozenset({"no-priming"})


def uses_priming(controller_name: str) -> bool:
    return controller_name not in NON_PRIMING_CONTROLLERS


@dataclass(frozen=True)
class TrialPlan:
    """When the operator acts during one trial, and the segments the metrics look at."""

    priming: bool
    buffer_s: float          # end of the inactive buffer (ARM for priming trials)
    actuate_at_s: float      # the actuation command time
    release_at_s: float      # end of the actuation segment: RELEASE, duty 0
    duration_s: float        # end of the cool-down segment = end of the trial
    commands: tuple[tuple[float, Command], ...]

    @property
    def actuate_s(self) -> float:
        return self.release_at_s - self.actuate_at_s

    @property
    def maintain_window_s(self) -> tuple[float, float]:
        """The longest span maintenance can occupy (preheat ends somewhere after buffer_s)."""
        return (self.buffer_s, self.actuate_at_s) if self.priming else (self.actuate_at_s, self.actuate_at_s)


def plan_trial(cfg: Mapping[str, Any], priming: bool) -> TrialPlan:
    """The command schedule of one trial from cfg["trial"] (7.2 / 7.2.1)."""
    trial = cfg["trial"]
    buffer_s = float(trial["buffer_s"])
    cooldown_s = float(trial["cooldown_s"])
    if priming:
        actuate_at_s = float(trial["actuate_at_s"])
        if actuate_at_s <= buffer_s:
            raise ValueError(
                f"trial.actuate_at_s ({actuate_at_s} s) must come after trial.buffer_s ({buffer_s} s): "
                "preheat and maintenance need time between them"
            )
        release_at_s = actuate_at_s + float(trial["actuate_s"])
        commands = (
            (buffer_s, Command.ARM),
            (actuate_at_s, Command.ACTUATE),
            (release_at_s, Command.RELEASE),
        )
    else:
        # 7.2.1: no preheat/maintenance; the longer actuation segment leaves room for the delay.
        actuate_at_s = buffer_s
        release_at_s = actuate_at_s + float(trial["no_priming_actuate_s"])
        commands = ((actuate_at_s, Command.ACTUATE), (release_at_s, Command.RELEASE))
    return TrialPlan(
        priming=priming,
        buffer_s=buffer_s,
        actuate_at_s=actuate_at_s,
        release_at_s=release_at_s,
        duration_s=release_at_s + cooldown_s,
        commands=commands,
    )


def plan_for_controller(cfg: Mapping[str, Any], controller_name: str) -> TrialPlan:
    return plan_trial(cfg, uses_priming(controller_name))


__all__ = ["NON_PRIMING_CONTROLLERS", "TrialPlan", "plan_for_controller", "plan_trial", "uses_priming"]

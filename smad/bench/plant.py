"""`smad bench plant`: how fast the emulated hardware and the data processor run."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from smad.emulation.board import EmulatedBoards
from smad.emulation.scenario import Scenario
from smad.processing.processor import DataProcessor
from smad.timing import control_cutoff_samples


def _run(cfg: Mapping[str, Any], seconds: float, seed: int, rows: int) -> tuple[float, float, int, float]:
    """Open loop, duty stepping every 2 s; `rows` independent boards in lockstep.

    Returns (simulated board-seconds, wall seconds, samples, CPU seconds of this process).
    """
    boards = EmulatedBoards(
        cfg, [Scenario(tamb_c=-10.0 + i, stress_mpa=189.0) for i in range(rows)], [seed + i for i in range(rows)]
    )
    processor = DataProcessor(cfg)
    cutoff = control_cutoff_samples(cfg)
    n_periods = round(seconds / boards.period_s)
    per_step = round(2.0 / boards.period_s)
    duties = np.random.default_rng(seed).uniform(0.0, 0.3, size=(n_periods // per_step + 1, rows))
    start = time.perf_counter()
    cpu0 = time.process_time()
    for k in range(n_periods):
        blocks, _ = boards.run_period(duties[k // per_step])
        reduced = processor.reduce(blocks[:, :cutoff])
        t_s = boards.t_s
        for i in range(rows):  # the records a controller would get
            processor.record(reduced, i, k, t_s, cutoff)
    wall_s = time.perf_counter() - start
    cpu_s = time.process_time() - cpu0
    return n_periods * boards.period_s * rows, wall_s, n_periods * boards.samples_per_period * rows, cpu_s


def bench_plant(cfg: Mapping[str, Any], seconds: float, seed: int = 0, rows: int = 16) -> dict:
    """Plant + chain + processing at 5 kHz, one PWM period per call, single board and batched.

    A short run first loads the compiled kernels (numba's on-disk cache), so neither figure
    includes that once-per-process cost. The CPU-time factor is the steadier one on a shared
    machine: other processes stretch the wall clock, not this process's CPU seconds."""
    _run(cfg, 1.0, seed, 1)
    _run(cfg, 1.0, seed, rows)
    single_sim, single_wall, _, _ = _run(cfg, seconds, seed, 1)
    batch_sim, batch_wall, batch_samples, batch_cpu = _run(cfg, seconds, seed, rows)
    return {
        "realtime_factor": round(batch_sim / batch_wall, 1),
        "realtime_factor_cpu": round(batch_sim / batch_cpu, 1),
        "realtime_factor_single_board": round(single_sim / single_wall, 1),
        "boards_in_lockstep": rows,
        "sim_seconds_per_board": seconds,
        "wall_seconds": round(batch_wall, 4),
        "us_per_board_period": round(batch_wall / (batch_sim / 0.04) * 1e6, 2),
        "us_per_period_single_board": round(single_wall / (single_sim / 0.04) * 1e6, 2),
        "samples": batch_samples,
        "samples_per_s": round(batch_samples / batch_wall),
        "goal_realtime_factor": 5000,
    }

"""`smad bench plant`: how fast the emulated hardware and the data processor run."""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from smad.cli import config_from_args, group
from smad.processing.processor import DataProcessor
from smad.sim.board import EmulatedBoard
from smad.sim.loop import control_cutoff_samples
from smad.sim.scenario import Scenario


def bench_plant(cfg: dict, seconds: float, seed: int = 0) -> dict:
    """Plant + chain + processing at 5 kHz, one PWM period per call, duty stepping every 2 s."""
    board = EmulatedBoard(cfg, Scenario(tamb_c=-10.0, stress_mpa=189.0), seed)
    processor = DataProcessor(cfg)
    cutoff = control_cutoff_samples(cfg)
    n_periods = round(seconds / board.period_s)
    per_step = round(2.0 / board.period_s)
    duties = np.random.default_rng(seed).uniform(0.0, 0.3, size=n_periods // per_step + 1)
    start_cpu = time.process_time()
    start = time.perf_counter()
    for k in range(n_periods):
        block, _ = board.run_period(float(duties[k // per_step]))
        processor.process(block[:cutoff], k, board.t_s)
    wall_s = time.perf_counter() - start
    cpu_s = time.process_time() - start_cpu
    sim_s = n_periods * board.period_s
    return {
        "realtime_factor": round(sim_s / wall_s, 1),
        "sim_seconds": sim_s,
        "wall_seconds": round(wall_s, 4),
        "cpu_seconds": round(cpu_s, 4),
        "periods": n_periods,
        "samples": n_periods * board.samples_per_period,
        "us_per_period": round(wall_s / n_periods * 1e6, 2),
        "goal_realtime_factor": 5000,
    }


def _pin_one_core() -> None:
    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})


def _bench_plant_cmd(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    _pin_one_core()
    result = bench_plant(cfg, args.seconds, args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>20}: {value}")
    return 0


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    bench = group(sub, "bench", "benchmarks: print figures, never pass/fail")
    p = bench.add_parser(
        "plant", parents=[common],
        help="realtime factor of plant + chain + processing at 5 kHz on one core",
        description="Run the emulated wire, electronics and data processor open loop (duty steps "
        "every 2 s) as fast as one core allows and report simulated seconds per wall second.",
    )
    p.add_argument("--seconds", type=float, default=120.0, help="simulated seconds (default 120)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench_plant_cmd)

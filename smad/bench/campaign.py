"""`smad bench campaign`: how fast complete trials run, and how a campaign scales with --jobs.

Figures only; nothing here passes or fails. A "complete trial" is the whole closed loop of
`smad sim trial`: emulated board (plant, chain, 5 kHz samples), data processor, controller and the
metrics, for the full protocol of 7.2 (90 s simulated; 42 s without priming).

Every wall-clock figure has a CPU-time twin (the process's, and the pool workers' own for --jobs):
on a machine shared with other jobs the wall clock measures them as much as smad, so the load
average is reported beside them. With a multi-channel config (--config config/quad.yaml) the trials
run as the channels of boards, C to a board, as `smad sim campaign` runs them.
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib
import math
import multiprocessing
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from smad.experiments.campaign import _chunks, guarded_chunk, run_specs
from smad.experiments.conditions import TrialSpec, campaign_specs
from smad.experiments.protocol import plan_for_controller
from smad.experiments.trial import run_trial, run_trial_chunk

THESIS_CONTROLLERS = ("priming", "no-priming")


@contextmanager
def one_core() -> Iterator[int | None]:
    """Pin this process to one CPU for the duration (restored after, so pool workers get all)."""
    if not hasattr(os, "sched_setaffinity"):
        yield None
        return
    before = os.sched_getaffinity(0)
    cpu = sorted(before)[-1]
    os.sched_setaffinity(0, {cpu})
    try:
        yield cpu
    finally:
        os.sched_setaffinity(0, before)


def thesis_specs(cfg: Mapping[str, Any], seed: int = 0) -> list[TrialSpec]:
    """The 350 trials of chapter 7: A with both controllers (300), B (30), C (20)."""
    return campaign_specs(cfg, ("A", "B", "C"), THESIS_CONTROLLERS, 10, seed)


def _sim_seconds(cfg: Mapping[str, Any], specs: Sequence[TrialSpec]) -> float:
    return float(sum(plan_for_controller(cfg, s.controller).duration_s for s in specs))


def _spread(specs: Sequence[TrialSpec], n: int) -> list[TrialSpec]:
    """n specs evenly spread over the list, so a batch has the campaign's mix of trial kinds."""
    if n >= len(specs):
        return list(specs)
    step = len(specs) / n
    return [specs[int(i * step)] for i in range(n)]


def _board_spread(specs: Sequence[TrialSpec], n: int, channels: int) -> list[TrialSpec]:
    """_spread for a C-channel config: n trials as n / C whole boards, each of C trials that share a
    board in a campaign (condition and chamber setpoint), so no board runs idle filler channels."""
    if channels <= 1:
        return _spread(specs, n)
    kinds: dict[tuple[Any, ...], list[TrialSpec]] = {}
    for spec in specs:
        kinds.setdefault((spec.plant_overrides, spec.condition, spec.tamb_c), []).append(spec)
    boards = [kind[i:i + channels] for kind in kinds.values() for i in range(0, len(kind) - channels + 1, channels)]
    return [spec for board in _spread(boards, max(1, n // channels)) for spec in board]


def _warm(cfg: Mapping[str, Any] | None = None, spec: TrialSpec | None = None) -> int:
    """Import what a trial needs and run one (numba's kernel caches load on first use), so worker
    start-up, which a campaign worker pays once, is timed apart from the trials."""
    for module in ("smad.control.registry", "smad.sim.loop", "smad.experiments.trial"):
        importlib.import_module(module)
    if cfg is not None and spec is not None:
        run_trial_chunk(cfg, [spec])

    time.sleep(0.2)   # hold this worker so the next warm-up lands on another one
    return os.getpid()


def _timed_chunk(cfg: Mapping[str, Any], chunk: Sequence[TrialSpec]) -> tuple[list[dict[str, Any]], float]:
    """A campaign worker's chunk and the CPU seconds this worker spent on it."""
    cpu0 = time.process_time()
    rows = guarded_chunk(run_trial, cfg, chunk)
    return rows, time.process_time() - cpu0


def _time_batch(
    cfg: Mapping[str, Any], batch: Sequence[TrialSpec], jobs: int
) -> tuple[float, float, float, int]:
    """(start-up s, batch wall s, batch CPU s of the workers, errors) for `batch` at `jobs` workers, as
    run_specs runs it."""
    if jobs <= 1:
        start, cpu0 = time.perf_counter(), time.process_time()
        rows = run_specs(cfg, batch, jobs=1, executor="process", progress=False)
        wall, cpu_s = time.perf_counter() - start, time.process_time() - cpu0
        return 0.0, wall, cpu_s, sum(1 for r in rows if "error" in r)
    ctx = multiprocessing.get_context("spawn")
    start = time.perf_counter()
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        warm = min(batch, key=lambda s: plan_for_controller(cfg, s.controller).duration_s)
        list(pool.map(_warm_task, [cfg] * jobs, [warm] * jobs))
        startup = time.perf_counter() - start
        start = time.perf_counter()
        chunks = _chunks(batch, jobs, channels=_channel_count(cfg))
        parts = list(pool.map(_timed_chunk, [cfg] * len(chunks), chunks))
        wall = time.perf_counter() - start
    rows = [row for part, _ in parts for row in part]
    return startup, wall, sum(cpu for _, cpu in parts), sum(1 for r in rows if "error" in r)


def _channel_count(cfg: Mapping[str, Any]) -> int:
    from smad.config import as_config

    return as_config(cfg).channel_count


def _warm_task(cfg: Mapping[str, Any], spec: TrialSpec) -> int:
    return _warm(cfg, spec)


def bench_campaign(
    cfg: Mapping[str, Any], trials: int = 16, jobs_levels: Sequence[int] = (1, 2), pool_trials: int = 32,
    seed: int = 0,
) -> dict[str, Any]:
    full = thesis_specs(cfg, seed)
    channels = _channel_count(cfg)
    load_before = _load_average()
    # One core: the same number of trials of each controller, from across condition A.
    per_ctrl: dict[str, dict[str, float]] = {}
    with one_core() as cpu:
        total_sim = total_wall = total_cpu = 0.0
        for ctrl in THESIS_CONTROLLERS:
            specs = _board_spread([s for s in full if s.controller == ctrl and s.condition == "A"], trials, channels)
            # one short trial first: imports and numba's kernel cache load once per process, which a
            # campaign worker pays once, not per batch
            run_trial_chunk(cfg, specs[:1])
            start, cpu0 = time.perf_counter(), time.process_time()
            run_trial_chunk(cfg, specs)  # one lockstep batch, as a campaign worker runs them
            wall, cpu_s = time.perf_counter() - start, time.process_time() - cpu0
            sim = _sim_seconds(cfg, specs)
            per_ctrl[ctrl] = {"trials": len(specs), "sim_seconds": sim, "wall_seconds": round(wall, 3),
                              "cpu_seconds": round(cpu_s, 3), "realtime_factor": round(sim / wall, 1),
                              "realtime_factor_cpu": round(sim / cpu_s, 1),
                              "trials_per_cpu_s": round(len(specs) / cpu_s, 2),
                              "trials_per_wall_s": round(len(specs) / wall, 2)}
            total_sim += sim
            total_wall += wall
            total_cpu += cpu_s
    realtime = total_sim / total_wall

    scaling: dict[str, dict[str, float]] = {}
    batch = _board_spread(full, pool_trials, channels)
    batch_sim = _sim_seconds(cfg, batch)
    for jobs in jobs_levels:
        startup, wall, cpu_s, errors = _time_batch(cfg, batch, jobs)
        scaling[str(jobs)] = {
            "trials": len(batch),
            "startup_seconds": round(startup, 3),
            "wall_seconds": round(wall, 3),
            "cpu_seconds": round(cpu_s, 3),     # the workers' own, summed
            "trials_per_s": round(len(batch) / wall, 3),
            "trials_per_cpu_s": round(len(batch) / cpu_s, 3) if cpu_s > 0 else None,
            "sim_s_per_wall_s": round(batch_sim / wall, 1),
            "sim_s_per_cpu_s": round(batch_sim / cpu_s, 1) if cpu_s > 0 else None,
            "errors": errors,
        }
    thesis_sim = _sim_seconds(cfg, full)
    # start-up once, then the steady rate of the warm pool
    projected = {
        jobs: round(v["startup_seconds"] + thesis_sim / v["sim_s_per_wall_s"], 1)
        for jobs, v in scaling.items() if v["sim_s_per_wall_s"]
    }
    # the same on cores of their own: J workers each at its measured CPU rate (start-up as measured)
    projected_cpu = {
        jobs: round(v["startup_seconds"] + thesis_sim / (int(jobs) * v["sim_s_per_cpu_s"]), 1)
        for jobs, v in scaling.items() if v["sim_s_per_cpu_s"]
    }
    base = scaling.get("1")
    speedup = {
        jobs: round(v["sim_s_per_wall_s"] / base["sim_s_per_wall_s"], 2) for jobs, v in scaling.items()
    } if base else {}
    return {
        "channels": channels,
        "load_average": {"before": load_before, "after": _load_average()},
        "realtime_factor": round(realtime, 1),
        "realtime_factor_cpu": round(total_sim / total_cpu, 1),
        "one_core": {"cpu": cpu, "sim_seconds": total_sim, "wall_seconds": round(total_wall, 3),
                     "cpu_seconds": round(total_cpu, 3),
                     "per_controller": per_ctrl},
        "jobs_scaling": scaling,
        "speedup_vs_jobs_1": speedup,
        "thesis_evaluation": {
            "trials": len(full),
            "sim_seconds": thesis_sim,
            "projected_wall_s_one_core": round(thesis_sim / realtime, 1),
            "projected_wall_s_by_jobs": projected,
            "projected_wall_s_by_jobs_own_cores": projected_cpu,
            "note": "projection = pool start-up + simulated seconds / warm-pool rate; jobs 1 runs "
                    "in-process as `smad sim campaign --jobs 1` does; _own_cores: each worker at its "
                    "CPU-time rate, as on cores no other job uses",
        },
        "cpu_count": os.cpu_count(),
    }


def _best_cpu_s(cfg: Mapping[str, Any], specs: Sequence[TrialSpec], repeats: int) -> float:
    """The least process CPU seconds of `repeats` runs of one lockstep batch (the first run of a
    process loads the kernels: warm before)."""
    best = math.inf
    for _ in range(repeats):
        cpu0 = time.process_time()
        run_trial_chunk(cfg, specs)
        best = min(best, time.process_time() - cpu0)
    return best


def _physics_us(cfg: Mapping[str, Any], rows: int, periods: int = 2250) -> float:
    """CPU us a period of the emulated board alone (plant, chain, samples) for `rows` one-wire rows."""
    from smad.emulation.board import EmulatedBoards
    from smad.emulation.scenario import Scenario

    boards = EmulatedBoards(cfg, [Scenario(tamb_c=20.0, stress_mpa=189.0)] * rows, list(range(rows)))
    duty = np.full(rows, 0.3)
    boards.run_period(duty)
    cpu0 = time.process_time()
    for _ in range(periods):
        boards.run_period(duty)
    return (time.process_time() - cpu0) / periods * 1e6


def bench_channels(cfg: Mapping[str, Any], repeats: int = 3, seed: int = 0) -> dict[str, Any]:
    """Issue 14's "a campaign over N channels is N times the trials per second": CPU seconds (best of
    `repeats`, the runs interleaved) of condition-A priming trials run as one board of C channels,
    as one one-wire board (1 trial), as C one-wire rows in lockstep, and as 4 boards against 4 C rows.

    ratio_board = (trials per CPU s of one C-channel board) / (that of one one-wire board): N x is C.
    Its ceiling, were the period layer free per channel, is C T1 / (T1 + (C-1) P), with T1 a one-wire
    board's period and P what the emulated board's physics costs per further wire (measured here too).
    channel_vs_row: a channel against a lockstep row of the one-wire config (1.0: a channel costs what a
    row does). On a shared machine compare the ratios, which are measured back to back, not the figures."""
    from smad.config import as_config

    cfg = as_config(cfg)
    channels = cfg.channel_count
    one = cfg.channel(0)    # channel 1's wire, electronics and settings as a one-channel config
    specs = campaign_specs(cfg, ("A",), ("priming",), 10, seed)   # the same trials on either config
    runs = {"one_wire_board": (one, specs[:1]), "board": (cfg, specs[:channels]),
            "one_wire_rows": (one, specs[:channels]), "boards_4": (cfg, specs[:4 * channels]),
            "one_wire_rows_4": (one, specs[:4 * channels])}
    load_before = _load_average()
    with one_core() as cpu:
        for c, batch in runs.values():
            run_trial_chunk(c, batch[:channels] if c is cfg else batch[:1])   # kernels load once per process
        best = {name: math.inf for name in runs}
        for _ in range(repeats):
            for name, (c, batch) in runs.items():
                best[name] = min(best[name], _best_cpu_s(c, batch, 1))
        phys_1, phys_c = _physics_us(one, 1), _physics_us(one, channels)
    out: dict[str, Any] = {"channels": channels, "cpu": cpu, "load_average": {"before": load_before}}
    for name, (_, batch) in runs.items():
        out[name] = {"trials": len(batch), "cpu_seconds": round(best[name], 4),
                     "trials_per_cpu_s": round(len(batch) / best[name], 2)}
    tps = {name: out[name]["trials_per_cpu_s"] for name in runs}
    ratio = tps["board"] / tps["one_wire_board"]
    n_periods = round(plan_for_controller(one, "priming").duration_s / one.timing.period_s)
    t1_us = best["one_wire_board"] / n_periods * 1e6
    # approximate: a constant duty, and one row's chamber advanced in Python where C rows' is compiled
    per_wire_us = max((phys_c - phys_1) / max(channels - 1, 1), 0.0)
    ceiling = channels * t1_us / (t1_us + (channels - 1) * per_wire_us) if channels > 1 else 1.0
    out |= {
        "ratio_board": round(ratio, 2),
        "ratio_board_of_n": round(ratio / channels, 3),
        "channel_vs_row": round(tps["board"] / tps["one_wire_rows"], 3),
        "channel_vs_row_4_boards": round(tps["boards_4"] / tps["one_wire_rows_4"], 3),
        "one_wire_board_us_per_period": round(t1_us, 1),
        "channel_us_per_period": round((best["board"] - best["one_wire_board"]) / n_periods * 1e6
                                       / max(channels - 1, 1), 2),
        "physics_us_per_period": {"one_wire": round(phys_1, 2), f"{channels}_wires": round(phys_c, 2),
                                  "per_further_wire": round(per_wire_us, 2)},
        "ratio_ceiling_physics": round(ceiling, 2),
    }
    out["load_average"]["after"] = _load_average()
    return out


def _load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the OS has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


__all__ = ["bench_campaign", "bench_channels", "one_core", "thesis_specs"]

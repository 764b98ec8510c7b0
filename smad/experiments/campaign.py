"""Campaigns: many trials fanned out over an executor, then grouped into the thesis's statistics.

Executors
  serial          in this process (jobs <= 1 with the default "process" executor is the same)
  process         a local spawn-context process pool of `jobs` workers (concurrent.futures)
  dask:ADDRESS    a running Dask distributed scheduler, e.g. dask:tcp://10.0.0.5:8786
  dask:local[:N]  a throw-away LocalCluster of N single-threaded worker processes (default jobs)
Every trial is a pure function of (config, spec) and carries its own seed, so the executor and the
number of workers never change a result; results come back in spec order whatever the finish order.
With a multi-channel config a trial also depends on the board it shares (its chamber and channel):
boards are packed once for the whole campaign (campaign_chunks), never per chunk, so that holds there
too (a chunk that fails and is rerun trial by trial runs each on a board of its own).
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import json
import math
import multiprocessing
import sys
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from smad.config import config_hash
from smad.experiments.conditions import TrialSpec, stress_label
from smad.experiments.trial import jsonable, pack_boards, run_trial, run_trial_chunk, spec_fields

TrialFn = Callable[[Mapping[str, Any], TrialSpec], dict[str, Any]]
# trials per lockstep batch: numpy's per-call cost is shared by the rows (a 16-trial batch of 90 s
# priming trials ran at 1041x real time per CPU second, 24 at 1114x, 32 at 1113x); more rows per chunk
# make fewer chunks and a longer tail on the pool
CHUNK_TRIALS = 24


def guarded_trial(trial_fn: TrialFn, cfg: Mapping[str, Any], spec: TrialSpec) -> dict[str, Any]:
    """Run one trial; an exception becomes an `error` row so one bad trial cannot sink a campaign."""
    try:
        return trial_fn(cfg, spec)
    except Exception as exc:  # any failure is reported in the row and fails the CLI's exit code
        row: dict[str, Any] = {
            "controller": spec.controller, "condition": spec.condition, "setting": spec.setting,
            "c_scenario": spec.c_scenario, "trial": spec.trial, "tamb_c": spec.tamb_c,
            "stress_mpa": spec.stress_mpa, "final_stress_mpa": spec.final_stress_mpa, "seed": spec.seed,
        }
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=8)
        return row


def guarded_chunk(trial_fn: TrialFn, cfg: Mapping[str, Any], specs: Sequence[TrialSpec]) -> list[dict[str, Any]]:
    """Run a chunk of trials; the default trial runs them as one lockstep batch (several times
    faster per trial), and a chunk that fails is rerun one by one so the bad trial is isolated."""
    if trial_fn is run_trial:
        try:
            return run_trial_chunk(cfg, specs)
        except Exception:
            pass
    return [guarded_trial(trial_fn, cfg, spec) for spec in specs]


def campaign_chunks(
    specs: Sequence[TrialSpec], jobs: int, size: int = CHUNK_TRIALS, channels: int = 1
) -> list[list[int]]:
    """The chunks a campaign runs, as indices into `specs`: up to `size` trials each, at least one chunk
    per worker while there are trials to go round. With a C-channel config the boards are packed once
    for the whole campaign (trial.pack_boards) and a chunk is a run of whole boards, so which trials
    share a board (their chamber, their channel) does not depend on --jobs or on the chunk size."""
    if channels <= 1:
        # a batch runs until its longest trial ends (a finished row still costs its plant step), and the
        # protocol's length is the controller's: chunk each controller's trials apart
        by_controller: dict[str, list[int]] = {}
        for i, spec in enumerate(specs):
            by_controller.setdefault(spec.controller, []).append(i)
        order = [i for idx in by_controller.values() for i in idx]
        n = max(1, min(size, math.ceil(len(specs) / max(jobs, 1))))
        return [order[i:i + n] for i in range(0, len(order), n)]
    boards = pack_boards(specs, channels)
    per = max(1, min(size // channels, math.ceil(len(boards) / max(jobs, 1))))
    return [[i for board in boards[j:j + per] for i in board] for j in range(0, len(boards), per)]


def _chunks(
    specs: Sequence[TrialSpec], jobs: int, size: int = CHUNK_TRIALS, channels: int = 1
) -> list[list[TrialSpec]]:
    """campaign_chunks as lists of specs."""
    return [[specs[i] for i in chunk] for chunk in campaign_chunks(specs, jobs, size, channels)]


def _channels(cfg: Mapping[str, Any]) -> int:
    from smad.config import as_config

    return as_config(cfg).channel_count


def _in_spec_order(n: int, chunks: Sequence[Sequence[int]], results: Sequence[Sequence[dict[str, Any]]]) -> list:
    out: list[Any] = [None] * n
    for chunk, rows in zip(chunks, results, strict=True):
        for i, row in zip(chunk, rows, strict=True):
            out[i] = row
    return out


def _progress(total: int, enabled: bool, desc: str) -> tqdm:
    return tqdm(total=total, file=sys.stderr, disable=not enabled, desc=desc, unit="trial", dynamic_ncols=True)


def _run_serial(cfg: Mapping[str, Any], specs: Sequence[TrialSpec], trial_fn: TrialFn, bar: tqdm) -> list:
    chunks = campaign_chunks(specs, 1, channels=_channels(cfg))
    results = []
    for chunk in chunks:
        results.append(guarded_chunk(trial_fn, cfg, [specs[i] for i in chunk]))
        bar.update(len(chunk))
    return _in_spec_order(len(specs), chunks, results)


def _run_pool(
    cfg: Mapping[str, Any], specs: Sequence[TrialSpec], trial_fn: TrialFn, jobs: int, bar: tqdm
) -> list:
    # spawn, not fork: the parent may hold threads (tqdm monitor, dask) and fork would copy locks.
    ctx = multiprocessing.get_context("spawn")
    chunks = campaign_chunks(specs, jobs, channels=_channels(cfg))
    results: list[Any] = [None] * len(chunks)
    with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        futures = {pool.submit(guarded_chunk, trial_fn, cfg, [specs[i] for i in chunk]): j
                   for j, chunk in enumerate(chunks)}
        _while_workers_run(cfg, specs)
        for fut in cf.as_completed(futures):
            results[futures[fut]] = fut.result()
            bar.update(len(chunks[futures[fut]]))
    return _in_spec_order(len(specs), chunks, results)


def _while_workers_run(cfg: Mapping[str, Any], specs: Sequence[TrialSpec]) -> None:
    """What the idle parent can do for the steps after the trials instead of doing it after them: load
    the plotting library, and for condition C run the plant's zero-shift experiment (Fig. 7.30, memoised
    in smad.experiments.trial; loading the simulation's compiled kernels is most of its cost)."""
    try:
        import matplotlib.pyplot  # noqa: F401  (the campaign's figures)

        if any(spec.condition == "C" for spec in specs):
            from smad.experiments.trial import plant_zero_shift_pct

            plant_zero_shift_pct(cfg)
    except Exception:   # a head start only: the steps after the trials do it again and report failures
        pass


def _run_dask(
    cfg: Mapping[str, Any], specs: Sequence[TrialSpec], trial_fn: TrialFn, target: str, jobs: int, bar: tqdm
) -> list:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if target == "local" or target.startswith("local:"):
        n = int(target.split(":", 1)[1]) if ":" in target else max(jobs, 1)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(target)
    try:
        cfg_future = client.scatter(dict(cfg), broadcast=True)
        # pure=False: two identical specs are still two trials, never a cached result
        chunks = campaign_chunks(specs, jobs, channels=_channels(cfg))
        futures = [
            client.submit(guarded_chunk, trial_fn, cfg_future, [specs[i] for i in chunk], pure=False)
            for chunk in chunks
        ]
        index = {fut.key: i for i, fut in enumerate(futures)}
        results: list[Any] = [None] * len(chunks)
        for fut in as_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            bar.update(len(chunks[i]))
        return _in_spec_order(len(specs), chunks, results)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_specs(
    cfg: Mapping[str, Any],
    specs: Sequence[TrialSpec],
    *,
    jobs: int = 1,
    executor: str = "process",
    trial_fn: TrialFn = run_trial,
    progress: bool = True,
    desc: str = "trials",
) -> list[dict[str, Any]]:
    """Run every spec; rows come back in spec order."""
    with _progress(len(specs), progress, desc) as bar:
        if executor == "serial" or (executor == "process" and jobs <= 1):
            return _run_serial(cfg, specs, trial_fn, bar)
        if executor == "process":
            return _run_pool(cfg, specs, trial_fn, jobs, bar)
        if executor.startswith("dask:"):
            return _run_dask(cfg, specs, trial_fn, executor[len("dask:"):], jobs, bar)
    raise ValueError(f"unknown executor {executor!r}: expected serial, process, dask:ADDRESS or dask:local[:N]")


# ---------------------------------------------------------------- statistics


def _stats(values: Iterable[Any]) -> dict[str, float | int]:
    """Mean and sample standard deviation (n-1, as for the thesis's sets of ten) of finite values."""
    v = np.asarray([x for x in values if x is not None and isinstance(x, (int, float)) and math.isfinite(x)],
                   dtype=np.float64)
    if v.size == 0:
        return {"mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan, "n": 0}
    return {
        "mean": float(np.mean(v)),
        "std": float(np.std(v, ddof=1)) if v.size > 1 else 0.0,
        "min": float(np.min(v)),
        "max": float(np.max(v)),
        "n": int(v.size),
    }


STAT_FIELDS: tuple[str, ...] = (
    "t_ad_s", "t_ad_thesis_s", "t_ad_true_s", "sm_pct", "sv_pct", "sv_min_pct", "sv_max_pct",
    "low_sm_pct", "low_sv_pct", "low_sv_min_pct", "low_sv_max_pct",
    "high_sm_pct", "high_sv_pct", "high_sv_min_pct", "high_sv_max_pct",
    "energy_primed_j", "energy_primed_est_j", "energy_preheat_j", "power_primed_mean_w",
    "tpeak_est_c", "tpeak_true_c", "margin_at_command_c", "preheat_overshoot_c", "tamb_act_c",
    "xi_deficit_max", "maintain_start_s",
)


def group_rows(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One entry per (controller, setting): the mean +- std behind each bar of Figs. 7.11-7.35."""
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["controller"], row["setting"]), []).append(row)
    out = []
    for (controller, setting), members in groups.items():
        first = members[0]
        # A trial that ended in FAULT (the supervisor cut the power) has no valid actuation; like
        # a trial the experimenter would repeat, it is counted but kept out of the statistics.
        ok = [m for m in members if "error" not in m and not m.get("faulted")]
        entry: dict[str, Any] = {
            "controller": controller,
            "setting": setting,
            "condition": first["condition"],
            "c_scenario": first.get("c_scenario"),
            "tamb_c": first["tamb_c"],
            "stress_mpa": first["stress_mpa"],
            "final_stress_mpa": first.get("final_stress_mpa"),
            "trials": len(members),
            "errors": len(members) - len(ok),
            "t_ad_missing": sum(1 for m in ok if not _finite(m.get("t_ad_s"))),
            "unintended_actuation": sum(1 for m in ok if m.get("unintended_actuation")),
            "faulted": sum(1 for m in members if m.get("faulted")),
        }
        for name in STAT_FIELDS:
            if any(name in m for m in ok):
                entry[name] = _stats(m.get(name) for m in ok)
        out.append(entry)
    return out


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _mean(entry: Mapping[str, Any] | None, name: str) -> float:
    if entry is None or name not in entry:
        return math.nan
    return float(entry[name]["mean"])


def improvement_factors(groups: Sequence[Mapping[str, Any]], baseline: str = "no-priming") -> list[dict]:
    """Fig. 7.35: mean t_AD without priming / mean t_AD with, per condition-A setting."""
    base = {g["setting"]: g for g in groups if g["controller"] == baseline and g["condition"] == "A"}
    out = []
    for g in groups:
        if g["controller"] == baseline or g["condition"] != "A" or g["setting"] not in base:
            continue
        num, den = _mean(base[g["setting"]], "t_ad_s"), _mean(g, "t_ad_s")
        out.append({
            "controller": g["controller"], "setting": g["setting"], "tamb_c": g["tamb_c"],
            "stress_mpa": g["stress_mpa"], "factor": num / den if den > 0 else math.nan,
        })
    return out


def _linear_fit(x: Sequence[float], y: Sequence[float]) -> dict[str, float]:
    xa, ya = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = np.isfinite(xa) & np.isfinite(ya)
    if ok.sum() < 2:
        return {"slope": math.nan, "intercept": math.nan, "r2": math.nan}
    slope, intercept = np.polyfit(xa[ok], ya[ok], 1)
    pred = slope * xa[ok] + intercept
    ss_res = float(np.sum((ya[ok] - pred) ** 2))
    ss_tot = float(np.sum((ya[ok] - np.mean(ya[ok])) ** 2))
    return {"slope": float(slope), "intercept": float(intercept), "r2": 1.0 - ss_res / ss_tot if ss_tot else 1.0}


def trends(rows: Sequence[Mapping[str, Any]], groups: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The thesis's qualitative claims, as numbers: t_AD vs T_amb,act per stress (7.5.1.1) and
    vs sigma, SM vs sigma, T_peak vs sigma (linear, below ~130 C)."""
    out: dict[str, Any] = {}
    controllers = sorted({r["controller"] for r in rows})
    for ctrl in controllers:
        a_rows = [r for r in rows if r["controller"] == ctrl and r["condition"] == "A" and "error" not in r]
        if not a_rows:
            continue
        per_stress = {}
        for s in sorted({r["stress_mpa"] for r in a_rows}):
            sel = [r for r in a_rows if r["stress_mpa"] == s]
            per_stress[stress_label(s)] = _linear_fit([r["tamb_act_c"] for r in sel], [r["t_ad_s"] for r in sel])
        a_groups = [g for g in groups if g["controller"] == ctrl and g["condition"] == "A"]
        by_stress_mean = {}
        for s in sorted({g["stress_mpa"] for g in a_groups}):
            vals = [_mean(g, "t_ad_s") for g in a_groups if g["stress_mpa"] == s]
            by_stress_mean[stress_label(s)] = float(np.nanmean(vals)) if vals else math.nan
        tp = _linear_fit([r["stress_mpa"] for r in a_rows], [r["tpeak_true_c"] for r in a_rows])
        out[ctrl] = {
            "t_ad_vs_tamb_act": per_stress,
            "t_ad_mean_by_stress_s": by_stress_mean,
            "t_ad_rises_with_stress": bool(np.all(np.diff(list(by_stress_mean.values())) > 0)),
            "tpeak_true_vs_stress": tp,
        }
    return out


DIAGNOSTIC_FIELDS: tuple[str, ...] = (
    "t_ad_s", "t_ad_thesis_s", "t_ad_true_s", "margin_at_command_c", "preheat_overshoot_c", "energy_primed_j",
    "power_primed_mean_w", "xi_deficit_max", "t_est_minus_true_c", "t_ref_minus_tpeak_est_c",
)


def diagnostics(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Pooled over a controller's trials in one condition: what explains its t_AD (see
    docs/experiments.md): how far below the true peak the wire waited, how good its T_peak
    estimate was, how much the bench's t_AD differs from the true one."""
    out = []
    keys = sorted({(r["controller"], r["condition"]) for r in rows})
    for ctrl, cond in keys:
        sel = [r for r in rows if r["controller"] == ctrl and r["condition"] == cond
               and "error" not in r and not r.get("faulted")]
        entry: dict[str, Any] = {"controller": ctrl, "condition": cond, "trials": len(sel)}
        for name in DIAGNOSTIC_FIELDS:
            entry[name] = _stats(r.get(name) for r in sel)
        entry["t_ad_minus_true_s"] = _stats(
            r["t_ad_s"] - r["t_ad_true_s"] for r in sel if _finite(r.get("t_ad_s")) and _finite(r.get("t_ad_true_s"))
        )
        # duty·V_s²/R against the true power: (1 + R_o/R)² (metrics.estimated_power_w)
        entry["energy_est_minus_true_pct"] = _stats(
            100.0 * (r["energy_primed_est_j"] / r["energy_primed_j"] - 1.0) for r in sel
            if _finite(r.get("energy_primed_est_j")) and _finite(r.get("energy_primed_j")) and r["energy_primed_j"] > 0
        )
        entry["tpeak_est_minus_true_c"] = _stats(
            r["tpeak_est_c"] - r["tpeak_true_c"] for r in sel
            if _finite(r.get("tpeak_est_c")) and _finite(r.get("tpeak_true_c"))
        )
        out.append(entry)
    return out


def summarise(rows: Sequence[Mapping[str, Any]], cfg: Mapping[str, Any], meta: Mapping[str, Any]) -> dict:
    from smad.experiments.thesis import compare

    groups = group_rows(rows)
    factors = improvement_factors(groups)
    summary = {
        "config_hash": config_hash(cfg),
        "campaign": dict(meta),
        "trials": len(rows),
        "errors": sum(1 for r in rows if "error" in r),
        "groups": groups,
        "improvement": factors,
        "trends": trends(rows, groups),
        "diagnostics": diagnostics(rows),
    }
    summary["comparison"] = compare(summary, meta.get("zero_shift"))
    if any(r.get("condition") in ("B", "C", "R") for r in rows):
        from smad.experiments.goals import goals

        summary["goals"] = goals(rows)
    return jsonable(summary)


# ---------------------------------------------------------------- files

CSV_FIRST = ("controller", "condition", "setting", "c_scenario", "trial", "tamb_c", "stress_mpa",
             "final_stress_mpa", "seed", "t_ad_s", "t_ad_thesis_s", "t_ad_true_s", "sm_pct", "sv_pct", "sv_min_pct",
             "sv_max_pct", "unintended_actuation", "energy_primed_j", "tpeak_est_c", "tpeak_true_c")


def write_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    keys = list(CSV_FIRST)
    for row in rows:
        keys += [k for k in row if k not in keys and k != "traceback"]
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _csv_value(row.get(k)) for k in keys})


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(round(v, 6))
    if isinstance(v, (list, tuple)):
        return json.dumps(jsonable(v))
    return "" if v is None else v


def write_outputs(
    rows: Sequence[Mapping[str, Any]], summary: Mapping[str, Any], out_dir: Path, plots: bool = True
) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "trials.csv", out_dir / "summary.json"]
    write_csv(rows, written[0])
    written[1].write_text(json.dumps(summary, indent=2) + "\n")
    if plots:
        from smad.experiments.plots import campaign_figures

        written += campaign_figures(summary, rows, out_dir)
    from smad.experiments.thesis import comparison_markdown

    md = out_dir / "comparison.md"
    text = comparison_markdown(summary)
    if summary.get("goals"):
        from smad.experiments.goals import goals_markdown

        text += "\n## priming-v2 goals (issue 9)\n\n" + goals_markdown(summary["goals"])
    md.write_text(text)
    written.append(md)
    return written


__all__ = [
    "campaign_chunks",
    "group_rows",
    "guarded_trial",
    "improvement_factors",
    "run_specs",
    "spec_fields",
    "summarise",
    "trends",
    "write_csv",
    "write_outputs",
]

"""`smad sim trial`, `smad sim campaign`, `smad sim hysteresis` and `smad bench campaign`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from smad.cli.common import config_from_args, group, number

# The CLI is built for every `smad` command, so the numpy-heavy modules are imported only when an
# experiments command runs. These must match smad.experiments.conditions.CONDITIONS (tested).
CONDITION_CHOICES = ("A", "B", "C", "R")
THESIS_CONDITIONS = ("A", "B", "C")      # what `--condition all` runs; R (robustness) is asked for by name


def _controller_names() -> tuple[str, ...]:
    from smad.control.registry import controller_names  # the one list (cheap: no controller is imported)

    return controller_names()


def _reference_names() -> list[str]:
    """The curves on file, for --help: a directory listing, so building the parser imports no numpy
    (tests/test_cli_light.py); smad.plant.reference.reference_names is the same list, tested."""
    import re

    folder = Path(__file__).resolve().parent.parent / "data" / "reference_curves"
    return sorted((p.stem for p in folder.glob("*.csv")),
                  key=lambda stem: tuple(int(x) if x.isdigit() else x for x in re.split(r"(\d+)", stem)))


TRIAL_KEYS = ("controller", "condition", "tamb_c", "stress_mpa", "seed", "t_ad_s", "t_ad_true_s", "sm_pct",
              "sv_pct", "unintended_actuation", "energy_primed_j", "tpeak_est_c", "tpeak_true_c")


def _jobs_levels(text: str) -> tuple[int, ...]:
    one = number(int, 1, 256)
    levels = tuple(one(j.strip()) for j in text.split(",") if j.strip())
    if not levels:
        raise argparse.ArgumentTypeError("needs at least one pool size, e.g. 1,2")
    return levels


def _fmt(v: Any, unit: str = "", digits: int = 2) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{digits}f}{unit}"
    return f"{v}{unit}"


def _trial_cmd(args: argparse.Namespace) -> int:
    from smad.experiments.conditions import single_spec
    from smad.experiments.protocol import uses_priming
    from smad.experiments.trial import jsonable, simulate_trial

    cfg = config_from_args(args)
    controller = args.controller or cfg.controller.name
    _parse_controllers(controller)
    if args.condition != "A" and not uses_priming(controller):
        print(f"smad: condition {args.condition} needs a priming controller (thesis 7.3); "
              f"{controller} has no maintenance phase", file=sys.stderr)
        return 2
    spec = single_spec(cfg, controller, args.condition, args.tamb_c, args.stress_mpa, args.seed,
                       args.final_stress_mpa)
    if args.inject:
        from smad.chain.faults import FaultSpec

        try:
            spec = dataclasses.replace(spec, faults=tuple(FaultSpec.parse(x) for x in args.inject))
        except ValueError as exc:
            print(f"smad: --inject: {exc}", file=sys.stderr)
            return 2
    if cfg.channel_count > 1:
        return _board_trial(cfg, spec, args)
    run = simulate_trial(cfg, spec)
    m = jsonable(run.metrics)
    if args.plot:
        from smad.experiments.plots import plot_trial

        plot_trial(run, Path(args.plot))
    if args.json:
        print(json.dumps(m))
        return 0
    plan = run.plan
    print(f"trial: {m['controller']}, condition {m['condition']} ({m['setting']}), seed {m['seed']}")
    print(f"  T_amb setpoint {m['tamb_c']:+.1f} °C, at the command {_fmt(m['tamb_act_c'], ' °C', 1)}; "
          f"sigma {m['stress_mpa']:.1f} MPa" + (f" -> {m['final_stress_mpa']:.1f} MPa at "
                                                f"{m['stress_change_t_s']:.1f} s" if m.get('final_stress_mpa') else ""))
    if m["door_openings"]:
        print("  door open: " + ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in m["door_openings"]))
    arm = f"ARM at {plan.buffer_s:.1f} s, " if plan.priming else ""
    print(f"  protocol: {arm}ACTUATE at "
          f"{plan.actuate_at_s:.1f} s, RELEASE at {plan.release_at_s:.1f} s, end {plan.duration_s:.1f} s")
    if plan.priming:
        print(f"  maintenance from {_fmt(m['maintain_start_s'], ' s', 2)} "
              f"(preheat overshoot {_fmt(m['preheat_overshoot_c'], ' °C', 1)} over the true peak)")
    print(f"  t_AD {_fmt(m['t_ad_s'], ' s')} (from R, 40 ms grid; as the thesis measured it, one period "
          f"later: {_fmt(m['t_ad_thesis_s'], ' s')}); true {_fmt(m['t_ad_true_s'], ' s', 3)}")
    print(f"  T_peak estimate {_fmt(m['tpeak_est_c'], ' °C', 1)}, true {_fmt(m['tpeak_true_c'], ' °C', 1)}; "
          f"wire {_fmt(m['margin_at_command_c'], ' °C', 1)} below its true peak at the command")
    if plan.priming:
        if m["condition"] == "C":
            print(f"  SM low-σ {_fmt(m['low_sm_pct'], ' %', 3)} (SV {_fmt(m['low_sv_pct'], ' %', 3)}), "
                  f"high-σ {_fmt(m['high_sm_pct'], ' %', 3)} (SV {_fmt(m['high_sv_pct'], ' %', 3)}), "
                  f"adjusted by the plant's own {_fmt(m.get('zero_shift_pct'), ' %', 3)} (Fig. 7.30)")
        else:
            print(f"  SM {_fmt(m['sm_pct'], ' %', 3)}, SV {_fmt(m['sv_min_pct'], '', 3)}..."
                  f"{_fmt(m['sv_max_pct'], ' %', 3)} (range {_fmt(m['sv_pct'], ' %', 3)})")
        print(f"  unintended actuation {_fmt(m['unintended_actuation'])} (worst xi_M deficit "
              f"{_fmt(m['xi_deficit_max'], '', 3)}); energy while primed {_fmt(m['energy_primed_j'], ' J', 1)} "
              f"(bench estimate {_fmt(m['energy_primed_est_j'], ' J', 1)}), mean "
              f"{_fmt(m['power_primed_mean_w'], ' W', 2)}")
    if args.plot:
        print(f"  plot: {args.plot}")
    return 0


def _board_trial(cfg: Any, spec: Any, args: argparse.Namespace) -> int:
    """`smad sim trial` on a multi-channel config: the trial on every channel of one board at once."""
    from smad.experiments.protocol import uses_priming
    from smad.experiments.trial import jsonable, simulate_board_trial

    names = [args.controller or cfg.channel(c).controller.name for c in range(cfg.channel_count)]
    if spec.condition != "A" and not all(uses_priming(n) for n in names):
        print(f"smad: condition {spec.condition} needs a priming controller on every channel (thesis 7.3); "
              f"the channels run {', '.join(names)}", file=sys.stderr)
        return 2
    runs = simulate_board_trial(cfg, spec, args.controller)
    rows = [jsonable(r.metrics) for r in runs]
    if args.plot:
        from smad.experiments.plots import plot_trial

        for r in runs:
            path = Path(args.plot)
            plot_trial(r, path.with_name(f"{path.stem}_channel{r.metrics['channel']}{path.suffix}"))
    if args.json:
        print(json.dumps({"channels": rows}))
        return 0
    print(f"trial on {len(rows)} channels: condition {spec.condition}, seed {spec.seed} (one chamber, one board)")
    for m in rows:
        print(f"  channel {m['channel']} ({m['channel_name']}), {m['controller']}: t_AD {_fmt(m['t_ad_s'], ' s')}, "
              f"SM {_fmt(m.get('sm_pct'), ' %', 3)}, energy primed {_fmt(m['energy_primed_j'], ' J', 1)}, "
              f"T_peak est {_fmt(m['tpeak_est_c'], ' °C', 1)} (true {_fmt(m['tpeak_true_c'], ' °C', 1)})"
              + (f", FAULT {m['fault_reason']}" if m["faulted"] else ""))
    return 0


def _parse_controllers(text: str) -> list[str]:
    known = _controller_names()
    names = [c.strip() for c in text.split(",") if c.strip()]
    bad = [c for c in names if c not in known]
    if bad or not names:
        raise SystemExit(f"smad: unknown controller(s) {', '.join(bad) or repr(text)}; known: {', '.join(known)}")
    return names


def _parse_conditions(text: str) -> list[str]:
    if text.lower() == "all":
        return list(THESIS_CONDITIONS)
    conds = [c.strip().upper() for c in text.split(",") if c.strip()]
    bad = [c for c in conds if c not in CONDITION_CHOICES]
    if bad:
        raise SystemExit(f"smad: unknown condition(s) {', '.join(bad)}; expected A, B, C, R or all")
    return conds


def _campaign_command(args: argparse.Namespace) -> str:
    """The command line that reproduces this campaign's results (jobs/executor do not change them)."""
    parts = ["smad", "sim", "campaign", "--condition", args.condition, "--controller", args.controller,
             "--trials", str(args.trials), "--seed", str(args.seed), "--out", args.out]
    for f in args.config:
        parts += ["--config", f]
    for s in args.sets:
        parts += ["--set", s]
    if args.doc:
        parts += ["--doc", args.doc]
    if args.readme:
        parts += ["--readme", args.readme]
    if args.goals_doc:
        parts += ["--goals-doc", args.goals_doc]
    return " ".join(shlex.quote(p) for p in parts)


def _campaign_cmd(args: argparse.Namespace) -> int:
    from smad.experiments.campaign import run_specs, summarise, write_outputs
    from smad.experiments.conditions import campaign_specs
    from smad.experiments.protocol import uses_priming
    from smad.experiments.trial import jsonable

    cfg = config_from_args(args)
    controllers = _parse_controllers(args.controller)
    conditions = _parse_conditions(args.condition)
    specs = campaign_specs(cfg, conditions, controllers, args.trials, args.seed)
    if not specs:
        print("smad: nothing to run (B and C need a priming controller)", file=sys.stderr)
        return 2
    skipped = [c for c in controllers if not uses_priming(c)]
    if skipped and any(c != "A" for c in conditions):
        print(f"smad: {', '.join(skipped)} run in condition A only (thesis 7.3)", file=sys.stderr)
    jobs = args.jobs or (os.cpu_count() or 1)
    t0 = time.perf_counter()
    rows = run_specs(cfg, specs, jobs=jobs, executor=args.executor, progress=not args.no_progress,
                     desc="campaign")
    zero_shift = None
    if "C" in conditions:
        from smad.experiments.trial import zero_shift_experiment

        try:
            zero_shift = jsonable(zero_shift_experiment(cfg, seed=args.seed))
        except Exception as exc:  # a side experiment; its failure is reported, not fatal
            zero_shift = {"error": f"{type(exc).__name__}: {exc}"}
            print(f"smad: Fig. 7.30 zero-shift experiment failed: {exc}", file=sys.stderr)
    wall_s = time.perf_counter() - t0
    meta = {
        "conditions": conditions, "controllers": controllers, "trials_per_setting": args.trials,
        "seed": args.seed, "executor": args.executor, "jobs": jobs, "wall_s": round(wall_s, 2),
        "sim_seconds": float(sum(r.get("sim_seconds", 0.0) for r in rows)),
        "command": _campaign_command(args),
        "zero_shift": zero_shift,
    }
    summary = summarise(rows, cfg, meta)
    out_dir = Path(args.out)
    written = write_outputs(rows, summary, out_dir, plots=not args.no_plots)
    if args.doc:
        from smad.experiments.report import update_doc

        update_doc(Path(args.doc), summary)
        written.append(Path(args.doc))
    if args.readme:
        from smad.experiments.report import update_readme

        update_readme(Path(args.readme), summary)
        written.append(Path(args.readme))
    if args.goals_doc:
        from smad.experiments.report import update_goals_doc

        update_goals_doc(Path(args.goals_doc), summary)
        written.append(Path(args.goals_doc))
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{len(rows)} trials ({summary['errors']} errors) in {wall_s:.1f} s with {args.executor} "
              f"x{jobs}; wrote {len(written)} files to {out_dir}")
        for r in summary["comparison"]:
            print(f"  {r['controller']:>16} | {r['quantity']:<46} | thesis {r['thesis']:<12} | "
                  f"sim {r['simulated']:<20} | {r['verdict']}")
    return 1 if summary["errors"] else 0


def _bench_campaign_cmd(args: argparse.Namespace) -> int:
    from smad.bench.campaign import bench_campaign, bench_channels
    from smad.experiments.trial import jsonable

    cfg = config_from_args(args)
    if args.channels_only:
        if cfg.channel_count < 2:
            raise SystemExit("smad bench campaign --channels-only: needs a multi-channel config "
                             "(e.g. --config config/quad.yaml)")
        result = {"channels_vs_one_wire": bench_channels(cfg, seed=args.seed)}
    else:
        result = bench_campaign(cfg, trials=args.trials, jobs_levels=list(args.jobs), pool_trials=args.pool_trials,
                                seed=args.seed)
        if cfg.channel_count > 1:
            result["channels_vs_one_wire"] = bench_channels(cfg, seed=args.seed)
    if args.json:
        print(json.dumps(jsonable(result)))
    else:
        for key, value in result.items():
            print(f"{key:>28}: {value}")
    return 0


def _plot_loops(curves: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    colours = {"major": "k", "minor_heating": "tab:red", "minor_cooling": "tab:blue"}
    for curve in curves:
        style = "-" if curve["model"] != "play" else ":"
        for name, p in curve["paths"].items():
            for ax, key in zip(axes, ("xi_m", "resistance_ohm", "strain_pct"), strict=True):
                ax.plot(p["temp_c"], p[key], style, color=colours[name], lw=1.2 if style == "-" else 1.0,
                        label=f"{curve['model']}: {name.replace('_', ' ')}")
    for ax, label in zip(axes, ("martensite fraction xi", "R [ohm]", "strain [%]"), strict=True):
        ax.set_xlabel("wire temperature T [C]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"plant hysteresis at {curves[0]['stress_mpa']:g} MPa (quasi-static: the material alone)")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_references(compared: list[dict], path: str) -> None:
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = len(compared) + (1 if len(compared) > 1 else 0)
    fig, axes = plt.subplots(rows, 2, figsize=(13, 4.2 * rows), squeeze=False)
    colours = {"major": "k", "minor_heating": "tab:red", "minor_cooling": "tab:blue"}
    for row, c in zip(axes, compared, strict=False):
        ref, curves, full = c["reference"], c["curves"], c["full_stroke_pct"]
        lo, hi = float(ref.temp_c.min()) - 10.0, float(ref.temp_c.max()) + 10.0
        # the minor-loop paths run out along the major branches: draw them first, the major loop on top
        for name in ("minor_heating", "minor_cooling", "major"):
            p = curves["paths"][name]
            t = np.asarray(p["temp_c"])
            lw = 1.8 if name == "major" else 1.0
            row[0].plot(t, np.asarray(p["strain_pct"]) / full, "-", color=colours[name], lw=lw,
                        label=f"model ({curves['model']}): {name.replace('_', ' ')}")
            row[1].plot(t, p["strain_pct"], "-", color=colours[name], lw=lw)
        h = slice(0, ref.hottest + 1)
        k = slice(ref.hottest, None)
        for ax, y in ((row[0], ref.strain_normalised), (row[1], ref.strain * 100.0)):
            ax.plot(ref.temp_c[h], y[h], "o", ms=3, mfc="none", color="tab:orange", label="measured, heating")
            ax.plot(ref.temp_c[k], y[k], "s", ms=3, mfc="none", color="tab:cyan", label="measured, cooling")
            ax.set_xlim(lo, hi)
            ax.set_xlabel("wire temperature T [C]")
            ax.grid(alpha=0.3)
        row[0].set_ylabel("transformed fraction (data: strain / its stroke; model: xi)")
        row[1].set_ylabel("strain relative to austenite [%]")
        row[0].set_title(f"{ref.name} at {ref.stress_mpa:g} MPa, normalised to each stroke", fontsize=10)
        row[1].set_title(f"the same in strain: stroke {ref.stroke_pct:.2f} % measured, {full:.2f} % model",
                         fontsize=10)
    axes[0][0].legend(fontsize=7, loc="lower left")
    if len(compared) > 1:
        from smad.plant.reference import clausius_clapeyron

        ax = axes[-1][0]
        cc = clausius_clapeyron([c["comparison"] for c in compared])
        stress = np.array([c["comparison"]["stress_mpa"] for c in compared])
        s_line = np.linspace(0.0, stress.max() * 1.1, 2)
        for who, marker, style in (("data", "o", "--"), ("model", "^", "-")):
            for branch, half, colour in (("heating", "A_50", "tab:red"), ("cooling", "M_50", "tab:blue")):
                t50 = [c["comparison"][who]["temperatures_c"][branch][half] for c in compared]
                fit = cc[who]
                ax.plot(stress, t50, marker, color=colour, mfc="none" if who == "data" else colour)
                ax.plot(s_line, fit[f"{branch}_at_0_mpa_c"] + fit[f"{branch}_c_per_mpa"] * s_line, style,
                        color=colour, lw=1.0,
                        label=f"{who} {half}: {fit[f'{branch}_c_per_mpa']:.3f} C/MPa")
        ax.set_xlabel("stress [MPa]")
        ax.set_ylabel("50 % transformation temperature [C]")
        ax.set_title("stress shift of the transformation (Clausius-Clapeyron)", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        axes[-1][1].axis("off")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110 if rows <= 2 else 80)   # a tall stack of rows stays a readable, small file
    plt.close(fig)


def _hysteresis_reference_cmd(args: argparse.Namespace, cfg: dict) -> int:
    """--reference: the model's loops at each measured curve's stress, and the numbers that compare them."""
    from smad.plant.loops import hysteresis_curves
    from smad.plant.reference import clausius_clapeyron, compare_major_loop, load_reference, reference_names

    names = reference_names() if args.reference.strip() == "all" else [
        n.strip() for n in args.reference.split(",") if n.strip()]
    try:
        refs = [load_reference(n) for n in names]
    except ValueError as e:
        print(f"smad: --reference: {e}", file=sys.stderr)
        return 2
    strain_cfg = cfg["plant"]["strain"]
    compared = []
    for ref in refs:
        curves = hysteresis_curves(cfg["plant"], ref.stress_mpa)
        full = strain_cfg["martensite_strain_pct"] + strain_cfg["martensite_strain_pct_per_mpa"] * ref.stress_mpa
        compared.append({"reference": ref, "curves": curves, "full_stroke_pct": full,
                         "comparison": compare_major_loop(ref, curves["paths"]["major"], full)})
    refs.sort(key=lambda r: r.stress_mpa)
    compared.sort(key=lambda c: c["reference"].stress_mpa)
    summary = clausius_clapeyron([c["comparison"] for c in compared]) if len(compared) > 1 else None
    if args.plot:
        _plot_references(compared, args.plot)
    if args.json:
        print(json.dumps({
            "model": compared[0]["curves"]["model"],
            "references": [{
                "name": c["reference"].name, "stress_mpa": c["reference"].stress_mpa, "source": c["reference"].source,
                "data": {"temp_c": c["reference"].temp_c.tolist(), "strain": c["reference"].strain.tolist(),
                         "hottest_index": c["reference"].hottest},
                "curves": c["curves"], "comparison": c["comparison"]} for c in compared],
            # the same comparisons keyed by stress, so a doc can quote one by a dotted key
            "comparisons": {f"at_{c['reference'].stress_mpa:g}_mpa": c["comparison"] for c in compared},
            "clausius_clapeyron": summary,
        }))
        return 0
    print(f"model {compared[0]['curves']['model']} (constants as configured, not fitted) against measured loops; "
          "temperatures at 10/50/90 % transformed, C")
    print(f"{'curve':>22} {'MPa':>5} | {'':>5} {'A_s':>6} {'A_50':>6} {'A_f':>6} {'M_s':>6} {'M_50':>6} {'M_f':>6} "
          f"| {'hyst':>5} {'span h':>6} {'span c':>6} | {'stroke %':>8} | rms heat/cool (aligned)")
    for c in compared:
        cmp_ = c["comparison"]
        for who in ("data", "model"):
            t = cmp_[who]["temperatures_c"]
            vals = [t["heating"][k] for k in ("A_s", "A_50", "A_f")] + [t["cooling"][k] for k in ("M_s", "M_50", "M_f")]
            rms = cmp_["rms_fraction"]
            tail = (f"{rms['heating']:.3f}/{rms['cooling']:.3f} ({rms['heating_midpoints_aligned']:.3f}/"
                    f"{rms['cooling_midpoints_aligned']:.3f})") if who == "model" else ""
            name = c["reference"].name if who == "data" else ""
            print(f"{name:>22} {cmp_['stress_mpa']:>5g} | {who:>5} " + " ".join(f"{v:6.1f}" for v in vals)
                  + f" | {cmp_[who]['hysteresis_at_half_c']:5.1f} {cmp_[who]['heating_span_c']:6.1f} "
                  f"{cmp_[who]['cooling_span_c']:6.1f} | {cmp_[who]['stroke_pct']:8.2f} | {tail}")
    if summary:
        print("dT_50/dsigma [C/MPa]: data heating {:.3f}, cooling {:.3f}; model heating {:.3f}, cooling {:.3f}".format(
            summary["data"]["heating_c_per_mpa"], summary["data"]["cooling_c_per_mpa"],
            summary["model"]["heating_c_per_mpa"], summary["model"]["cooling_c_per_mpa"]))
    if args.plot:
        print(f"wrote {args.plot}")
    return 0


def _hysteresis_cmd(args: argparse.Namespace) -> int:
    from smad.plant.loops import hysteresis_curves

    cfg = config_from_args(args)
    if args.reference is not None:
        if args.stress_mpa is not None:
            print("smad: --stress-mpa and --reference: a reference is compared at its own measured stress; "
                  "drop --stress-mpa", file=sys.stderr)
            return 2
        if args.compare_play:
            print("smad: --compare-play does not combine with --reference; run them separately", file=sys.stderr)
            return 2
        return _hysteresis_reference_cmd(args, cfg)
    if args.stress_mpa is None:
        args.stress_mpa = 189.0
    curves = hysteresis_curves(cfg["plant"], args.stress_mpa)
    shown = [curves]
    if args.compare_play and curves["model"] != "play":
        shown.append(hysteresis_curves(cfg["plant"], args.stress_mpa, "play"))
    if args.plot:
        _plot_loops(shown, args.plot)
    if args.json:
        print(json.dumps(curves))
    else:
        for name, p in curves["paths"].items():
            turns = ", ".join(f"{t:.1f}" for t in p["turning_points_c"])
            xi = p["xi_m"]
            print(f"{curves['model']} {name:>14}: T through {turns} C; xi {xi[0]:.3f} -> {xi[-1]:.3f}, "
                  f"R {min(p['resistance_ohm']):.3f}...{max(p['resistance_ohm']):.3f} ohm")
    return 0


def _cycle_cmd(args: argparse.Namespace) -> int:
    from smad.experiments.cycle import CycleSpec, comparison_table, run_cycles, summary

    listed = str(args.controller)
    names = [n.strip() for n in listed.split(",") if n.strip()]
    known = _controller_names()
    for name in names:
        if name not in known:
            print(f"smad: --controller {name!r} is not one of {', '.join(known)}", file=sys.stderr)
            return 2
    conditions = [c.strip() for c in args.condition.split(",") if c.strip()]
    to = tuple(x.strip().upper() for x in args.to.split(",") if x.strip()) if args.to else ()
    bad = [x for x in to if x not in ("A", "B")]
    if args.to is not None and (bad or not to):
        print(f"smad: --to {args.to!r}: a comma list of pair sides A and B (e.g. A,B,B,A), "
              f"got {', '.join(repr(x) for x in bad) or 'none'}", file=sys.stderr)
        return 2
    specs = [CycleSpec(controller=n, condition=c, seed=seed, every_s=args.every_s, minute_s=args.minute_s,
                       tamb_c=args.tamb_c, external_load_n=args.load_n, actuation=args.actuation, to=to)
             for n in names for c in conditions for seed in (args.seed or [202])]
    try:
        for c in conditions:
            _check_condition(c)
    except ValueError as e:
        print(f"smad: {e}", file=sys.stderr)
        return 2

    def progress(k: int, total: int) -> None:
        if not args.json and (k % 250 == 0 or k == total):
            print(f"\r  {k}/{total} periods", end="" if k < total else "\n", file=sys.stderr, flush=True)

    runs = run_cycles(specs, args.sets, progress=progress)
    out = [summary(r) for r in runs]
    if args.json:
        print(json.dumps(out[0] if len(out) == 1 else out, default=float))
    else:
        print(comparison_table(out))
    return 0


def _check_condition(condition: str) -> None:
    from smad.experiments.cycle import PAIR_CONDITIONS

    if condition not in PAIR_CONDITIONS:
        raise ValueError(f"--condition {condition!r}: a pair's cycle runs under {', '.join(PAIR_CONDITIONS)}")


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    sim = group(sub, "sim", "simulated-time runs of the closed loop")
    h = sim.add_parser(
        "hysteresis", parents=[common], help="the plant's hysteresis alone: major and minor loops of xi, R, strain",
        description="Drive the wire's phase model quasi-statically (T set, not solved) through the major "
        "loop and nested minor loops on the heating and on the cooling branch at one stress, and "
        "report xi, R and strain against T for the configured plant.hysteresis model "
        "(docs/plant-hysteresis.md). Use --set plant.hysteresis=madill-wang|play to choose.",
    )
    h.add_argument("--stress-mpa", type=number(float, 0.0, 1000.0), default=None,
                   help="wire stress (default 189 MPa, the 2 lb load)")
    h.add_argument("--json", action="store_true", help="print one JSON object: per path, T, xi, R and strain")
    h.add_argument("--plot", metavar="FILE", default=None, help="write a PNG of xi, R and strain against T")
    h.add_argument("--compare-play", action="store_true",
                   help="also draw the play model's curves (dotted) on the plot")
    h.add_argument("--reference", metavar="NAME[,NAME...]|all", default=None,
                   help="overlay published measured loops (smad/data/reference_curves/NAME.csv, cited in each "
                   "file's header and docs/model.md) on the model's loops at each curve's own stress, and print "
                   "transformation temperatures, hysteresis, spans and RMS gaps; strain is compared normalised to "
                   "each stroke (data: strain/stroke, model: xi) and in %%. Known: "
                   + ", ".join(_reference_names()))
    h.set_defaults(func=_hysteresis_cmd)
    p = sim.add_parser(
        "trial", parents=[common], help="one thesis trial (7.2) in simulated time, with its 7.4 metrics",
        description="Run one trial of the thesis protocol (buffer, ARM, maintain, ACTUATE at 60 s, "
        "RELEASE, cool down; no-priming: ACTUATE after the buffer) against the simulated wire and "
        "print t_AD, SM, SV and the ground-truth metrics.",
    )
    p.add_argument("--controller", default=None, metavar="NAME",
                   help=f"{', '.join(_controller_names())} "
                   "(default: controller.name from the config, priming)")
    p.add_argument("--condition", choices=CONDITION_CHOICES, default="A",
                   help="test condition of 7.3 (default A), or R: a plant drawn from the seed that "
                   "disagrees with the controller's model (docs/experiments.md, robustness)")
    p.add_argument("--tamb-c", type=number(float, -60, 100), default=None,
                   help="chamber setpoint (default: environment.chamber.setpoint_c for A, the "
                   "door-closed fridge temperature for B and C, drawn from the seed for R)")
    p.add_argument("--stress-mpa", type=number(float, 0, 1000, low_open=True), default=None,
                   help="(initial) wire stress, default the 2 lb load (~189 MPa; C: ~101 MPa)")
    p.add_argument("--final-stress-mpa", type=number(float, 0, 1000, low_open=True), default=None,
                   help="condition C: stress after the one-time change (default the other end of 101/277); "
                   "condition R: a drop to this stress during maintenance (default none)")
    p.add_argument("--seed", type=number(int, 0), default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", metavar="FILE", default=None, help="write a Fig. 7.1-style PNG of the trial")
    p.add_argument("--inject", action="append", default=[], metavar="NAME@T_S",
                   help="inject a fault at T_S s (NAME@T_S..T_END heals at T_END); repeatable. The JSON "
                   "gains 'faults': name, injected_at_s, detected_at_s, state_after, max_duty_after")
    p.set_defaults(func=_trial_cmd)

    y = sim.add_parser(
        "cycle", parents=[common], help="the pair's cycle protocol: prime both wires, toggle every N s for a minute",
        description="Run config/pair.yaml as an antagonistic pair: arm both wires, toggle (contract one, "
        "release the other) every --every-s s for --minute-s s, and print per toggle the delay (to 2 %% of "
        "the stroke, encoder), the stroke time (to 90 %%), the releasing wire's return delay, the peak wire "
        "temperature, the energy and the unintended motion while primed (docs/two-way.md).",
    )
    y.add_argument("--controller", default="two-way", metavar="NAME[,NAME...]",
                   help="controller(s) on both wires (default two-way)")
    y.add_argument("--condition", default="A",
                   help="A, B, C (the joint's load changes by the weight of 2 lb, door open) or R, or a comma "
                   "list (default A)")
    y.add_argument("--tamb-c", type=number(float, -60, 100), default=20.0, help="condition A's chamber (default 20)")
    y.add_argument("--load-n", type=number(float, -20, 20), default=0.0, help="external load on the joint (N)")
    y.add_argument("--every-s", type=number(float, 0.2, 60), default=2.0, help="toggle period (default 2 s)")
    y.add_argument("--minute-s", type=number(float, 1, 600), default=60.0, help="how long to toggle (default 60 s)")
    y.add_argument("--actuation", choices=("burst", "ramp"), default="burst",
                   help="two-way's actuation: fast-heat's burst (default) or the 60 C/s ramp")
    y.add_argument("--seed", type=number(int, 0), action="append", default=None,
                   help="trial seed, repeatable (default 202, a report seed)")
    y.add_argument("--to", metavar="A|B[,...]", default=None,
                   help="`smad actuate --to` in simulated time: each request contracts the next side of this "
                   "list, cycled (A,A,B: twice to A, then B), and does nothing when that side is contracted "
                   "already (counted as already_there); default: toggles")
    y.add_argument("--json", action="store_true", help="print the summary (with every toggle) as JSON")
    y.set_defaults(func=_cycle_cmd)

    c = sim.add_parser(
        "campaign", parents=[common], help="the thesis's test campaign (7.3) over a process pool or Dask",
        description="Run many trials (test conditions A, B, C of 7.3), write trials.csv, summary.json, "
        "comparison.md and Fig. 7.11/7.16/7.17/7.19/7.21/7.35-style PNGs.",
    )
    c.add_argument("--condition", default="all",
                   help="A, B, C, R, a comma list, or all = the thesis's A,B,C (default all). R is the "
                   "robustness suite: each trial's plant disagrees with the controller's model (h +-20 %%, "
                   "length 28.3-29.5 cm, V_s 9.5-11.5 V with ripple and sags, latent heat, ambient "
                   "ramps, thermocouple staircase; settings 101/189/277 MPa and a 277->101 MPa drop)")
    c.add_argument("--controller", default="priming,no-priming",
                   help="comma-separated controllers (default priming,no-priming)")
    c.add_argument("--trials", type=number(int, 1), default=10, help="trials per setting (default 10, as 7.3)")
    c.add_argument("--jobs", type=number(int, 1, 256), default=None, help="worker processes (default: all cores)")
    c.add_argument("--executor", default="process",
                   help="process (default), serial, dask:ADDRESS, or dask:local[:N]")
    c.add_argument("--seed", type=number(int, 0), default=0, help="campaign seed; each trial's seed derives from it")
    c.add_argument("--out", default="runs/campaign", help="output directory (default runs/campaign)")
    c.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    c.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    c.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    c.add_argument("--doc", metavar="FILE", default=None,
                   help="also rewrite the generated section of this markdown file (docs/experiments.md)")
    c.add_argument("--readme", metavar="FILE", default=None,
                   help="also rewrite the generated comparison table of this README (README.md): the "
                   "headline thesis rows, a column per controller")
    c.add_argument("--goals-doc", metavar="FILE", default=None,
                   help="also rewrite the generated priming-v2 goals table of this markdown file "
                   "(docs/priming-v2.md): t_AD per setting, spread, unintended actuations, SV, energy")
    c.set_defaults(func=_campaign_cmd)

    bench = group(sub, "bench", "benchmarks: print figures, never pass/fail")
    b = bench.add_parser(
        "campaign", parents=[common], help="realtime factor of complete trials, and pool scaling",
        description="Time complete closed-loop trials (plant + chain + processing + controller) on "
        "one core, then batches on the process pool at each --jobs level, and project the thesis's "
        "350-trial evaluation.",
    )
    b.add_argument("--trials", type=number(int, 1), default=16,
                   help="one-core trials per controller, run as one lockstep batch (default 16)")
    b.add_argument("--jobs", type=_jobs_levels, default=(1, 2), help="comma list of pool sizes to time (default 1,2)")
    b.add_argument("--pool-trials",
                   type=number(int, 1), default=32, help="trials timed at each --jobs level (default 32)")
    b.add_argument("--seed", type=number(int, 0), default=0)
    b.add_argument("--channels-only", action="store_true",
                   help="with a multi-channel --config: only the channel figures (one C-channel board against one "
                        "one-wire board and against C lockstep rows, and the physics ceiling of that ratio), "
                        "which a multi-channel config otherwise adds under 'channels_vs_one_wire'")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(func=_bench_campaign_cmd)


__all__ = ["register"]

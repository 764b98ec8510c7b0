"""The fast-heating comparison (issue 15) from a campaign's trial rows: one table per condition of
the actuation figures (smad.experiments.trial.actuation_metrics), a column per controller, and the
paired stroke-time ratio against the 60 °C/s ramp from the same primed state (same seed).

    python -m smad.experiments.actuation runs/fh-report/trials.csv --doc docs/fast-heating.md

rewrites the generated block of the doc; nothing in it is typed in.
"""

from __future__ import annotations

import argparse
import csv
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

RAMP = "priming-v2"          # the 60 °C/s ramp from the primed state
ORDER = ("no-priming", "priming-v2", "fast-heat", "allston")
# (row label, column, format, aggregate): mean over the trials, or the worst (max)
QUANTITIES: tuple[tuple[str, str, str, str], ...] = (
    ("stroke delay, command to 2 % [s]", "stroke_delay_s", "{:.3f}", "mean"),
    ("stroke time, command to 90 % [s]", "stroke_90_s", "{:.3f}", "mean"),
    ("stroke time, worst trial [s]", "stroke_90_s", "{:.3f}", "max"),
    ("t_AD (R peak) [s]", "t_ad_s", "{:.3f}", "mean"),
    ("ξ_M (truth) where R crossed R_thr, mean [-]", "threshold_xi", "{:.3f}", "mean"),
    ("ξ_M (truth) where R crossed R_thr, worst [-]", "threshold_xi", "{:.3f}", "max"),
    ("stroke [mm]", "stroke_mm", "{:.2f}", "mean"),
    ("peak wire temperature, truth [°C]", "peak_temp_act_c", "{:.0f}", "max"),
    ("peak T̃, the supervisor's reading [°C]", "t_est_max_c", "{:.0f}", "max"),
    ("energy, command to 90 % stroke [J]", "energy_to_stroke_j", "{:.2f}", "mean"),
    ("hold power, last 2 s before release [W]", "power_hold_w", "{:.2f}", "mean"),
    ("return delay, release to 2 % back [s]", "return_delay_s", "{:.3f}", "mean"),
    ("return time, release to 90 % back [s]", "return_90_s", "{:.3f}", "mean"),
)
BEGIN = "<!-- BEGIN GENERATED: fast-heating table (smad.experiments.actuation) -->"
END = "<!-- END GENERATED: fast-heating table -->"


def _num(v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x


def read_rows(path: Path) -> list[dict[str, Any]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _agg(values: Sequence[float], how: str) -> float:
    v = np.asarray([x for x in values if math.isfinite(x)])
    if v.size == 0:
        return math.nan
    return float(np.max(v) if how == "max" else np.mean(v))


def paired_ratio(rows: Sequence[Mapping[str, Any]], controller: str, condition: str) -> tuple[float, float, int]:
    """(mean, worst) of stroke_90(controller) / stroke_90(priming-v2) over the seeds both ran."""
    ramp = {(r["seed"], r["setting"]): _num(r.get("stroke_90_s")) for r in rows
            if r["controller"] == RAMP and r["condition"] == condition}
    ratios = []
    for r in rows:
        if r["controller"] != controller or r["condition"] != condition:
            continue
        a, b = _num(r.get("stroke_90_s")), ramp.get((r["seed"], r["setting"]), math.nan)
        if math.isfinite(a) and math.isfinite(b) and b > 0.0:
            ratios.append(a / b)
    if not ratios:
        return math.nan, math.nan, 0
    return float(np.mean(ratios)), float(np.max(ratios)), len(ratios)


def tables_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    ok = [r for r in rows if not r.get("error")]
    out = []
    for cond in sorted({r["condition"] for r in ok}):
        mine = [r for r in ok if r["condition"] == cond]
        names = [n for n in ORDER if any(r["controller"] == n for r in mine)]
        names += sorted({r["controller"] for r in mine} - set(names))
        counts = {n: sum(1 for r in mine if r["controller"] == n) for n in names}
        out.append(f"**Condition {cond}** ({', '.join(f'{n}: {counts[n]}' for n in names)} trials)\n")
        out.append("| | " + " | ".join(f"`{n}`" for n in names) + " |")
        out.append("|---|" + "---|" * len(names))
        for label, key, fmt, how in QUANTITIES:
            cells = []
            for n in names:
                # a burst the bound ended has no threshold crossing (rows before burst_end said so wrongly)
                x = _agg([_num(r.get(key)) for r in mine if r["controller"] == n
                          and not (key == "threshold_xi" and str(r.get("burst_bound_hit")) == "True")], how)
                cells.append("-" if not math.isfinite(x) else fmt.format(x))
            out.append(f"| {label} | " + " | ".join(cells) + " |")
        cells = []
        for n in names:
            faults = sum(1 for r in mine if r["controller"] == n and str(r.get("faulted")) == "True")
            cells.append(str(faults))
        out.append("| trials with a fault (supervisor or controller) | " + " | ".join(cells) + " |")
        cells = [str(sum(1 for r in mine if r["controller"] == n and str(r.get("burst_bound_hit")) == "True"))
                 if n in ("fast-heat", "allston") else "-" for n in names]
        out.append("| bursts ended by the bound, not the threshold | " + " | ".join(cells) + " |")
        if any("burst_end" in r for r in mine):
            cells = [str(sum(1 for r in mine if r["controller"] == n and r.get("burst_end") == "turned-up"))
                     if n in ("fast-heat", "allston") else "-" for n in names]
            out.append("| bursts ended by R turning up past the minimum | " + " | ".join(cells) + " |")
        cells = []
        for n in names:
            if n == RAMP or not any(r["controller"] == RAMP for r in mine):
                cells.append("1 (reference)" if n == RAMP else "-")
                continue
            mean, worst, k = paired_ratio(mine, n, cond)
            cells.append("-" if k == 0 else f"{mean:.2f} (worst {worst:.2f}, {k} pairs)")
        out.append("| stroke time / ramp's, same seed | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def design_markdown(cfg: Mapping[str, Any]) -> str:
    """The threshold and the bound as the controller derives them from its model (no plant, no trials)."""
    from smad.control.fast_heat import FastHeatBurst, branch_temp_c
    from smad.plant.material import WireModel

    ctl = cfg["controller"]
    model = WireModel.from_config(ctl["model"])
    lo, hi = (float(v) for v in ctl["stress_range_mpa"])
    burst = FastHeatBurst(model, ctl["fast_heat"], 1.0 / float(cfg["rates"]["pwm_hz"]), float(ctl["power_limit_w"]),
                          float(cfg["supervisor"]["wire_temp_max_c"]), (lo, hi))
    frac = burst.complete_fraction
    lines = [
        f"complete_fraction = {frac:g} (ξ_M = {1.0 - frac:.2f} left), hold margin {burst.hold_margin_c:g} °C, "
        f"σ̂ uncertainty Δσ = {burst.stress_uncertainty_mpa:g} MPa, over-current {burst.power_w:g} W; "
        "worst-case bound: h ≥ "
        f"{burst.conductance_floor_w_c / model.conductance_w_c:g} × hA, start max(T̃, min(f(σ_max) + "
        f"{burst.start_uncertainty_c:g} °C, T_w,peak)) primed, T̃ + {burst.start_uncertainty_c:g} °C otherwise, "
        f"limit {burst.temp_limit_c:g} °C "
        f"(= wire_temp_max_c − limit_margin_c).\n",
        "| σ [MPa] | T_peak [°C] | R_peak [Ω] | T_done [°C] | R(T_done) [Ω] | R_min [Ω] at T [°C] "
        "| R_thr armed at σ̂ = σ [Ω] | ξ_M where R crosses it: σ̂ = σ / σ̂ = σ − Δσ | T_hold [°C] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    du = burst.stress_uncertainty_mpa
    for c in burst.checks:
        s = c.stress_mpa
        xis = []
        for est in (s, s - du):
            burst.arm(c.r_peak_ohm / model.peak(est)[1], est)   # c_scaling · g(σ̂) = the measured peak
            xis.append(model.martensite_fraction_scalar(branch_temp_c(model, s, burst.threshold_ohm), s))
        burst.arm(1.0, s)
        lines.append(f"| {s:.0f} | {c.t_peak_c:.1f} | {c.r_peak_ohm:.4f} | {c.t_done_c:.1f} | "
                     f"{c.r_done_ohm:.4f} | {c.r_min_ohm:.4f} at {c.t_min_c:.0f} | {burst.threshold_ohm:.4f} | "
                     f"{xis[0]:.3f} / {xis[1]:.3f} | {burst.hold_temp_c(s):.1f} |")
    return "\n".join(lines) + "\n"


def plot_comparison(cfg: Mapping[str, Any], path: Path, seed: int = 0, tamb_c: float = 20.0,
                    stress_mpa: float = 189.0) -> Path:
    """One trial per controller from the same primed state (same seed): stroke, R with fast-heat's
    threshold, the true wire temperature, around the command and around the release."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from smad.experiments.conditions import single_spec
    from smad.experiments.trial import simulate_trial

    names = ("priming-v2", "fast-heat", "allston")
    colours = {"priming-v2": "tab:blue", "fast-heat": "tab:red", "allston": "tab:green"}
    fig, axes = plt.subplots(3, 2, figsize=(11, 8.5), sharex="col")
    t_cmd = t_rel = 0.0
    for name in names:
        run = simulate_trial(cfg, single_spec(cfg, name, "A", tamb_c, stress_mpa, seed))
        sim, plan = run.sim, run.plan
        t_cmd, t_rel = plan.actuate_at_s, plan.release_at_s
        t = np.asarray(sim.t_s)
        for col, (t0, t1) in enumerate(((t_cmd - 0.3, t_cmd + 1.7), (t_rel - 0.3, t_rel + 2.7))):
            sel = (t >= t0) & (t <= t1)
            c = colours[name]
            axes[0, col].plot(t[sel] - (t_cmd if col == 0 else t_rel), np.asarray(sim.displacement_mm)[sel], c=c,
                              label=name)
            if col == 0:
                axes[1, 0].plot(t[sel] - t_cmd, np.asarray(sim.resistance_ohm)[sel], ".-", c=c, ms=3, label=name)
            else:   # duty 0 after RELEASE: nothing to measure R with; the truth's martensite share instead
                axes[1, 1].plot(t[sel] - t_rel, np.asarray(sim.truth_xi_m)[sel], c=c, label=name)
            axes[2, col].plot(t[sel] - (t_cmd if col == 0 else t_rel), np.asarray(sim.truth_temp_c)[sel], c=c,
                              label=f"{name} (truth)")
            if name == "fast-heat" and col == 0:
                thr = np.asarray(sim.observables["r_threshold_ohm"])[sel]
                axes[1, 0].plot(t[sel] - t_cmd, thr, "k--", lw=1, label="fast-heat's R_thr")
    axes[0, 0].set_title(f"ACTUATE from the primed state (A, {tamb_c:g} °C, {stress_mpa:g} MPa, seed {seed})")
    axes[0, 1].set_title("RELEASE: the return")
    axes[0, 0].set_ylabel("encoder displacement [mm]")
    axes[1, 0].set_ylabel("R_sma [Ω]")
    axes[1, 1].set_ylabel("martensite share ξ_M, truth")
    axes[2, 0].set_ylabel("wire temperature, truth [°C]")
    axes[2, 0].set_xlabel("s after ACTUATE")
    axes[2, 1].set_xlabel("s after RELEASE")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="lower right", fontsize=8)
    axes[1, 0].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def update_doc(doc: Path, rows: Sequence[Mapping[str, Any]], command: str, cfg: Mapping[str, Any]) -> None:
    text = doc.read_text()
    block = (f"{BEGIN}\nGenerated from `{command}` by `python -m smad.experiments.actuation`.\n\n"
             f"**The threshold as derived from the controller's model**\n\n{design_markdown(cfg)}\n"
             f"{tables_markdown(rows)}{END}")
    pattern = re.compile(re.escape(BEGIN) + ".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        raise SystemExit(f"{doc}: no generated block ({BEGIN}) to replace")
    doc.write_text(pattern.sub(lambda _m: block, text))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m smad.experiments.actuation", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("trials_csv", type=Path, help="trials.csv of a campaign (smad sim campaign --out DIR)")
    p.add_argument("--doc", type=Path, default=None, help="rewrite this doc's generated block instead of printing")
    p.add_argument("--command", default="", help="the campaign's command line, quoted in the doc")
    p.add_argument("--figure", type=Path, default=None,
                   help="also draw one trial per controller from the same primed state to this PNG")
    args = p.parse_args(argv)
    from smad.config import load_config

    rows = read_rows(args.trials_csv)
    cfg = load_config()
    if args.doc is None:
        print(design_markdown(cfg))
        print(tables_markdown(rows))
    else:
        update_doc(args.doc, rows, args.command or str(args.trials_csv), cfg)
    if args.figure is not None:
        plot_comparison(cfg, args.figure)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["design_markdown", "paired_ratio", "plot_comparison", "tables_markdown", "update_doc"]

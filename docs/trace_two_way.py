"""Print the per-period signals of a pair's cycle around its worst toggles (docs/two-way.md, "What limits it").

    .venv/bin/python docs/trace_two_way.py --condition R --every-s 5 --seed 101            # motion while primed
    .venv/bin/python docs/trace_two_way.py --condition C --every-s 2 --seed 102 --by delay  # the slowest toggles
    .venv/bin/python docs/trace_two_way.py --condition B --every-s 5 --minute-s 300 --seed 101 --by short --step 3
                                                               # strokes under 80 % of the full stroke

Use the tuning seeds (smad.experiments.cycle.TUNING_SEEDS) to look for causes; the report seeds are for the
tables. Per period and wire: state, MAINTAIN sub-phase (0 hold, 1 cool, 2 search), ACTUATE sub-phase (0 burst,
1 hold, 2 precool, 3 finish), the plant's true T, the controller's T̃, the true martensite share ξ, R_sma, the
duty and the true stress; x is the joint (encoder), + toward wire A.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

import numpy as np

from smad.experiments.cycle import UNINTENDED_LIMIT_PCT, CycleSpec, full_stroke_mm, run_cycles, toggle_metrics
from smad.sim.loop import SimResult


def _wire(res: SimResult, j: int) -> str:
    o = res.observables
    return (f"{res.state[j][:4]:4s} {o['phase_code'][j]:3.0f} {o['act_phase_code'][j]:3.0f} "
            f"{res.truth_temp_c[j]:6.1f} {o['t_est_c'][j]:6.1f} {res.truth_xi_m[j]:.3f} "
            f"{res.resistance_ohm[j]:.4f} {res.duty[j]:.3f} {res.truth_stress_mpa[j]:4.0f}")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--condition", default="A")
    ap.add_argument("--every-s", type=float, default=2.0)
    ap.add_argument("--minute-s", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--by", choices=("primed", "delay", "short"), default="primed",
                    help="primed: windows with motion while primed over 2 %%; delay: the three slowest toggles; "
                         "short: toggles whose stroke fell short of 80 %% of the full stroke (the first three)")
    ap.add_argument("--periods", type=int, default=40, help="periods printed per toggle")
    ap.add_argument("--step", type=int, default=1, help="print every STEP-th period")
    args = ap.parse_args(argv)
    run = run_cycles([CycleSpec(condition=args.condition, every_s=args.every_s, minute_s=args.minute_s,
                                seed=args.seed)])[0]
    rows = toggle_metrics(run)
    if args.by == "primed":
        chosen = [r for r in rows[1:] if r.unintended_primed_pct > UNINTENDED_LIMIT_PCT]
    elif args.by == "short":
        full = full_stroke_mm(run)
        chosen = [r for r in rows[1:] if r.stroke_mm < 0.8 * full][:3]
    else:
        chosen = sorted((r for r in rows if math.isfinite(r.delay_s)), key=lambda r: -r.delay_s)[:3]
    a, b = run.results
    t = a.t_s
    head = "st  mph aph  T     T~     xi    R       duty  sigma"
    for r in chosen:
        print(f"toggle {r.index} to {'AB'[r.to_wire - 1]} at {r.t_request_s:.2f} s: delay {r.delay_s:.3f} s, "
              f"stroke {r.stroke_mm:.2f} mm, motion while primed {r.unintended_primed_pct:.1f} %")
        wire = run.results[r.to_wire - 1]
        for tr in wire.transitions:     # how its burst ended, and its hold's re-applies
            if r.t_request_s <= tr.t_s < r.t_request_s + args.periods * args.step * run.period_s:
                print(f"  {'AB'[r.to_wire - 1]} {tr.t_s:6.2f} {tr.reason}")
        print(f"     t      x | A: {head} | B: {head}")
        j0 = max(0, int(np.searchsorted(t, r.t_request_s)) - 2)
        for j in range(j0, min(j0 + args.periods * args.step, len(t)), args.step):
            print(f"{t[j]:6.2f} {a.displacement_mm[j]:6.3f} | {_wire(a, j)} | {_wire(b, j)}")
    if not chosen:
        print("nothing to show")
    return 0


if __name__ == "__main__":
    sys.exit(main())

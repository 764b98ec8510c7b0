#!/bin/sh
# Regenerate the simulated-vs-thesis tables of docs/experiments.md and README.md from fresh campaigns:
# 1. the thesis's 350-trial evaluation (A: 5 T_amb x 3 sigma x 10 trials, B: 30, C: 20) for every
#    registered controller on the same seeds, plus the Fig. 7.30 zero-shift experiment;
# 2. what each of smad's three fixes buys: `priming` with one fix reverted at a time (200 trials each).
# Figures and CSV go to runs/thesis*. 1950 trials: 1 min 24 s wall with --jobs 2 on the quiet 2-core
# development VM (20-27 min when it was shared at load ~9). tests/test_docs_numbers.py checks that README.md quotes this run.
# SEED is a report seed: no setting was chosen on it. Seed 0 is where priming-v2's detector settings
# were chosen and seed 2 where T_buffer = 9 C was (docs/plant-hysteresis.md), so neither is used here.
# Usage: docs/regenerate_experiments.sh [extra smad args, e.g. --jobs 4]
set -eu
cd "$(dirname "$0")/.."
SMAD="${SMAD:-.venv/bin/smad}"
PYTHON="${PYTHON:-.venv/bin/python}"
SEED="${SEED:-3}"
"$SMAD" sim campaign --condition all \
    --controller priming-thesis,priming,priming-v2,no-priming,probing-half,probing-minus,probing-bangbang \
    --trials 10 --seed "$SEED" --out runs/thesis --doc docs/experiments.md --readme README.md "$@"
for fix in predictive:controller.peak_detector=thesis hysteresis:controller.psi_branch=heating \
           guard:controller.thermal_guard=false; do
    "$SMAD" sim campaign --condition all --controller priming --trials 10 --seed "$SEED" --no-plots \
        --set "${fix#*:}" --out "runs/thesis-without-${fix%%:*}" "$@"
done
"$PYTHON" -m smad.experiments.report runs/thesis/summary.json docs/experiments.md --readme README.md \
    --ablation predictive=runs/thesis-without-predictive/summary.json \
    --ablation hysteresis=runs/thesis-without-hysteresis/summary.json \
    --ablation guard=runs/thesis-without-guard/summary.json

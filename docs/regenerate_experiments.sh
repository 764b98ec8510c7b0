#!/bin/sh
# Regenerate the simulated-vs-thesis tables of docs/experiments.md from a fresh campaign:
# the thesis's 350-trial evaluation (A: 5 T_amb x 3 sigma x 10 trials, B: 30, C: 20) for every
# registered controller, plus the Fig. 7.30 zero-shift experiment. Figures and CSV go to runs/thesis.
# Usage: docs/regenerate_experiments.sh [extra smad args, e.g. --jobs 4 or --set key=value]
set -eu
cd "$(dirname "$0")/.."
SMAD="${SMAD:-.venv/bin/smad}"
exec "$SMAD" sim campaign --condition all \
    --controller priming,no-priming,probing-half,probing-minus,probing-bangbang \
    --trials 10 --seed 0 --out runs/thesis --doc docs/experiments.md "$@"

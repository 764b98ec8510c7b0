#!/bin/sh
# Regenerate the priming-v2 goals table of docs/priming-v2.md from a fresh campaign: the thesis's
# conditions A, B, C plus the robustness suite R, 21 trials per setting (24 settings: 504 trials per
# priming controller), every registered controller on the same seeds. CSV and figures go to runs/v2.
# Usage: docs/regenerate_priming_v2.sh [extra smad args, e.g. --jobs 4]
set -eu
cd "$(dirname "$0")/.."
SMAD="${SMAD:-.venv/bin/smad}"
exec "$SMAD" sim campaign --condition A,B,C,R \
    --controller priming-v2,priming,no-priming,probing-half,probing-minus,probing-bangbang \
    --trials 21 --seed 0 --out runs/v2 --goals-doc docs/priming-v2.md "$@"

#!/bin/sh
# Regenerate docs/priming-v2.md's tables.
#
#   docs/regenerate_priming_v2.sh [extra smad args, e.g. --jobs 4]
#       the in-sample goals table (the GENERATED block): conditions A, B, C plus the robustness
#       suite R, 21 trials per setting (24 settings: 504 trials per priming controller), every
#       registered controller on the same seeds, seed 0, on the play plant its settings were
#       chosen on. CSV and figures go to runs/v2.
#   docs/regenerate_priming_v2.sh oos [TRIALS [REPORT_TRIALS]]
#       the out-of-sample table ("Out of sample (issue 13)"): tuning seed 6 and report seeds 10, 11 on
#       the madill-wang default (REPORT_TRIALS per setting, default 21: 504 v2 trials a seed), segmented
#       wires and minor-loop parameters that differ from the controller's model (TRIALS per setting,
#       default 6, as the tuning seed), printed as markdown, then what limits each goal
#       (docs/priming_v2_limits.py on the same campaigns).
set -eu
cd "$(dirname "$0")/.."
SMAD="${SMAD:-.venv/bin/smad}"
PY="${PY:-.venv/bin/python}"
if [ "${1:-}" = "oos" ]; then
    n_tune="${2:-6}"
    n_report="${3:-21}"
    run() { name=$1; seed=$2; ctl=$3; n=$4; shift 4
        nice -n 19 "$SMAD" sim campaign --condition A,B,C,R --controller "$ctl" --trials "$n" --seed "$seed" \
            --set plant.hysteresis=madill-wang --set controller.psi_branch=minor-loops "$@" \
            --no-progress --no-plots --out "runs/oos-$name" >/dev/null; }
    run tune6 6 priming-v2,priming "$n_tune"
    run rep10 10 priming-v2 "$n_report"
    run rep11 11 priming-v2 "$n_report"
    run seg3 10 priming-v2 "$n_tune" --set plant.segments=3 --set plant.clamps.temp_offset_c=-5
    run seg9 11 priming-v2 "$n_tune" --set plant.segments=9 --set plant.clamps.temp_offset_c=-40
    run ml10 10 priming-v2 "$n_tune" --set plant.phase.cooling_shift_c=25 --set plant.phase.cooling_b_c_per_mpa=0.17
    "$PY" docs/priming_v2_out_of_sample.py "tuning: seed 6=runs/oos-tune6" "seed 10=runs/oos-rep10" \
        "seed 11=runs/oos-rep11" "seed 10, 3 segments, clamps -5 C=runs/oos-seg3" \
        "seed 11, 9 segments, clamps -40 C=runs/oos-seg9" "seed 10, cooling shift 25 C, b_cool 0.17=runs/oos-ml10"
    echo
    exec "$PY" docs/priming_v2_limits.py runs/oos-rep10 runs/oos-rep11 runs/oos-seg3 runs/oos-seg9 runs/oos-ml10
fi
exec "$SMAD" sim campaign --condition A,B,C,R \
    --controller priming-v2,priming,no-priming,probing-half,probing-minus,probing-bangbang \
    --trials 21 --seed 0 --set plant.hysteresis=play --set controller.psi_branch=hysteresis \
    --set controller.t_buffer_c=5 --out runs/v2 --goals-doc docs/priming-v2.md "$@"

#!/usr/bin/env bash
# CaT Table 1's privileged rows on this machine: the teacher trained on each of the
# four BEV channel sets with the same budget, then evaluated closed loop (quick suite,
# 3 repetitions) and open loop (every STRIDE-th validation tick).
#
#   bash scripts/bev_presets.sh            # needs data/train and data/val (cat-gym collect)
#   EPOCHS=15 bash scripts/bev_presets.sh  # the full cpu schedule (about 33 min per preset)
#   TRAIN_ARGS="--turn-repeat 1" bash scripts/bev_presets.sh   # more flags of cat-gym train teacher
#
# Resumable: rerun the same command and each training and evaluation picks up where it
# stopped. Run folders go under runs/bev_presets/; the tables are printed at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
EPOCHS="${EPOCHS:-5}"
STRIDE="${STRIDE:-20}"
SUITE="${SUITE:-quick}"
REPS="${REPS:-3}"
read -r -a TRAIN_ARGS <<< "${TRAIN_ARGS:-}"
OUT="${OUT:-runs/bev_presets}"
CAT=.venv/bin/cat-gym
[ -x "$CAT" ] || CAT=cat-gym
PRESETS=(basic history forecast full)

for p in "${PRESETS[@]}"; do
    $CAT train teacher --data data/train --val-data data/val --preset cpu --bev-channels "$p" \
        --epochs "$EPOCHS" --out "$OUT/$p" ${TRAIN_ARGS[@]+"${TRAIN_ARGS[@]}"}
    $CAT evaluate --agent teacher --checkpoint "$OUT/$p/best.pt" --suite "$SUITE" \
        --repetitions "$REPS" --seed 0 --out "$OUT/$p/closed_loop"
    $CAT evaluate --agent teacher --checkpoint "$OUT/$p/best.pt" --open-loop --data data/val \
        --stride "$STRIDE" --out "$OUT/$p/open_loop"
done

closed=() open=()
for p in "${PRESETS[@]}"; do
    closed+=("$OUT/$p/closed_loop")
    open+=("$OUT/$p/open_loop")
done
$CAT table "${closed[@]}" --labels "${PRESETS[@]}"
$CAT table "${open[@]}" --labels "${PRESETS[@]}"

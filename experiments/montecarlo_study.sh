#!/bin/bash
# Reproduces the numbers in docs/montecarlo.md (CPU, float64).  Every step is resumable:
# rerun the script after an interruption and finished shards are kept.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
OUT=${OUT:-runs}
mkdir -p "$OUT"

# 1. 1,000-problem Monte Carlo study, both modes in one batch per 500 problems (B = 1000).
python -m torchplan montecarlo --n 1000 --seed 2026 --batch-size 500 --mode both --variant paper \
    --dt 5 --max-iter 500 --out "$OUT/mc1000"

# 2. Dataset throughput, local vs Ray (short problems: T = 300 s near the free-run end point).
SHORT="--T 300 --r-min 0 --r-max 2000 --box-n 950 1030 --box-e -30 70 --heading -0.2 0.2 --dt 5 --tol 2 --max-iter 40"
python -m torchplan dataset --n 32 --seed 7 --shard-size 8 $SHORT --out "$OUT/ds_local"
python -m torchplan dataset --n 32 --seed 7 --shard-size 8 $SHORT --executor ray --out "$OUT/ds_ray"
python -m torchplan dataset --verify "$OUT/ds_local"
python -m torchplan dataset --verify "$OUT/ds_ray"
python -m torchplan dataset --n 128 --seed 7 --shard-size 16 $SHORT --out "$OUT/ds128_local"
python -m torchplan dataset --n 128 --seed 7 --shard-size 16 $SHORT --executor ray --out "$OUT/ds128_ray"

# 3. Learned warm start: train on the study's converged task-priority solutions,
#    evaluate on 64 held-out problems (another seed) against the paper's lam0.
#    (docs/montecarlo.md reports models trained on shard 0 alone and on all 1000 problems.)
for MODE in single priority; do
    MAXIT=$([ $MODE = single ] && echo 400 || echo 500)
    python -m torchplan warmstart train --data "$OUT/mc1000/results.parquet" --out "$OUT/ws_$MODE.pt" --mode $MODE
    python -m torchplan warmstart eval --model "$OUT/ws_$MODE.pt" --mode $MODE --n 64 --seed 12345 --dt 5 \
        --max-iter $MAXIT --json "$OUT/ws_eval_$MODE.json"
done

#!/bin/bash
# Reproduces the numbers in docs/montecarlo.md, "Measured on this machine" (CPU, float64): the 1,000-problem
# study (montecarlo_1000*.json/parquet), the step rules on it (montecarlo_steps*), the dataset throughput, the
# first learned warm start and the warm-start comparison (warmstart_compare*), then the page's blocks.
# Every step is resumable: rerun the script after an interruption and finished shards are kept.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD OMP_NUM_THREADS=1
OUT=${OUT:-runs}
mkdir -p "$OUT"

# 1. 1,000-problem Monte Carlo study, both modes in one batch per 500 problems (B = 1000).
python -m torchplan montecarlo --n 1000 --seed 2026 --batch-size 500 --mode both --variant paper \
    --dt 5 --discretisation-tol inf --max-iter 500 --compile --out "$OUT/mc1000"
# committed as experiments/results/montecarlo_1000_results.parquet (+ summary and figures in docs/figures/montecarlo/)
python experiments/montecarlo_report.py "$OUT/mc1000/results.parquet"   # -> experiments/results/montecarlo_1000.json

# 2. Dataset throughput, local vs Ray (short problems: T = 300 s near the free-run end point),
#    both checked with --verify and compared -> experiments/results/dataset_throughput.json
python experiments/dataset_throughput.py --sizes 32:8 128:16 --out "$OUT/throughput"

# 3. Learned warm start: train on the study's converged task-priority solutions,
#    evaluate on 64 held-out problems (another seed) against the paper's lam0.
#    (docs/montecarlo.md reports models trained on shard 0 alone and on all 1000 problems.)
for MODE in single priority; do
    MAXIT=$([ $MODE = single ] && echo 400 || echo 500)
    python -m torchplan warmstart train --data "$OUT/mc1000/results.parquet" --out "$OUT/ws_$MODE.pt" --mode $MODE
    python -m torchplan warmstart eval --model "$OUT/ws_$MODE.pt" --mode $MODE --n 64 --seed 12345 --dt 5 --discretisation-tol inf \
        --max-iter $MAXIT --json "$OUT/ws_eval_$MODE.json"
done

# 4. The same 1,000 problems with both step rules and both ship variants (one batch per variant and
#    rule) -> experiments/results/montecarlo_steps.json (+ _results.parquet), docs/figures/montecarlo_steps_*.png
python experiments/step_rules.py montecarlo

# 5. Warm starts compared on 1,000 held-out problems (seed 12345): lam0, MLP, knn, nearest, nearest
#    + first-order correction; training datasets of 4,000 problems per variant and step rule in
#    $OUT/warmstart -> experiments/results/warmstart_compare.json, docs/figures/warmstart_compare.png
python experiments/warmstart_compare.py --out "$OUT/warmstart"
#    the same with adaptive-rule solutions for every cell -> warmstart_compare_adaptive_data.json
python experiments/warmstart_compare.py --out "$OUT/warmstart" --train-step adaptive

# 6. The generated blocks of docs/montecarlo.md from the result files.
python experiments/render_docs.py docs/montecarlo.md

#!/usr/bin/env bash
# GPU part of the benchmark (issue 5): W2 up to B = 65,536 on one CUDA device, float64.
# Budget: < 5 min (compile ~1 min, then ~4 iterations per size and setting; no autograd, no memory
# subprocess for the eager torchdiffeq path at 65,536).  Writes $OUT/bench_gpu.json (or ./bench_gpu.json).
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD
OUTDIR=${OUT:-.}
nvidia-smi --query-gpu=name,memory.total --format=csv || true
timeout 290 python -m torchplan bench --device cuda --no-converge --iters 3 \
    --sizes 1 256 4096 65536 --settings fused/variational fused+compile/variational \
    --json "$OUTDIR/bench_gpu.json"

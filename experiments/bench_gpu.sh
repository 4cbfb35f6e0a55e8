#!/usr/bin/env bash
# GPU part of the benchmark: W2 up to B = 65,536 on one CUDA device, float64, including the generated
# Triton kernel (backend "kernel" on CUDA tensors), then the kernel alone at B = 65,536 with its achieved
# memory bandwidth and flop rate against the device's peak (experiments/bench_gpu_kernel.py).
# Budget: < 8 min (Triton compiles the kernel in ~10-60 s; inductor ~1 min; ~3 iterations per size and
# setting; no autograd, no convergence runs).  Writes $OUT/bench_gpu.json and $OUT/bench_gpu_kernel.json
# (or ./ when OUT is unset).
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD
OUTDIR=${OUT:-.}
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm,clocks.max.mem --format=csv || true
python -c "import triton; print('triton', triton.__version__)" || pip install -q triton || true
# the kernel alone first (the number the issue asks for), then the planner-level table
timeout 200 python experiments/bench_gpu_kernel.py --batch 65536 --json "$OUTDIR/bench_gpu_kernel.json"
timeout 280 python -m torchplan bench --device cuda --no-converge --no-memory --iters 3 \
    --sizes 1 256 4096 65536 --settings kernel/variational fused/variational fused+compile/variational \
    --json "$OUTDIR/bench_gpu.json"

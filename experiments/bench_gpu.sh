#!/usr/bin/env bash
# GPU part of the benchmark: W2 up to B = 65,536 on one CUDA device, float64, including the generated
# Triton kernel (backend "kernel" on CUDA tensors), then the kernel alone at B = 65,536 with its achieved
# memory bandwidth and flop rate against the device's peak (experiments/bench_gpu_kernel.py).
# Budget: < 8 min (Triton compiles the kernel in ~10-60 s; inductor ~1 min; ~3 iterations per size and
# setting; no autograd, no convergence runs).  Writes $OUT/bench_gpu.json, $OUT/bench_gpu_kernel.json and
# $OUT/bench_gpu_kernel_dop853.json
# (or ./ when OUT is unset); copy them to experiments/results/ (docs/benchmarks.md, "GPU").
#
# When a device is lent:   OUT=/some/dir bash experiments/bench_gpu.sh
# Without one, a dry run of the same commands and flags on the CPU (tiny sizes, 30 s RK4 step, no
# baseline; ~2-3 min, mostly inductor compiling fused+compile; no figure to quote):
#                          DRY_RUN=1 OUT=/tmp/gpu bash experiments/bench_gpu.sh
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH=$PWD
OUTDIR=${OUT:-.}
mkdir -p "$OUTDIR"
if [ "${DRY_RUN:-0}" = 1 ]; then
    DEVICE=cpu; BATCH=256; SIZES="1 4"; EXTRA="--dt 30 --no-baseline"; KEXTRA="--dt 30 --reps 2"
else
    DEVICE=cuda; BATCH=65536; SIZES="1 256 4096 65536"; EXTRA=""; KEXTRA=""
    nvidia-smi --query-gpu=name,memory.total,clocks.max.sm,clocks.max.mem --format=csv || true
    python -c "import triton; print('triton', triton.__version__)" || pip install -q triton || true
fi
# the kernel alone first (the number the issue asks for), then the planner-level table; a failure of the
# first does not cost the second
# shellcheck disable=SC2086
timeout 200 python experiments/bench_gpu_kernel.py --device "$DEVICE" --batch "$BATCH" $KEXTRA \
    --json "$OUTDIR/bench_gpu_kernel.json" || echo "bench_gpu.sh: bench_gpu_kernel.py failed (exit $?)" >&2
# the same with the planner's automatic method: the 12-stage dop853 at 15 s (100 steps)
# shellcheck disable=SC2086
timeout 200 python experiments/bench_gpu_kernel.py --device "$DEVICE" --batch "$BATCH" $KEXTRA --method dop853 --dt 15 \
    --json "$OUTDIR/bench_gpu_kernel_dop853.json" || echo "bench_gpu.sh: bench_gpu_kernel.py (dop853) failed (exit $?)" >&2
# shellcheck disable=SC2086
timeout 280 python -m torchplan bench --device "$DEVICE" --no-converge --no-memory --iters 3 $EXTRA \
    --sizes $SIZES --settings kernel/variational fused/variational fused+compile/variational \
    --json "$OUTDIR/bench_gpu.json"

"""torchplan.studies.bench_gpu: the flop count of a kernel's source and the traffic by hand, and the CPU dry
run of the kernel benchmark (the C++ kernel against itself)."""
import pytest

from torchplan.integrate.kernel import triton as tk
from torchplan.ship.problem import paper_problem
from torchplan.studies.bench_gpu import PEAKS, count_flops, kernel_rollout_bench, traffic_bytes
from torchplan.systems.symbolic import trace

SOURCE = """
@triton.jit
def tp_state(x):
    for st in range(steps):
        a = b + c * d
    jlo = 0

@triton.jit
def tp_sens(x):
    y = 1 + 2
    for st in range(steps):
        f = tl.load(p + st * 3)
        a = b * c + d / e - f
        s = tl.sin(a) + tl.cos(a) + tl.sqrt(b)
    jlo = 1 + 2
"""


def test_count_flops_by_hand():
    # tp_sens's step: 2 (the load's address) + 4 + 2 + sin, cos, sqrt = 11, minus 2 for the one load
    assert count_flops(SOURCE) == 9
    assert count_flops(SOURCE, "tp_state") == 2  # the kernel ends at the next @triton.jit
    with pytest.raises(ValueError):
        count_flops(SOURCE, "tp_none")


def test_traffic_by_hand():
    # 70 samples, n = 6, d = 5: 8 * 70 * (6 + 5 + 6 + 30) bytes of inputs and outputs; 2 programs of 64
    # read 50 steps of (4 * 5 + 1) features each
    assert traffic_bytes(70, 6, 5, steps=50, stages=4, block=64) == 8 * 70 * 47 + 8 * 2 * 50 * 21 == 43120


def test_dry_run_on_the_cpu_is_the_cpp_kernel_against_itself():
    out = kernel_rollout_bench(batch=3, reps=2, device="cpu", dt=30.0)
    assert out["kernel"] == "c++" and out["dry_run"] and out["backend"] == "kernel" and out["device"] == "cpu"
    assert out["max_rel_vs_cpu"] == 0.0 and out["steps"] == 50 and len(out["all_seconds"]) == 2
    assert out["seconds"] == min(out["all_seconds"]) and out["sample_iterations_per_s"] == pytest.approx(3 / out["seconds"])
    pp = paper_problem()
    per_step = count_flops(tk.triton_source(trace(pp.system), pp.basis.owner, method="rk4"))
    assert per_step > 100 and out["flops"] == per_step * 50 * 3
    assert out["bytes"] == traffic_bytes(3, pp.system.n, pp.basis.d, steps=50, stages=4, block=tk.BLOCK)
    assert out["flop_rate"] == pytest.approx(out["flops"] / out["seconds"])
    assert out["peak_flop_rate"] is None and out["flop_fraction"] is None and out["bandwidth_fraction"] is None
    assert PEAKS["H100"] == (67e12, 3.35e12)

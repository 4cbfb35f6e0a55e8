"""``TORCHPLAN_KERNEL_MARCH``: the generated C++ kernel built for another instruction set.

``-march=native`` makes the kernel's last bits depend on the machine (fused multiply-adds, the SIMD
width); the variable replaces ``native`` (``torchplan/integrate/kernel/build.py``), so one machine can
build, and test, the kernel of another (``.ci/run`` runs the rounding-sensitive tests a second time with
``x86-64-v2``: SSE4.2, no FMA, no AVX).  Each instruction set has its own cache key; a rollout differs
from the native build's by rounding only.
"""
import json
import os
import platform
import subprocess
import sys

import pytest
import torch

from torchplan.integrate.backend import BackendUnavailable
from torchplan.integrate.kernel import build

pytestmark = pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"),
                                reason="x86-64 instruction sets")

TINY = 'extern "C" double tp_twice(double x) { return 2.0 * x; }\n'


def _compiler_or_skip():
    try:
        build.compiler()
    except BackendUnavailable as exc:
        pytest.skip(str(exc))


def test_the_instruction_set_replaces_native_in_the_flags_and_the_key(tmp_path, monkeypatch):
    _compiler_or_skip()
    monkeypatch.setenv("TORCHPLAN_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv(build.MARCH_ENV, raising=False)
    assert build.march() == "native" and build.flags() == build.FLAGS
    monkeypatch.setenv(build.MARCH_ENV, "  ")  # blank: the default
    assert build.flags() == build.FLAGS
    native = build.build(TINY + "// march test native\n")
    monkeypatch.setenv(build.MARCH_ENV, "x86-64-v2")
    assert build.march() == "x86-64-v2"
    assert "-march=x86-64-v2" in build.flags() and "-march=native" not in build.flags()
    assert [f for f in build.flags() if not f.startswith("-march=")] == [f for f in build.FLAGS if f != "-march=native"]
    before = build.STATS["compiles"]
    v2 = build.build(TINY + "// march test native\n")  # the same source, another instruction set: built anew
    assert build.STATS["compiles"] == before + 1 and not v2.cached
    assert os.path.basename(v2.path) != os.path.basename(native.path)
    build.forget_loaded()
    again = build.build(TINY + "// march test native\n")  # from the disk cache, under its own key
    assert again.cached and again.path == v2.path and build.STATS["compiles"] == before + 1


@pytest.mark.parametrize("value", ["x86-64 -O0", "-mavx", "native;true", "x86 64"])
def test_a_value_that_is_no_instruction_set_name_names_the_variable(value, tmp_path, monkeypatch):
    _compiler_or_skip()
    monkeypatch.setenv("TORCHPLAN_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv(build.MARCH_ENV, value)
    with pytest.raises(BackendUnavailable, match="TORCHPLAN_KERNEL_MARCH"):
        build.build(TINY)
    assert not list(tmp_path.glob("kernel-*"))  # nothing compiled, nothing left behind


def test_an_instruction_set_the_compiler_rejects_names_the_variable(tmp_path, monkeypatch):
    _compiler_or_skip()
    monkeypatch.setenv("TORCHPLAN_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv(build.MARCH_ENV, "no-such-cpu")
    with pytest.raises(BackendUnavailable, match=r"TORCHPLAN_KERNEL_MARCH='no-such-cpu'.*-march=no-such-cpu"):
        build.build(TINY)
    assert not list(tmp_path.glob("kernel-*"))


# the paper case (son-nomoto, the paper's guess and 10 scaled copies: the one-lane path and SIMD blocks), end point
# and sensitivity on the kernel, as tests/integrate/test_kernel.py rolls it out; run in a fresh process per build
_ROLLOUT = """
import json, torch, torchplan as tp
from torchplan.integrate.kernel import build, cpu
pr = tp.paper_problem("son-nomoto")
B = 11
x0 = torch.tensor([pr.x0], dtype=torch.float64).repeat(B, 1)
lam = torch.tensor([pr.lam0], dtype=torch.float64) * (1 + 1e-3 * torch.arange(B, dtype=torch.float64))[:, None]
tr = tp.rollout(pr.system, pr.basis, x0, lam, pr.T, integrator=tp.Integrator(step_size=2.0, backend="kernel"),
                sensitivity=True)
print(json.dumps(dict(backend=tr.backend, library=cpu.kernel_library(pr.system, pr.basis.owner),
                      compiles=build.STATS["compiles"], flags=build.flags(), x_T=tr.x_T.tolist(),
                      xi_T=tr.xi_T.tolist())))
"""


def _rollout(cache, march):
    env = dict(os.environ, TORCHPLAN_CACHE_DIR=str(cache))
    env.pop(build.MARCH_ENV, None)
    if march is not None:
        env[build.MARCH_ENV] = march
    p = subprocess.run([sys.executable, "-c", _ROLLOUT], capture_output=True, text=True, env=env, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = json.loads(p.stdout.strip().splitlines()[-1])
    for k in ("x_T", "xi_T"):
        out[k] = torch.tensor(out[k], dtype=torch.float64)
    return out


def _per_sample_rel(a, b):
    """``(B,)``: ``max |a - b| / max |b|`` per sample."""
    return (a - b).flatten(1).abs().amax(1) / b.flatten(1).abs().amax(1)


@pytest.mark.slow
def test_a_paper_case_rollout_built_for_x86_64_v2_is_within_rounding_of_the_native_build(tmp_path):
    _compiler_or_skip()
    native = _rollout(tmp_path, None)
    v2 = _rollout(tmp_path, "x86-64-v2")  # the same cache folder: its own key, so its own compile
    assert native["backend"] == v2["backend"] == "kernel"
    assert "-march=native" in native["flags"] and "-march=x86-64-v2" in v2["flags"]
    assert native["compiles"] == v2["compiles"] == 1
    assert os.path.basename(native["library"]) != os.path.basename(v2["library"])
    assert len(list(tmp_path.glob("kernel-*.so"))) == 2
    for k in ("x_T", "xi_T"):
        assert (_per_sample_rel(v2[k], native[k]) <= 1e-13).all(), (k, _per_sample_rel(v2[k], native[k]).tolist())

"""``torchplan solve`` says "building the generated C++ kernel..." only when it builds the kernel.

The note comes from the build itself (``torchplan.integrate.kernel.build.on_compile``, right before the
compiler is invoked), so a solve whose library is already in the disk cache prints nothing of the kind.
Each solve runs in a fresh process (the in-process tables of loaded libraries would hide the cold cache).
"""
import os
import subprocess
import sys

NOTE = "building the generated C++ kernel"
ARGV = ("solve", "--variant", "son-nomoto", "--max-iter", "1")  # one update: the build, not the solve


def _solve(cache):
    env = dict(os.environ, TORCHPLAN_CACHE_DIR=str(cache))
    env.pop("TORCHPLAN_KERNEL_MARCH", None)
    p = subprocess.run([sys.executable, "-m", "torchplan", *ARGV], capture_output=True, text=True, env=env,
                       timeout=600)
    assert p.returncode == 3, p.stderr[-3000:]  # max_iter: "did not converge", the exit status of a finished solve
    return p.stderr


def test_the_kernel_note_only_when_the_kernel_is_built(tmp_path):
    first = _solve(tmp_path)
    assert NOTE in first, first
    assert list(tmp_path.glob("kernel-*.so")), "the first solve built a library"
    second = _solve(tmp_path)
    assert NOTE not in second, second
    assert first.count(NOTE) == 1

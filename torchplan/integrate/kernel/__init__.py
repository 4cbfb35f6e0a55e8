"""The generated-kernel backend ``"kernel"``: one compiled call integrates the whole horizon.

* :mod:`~torchplan.integrate.kernel.codegen` -- C++ source from the system's
  symbolic trace (sympy ``F``, ``A``, ``G``, ``cse``);
* :mod:`~torchplan.integrate.kernel.build` -- compile with the system C++
  compiler, cache on disk, load with ctypes;
* :mod:`~torchplan.integrate.kernel.cpu` -- the :class:`KernelBackend` and the
  custom op ``torchplan::kernel_rollout``;
* :mod:`~torchplan.integrate.kernel.triton` -- the same expressions as a
  Triton kernel for CUDA tensors.
"""
from .cpu import KernelBackend  # noqa: F401  (registers the backend)

__all__ = ["KernelBackend"]

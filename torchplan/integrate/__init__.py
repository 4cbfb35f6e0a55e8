"""Batched integration of ``x' = f(x) + G(x) Psi(t) lam`` (and its variational equations).

:func:`rollout` integrates with the backend named by :class:`Integrator`
(``backend="auto"`` picks one, see :func:`auto_order`); every backend is
one module registered in the table of :mod:`torchplan.integrate.backend`
(:mod:`torchplan.integrate.dispatch` picks one and falls back):

* :mod:`~torchplan.integrate.reference` -- ``"torchdiffeq"``, the reference
  integrator (every method, time grids);
* :mod:`~torchplan.integrate.fused` -- ``"fused"``, torchdiffeq's RK4 and the
  fixed-step DOP853 written out eagerly (any system; the reference of ``"dop853"``);
* :mod:`~torchplan.integrate.compiled` -- ``"compiled"``, the fused step
  through ``torch.compile``;
* :mod:`~torchplan.integrate.kernel` -- ``"kernel"``, a C++ (CPU) or Triton
  (CUDA) kernel generated from the system's symbolic trace that runs the
  whole fixed-step rollout in one call (the first choice of ``"auto"``).

The right-hand sides they share are in :mod:`torchplan.integrate.rhs`, the Butcher tableaus of the
fixed-step methods in :mod:`torchplan.integrate.tableau`.  The reverse mode of the discrete rollout
(vector-Jacobian products of the end state, on a generated kernel of its own) is
:func:`torchplan.integrate.reverse.reverse_rollout`.
"""
from . import compiled, fused, kernel, reference  # noqa: F401  (register the built-in backends)
from .backend import Backend, BackendUnavailable, RolloutRequest, backend_names, get_backend, register_backend
from .dispatch import PreparedRollout, auto_order, rollout
from .settings import AUTO_STEPS, DEFAULT_STEPS, FIXED_STEP_METHODS, Integrator, Trajectory, time_grid, union_grid
from .tableau import TABLEAUS, Tableau

__all__ = ["Integrator", "Trajectory", "rollout", "time_grid", "union_grid", "FIXED_STEP_METHODS", "DEFAULT_STEPS",
           "AUTO_STEPS", "Tableau", "TABLEAUS", "Backend", "BackendUnavailable",
           "RolloutRequest", "register_backend", "get_backend", "backend_names", "auto_order", "PreparedRollout"]

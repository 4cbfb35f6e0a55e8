"""torchplan: batched task-priority motion planning of underactuated systems.

The endogenous configuration space method of Ratajczak, Karpinska and Tchon
(Robotica), vectorised over many problems in PyTorch.

The public names of ``__all__`` are imported on first use (PEP 562), so
``import torchplan`` and the command line's ``--help`` do not import torch.
"""
from __future__ import annotations

import importlib

from ._version import __version__  # noqa: F401,E402

#: public name -> submodule of :mod:`torchplan` that defines it
_EXPORTS = {
    **dict.fromkeys(("ControlBasis", "FourierBasis", "LegendreBasis", "PiecewiseConstantBasis", "ShipBasis"), "basis"),
    **dict.fromkeys(("EndpointEval", "EndpointVJP", "endpoint_jacobian", "endpoint_map", "endpoint_vjp"), "jacobian"),
    **dict.fromkeys(("pinv", "projector"), "linalg"),
    **dict.fromkeys(("ControlMetrics", "control_metrics"), "metrics"),
    **dict.fromkeys(("IterationState", "PlannerSettings", "plan", "priority_update", "replan", "shift_coefficients"),
                    "planner"),
    **dict.fromkeys(("Sensitivity", "plan_sensitivity"), "sensitivity"),
    **dict.fromkeys(("PlanVJP", "plan_vjp"), "adjoint"),
    **dict.fromkeys(("PAPER", "ShipProblem", "paper_problem"), "ship.problem"),
    **dict.fromkeys(("ProblemSet", "SolveConfig", "solve_batch"), "ship.batch"),
    **dict.fromkeys(("PlanHistory", "PlanResult", "Status"), "result"),
    **dict.fromkeys(("Constraint", "ControlBound", "ObstacleAvoidance"), "constraints"),
    **dict.fromkeys(("Integrator", "Trajectory", "rollout"), "integrate"),
    **dict.fromkeys(("ReverseTrajectory", "reverse_rollout"), "integrate.reverse"),
    **dict.fromkeys(("AffineSystem", "ContainerShip", "ShipParameters", "Unicycle", "Hovercraft",
                     "HovercraftParameters", "BoundedInputs"), "systems"),
    **dict.fromkeys(("ControlBoundTask", "ControlEnergyTask", "EndpointTask", "FunctionTask", "ObstacleTask", "Task",
                     "TaskContext", "TaskEval"), "tasks"),
}
#: public submodules reachable as attributes
_MODULES = {"plotting": "ship.plotting"}

__all__ = [
    "AffineSystem", "ContainerShip", "ShipParameters", "Unicycle", "Hovercraft", "HovercraftParameters",
    "BoundedInputs", "ControlBasis", "FourierBasis", "ShipBasis", "LegendreBasis", "PiecewiseConstantBasis",
    "Integrator", "Trajectory", "rollout", "ReverseTrajectory", "reverse_rollout",
    "EndpointEval", "EndpointVJP", "endpoint_jacobian", "endpoint_map", "endpoint_vjp",
    "pinv", "projector",
    "Task", "TaskContext", "TaskEval", "EndpointTask", "ControlEnergyTask", "FunctionTask",
    "ControlBoundTask", "ObstacleTask", "Constraint", "ControlBound", "ObstacleAvoidance",
    "IterationState", "PlannerSettings", "plan", "priority_update", "replan", "shift_coefficients", "Sensitivity",
    "plan_sensitivity", "PlanVJP", "plan_vjp",
    "PlanResult", "PlanHistory", "Status",
    "ControlMetrics", "control_metrics", "PAPER", "ShipProblem", "paper_problem",
    "ProblemSet", "SolveConfig", "solve_batch", "plotting",
]


def __getattr__(name: str):
    if name in _MODULES:
        value = importlib.import_module(f"{__name__}.{_MODULES[name]}")
        globals()[name] = value
        return value
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))

"""torchplan: batched task-priority motion planning of underactuated systems.

The endogenous configuration space method of Ratajczak, Karpinska and Tchon
(Robotica), vectorised over many problems in PyTorch.
"""
from .basis import ControlBasis, FourierBasis, LegendreBasis, PiecewiseConstantBasis, ShipBasis
from .jacobian import EndpointEval, endpoint_jacobian, endpoint_map
from .linalg import pinv, projector
from .metrics import ControlMetrics, control_metrics
from .planner import PlannerSettings, plan, priority_update
from .ship.problem import PAPER, ShipProblem, paper_problem
from .result import PlanHistory, PlanResult, Status
from .integrate import Integrator, Trajectory, rollout
from .systems import AffineSystem, ContainerShip, ShipParameters, Unicycle
from .systems import Hovercraft, HovercraftParameters
from .tasks import ControlBoundTask, ControlEnergyTask, EndpointTask, FunctionTask, ObstacleTask, Task, TaskContext, TaskEval

from ._version import __version__  # noqa: F401,E402

__all__ = [
    "AffineSystem", "ContainerShip", "ShipParameters", "Unicycle", "Hovercraft", "HovercraftParameters",
    "ControlBasis", "FourierBasis", "ShipBasis", "LegendreBasis", "PiecewiseConstantBasis",
    "Integrator", "Trajectory", "rollout",
    "EndpointEval", "endpoint_jacobian", "endpoint_map",
    "pinv", "projector",
    "Task", "TaskContext", "TaskEval", "EndpointTask", "ControlEnergyTask", "FunctionTask",
    "ControlBoundTask", "ObstacleTask",
    "PlannerSettings", "plan", "priority_update",
    "PlanResult", "PlanHistory", "Status",
    "ControlMetrics", "control_metrics", "PAPER", "ShipProblem", "paper_problem",
]

"""The container-ship experiment of the paper: its constants, modes and :class:`ShipProblem`.

Every constant of the paper's experiment lives here (``docs/method.md``).

:class:`ShipProblem` bundles everything one batch of ship problems needs
(system, basis, tasks, start, guess, horizon, gains) and :meth:`ShipProblem.solve`
runs the planner in ``"single"`` (Jacobian pseudo-inverse) or
``"priority"`` (end point > rudder energy) mode.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import torch

from ..basis import ShipBasis
from ..constraints import ControlBound, ObstacleAvoidance
from ..integrate import Integrator
from ..systems.bounded import BoundedInputs
from ..metrics import ControlMetrics, control_metrics
from ..planner import PlannerSettings, plan
from ..result import PlanResult
from ..validation import check_positive
from ..systems.ship import ContainerShip
from ..tasks import ControlEnergyTask, EndpointTask
from .constants import MODES, PAPER

__all__ = ["ShipProblem", "paper_problem", "PAPER", "MODES", "MODE_GAINS", "mode_gains", "BOUND_METHODS"]

#: how :class:`ShipProblem` enforces ``rudder_bound``/``thrust_range``
BOUND_METHODS = ("saturation", "constraint")





def mode_gains(mode: str, gains=PAPER["gains"]) -> tuple[float, float]:
    """Gains ``(gamma_1, gamma_2)`` of ``mode`` on the tasks ``[end point, rudder energy]``.

    ``"single"`` uses ``(gamma_1, 0)``: a zero energy gain is exactly the
    single-task (Jacobian pseudo-inverse) algorithm.
    """
    if mode not in MODES:
        raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
    g1, g2 = (float(g) for g in gains)
    return (g1, 0.0) if mode == "single" else (g1, g2)


#: the paper's per-mode gains
MODE_GAINS = {m: mode_gains(m) for m in MODES}


@dataclass
class ShipProblem:
    """A batch of container-ship planning problems sharing ``T`` and ``omega``.

    x0 ``(B, 6)`` or ``(6,)``; target ``(B, 3)`` or ``(3,)``; lam0 ``(B, d)``
    or ``(d,)`` (``d = 5`` for the paper's basis; a paper-basis ``lam0`` of 5
    entries is embedded into a richer basis by :meth:`ShipBasis.embed`).
    ``omega`` defaults to ``2 pi / T``; ``harmonics``: ``None`` (the paper's
    rudder series) or ``K`` rudder harmonics (:class:`~torchplan.basis.ShipBasis`).

    Constraints (``docs/constraints.md``): ``rudder_bound`` ``b`` [rad]
    (``|delta(t)| <= b``), ``thrust_range`` ``(lo, hi)`` [N], enforced by
    ``bound_method``: ``"saturation"`` (the system becomes
    :class:`~torchplan.systems.bounded.BoundedInputs`, every iterate within
    the bounds) or ``"constraint"`` (set-based
    :class:`~torchplan.constraints.ControlBound` rows); ``obstacles``: discs
    ``(n, e, radius)`` [m] avoided by :class:`~torchplan.constraints.ObstacleAvoidance`
    rows planned with ``clearance`` [m] and checked on a 1 s grid.
    """

    variant: str = "paper"
    T: float = PAPER["T"]
    x0: object = PAPER["x0"]
    target: object = PAPER["target"]
    lam0: object = PAPER["lam0"]
    gains: tuple = PAPER["gains"]
    sigma: tuple = PAPER["sigma"]
    omega: float | None = None
    harmonics: int | None = None
    settings: PlannerSettings = field(default_factory=PlannerSettings)  # method="auto": the planner picks the step
    rudder_bound: float | None = None
    thrust_range: tuple | None = None
    bound_method: str = "saturation"
    obstacles: tuple = ()
    clearance: float = 5.0

    def __post_init__(self):
        if self.bound_method not in BOUND_METHODS:
            raise ValueError(f"bound_method: expected one of {BOUND_METHODS}, got {self.bound_method!r}")
        if self.rudder_bound is not None and not (math.isfinite(self.rudder_bound) and self.rudder_bound > 0):
            raise ValueError(f"rudder_bound: must be a positive angle [rad], got {self.rudder_bound}")
        if self.thrust_range is not None:
            lo, hi = (float(v) for v in self.thrust_range)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"thrust_range: need finite LO < HI [N], got {tuple(self.thrust_range)}")
            self.thrust_range = (lo, hi)
        obs = []
        for i, o in enumerate(self.obstacles):
            o = tuple(float(v) for v in o)
            if len(o) != 3 or not all(math.isfinite(v) for v in o) or not o[2] > 0:
                raise ValueError(f"obstacles: disc {i} must be (n, e, radius) with radius > 0 [m], got {o}")
            obs.append(o)
        self.obstacles = tuple(obs)
        check_positive("clearance", self.clearance, allow_zero=True)

    def _bounds(self) -> dict:
        out = {}
        if self.thrust_range is not None:
            out["Gamma"] = self.thrust_range
        if self.rudder_bound is not None:
            out["delta"] = (-self.rudder_bound, self.rudder_bound)
        return out

    @property
    def system(self):
        bounds = self._bounds()
        key = (self.variant, tuple(bounds.items()), self.bound_method)
        return self._cached("_system", key, lambda: BoundedInputs(ContainerShip(self.variant), bounds)
                            if bounds and self.bound_method == "saturation" else ContainerShip(self.variant))

    def _cached(self, name, key, make):
        """The object ``make()`` built for these field values (one per problem: the caches of the kernel
        library and its step tables know a system and a basis by identity, so every solve of this
        problem finds them)."""
        hit = self.__dict__.get(name)
        if hit is None or hit[0] != key:
            hit = self.__dict__[name] = (key, make())
        return hit[1]

    def constraints(self) -> list:
        """The hard constraints given to the planner (set-based bounds and obstacles)."""
        out = []
        if self.bound_method == "constraint":
            out += [ControlBound(name, lo, hi, name=f"bound[{name}]") for name, (lo, hi) in self._bounds().items()]
        if self.obstacles:
            out.append(ObstacleAvoidance([o[:2] for o in self.obstacles], [o[2] for o in self.obstacles],
                                         clearance=self.clearance))
        return out

    @property
    def basis(self) -> ShipBasis:
        check_positive("T", self.T)
        omega = self.omega if self.omega is not None else 2.0 * math.pi / self.T
        return self._cached("_basis", (omega, self.harmonics), lambda: ShipBasis(omega=omega, harmonics=self.harmonics))

    def tasks(self, mode: str):
        if mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {mode!r}")
        end = EndpointTask(self.target)
        return [end] if mode == "single" else [end, ControlEnergyTask(self.sigma)]

    def solve(self, mode: str = "priority", *, progress: bool = False, hessian0=None, **overrides) -> PlanResult:
        """Run the planner; ``overrides`` replace :class:`PlannerSettings` fields; ``hessian0``: the priority
        rule's first Lagrangian Hessian (:func:`~torchplan.planner.plan`)."""
        tasks = self.tasks(mode)
        overrides.setdefault("gains", tuple(self.gains[: len(tasks)]))
        settings = replace(self.settings, **overrides)
        return plan(self.system, self.basis, tasks, self.x0, self.initial_lam(), self.T, settings=settings,
                    progress=progress, constraints=self.constraints(), hessian0=hessian0)

    def initial_lam(self) -> torch.Tensor:
        """``lam0`` in this problem's basis.

        A 5-entry paper-basis guess is embedded into a richer basis; with a
        saturated thrust (``thrust_range``, ``bound_method="saturation"``) the
        thrust coefficient is mapped through the inverse saturation, so that
        the initial plan applies the guess' thrust (clipped into the range).
        A ``lam0`` given as numbers is put on the device and dtype of a tensor
        ``x0`` (or ``target``), else float64 on the CPU, so that
        ``paper_problem(x0=x0.cuda())`` plans on the GPU.
        """
        basis = self.basis
        lam0 = self.lam0
        if not isinstance(lam0, torch.Tensor):  # on the device (and floating dtype) of a tensor x0 or target
            like = next((v for v in (self.x0, self.target) if isinstance(v, torch.Tensor) and v.is_floating_point()),
                        None)
            lam0 = torch.as_tensor(lam0, dtype=torch.float64 if like is None else like.dtype,
                                   device="cpu" if like is None else like.device)
        if lam0.shape[-1] == 5 and basis.d != 5:
            lam0 = basis.embed(lam0)
        if self.thrust_range is not None and self.bound_method == "saturation":
            lo, hi = self.thrust_range
            inside = lam0[..., :1].clamp(lo + 1e-3 * (hi - lo), hi - 1e-3 * (hi - lo))
            u = torch.cat([inside, torch.zeros_like(inside)], dim=-1)  # (thrust, any rudder)
            lam0 = lam0.clone()
            lam0[..., :1] = BoundedInputs(ContainerShip(self.variant), {"Gamma": (lo, hi)}).virtual_controls(u)[..., :1]
        return lam0

    def metrics(self, lam: torch.Tensor, *, bound: float | None = None) -> ControlMetrics:
        """Thrust, rudder and energy figures of ``lam (B, d)`` (of the applied controls).

        ``bound``: the rudder bound of ``fraction_outside`` (default: ``rudder_bound``, else the paper's 0.175 rad).
        """
        if bound is None:
            bound = self.rudder_bound if self.rudder_bound is not None else PAPER["rudder_bound"]
        return control_metrics(self.basis, lam, self.T, sigma=self.sigma, bound=bound, system=self.system)


def paper_problem(variant: str = "paper", **changes) -> ShipProblem:
    """The paper's experiment as a :class:`ShipProblem` (fields may be changed)."""
    return ShipProblem(variant=variant, **changes)

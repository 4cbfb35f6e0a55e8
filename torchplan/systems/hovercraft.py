"""An underactuated planar hovercraft / surface vessel with drift.

State ``x = (x, y, psi, u, v, r)``: position [m] in the earth frame, heading
[rad], body surge and sway velocities [m/s] and yaw rate [rad/s].  Controls
``(tau_u, tau_r)``: surge force and yaw torque; there is *no sway actuator*.
The standard underactuated surface-vessel model (diagonal inertia, linear
damping, e.g. Pettersen & Egeland's form)::

    x'   = u cos psi - v sin psi
    y'   = u sin psi + v cos psi
    psi' = r
    m11 u' =  m22 v r - d11 u + tau_u
    m22 v' = -m11 u r - d22 v
    m33 r' = (m11 - m22) u v - d33 r + tau_r

Sway is driven only through the Coriolis coupling ``-m11 u r``, so the
system is underactuated with drift (``f != 0``).  Output: ``"pose"``
``y = (x, y, psi)`` (default, r = 3) or ``"position"`` ``y = (x, y)`` (r = 2).
At rest (``u = v = r = 0``) with zero control the linearisation has no path
from the controls to sway, so the end-point Jacobian is rank deficient there;
start from a moving state or non-zero controls.  For a hovercraft
``m11 = m22`` (no added mass) and the ``u v`` term in the yaw equation
vanishes; the defaults keep a small difference so that it is exercised.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from .base import AffineSystem

__all__ = ["Hovercraft", "HovercraftParameters"]


@dataclass(frozen=True)
class HovercraftParameters:
    """Inertia and linear damping (SI-like units, unit-mass scale; illustrative values)."""

    m11: float = 1.0
    m22: float = 1.2
    m33: float = 0.2
    d11: float = 0.2
    d22: float = 0.5
    d33: float = 0.3

    def __post_init__(self):
        for k, v in vars(self).items():
            if not v > 0:
                raise ValueError(f"{k}: must be positive, got {v}")


class Hovercraft(AffineSystem):
    """Batched 3-DOF underactuated hovercraft; see the module docstring.

    Parameters
    ----------
    params: :class:`HovercraftParameters`.
    output: ``"pose"`` (``(x, y, psi)``) or ``"position"`` (``(x, y)``).
    """

    n, m = 6, 2
    params_class = HovercraftParameters
    state_names = ("x", "y", "psi", "u", "v", "r")
    control_names = ("tau_u", "tau_r")
    OUTPUTS = {"pose": (0, 1, 2), "position": (0, 1)}
    planar_pose = (0, 1, 2)

    def __init__(self, params: HovercraftParameters | None = None, *, output: str = "pose"):
        if output not in self.OUTPUTS:
            raise ValueError(f"output: expected one of {sorted(self.OUTPUTS)}, got {output!r}")
        self.params = params or HovercraftParameters()
        self.output = output
        self._out = list(self.OUTPUTS[output])
        self.r = len(self._out)
        self.output_names = tuple(self.state_names[i] for i in self._out)

    def __repr__(self) -> str:
        return f"Hovercraft(output={self.output!r})"

    def symbolic_key(self) -> tuple:
        return ("Hovercraft", self.params)

    def spec(self) -> dict:
        return {"type": "Hovercraft", "params": dataclasses.asdict(self.params), "output": self.output}


    def rhs(self, x, u, ops):
        p = self.params
        _, _, psi, su, sv, yr = x  # surge u, sway v, yaw rate r
        tau_u, tau_r = u
        c, s = ops.cos(psi), ops.sin(psi)
        return (
            su * c - sv * s,
            su * s + sv * c,
            yr,
            (p.m22 * sv * yr - p.d11 * su + tau_u) / p.m11,
            (-p.m11 * su * yr - p.d22 * sv) / p.m22,
            ((p.m11 - p.m22) * su * sv - p.d33 * yr + tau_r) / p.m33,
        )

    def h(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, self._out]

    def output_selection(self):
        return self._own_selection(Hovercraft, self._out)

    def output_jacobian(self, x: torch.Tensor) -> torch.Tensor:
        C = torch.zeros(x.shape[0], self.r, 6, dtype=x.dtype, device=x.device)
        for i, j in enumerate(self._out):
            C[:, i, j] = 1.0
        return C

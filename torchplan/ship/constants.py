"""The constants of the paper's container-ship experiment (``docs/method.md`` §3).

A leaf module (no torch, no numpy), so that the command line can show them
in ``--help`` without importing the library.
"""
from __future__ import annotations

import math

__all__ = ["PAPER", "MODES", "THRUST_RANGE"]

#: the paper's experiment: horizon [s], start, target (n, e, phi), initial coefficients,
#: gains (gamma_1, gamma_2), energy weights sigma = diag(0, 1) and the rudder bound [rad]
PAPER = dict(
    T=1500.0,
    x0=(0.0, 0.0, 0.0, 2.0, 0.0, 0.0),
    target=(2000.0, 3500.0, -2.0 * math.pi / 3.0),
    lam0=(300000.0, 0.0, 0.1, 0.0, 0.0),
    gains=(0.08, 0.04),
    sigma=(0.0, 1.0),
    rudder_bound=0.175,
    dt=2.0,  # the RK4 step [s] the paper case is solved on (yaw time constant ~12 s: docs/method.md)
)

#: the thrust range [N] of the constraint study (``docs/constraints.md``): ``torchplan solve --rudder-bound``
#: lets the thrust move in it unless ``--thrust-range`` says otherwise
THRUST_RANGE = (1.0e5, 1.5e6)

#: single: the end-point task alone (Jacobian pseudo-inverse); priority: end point > rudder energy
MODES = ("single", "priority")

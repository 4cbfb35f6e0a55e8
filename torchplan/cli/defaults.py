"""The library defaults the flags show, as plain numbers (no torch or numpy import).

``--help`` and argument errors must answer without importing torch, so the
command line cannot read :data:`torchplan.ship.problem.PAPER` or
:class:`torchplan.studies.sampling.SamplerConfig` while it builds its parser.
These copies are checked against them by ``tests/cli/test_cli_ux.py``.
"""
from __future__ import annotations

import math

__all__ = ["PAPER", "SAMPLER", "BACKENDS"]

#: :data:`torchplan.ship.problem.PAPER` (the keys the flags use)
PAPER = dict(
    T=1500.0,
    x0=(0.0, 0.0, 0.0, 2.0, 0.0, 0.0),
    target=(2000.0, 3500.0, -2.0 * math.pi / 3.0),
    lam0=(300000.0, 0.0, 0.1, 0.0, 0.0),
    gains=(0.08, 0.04),
)

#: ``"auto"`` and the names of the registered backends (:func:`torchplan.integrate.backend_names`)
BACKENDS = ("auto", "kernel", "compiled", "fused", "torchdiffeq")

#: the defaults of :class:`torchplan.studies.sampling.SamplerConfig` the flags use
SAMPLER = dict(
    r_min=2000.0,
    r_max=4500.0,
    heading=(-math.pi, math.pi),
    T_range=(1500.0, 1500.0),
    lam0_spread=(0.0, 0.0, 0.0, 0.0, 0.0),
)

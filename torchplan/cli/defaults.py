"""The library defaults the flags show, as plain numbers (no torch or numpy import).

``--help`` and argument errors must answer without importing torch, so the
command line cannot read :class:`torchplan.studies.sampling.SamplerConfig`
(numpy) while it builds its parser; the copies below are checked against it by
``tests/cli/test_cli_ux.py``.  The paper's constants come from the torch-free
:mod:`torchplan.ship.constants`, the backend names from the torch-free
:mod:`torchplan.defaults`.
"""
from __future__ import annotations

import math

from ..defaults import BUILTIN_BACKENDS
from ..ship.constants import PAPER as _PAPER
from ..ship.constants import THRUST_RANGE

__all__ = ["PAPER", "SAMPLER", "BACKENDS", "THRUST_RANGE"]

#: :data:`torchplan.ship.constants.PAPER` (a torch-free leaf module)
PAPER = _PAPER

#: ``"auto"`` and the names of the registered backends (:func:`torchplan.integrate.backend_names`)
BACKENDS = ("auto",) + BUILTIN_BACKENDS

#: the defaults of :class:`torchplan.studies.sampling.SamplerConfig` the flags use
SAMPLER = dict(
    r_min=2000.0,
    r_max=4500.0,
    heading=(-math.pi, math.pi),
    T_range=(1500.0, 1500.0),
    lam0_spread=(0.0, 0.0, 0.0, 0.0, 0.0),
)

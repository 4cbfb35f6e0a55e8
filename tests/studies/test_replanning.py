"""Replanning along the way (``torchplan/studies/replanning.py``)."""
from __future__ import annotations

import math

import torch

from torchplan.basis import ShipBasis
from torchplan.ship.constants import PAPER
from torchplan.ship.problem import ShipProblem
from torchplan.studies.replanning import simulate, replanning_study


def test_simulate_matches_the_planners_end_point_of_the_same_plan():
    """The true ship's integration (1 s steps) against the plan's own end point (its chosen step): the
    discretisation check's tolerance, 5e-7, with room."""
    T = float(PAPER["T"])
    ship = ShipProblem(variant="son-nomoto", harmonics=2, omega=2 * math.pi / T)
    res = ship.solve("priority")
    assert res.converged.all()
    x = simulate(ship.system, ShipBasis(omega=2 * math.pi / T, harmonics=2), torch.tensor([PAPER["x0"]], dtype=torch.float64),
                 res.lam, T)
    assert float((ship.system.h(x) - res.y_T).norm()) <= 1e-6


def test_replanning_absorbs_the_disturbances_in_few_evaluations():
    """Two realisations, replanning at 60 and 120 s: every replanning converges, from the shifted previous plan in
    at most 10 evaluations and fewer than from ``lam0`` (5 against 28 and 71 here); the true end point is
    within 1e-5 of the target (the tolerance and the truth's integration) while the open-loop plan misses by metres."""
    r = replanning_study("son-nomoto", B=2, until=120.0, log=lambda m: None)
    assert [p["t"] for p in r["replans"]] == [60.0, 120.0]
    for p in r["replans"]:
        assert p["converged"] == 2 and p["cold"]["converged"] == 2
        assert p["evaluations"]["max"] <= 10 and p["evaluations"]["max"] < p["cold"]["evaluations"]["median"]
        assert p["shifted_miss"]["max"] > 1.0  # the disturbance moved the end point of the shifted plan
    assert r["final"]["replanned"]["position_max"] <= 1e-5 and r["final"]["replanned"]["heading_max"] <= 1e-6
    assert r["final"]["open_loop"]["position_median"] > 1.0


def test_without_disturbance_the_shifted_plan_is_already_the_plan_of_the_rest():
    """No disturbance: the previous plan shifted to local time lands where the first plan did (1.5e-7 and 5e-10
    from the target here, bound 1e-5).  The replanning still takes a few evaluations (5 here): the energy of the
    rest of the horizon is another objective, and its stationarity is certified anew."""
    r = replanning_study("son-nomoto", B=1, until=120.0, sigma=(0.0,) * 6, cold=False, log=lambda m: None)
    for p in r["replans"]:
        assert p["shifted_miss"]["max"] <= 1e-5, p
        assert p["converged"] == 1
    assert r["final"]["replanned"]["position_max"] <= 1e-5

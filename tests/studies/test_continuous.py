"""The independent continuous-system check (``torchplan/studies/continuous.py``) against a closed form and a
spoilt plan."""
import math

import numpy as np
import torch
import torchplan as tp
from torchplan.studies.continuous import continuous_check, continuous_misses
from tests.helpers import ChainIntegrator as Integrator2



def test_misses_match_a_closed_form():
    basis = tp.PiecewiseConstantBasis(1, 1, T=2.0)
    lam = np.array([[0.5], [-1.0]])
    target = np.array([[1.0, 1.0], [0.0, 0.0]])  # sample 0 exactly on target; sample 1 at (-2, -2)
    miss = continuous_misses(Integrator2(), basis, np.zeros((2, 2)), lam, target, 2.0)
    assert miss[0] <= 1e-12 and abs(miss[1] - math.sqrt(8.0)) <= 1e-10, miss


def test_check_counts_converged_rows_within_tol_and_names_a_spoilt_one():
    """Three converged rows of a table, one plan spoilt by 1e-3 in its constant control: two within tol, one
    missing by ~1e-3 m (named), the same in two forked workers."""
    basis = tp.PiecewiseConstantBasis(1, 1, T=2.0)
    d = dict(status=["converged"] * 3 + ["max_iter"], variant=["v"] * 4, T=[2.0] * 4, mode=["single"] * 4,
             problem_id=[0, 1, 2, 3], x0=[[0.0, 0.0]] * 4, lam=[[0.5], [0.5 + 1e-3], [1.0], [5.0]],
             target=[[1.0, 1.0], [1.0, 1.0], [2.0, 2.0], [0.0, 0.0]])
    prob = type("P", (), dict(system=Integrator2(), basis=basis))
    for workers in (1, 2):
        out = continuous_check(d, lambda v, T: prob, tol=1e-6, workers=workers)["single"]
        assert out["checked"] == 3 and out["within_tol"] == 2, out
        assert [m["problem_id"] for m in out["missing"]] == [1]
        assert abs(out["missing"][0]["miss"] - 1e-3 * math.sqrt(4 + 4)) <= 1e-9, out
        assert abs(out["missing"][0]["miss_radau"] - 1e-3 * math.sqrt(4 + 4)) <= 1e-8 and out["within_tol_radau"] == 0

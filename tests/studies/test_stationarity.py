"""torchplan.studies.stationarity against a closed form (a double integrator with polynomial controls, its
end-point map in closed form) and against the committed ``experiments/results/stationarity.json``."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torchplan as tp
from torchplan.studies.stationarity import cell_rows, projected_gradient_ratio
from tests.helpers import ChainIntegrator as DoubleIntegrator

ROOT = Path(__file__).resolve().parents[2]



def test_the_ratio_is_the_closed_form_and_zero_at_the_minimum_energy_plan():
    """Legendre controls of degree 3: ``x1(T) = int psi``, ``x2(T) = int (T - t) psi`` (Gauss-Legendre, exact)."""
    T = 2.0
    basis = tp.LegendreBasis(1, 3, T=T)
    t, w = np.polynomial.legendre.leggauss(10)
    t, w = T / 2 * (t + 1), T / 2 * w
    psi = basis.features(torch.tensor(t)).numpy()  # (10, d)
    J = np.stack([w @ psi, (w * (T - t)) @ psi])  # (2, d)
    Q = basis.gram([1.0], T).numpy()
    lam = np.array([0.3, -1.0, 2.0, 0.5])
    g = Q @ lam
    want = np.linalg.norm((np.eye(4) - np.linalg.pinv(J) @ J) @ g) / np.linalg.norm(g)
    got = projected_gradient_ratio(DoubleIntegrator(), basis, [0.0, 0.0], lam, T, sigma=[1.0], dt=T / 400)
    assert 0.1 < want < 1 and got == pytest.approx(want, rel=1e-7)
    Qi = np.linalg.inv(Q)
    best = Qi @ J.T @ np.linalg.solve(J @ Qi @ J.T, np.array([1.0, 1.0]))  # the minimum-energy plan to (1, 1)
    assert projected_gradient_ratio(DoubleIntegrator(), basis, [0.0, 0.0], best, T, sigma=[1.0], dt=T / 400) < 1e-8
    scaled = projected_gradient_ratio(DoubleIntegrator(), basis, [0.0, 0.0], lam, T, sigma=[3.0], dt=T / 400)
    assert scaled == pytest.approx(got, rel=1e-12)  # a scalar weight cancels


def test_the_committed_rows_of_the_dt10_cells_come_back():
    cells = json.loads((ROOT / "docs" / "paper_reproduction_cells.json").read_text())
    committed = json.loads((ROOT / "experiments" / "results" / "stationarity.json").read_text())["rows"]
    rows = cell_rows([c for c in cells if c["config"]["dt"] == 10.0])
    old = [r for r in committed if r["dt"] == 10.0]
    assert len(rows) == len(old) == 8
    for new, ref in zip(rows, old):
        assert {k: v for k, v in new.items() if k != "P1_Qlam_over_Qlam"} == \
            {k: v for k, v in ref.items() if k != "P1_Qlam_over_Qlam"}
        assert new["P1_Qlam_over_Qlam"] == pytest.approx(ref["P1_Qlam_over_Qlam"], rel=1e-6)

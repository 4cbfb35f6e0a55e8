"""What the warm starts' energy test compares (``torchplan/studies/amortized_energy.py``)."""
from __future__ import annotations

import numpy as np
import pytest

from torchplan.studies.amortized import energy_record, k_nearest, nearest, solve_set, warm_starts
from torchplan.studies.amortized_energy import least_energy_starts
from torchplan.studies.sampling import SamplerConfig, sample_problems


def test_k_nearest_is_the_brute_force_order_in_standardised_coordinates():
    rng = np.random.default_rng(1)
    data = rng.normal(size=(300, 3)) * np.array([3000.0, 3000.0, 1.0])
    query = rng.normal(size=(40, 3)) * np.array([3000.0, 3000.0, 1.0])
    s = data.std(axis=0)
    d = (((query / s)[:, None, :] - (data / s)[None]) ** 2).sum(-1)
    got = k_nearest(data, query, 5, chunk=7)
    assert (got == np.argsort(d, axis=1)[:, :5]).all()
    assert (got[:, 0] == nearest(data, query)).all()
    with pytest.raises(ValueError, match="k: expected 1 to 300"):
        k_nearest(data, query, 0)


def _synthetic(rng, N=200, d=5):
    return dict(lam=rng.normal(size=(N, d)), S=0.01 * rng.normal(size=(N, d, 3)), converged=np.ones(N, bool),
                H=rng.normal(size=(N, d, d)), Q=np.diag([0.0, 1.0, 2.0, 1.0, 0.5]))


def test_least_energy_starts_pick_the_least_predicted_energy_among_the_k_nearest():
    """Synthetic plans: the pick is the argmin of ``1/2 lam^T Q lam`` over the ``k`` nearest first-order
    predictions; ``k = 1`` is the nearest plan moved by its sensitivity; an unconverged row is never picked."""
    rng = np.random.default_rng(2)
    data = _synthetic(rng)
    data["converged"][:50] = False
    targets = rng.normal(size=(200, 3)) * np.array([3000.0, 3000.0, 1.0])
    test = sample_problems(SamplerConfig(), 5, np.arange(30))
    lam, H, picked = least_energy_starts(data, targets, test, 8)
    assert (picked >= 50).all() and np.array_equal(H, data["H"][picked])
    ok = np.nonzero(data["converged"])[0]
    nb = ok[k_nearest(targets[ok], test.target, 8)]
    pred = data["lam"][nb] + np.einsum("mkdr,mkr->mkd", data["S"][nb], test.target[:, None] - targets[nb])
    E = 0.5 * np.einsum("mkd,de,mke->mk", pred, data["Q"], pred)
    assert np.array_equal(picked, nb[np.arange(30), E.argmin(1)])
    assert np.allclose(0.5 * np.einsum("md,de,me->m", lam, data["Q"], lam), E.min(1), rtol=1e-12)
    one, _, p1 = least_energy_starts(data, targets, test, 1)
    assert np.array_equal(p1, nb[:, 0])
    assert np.allclose(one, data["lam"][p1] + np.einsum("mdr,mr->md", data["S"][p1], test.target - targets[p1]),
                       rtol=0, atol=1e-12)


def test_energy_record_counts_against_the_cold_plans():
    """Hand-made energies: within 1 %, at most 1 % above, more than 1 % below, the thrusts' agreement; samples
    that did not converge from both starts are left out."""
    cold = dict(converged=np.array([True] * 5 + [False]), energy=np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0]),
                lam=np.array([[3e5, 0.1]] * 6))
    warm = dict(converged=np.array([True, True, True, True, False, True]),
                energy=np.array([1.005, 0.98, 1.02, 0.995, 7.0, 1.0]),
                lam=np.array([[3e5, 0.1], [4e5, 0.1], [3e5, 0.1], [3e5 * (1 + 1e-12), 0.1], [3e5, 0.1], [3e5, 0.1]]))
    r = energy_record(warm, cold)
    assert (r["energy_compared"], r["energy_within_1pct"], r["energy_at_most_1pct_above"],
            r["energy_more_than_1pct_below"], r["thrust_as_cold"]) == (4, 2, 3, 1, 3)
    assert r["energy_ratio_max"] == pytest.approx(1.02) and r["energy_ratio_median"] == pytest.approx(1.0)


def test_one_neighbour_is_the_amortized_studys_start():
    """Six solved ship problems as the dataset, the same problems 1 m and 1 mrad off as the queries: ``k = 1`` gives
    :func:`~torchplan.studies.amortized.warm_starts`'s starts (to rounding: another einsum) and Hessians."""
    ps = sample_problems(SamplerConfig(), 0, np.arange(6))
    data = solve_set("son-nomoto", ps, "priority", sensitivity=True)
    test = sample_problems(SamplerConfig(), 0, np.arange(6))
    test.target = test.target + np.array([1.0, -1.0, 1e-3])
    lam, H, _ = least_energy_starts(data, ps.target, test, 1)
    ref, _, H_ref = warm_starts("son-nomoto", data, ps.target, test, "priority")
    assert np.allclose(lam, ref, rtol=1e-14, atol=0) and np.array_equal(H, H_ref, equal_nan=True)

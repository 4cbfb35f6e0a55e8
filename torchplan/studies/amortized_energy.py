"""What the warm starts' energy test compares: plans at different thrusts.

The amortized study (:mod:`torchplan.studies.amortized`) compares a warm plan's rudder energy with its cold
plan's.  In priority mode the ship's thrust is held by the energy (``sigma = diag(0, 1)`` does not weigh it):
a cold plan ends at the thrust its own search reached (the held search keeps ``lam0``'s; a freed one moves it
as the end point needs), a warm plan at its neighbour's, and the rudder energy at another thrust is another
minimum.  This study makes that visible: among the ``k`` nearest converged dataset plans, each moved by its
sensitivity (:func:`~torchplan.studies.amortized.neighbour_predictions`), the start is the one with the least
*predicted* energy ``1/2 lam^T Q lam`` (:func:`least_energy_starts`; ``k = 1``: the nearest, the amortized
study's start).
Per ``k`` it records the planner's evaluations, how the warm plans' energies compare with the cold plans'
(:func:`~torchplan.studies.amortized.energy_record`) and at which thrusts both ended.
"""
from __future__ import annotations

import numpy as np

from .amortized import dataset_and_cold, energy_record, evaluation_stats, neighbour_predictions, solve_set
from .sampling import SamplerConfig, sample_problems

__all__ = ["least_energy_starts", "energy_selection_study"]


def least_energy_starts(data: dict, data_targets: np.ndarray, test_ps, k: int):
    """``(lam0 (M, d), hessian0 (M, d, d), picked (M,))``: per held-out problem of ``test_ps``, among its ``k``
    nearest converged plans of ``data`` (:func:`~torchplan.studies.amortized.solve_set` with
    ``sensitivity=True``, priority mode) moved by their sensitivities, the one of least predicted energy
    ``1/2 lam^T Q lam`` (``data["Q"]``), its neighbour's Lagrangian Hessian and the dataset index it came from."""
    nb, lam = neighbour_predictions(data, data_targets, test_ps.target, k)  # (M, k), (M, k, d)
    energy = 0.5 * np.einsum("mkd,de,mke->mk", lam, data["Q"], lam)
    j = energy.argmin(axis=1)
    rows = np.arange(len(nb))
    picked = nb[rows, j]
    return lam[rows, j], data["H"][picked], picked


def energy_selection_study(variant: str, *, n_data: int, n_test: int, ks=(1, 4, 16), seed: int = 0,
                           test_seed: int = 777, chunk: int = 1024, log=print) -> dict:
    """Priority mode, one ship variant: the dataset of ``n_data`` problems and the ``n_test`` held-out problems of
    :func:`~torchplan.studies.amortized.amortized_study` (the same seeds), the cold starts, and for each ``k`` of
    ``ks`` the warm starts of :func:`least_energy_starts` (with their neighbours' Hessians as ``hessian0``):
    their evaluation statistics and :func:`~torchplan.studies.amortized.energy_record`."""
    cfg = SamplerConfig()
    data_ps = sample_problems(cfg, seed, np.arange(n_data))
    test_ps = sample_problems(cfg, test_seed, np.arange(n_test))
    data, cold, dataset = dataset_and_cold(variant, data_ps, test_ps, "priority", chunk=chunk, log=log)
    out = dict(variant=variant, n_data=n_data, n_test=n_test, seed=seed, test_seed=test_seed, dataset=dataset,
               cold=evaluation_stats(cold["evaluations"], cold["converged"]), k={})
    for k in ks:
        lam0, H0, _ = least_energy_starts(data, data_ps.target, test_ps, int(k))
        warm = solve_set(variant, test_ps, "priority", lam0=lam0, hessian0=H0, chunk=chunk)
        out["k"][str(k)] = rec = dict(**evaluation_stats(warm["evaluations"], warm["converged"]),
                                      **energy_record(warm, cold))
        log(f"{variant} k = {k}: {rec}")
    return out

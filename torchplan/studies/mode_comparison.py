"""The two modes of a Monte Carlo study compared problem by problem (``docs/montecarlo.md``, the 1,000-problem
study; ``experiments/results/montecarlo_1000.json``).

:func:`compare_modes` reads the columns of a study's ``results.parquet`` (``torchplan montecarlo --mode both``:
one row per problem and mode) and gives what the summary does not hold: the failures of the single-task runs by
target quadrant, the task-priority success by target heading, the two modes on the problems that converge in both,
and the number of sample-iterations.
"""
from __future__ import annotations

import numpy as np

__all__ = ["compare_modes", "HEADING_BINS"]

#: the target-heading bins [rad] of ``priority_success_by_heading``
HEADING_BINS = ((-np.pi, -2.5), (-2.5, -1.0), (-1.0, 0.0), (0.0, 1.0), (1.0, 2.5), (2.5, np.pi))


def compare_modes(columns: dict, *, bound: float = 0.175) -> dict:
    """The comparison of a study's ``single`` and ``priority`` rows.

    ``columns``: ``mode``, ``problem_id``, ``status``, ``target (N, 3)``, ``x0 (N, 6)``, ``iterations``, ``energy``,
    ``max_abs_rudder``, ``thrust``, ``backend`` (a table's ``to_pydict()``; every problem in both modes).  Returns

    * ``rows``, ``backend`` (sorted distinct);
    * ``single_failures``: the count; behind the ship (``dn < 0``); behind and west (``de < 0`` too); per status;
    * ``priority_success_by_heading``: per bin of :data:`HEADING_BINS` (``lo <= heading < hi``) ``n`` and the
      converged share (NaN for an empty bin);
    * ``both_converged``: on the problems converged in both modes, the share where priority has the lower energy
      and the lower max ``|delta|``, the median ratios priority / single, the iteration ratio of sums and median
      (single iterations counted at least 1), the largest ``|thrust - 300 kN|`` and how many plans of each mode
      keep ``|delta| <= bound``;
    * ``sample_iterations``: the sum of ``iterations``, and of ``iterations + 1``.
    """
    mode, pid, status = (np.array(columns[k]) for k in ("mode", "problem_id", "status"))
    target, x0 = np.array(columns["target"], dtype=float), np.array(columns["x0"], dtype=float)
    dn, de, heading = target[:, 0] - x0[:, 0], target[:, 1] - x0[:, 1], target[:, 2]
    it = np.array(columns["iterations"])
    energy, rudder, thrust = (np.array(columns[k], dtype=float) for k in ("energy", "max_abs_rudder", "thrust"))
    out = dict(rows=len(pid), backend=sorted(set(columns["backend"])))
    single, prio = mode == "single", mode == "priority"
    fail = single & (status != "converged")
    out["single_failures"] = dict(n=int(fail.sum()), behind_ship_dn_lt_0=int((fail & (dn < 0)).sum()),
                                  behind_and_west_de_lt_0=int((fail & (dn < 0) & (de < 0)).sum()),
                                  statuses={s: int((fail & (status == s)).sum()) for s in sorted(set(status[fail]))})
    out["priority_success_by_heading"] = []
    for lo, hi in HEADING_BINS:
        sel = prio & (heading >= lo) & (heading < hi)
        out["priority_success_by_heading"].append(
            dict(heading=[lo, hi], n=int(sel.sum()), success=float((status[sel] == "converged").mean()) if sel.any()
                 else float("nan")))
    row = {(m, p): i for i, (m, p) in enumerate(zip(mode, pid))}
    both = [p for p in sorted(set(pid))
            if status[row[("single", p)]] == "converged" and status[row[("priority", p)]] == "converged"]
    s = np.array([row[("single", p)] for p in both], dtype=int)
    q = np.array([row[("priority", p)] for p in both], dtype=int)
    out["both_converged"] = dict(
        n=len(both),
        priority_lower_energy=float((energy[q] < energy[s]).mean()),
        energy_ratio_median=float(np.median(energy[q] / energy[s])),
        priority_lower_max_abs_rudder=float((rudder[q] < rudder[s]).mean()),
        max_abs_rudder_ratio_median=float(np.median(rudder[q] / rudder[s])),
        iterations_ratio_of_sums=float(it[q].sum() / it[s].sum()),
        iterations_ratio_median=float(np.median(it[q] / np.maximum(it[s], 1))),
        max_thrust_deviation_N=float(np.abs(thrust[np.concatenate([s, q])] - 3e5).max()),
        within_0175_single=int((rudder[s] <= bound).sum()), within_0175_priority=int((rudder[q] <= bound).sum()))
    out["sample_iterations"] = dict(sum_of_iterations=int(it.sum()), updates_plus_final_evaluation=int((it + 1).sum()))
    return out

"""Numbers of docs/montecarlo.md's 1,000-problem study that the summary does not hold.

Reads a study's ``results.parquet`` (``torchplan montecarlo ... --out DIR``) and writes
``experiments/results/montecarlo_1000.json``: the failures of the single-task runs by target
quadrant, success against target heading, the comparison of the two modes on the problems
that converge in both, and the number of sample-iterations.

    PYTHONPATH=. python experiments/montecarlo_report.py DIR/results.parquet
"""
from __future__ import annotations

import os
import sys

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import write_json  # noqa: E402


def main(path):
    d = pq.read_table(path).to_pydict()
    mode = np.array(d["mode"])
    pid = np.array(d["problem_id"])
    status = np.array(d["status"])
    tgt, x0 = np.array(d["target"]), np.array(d["x0"])
    dn, de, heading = tgt[:, 0] - x0[:, 0], tgt[:, 1] - x0[:, 1], tgt[:, 2]
    it = np.array(d["iterations"])
    energy, rud, thrust = (np.array(d[k], dtype=float) for k in ("energy", "max_abs_rudder", "thrust"))
    out = dict(source=os.path.relpath(os.path.abspath(path), os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), rows=len(pid), backend=sorted(set(d["backend"])))
    single, prio = mode == "single", mode == "priority"
    fail = single & (status != "converged")
    out["single_failures"] = dict(n=int(fail.sum()), behind_ship_dn_lt_0=int((fail & (dn < 0)).sum()),
                                  behind_and_west_de_lt_0=int((fail & (dn < 0) & (de < 0)).sum()),
                                  statuses={s: int((fail & (status == s)).sum()) for s in set(status[fail])})
    bins = [(-np.pi, -2.5), (-2.5, -1.0), (-1.0, 0.0), (0.0, 1.0), (1.0, 2.5), (2.5, np.pi)]
    out["priority_success_by_heading"] = [
        dict(heading=[lo, hi], n=int((prio & (heading >= lo) & (heading < hi)).sum()),
             success=float((status[prio & (heading >= lo) & (heading < hi)] == "converged").mean()))
        for lo, hi in bins]
    by = {(m, p): i for i, (m, p) in enumerate(zip(mode, pid))}
    both = [p for p in sorted(set(pid)) if status[by[("single", p)]] == "converged" and status[by[("priority", p)]] == "converged"]
    s_i = np.array([by[("single", p)] for p in both])
    p_i = np.array([by[("priority", p)] for p in both])
    out["both_converged"] = dict(
        n=len(both),
        priority_lower_energy=float((energy[p_i] < energy[s_i]).mean()),
        energy_ratio_median=float(np.median(energy[p_i] / energy[s_i])),
        priority_lower_max_abs_rudder=float((rud[p_i] < rud[s_i]).mean()),
        max_abs_rudder_ratio_median=float(np.median(rud[p_i] / rud[s_i])),
        iterations_ratio_of_sums=float(it[p_i].sum() / it[s_i].sum()),
        iterations_ratio_median=float(np.median(it[p_i] / np.maximum(it[s_i], 1))),
        max_thrust_deviation_N=float(np.abs(thrust[np.concatenate([s_i, p_i])] - 3e5).max()),
        within_0175_single=int((rud[s_i] <= 0.175).sum()), within_0175_priority=int((rud[p_i] <= 0.175).sum()))
    out["sample_iterations"] = dict(sum_of_iterations=int(it.sum()), updates_plus_final_evaluation=int((it + 1).sum()))
    print(write_json("montecarlo_1000", out))
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(main(sys.argv[1]), indent=1))

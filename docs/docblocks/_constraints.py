"""Shared pieces of the page modules of docs/constraints.md (``constraints.py``, ``constraints_planner.py``):
the result files of the oracle, number formats, the rules that count a torchplan plan, the priority rule's
statistics."""
from __future__ import annotations

import math

import numpy as np

from torchplan.studies.constraint_cases import CLEAR_TOL, load_groups as _load_groups, result_files as _result_files
from torchplan.studies.constraint_planner import respects
from torchplan.studies.summary import percentile

from ._results import RESULTS, load_result as load  # noqa: F401 (the page modules import it from here)


def result_files():
    """The oracle's result files (not the checks, not the ``*_priority`` files)."""
    return _result_files(RESULTS)


def load_groups(prefix):
    """The oracle's result files starting with ``prefix``, the parts ``<name>_partLO-HI`` merged into ``<name>``."""
    return _load_groups(RESULTS, prefix)


def fmt(x, spec=".4g"):
    """A table cell: ``–`` for ``None`` or NaN, a float in ``spec``, anything else as text."""
    if x is None:
        return "–"
    if isinstance(x, float):
        return "–" if math.isnan(x) else format(x, spec)
    return str(x)


def basis_tag(b):
    """``"paper basis"`` or ``"K harmonics"``."""
    return "paper basis" if b == "paper" else f"{b} harmonics"


def tp_cells(tpr, obstacle=False):
    """The torchplan columns of the paper-case table (``–`` without a plan)."""
    if not tpr:
        return ["–"] * (5 if not obstacle else 4)
    if obstacle:
        return [tpr.get("status"), fmt(tpr.get("min_clearance"), ".1f"), fmt(tpr.get("energy"), ".4g"), fmt(tpr.get("wall_time"), ".1f")]
    return [tpr.get("status"), fmt(tpr.get("max_abs_delta"), ".4f"), fmt(tpr.get("energy"), ".4g"),
            fmt(tpr.get("thrust"), ".4g"), fmt(tpr.get("wall_time"), ".1f")]


def short_exp(x: float) -> str:
    """``x`` as ``3.7e18`` / ``6.9e-18`` (two significant digits, no ``+`` or leading zeros in the exponent)."""
    m, e = f"{x:.1e}".split("e")
    return f"{m}e{int(e)}"


def plain_exp(v, spec=".0e"):
    """``v`` in ``spec`` without the leading zero of a negative exponent (``1e-6``)."""
    return format(v, spec).replace("e-0", "e-")


def tp_good(r) -> bool:
    """torchplan's first run on this case converged and respects the case's bound or disc (the tables' rule)."""
    t = r.get("torchplan") or {}
    if t.get("status") != "converged":
        return False
    if r["case"].get("obstacle"):
        return t.get("min_clearance") is not None and t["min_clearance"] >= -1e-9
    return r["case"].get("bound") is None or t["max_abs_delta"] <= r["case"]["bound"] + 1e-9


def blocking(row) -> bool:
    return row["case"].get("obstacle") is not None and (row["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL


#: the case sets of the priority-rule table: (result group, label)
PRIORITY_SETS = (("constraints_oracle", "paper case, 36 cases"),
                 ("constraints_oracle_mc", "200 random targets, bound 0.1 rad, thrust free"),
                 ("constraints_oracle_obstacles_fixed", "200 discs on the straight route, 300 kN"),
                 ("constraints_oracle_obstacles", "200 discs on the straight route, thrust free"))


PRIORITY_LABELS = {"adaptive": "adaptive, refine 100 (the runs above)",
                   "saturation/priority": "priority before the active-rows change, saturation",
                   "constraint/priority": "priority before the active-rows change, ControlBound rows",
                   "saturation/priority-rows": "priority with the active-rows change, saturation",
                   "constraint/priority-rows": "priority with the active-rows change, ControlBound rows",
                   "saturation/priority-rows-free": "priority with the change, secondary moves a freed thrust (reg 0.01), saturation"}


def priority_stats(rows, label) -> dict:
    """The priority-rule table's numbers for one run (``label``; ``"adaptive"``: the committed adaptive run) over
    the rows of one ``*_priority.json``: statuses, reached-and-respected (independent checks) among IPOPT's
    feasible cases, evaluations and energy ratio over those plans, the share within 1 % of IPOPT's energy
    counted over *all* IPOPT-feasible cases."""
    get = (lambda r: r["adaptive"]) if label == "adaptive" else (lambda r: r["torchplan"][label])
    statuses = {}
    for r in rows:
        statuses[get(r)["status"]] = statuses.get(get(r)["status"], 0) + 1
    feas = [r for r in rows if r["ipopt"]["verdict"] == "feasible"]
    good = [r for r in feas if respects(r["case"], get(r))]
    rat = np.array([get(r)["energy"] / r["ipopt"]["energy"] for r in good])
    ev = [get(r)["evaluations"] for r in good]
    fb = [r for r in feas if blocking(r)]
    return dict(n=len(rows), feasible=len(feas), statuses=statuses, good=len(good),
                blocking=len(fb), goodblocking=sum(respects(r["case"], get(r)) for r in fb),
                ev_median=percentile(ev, 50), ev_p90=percentile(ev, 90),
                ratio_median=float(np.median(rat)) if rat.size else None, within=int((rat <= 1.01).sum()),
                worst=float(rat.max()) if rat.size else None,
                thrust_median=percentile([get(r)["thrust"] for r in good], 50))


def choices_table(data) -> str:
    """The markdown table of ``results/constraints_choices.json``."""
    rows = [("random targets, bound 0.1 rad, thrust free", "saturation (BoundedInputs)", data["mc"]["saturation"]),
            ("random targets, bound 0.1 rad, thrust free", "ControlBound rows from the start", data["mc"]["constraint/always"]),
            ("random targets, bound 0.1 rad, thrust free", "ControlBound rows after convergence", data["mc"]["constraint/after"]),
            ("200 discs on the straight route, 300 kN", "obstacle rows after convergence", data["obstacles"]["after"]),
            ("200 discs on the straight route, 300 kN", "obstacle rows from the start", data["obstacles"]["always"])]
    out = ["| cases | constraint imposed by | reached and respected | Wilson 95 % | statuses | evaluations median / p90 | wall [s] |",
           "|---|---|---|---|---|---|---|"]
    for case, how, r in rows:
        st = ", ".join(f"{k} {v}" for k, v in sorted(r["statuses"].items()))
        out.append(f"| {case} | {how} | {r['success']}/{r['n']} | {r['wilson95'][0]:.3f}-{r['wilson95'][1]:.3f} | {st} | "
                   f"{r['evaluations_median']:.0f} / {r['evaluations_p90']:.0f} | {r['wall_time']:.0f} |")
    out.append("")
    out.append("Adaptive step, single task, from the paper's lam0, dt = 5 s, max_iter 500; a case counts when the plan "
               "converged and the independent checks hold (`experiments/results/constraints_choices.json`).")
    return "\n".join(out)

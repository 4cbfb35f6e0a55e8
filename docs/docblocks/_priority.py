"""Shared pieces of the priority rule's page modules (:mod:`docblocks.priority`, :mod:`docblocks.priority_v2`):
the result files of the study and the number formats of its tables."""
from __future__ import annotations

import numpy as np

from ._results import load_result

#: the result files: first round (with IPOPT and the prototype's ablation), second round (the ported
#: rule's variants and the basin check); son-nomoto (with the paper case) and paper
FIRST = ("priority_rule_proto", "priority_rule_proto_paper")
SECOND = ("priority_rule_proto_v2", "priority_rule_proto_paper_v2")
PORT = "priority (ported rule)"


def _res(name):
    data = load_result(name)
    assert data is not None, f"experiments/results/{name}.json missing"
    return data


def _pct(x, digits=1):
    return f"{100 * x:.{digits}f} %"


def _ev(x):
    """An evaluation count (median, quantile): 3 significant digits, whole numbers from 100 up."""
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def _sci(x):
    """``4e-8``: one significant digit, no zero-padded exponent."""
    m, e = f"{x:.0e}".split("e")
    return f"{m}e{int(e)}"


def _span(values, fmt="{:.0f}"):
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return lo if lo == hi else f"{lo}–{hi}"


def _primary_evals(o):
    """Median and p90 of the evaluations over the primary-converged plans of one rule."""
    ev = np.array(o["evaluations"], dtype=float)[np.array(o["primary"], dtype=bool)]
    return float(np.median(ev)), float(np.quantile(ev, 0.9))


def _vs_fixed(res, label):
    """Per plan of ``label`` converged (primary) with the fixed rule: ratio to the fixed rule's energy, freed flag,
    thrust, index."""
    o, fx = res["rules"][label], res["rules"]["fixed"]
    m = np.array(o["primary"], dtype=bool) & np.array(fx["primary"], dtype=bool)
    r = np.array(o["energy"]) / np.array(fx["energy"])
    freed = np.array(o.get("freed", [False] * len(m)), dtype=bool)
    return m, r, freed


def _table_row(res, label, name, extra=()):
    s, o = res["summary"][label], res["rules"][label]
    med, p90 = _primary_evals(o)
    drift = "0" if s["thrust_drift_max"] < 1e-6 else f"{_pct(s['thrust_drift_median'], 0)} / {_pct(s['thrust_drift_max'], 0)}"
    cells = [f"{res['variant']}, {res['n']}", name, str(s["primary"]), str(s["both"]), f"{_ev(med)} / {_ev(p90)}",
             f"{s['ratio_to_fixed_median']:.4f}, {_pct(s['share_le_1p01_fixed'])} ({s['ratio_to_fixed_n']})",
             _pct(s["share_le_single"]), drift, *extra]
    return "| " + " | ".join(cells) + " |"


def _paper_case_line(pc, label):
    return {v: pc[v][label] for v in ("son-nomoto", "paper")}


HEADER = ("| variant, n | rule | converged (primary) | both levels | evaluations median / p90 | "
          "E / E_fixed median, share <= 1.01 (n) | E / E_single share <= 1 | thrust drift median / max |")

"""docs/paper_reproduction.md: the tables and paragraphs of the reproduction study, from the committed cells
``docs/paper_reproduction_cells.json`` (collected by ``experiments/paper_reproduction.py``) and
``experiments/results/stationarity.json``.  :func:`grid_table` and :func:`claims_doc_table` take any list of
cells (the script's ``--report`` prints them for the cells it collected)."""
from __future__ import annotations

import json
import math
import os

from torchplan.studies.paper_grid import BOUND, VARIANTS, claims, readings_of

from . import ROOT
from ._results import load_result

DOC = "docs/paper_reproduction.md"
CELLS = os.path.join(ROOT, "docs", "paper_reproduction_cells.json")
OMEGA_LABEL = {2: "2π/T", 1: "π/T", 4: "4π/T"}


def yn(v) -> str:
    return "n/a" if v is None else ("yes" if v else "**no**")


def reading_label(c: dict, reading: str) -> str:
    return "stop" if reading == "stop" else f"+{c['config']['extra_iterations']} extra"


def _cells() -> dict:
    """cell name -> cell of ``docs/paper_reproduction_cells.json`` (the committed cells of this study)."""
    with open(CELLS, encoding="utf-8") as fh:
        cells = json.load(fh)
    for c in cells:  # the fields that collect() adds
        c.setdefault("variant", c["config"]["variant"])
        c.setdefault("omega_k", round(c["config"]["omega"] * c["config"]["T"] / math.pi))
    return {c["cell"]: c for c in cells}


def _minus(text: str) -> str:
    return text.replace("-", "−")


def default_table(variant: str) -> str:
    """The table of the default case at dt = 2 s (``torchplan paper``), from its cell."""
    c = _cells()[f"{variant}_w2piT_dt2_torchplan_paper"]
    names = {"single": "single-task", "priority": "task-priority"}
    lines = ["| algorithm | status | iterations | final ‖e1‖ | λ | thrust [kN] | max abs δ [rad] | rudder energy ½λᵀQλ | "
             f"time with abs δ > {c['config']['rudder_bound']:g} | wall time [s] |",
             "|---|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    for r in c["stop"]:
        lam = ", ".join(_minus(f"{v:.6g}") for v in r["lam"])
        lines.append(f"| {names[r['algorithm']]} | {r['status']} | {r['iterations']} | {r['error_norm']:.3e} | ({lam}) | "
                     f"{r['thrust'] / 1e3:.6f} | {r['max_abs_rudder']:.4f} | {r['energy']:.4f} | "
                     f"{100 * r['fraction_outside_bound']:.1f} % | {r['wall_time']:.1f} |")
    return "\n".join(lines)


def step_size_check() -> str:
    """"Step size, honestly": the default cases at dt = 2 s against dt = 10 s, and the failing cells at dt = 10 s."""
    cells = _cells()
    its, digits, lam = [], [], []
    for v in VARIANTS:
        a, b = cells[f"{v}_w2piT_dt2_torchplan_paper"]["stop"], cells[f"{v}_w2piT"]["stop"]
        its.append("/".join(str(r["iterations"]) for r in a))
        assert [r["iterations"] for r in a] == [r["iterations"] for r in b]
        for x, y in zip(a, b):
            for k in ("max_abs_rudder", "energy"):
                digits.append(-math.log10(max(abs(x[k] - y[k]) / abs(x[k]), 1e-17)))
            lam.append(max(abs(p - q) / max(abs(p), 1e-300) for p, q in zip(x["lam"], y["lam"]) if abs(p) > 1e-3))
    p4, s4, s1 = cells["paper_w4piT"]["stop"], cells["son-nomoto_w4piT"]["stop"], cells["son-nomoto_w1piT"]["stop"]
    lam_e = f"{max(lam):.0e}".replace("e-0", "e-")
    return "\n".join([
        f"iteration counts ({' and '.join(its)}) and the same max |δ| and energy to at least {math.floor(min(digits)):.0f}",
        f"significant digits, λ to {lam_e} relative (grid table below). At dt = {cells['paper_w4piT']['config']['dt']:g} s, "
        f"`paper`, 4π/T ends `{p4[0]['status']}` after {p4[0]['iterations']} update;",
        f"`son-nomoto`, 4π/T ends `{s4[0]['status']}` after {s4[0]['iterations']} iterations (‖e1‖ = "
        f"{s4[0]['error_norm']:.0f} m); `son-nomoto`, π/T",
        f"ends `{s1[0]['status']}`, the values non-finite at iterations {s1[0]['iterations']} and {s1[1]['iterations']} "
        "(`docs/paper_reproduction_cells.json`).",
        "These failures were re-checked at dt = 2 s where that was cheap and behaved the same way",
        "(the same divergence, the same `singular` stop, the same runaway of the rudder amplitudes);",
        "those re-check runs were not kept, so their figures are not quoted here.",
    ])


def doc_default_paper():
    print(default_table("paper"))


def doc_default_son_nomoto():
    print(default_table("son-nomoto"))


def doc_step_size_check():
    print(step_size_check())


def grid_table(cells: list[dict]) -> str:
    """The grid table: one row per cell, reading and algorithm."""
    lines = ["| variant | ω | dt [s] | reading | algorithm | status | iterations (first ‖e1‖ ≤ 1e-6) | final ‖e1‖ | "
             "thrust Γ [N] | max abs δ [rad] | time abs δ > 0.175 | rudder energy | λ₂..λ₅ |",
             "|---|---|---:|---|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for c in cells:
        for reading in readings_of(c):
            for r in c[reading]:
                lam = ", ".join(f"{v:.4f}" for v in r["lam"][1:])
                first = r["first_convergence"] if r["first_convergence"] is not None else "never"
                lines.append(f"| {c['variant']} | {OMEGA_LABEL[c['omega_k']]} | {c['config']['dt']:g} | "
                             f"{reading_label(c, reading)} | {r['algorithm']} | {r['status']} | {r['iterations']} ({first}) | "
                             f"{r['error_norm']:.2e} | {r['thrust']:.4f} | {r['max_abs_rudder']:.4f} | "
                             f"{100 * r['fraction_outside_bound']:.1f} % | {r['energy']:.4f} | {lam} |")
    return "\n".join(lines)


GRID_ORDER = ("paper_w2piT_dt2_torchplan_paper", "paper_w2piT", "son-nomoto_w2piT_dt2_torchplan_paper", "son-nomoto_w2piT",
              "paper_w1piT", "son-nomoto_w1piT", "paper_w4piT", "son-nomoto_w4piT")


def doc_grid_table():
    cells = _cells()
    print(grid_table([cells[n] for n in GRID_ORDER]))


def claims_doc_table(cells: list[dict]) -> str:
    """The table of "Which claims hold, under which reading" (the claims of :func:`claims`, with the figures
    behind each verdict)."""
    lines = ["| variant | ω | dt [s] | reading | both reach the target in < 500 it. | thrust ≈ 300 kN | single-task rudder "
             f"leaves ±{BOUND:g} (max abs δ) | task-priority rudder stays inside (max abs δ) | less energy with priority "
             "(ratio E_prio / E_single) |", "|---|---|---:|---|---|---|---|---|---|"]
    for c in cells:
        for reading in readings_of(c):
            rows = c[reading]
            cl, (s_, p_) = claims(rows), rows
            st = [r["status"] for r in rows]
            if cl["under_500"]:
                reach = "yes" + (f" ({s_['iterations']}, {p_['iterations']})" if reading == "stop" else "")
            elif "max_iter" in st:
                r = rows[st.index("max_iter")]
                reach = f"**no** ({r['algorithm']}: ‖e1‖ = {r['error_norm']:.2g} m after {r['iterations']})"
            elif st == ["diverged", "diverged"]:
                reach = "**no** (both diverge" + (" at the 1st update)" if s_["iterations"] == p_["iterations"] == 1 else ")")
            elif st[0] == st[1]:
                reach = f"**no** (both {st[0]}" + (f" at {s_['iterations']})" if s_["iterations"] == p_["iterations"] else ")")
            else:
                reach = f"**no** ({', '.join(st)})"
            if cl["single_leaves_band"] is None:
                rest = ["n/a", "n/a", "n/a"]
            else:
                ratio = p_["energy"] / s_["energy"]
                less = yn(cl["priority_less_energy"])
                rest = [f"{yn(cl['single_leaves_band'])} ({s_['max_abs_rudder']:.3f})",
                        f"{yn(cl['priority_inside_band'])} ({p_['max_abs_rudder']:.3f})",
                        (f"{less}, barely ({ratio:.5f})" if less == "yes" and ratio > 0.999 else f"{less} ({ratio:.3f})")]
            lines.append(f"| {c['variant']} | {OMEGA_LABEL[c['omega_k']]} | {c['config']['dt']:g} | {reading_label(c, reading)} | "
                         + " | ".join([reach, yn(cl["thrust_300kN"])] + rest) + " |")
    return "\n".join(lines)


def doc_claims_table():
    cells = _cells()
    print(claims_doc_table([cells[n] for n in GRID_ORDER]))


def claims_3_to_5() -> str:
    """Claims 3-5 and "Stop vs continue" (the default cells at dt = 2 s; the extra iterations of the dt = 10 s cells;
    the projected gradients of ``experiments/results/stationarity.json``)."""
    cells = _cells()
    d = {v: cells[f"{v}_w2piT_dt2_torchplan_paper"]["stop"] for v in VARIANTS}
    (ps, pp), (ss, sp) = d["paper"], d["son-nomoto"]
    pct = lambda r: f"{100 * r['fraction_outside_bound']:.1f} %"  # noqa: E731
    rel = lambda a, b: (b["energy"] - a["energy"]) / a["energy"]  # noqa: E731
    ten = {v: cells[f"{v}_w2piT"] for v in VARIANTS}
    e_stop = {v: ten[v]["stop"][1]["energy"] for v in VARIANTS}
    e_fin = {v: ten[v]["final"][1]["energy"] for v in VARIANTS}
    dd = max(abs(ten[v]["final"][i]["max_abs_rudder"] - ten[v]["stop"][i]["max_abs_rudder"]) for v in VARIANTS for i in (0, 1))
    err = max(r["error_norm"] for v in VARIANTS for r in ten[v]["final"])
    st = {(r["variant"], r["reading"], r["algorithm"]): r["P1_Qlam_over_Qlam"] for r in load_result("stationarity")["rows"]
          if r["dt"] == 10.0}
    e = lambda x: f"{x:.1e}".replace("e-0", "e-")  # noqa: E731
    sn_single = st[("son-nomoto", "stop", "single")]
    dd_text = "5e-6" if dd < 5e-6 else f"{dd:.0e}".replace("e-0", "e-")
    err_text = f"{err:.0e}".replace("e-", "e-").replace("e-0", "e-")
    return "\n".join([
        f"**Claim 3 — the single-task rudder leaves the ±{BOUND:g} rad band.** Holds for the `paper`",
        f"variant (max |δ| = {ps['max_abs_rudder']:.3f} rad, outside the band {pct(ps)} of the time), fails for the",
        f"`son-nomoto` variant (max |δ| = {ss['max_abs_rudder']:.3f} rad, "
        + ("never outside)." if ss["fraction_outside_bound"] == 0 else f"outside {pct(ss)}).") ,
        "",
        "**Claim 4 — the task-priority rudder stays inside the band.** Fails for the `paper`",
        f"variant (max |δ| = {pp['max_abs_rudder']:.3f} rad, outside {pct(pp)} of the time; the rudder curves of the two",
        f"algorithms are almost on top of each other), holds for `son-nomoto` ({sp['max_abs_rudder']:.3f} rad) — but",
        "there the single-task rudder stays inside too, so under no reading do claims 3 and 4 hold",
        "together. Continuing for 500 more iterations does not change this: see below.",
        "",
        "**Claim 5 — the task-priority algorithm uses less rudder energy.** Holds in every",
        f"converged case, strongly for `son-nomoto` ({sp['energy']:.4f} vs {ss['energy']:.4f}, "
        f"{_minus(f'{100 * rel(ss, sp):.0f}')} %), negligibly for",
        f"`paper` ({pp['energy']:.4f} vs {ps['energy']:.4f}, {_minus(f'{100 * rel(ps, pp):.3f}')} %).",
        "",
        "**Stop vs continue.** Continuing up to 500 iterations after primary convergence changes",
        f"nothing measurable: the task-priority rudder energy goes from {e_stop['paper']:.10f} to",
        f"{e_fin['paper']:.10f} (`paper`) and from {e_stop['son-nomoto']:.10f} to {e_fin['son-nomoto']:.10f} "
        f"(`son-nomoto`), max |δ| by",
        f"< {dd_text} rad, while ‖e1‖ drops to ~{err_text}. The reason: at the moment the primary task",
        "converges, the task-priority iterate is already close to a stationary point of the energy on",
        "the solution set — the energy gradient projected on the null space of J1, ‖P1 Qλ‖ / ‖Qλ‖, is",
        f"{e(st[('paper', 'stop', 'priority')])} (`paper`) and {e(st[('son-nomoto', 'stop', 'priority')])} (`son-nomoto`) "
        f"there and {e(st[('paper', 'final', 'priority')])} and {e(st[('son-nomoto', 'final', 'priority')])} after the 500 extra",
        f"iterations, against {e(st[('paper', 'stop', 'single')])} and {sn_single:.2g} "
        "at the single-task solutions (dt = 10 s cells;",
        "`experiments/results/stationarity.json`, from `experiments/stationarity.py`). The paper's",
        "stopping rule is therefore not what limits the energy task here.",
    ])


def doc_claims_3_to_5():
    print(claims_3_to_5())


def claims_1_2() -> str:
    """Claims 1 and 2 (the cells of ``docs/paper_reproduction_cells.json``, the π/T history included)."""
    cells = _cells()
    default = [r for v in VARIANTS for r in cells[f"{v}_w2piT_dt2_torchplan_paper"]["stop"]]
    its = sorted(r["iterations"] for r in default)
    p1 = cells["paper_w1piT"]
    s1, q1 = p1["stop"]
    h = p1["history"]["priority"]["error_norm"]
    p4, s4 = cells["paper_w4piT"]["stop"], cells["son-nomoto_w4piT"]["stop"]
    conv = [r for c in cells.values() for rd in readings_of(c) for r in c[rd] if r["status"] == "converged"]
    bad = [r for c in cells.values() for rd in readings_of(c) for r in c[rd] if r["status"] != "converged"]
    dconv = max(abs(r["thrust"] - 3e5) for r in conv)
    dbad = max(abs(r["thrust"] - 3e5) for r in bad)
    bound_conv = next(b for b in (1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3) if dconv < b)
    return "\n".join([
        "**Claim 1 — both algorithms reach the target in under 500 iterations.** Holds for",
        f"ω = 2π/T in both variants ({its[0]}–{its[-1]} iterations, ‖e1‖ < 1e-6, pinned in",
        "`tests/ship/test_paper_case.py`). It fails for the other two frequencies in both variants: at π/T the",
        f"`paper` single-task run converges ({s1['iterations']} iterations, but with max |δ| = "
        f"{s1['max_abs_rudder']:.2f} rad) while the",
        f"task-priority run stalls and slowly drifts away (‖e1‖ = {h[250]:.2g} m at iteration 250,",
        f"{q1['error_norm']:.2g} m at {q1['iterations']}: the error grows while the energy term is active, which the "
        "single-task",
        "run, identical but for γ2 = 0, does not show; not analysed further); the `son-nomoto` runs",
        "at π/T grow the rudder amplitude without bound (tens of radians) until the values are",
        f"non-finite. At 4π/T the very first update of the `paper` variant asks for a {p4[0]['max_abs_rudder']:.1f} rad",
        "rudder and the values at that control are non-finite; the `son-nomoto` variant reaches a",
        f"numerically singular J1 J1ᵀ after {s4[0]['iterations']} iterations at ‖e1‖ = {s4[0]['error_norm']:.0f} m. "
        "So the claim holds",
        "under the natural reading ω = 2π/T only, which suggests that the paper used it.",
        "",
        "**Claim 2 — thrust stays about 300 kN.** Holds everywhere, but for a reason that makes it",
        f"uninformative: thrust moves by less than {bound_conv:.0e} N in every converged run (by at most".replace("e-0", "e-"),
        f"{dbad:.2g} N even in the diverging ones). The end-point Jacobian's thrust column is tiny against",
        "the rudder columns (in metres per newton against metres per radian; the column norms were",
        "measured at the solution but not kept in a result file),",
        "so the Euclidean pseudo-inverse, which minimises ‖Δλ‖, practically never moves λ1. Thrust",
        "is fixed by the initial guess λ0, not chosen by the planner. To let the planner use",
        "thrust one needs the weighted inner product of the paper's R(t) (or any metric that",
        "scales λ1 to the rudder coefficients); with it the thrust claim would become a real test.",
    ])


def doc_claims_1_2():
    print(claims_1_2())


def closing_note() -> str:
    """The closing note (the default cells at dt = 2 s)."""
    cells = _cells()
    ps, pp = cells["paper_w2piT_dt2_torchplan_paper"]["stop"]
    ss, sp = cells["son-nomoto_w2piT_dt2_torchplan_paper"]["stop"]
    dth = max(abs(r["thrust"] - 3e5) for r in (ps, pp))
    bound = next(b for b in (1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3) if dth < b)
    out = round(100 * min(ps["fraction_outside_bound"], pp["fraction_outside_bound"]))
    out2 = round(100 * max(ps["fraction_outside_bound"], pp["fraction_outside_bound"]))
    outs = f"{out} %" if out == out2 else f"{out}-{out2} %"
    e_p = 100 * (ps["energy"] - pp["energy"]) / ps["energy"]
    e_s = 100 * (sp["energy"] - ss["energy"]) / ss["energy"]
    return "\n".join([
        "Under the default settings (`torchplan paper`: variant `paper`, ω = 2π/T, RK4 dt = 2 s,",
        "stop at ‖e1‖ ≤ 1e-6) both algorithms converge in "
        + (f"{ps['iterations']} iterations" if ps["iterations"] == pp["iterations"]
           else f"{ps['iterations']} / {pp['iterations']} iterations") + "; thrust stays at",
        f"300 kN (to {bound:.0e} N); the single-task rudder reaches {ps['max_abs_rudder']:.4f} rad and the task-priority "
        "rudder".replace("e-0", "e-"),
        f"{pp['max_abs_rudder']:.4f} rad, both outside ±{BOUND:g} rad for {outs} of the time; the rudder energy is "
        f"{ps['energy']:.4f}",
        f"(single) vs {pp['energy']:.4f} (priority). Of the paper's claims, \"< 500 iterations\", \"≈ 300 kN\", \"the",
        "single-task rudder leaves the band\" and \"less energy with priority\" hold (the thrust claim",
        f"trivially, the energy claim by {e_p:.3f} %); \"the task-priority rudder stays inside the band\"",
        f"does not. With the `son-nomoto` sign (dt = 2 s too: {ss['iterations']} and {sp['iterations']} iterations) "
        f"the energy saving is real ({_minus(f'{e_s:.0f}')} %) and the",
    ])


def doc_closing_note_paragraph():
    """The closing note and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    print(closing_note())
    print("priority rudder stays inside the band, but so does the single-task rudder. No reading of the\n"
          "grid reproduces all five claims at once; continuing after primary convergence changes\n"
          "nothing, and at the other two basis frequencies the two algorithms do not both converge\n"
          "(only the `paper`-variant single-task run at π/T does).")

BLOCKS = {"paper_default_table": doc_default_paper, "paper_default_son_nomoto_table": doc_default_son_nomoto,
          "paper_step_size_check": doc_step_size_check, "paper_grid_table": doc_grid_table,
          "paper_claims_table": doc_claims_table, "paper_claims_1_2": doc_claims_1_2,
          "paper_claims_3_to_5": doc_claims_3_to_5, "paper_closing_note": doc_closing_note_paragraph}

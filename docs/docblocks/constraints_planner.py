"""docs/constraints.md, the planner's sections: how the constraints are imposed (``constraints_choices.json``),
which to use, the saturation's rounding and its plans, the figure's caption, and the priority rule on the
oracle's cases (``constraints_oracle*_priority.json``)."""
from __future__ import annotations

import numpy as np

from torchplan.ship.problem import PAPER
from torchplan.studies.constraint_cases import CLEAR_TOL, STEP_SUFFIX, THRUST_RANGE
from torchplan.studies.constraint_planner import PRIORITY_RUNS

from ._constraints import (PRIORITY_LABELS, PRIORITY_SETS, blocking, choices_table, fmt, load, load_groups,
                           priority_stats, respects, short_exp)

DOC = "docs/constraints.md"


def section_choices():
    print(choices_table(load("constraints_choices")))


def section_which_prose():
    """"When the rows enter" and "Which to use": ``constraints_choices.json`` and the per-method runs of
    ``constraints_oracle.json`` (``torchplan.runs``)."""
    ch = load("constraints_choices")
    data = load("constraints_oracle")
    groups = load_groups("constraints_oracle_obstacles")
    if not ch or not data:
        return
    fixed = groups.get("constraints_oracle_obstacles_fixed")
    nonblock = sum((r["ipopt"].get("unconstrained_clearance") or 1.0) >= CLEAR_TOL for r in fixed["rows"]) if fixed else None
    oa, ob = ch["obstacles"]["after"], ch["obstacles"]["always"]
    ma, mb, ms = ch["mc"]["constraint/after"], ch["mc"]["constraint/always"], ch["mc"]["saturation"]
    feas = [r for r in data["rows"] if r["ipopt"]["verdict"] == "feasible"]

    def method(key):
        good = [r for r in feas if (r["torchplan"]["runs"].get(key) or {}).get("status") == "converged"
                and r["torchplan"]["runs"][key]["max_abs_delta"] <= r["case"]["bound"] + 1e-9]
        rat = np.array([r["torchplan"]["runs"][key]["energy"] / r["ipopt"]["energy"] for r in good])
        return len(good), rat

    sat_n, sat_r = method("saturation/priority")
    con_n, con_r = method("constraint/priority")
    cmp = lambda a, b: "better" if a > b else ("worse" if a < b else "the same")  # noqa: E731
    print("\n".join([
        "**When the rows enter.** A control bound's rows are stacked from the first iteration; an",
        "obstacle's only after the sample has converged on the tasks alone (`constraint_phase`,",
        "per constraint by default). The first iterates' routes sweep across discs that the final",
        f"route misses ({nonblock} of the {len(fixed['rows'])} discs below do not block the final route at all), and a stack",
        f"that includes them from the start follows those transients: {ob['success']} instead of {oa['success']} of "
        f"{oa['n']}",
        f"placements, p90 {ob['evaluations_p90']:.0f} instead of {oa['evaluations_p90']:.0f} evaluations (table below). "
        "A bound on the controls has no",
        f"such transient; stacked from the start it did marginally {cmp(mb['success'], ma['success'])} "
        f"({mb['success']} against {ma['success']} of {ma['n']}).",
        "",
        "**Which to use.** Measured on the oracle's case sets (single task, table below): on the "
        f"{ms['n']}",
        f"random targets with bound 0.1 rad, saturation reaches and respects "
        + ("every target" if ms["success"] == ms["n"] else f"{ms['success']} targets") + " in a median",
        f"{ms['evaluations_median']:.0f} evaluations, the set-based rows {mb['success']} in {mb['evaluations_median']:.0f}. "
        "On the paper-case table (priority mode,",
        "`experiments/results/constraints_oracle.json`, `torchplan.runs`) saturation with the",
        f"refinement converges within the bound on {sat_n} of the {len(feas)} cases where IPOPT finds a plan, at a median",
        f"{np.median(sat_r):.3f}x IPOPT's energy (at most {sat_r.max():.3f}x), because the refinement may move a "
        "saturated thrust up",
        f"to its {THRUST_RANGE[1] / 1e6:g} MN limit as IPOPT does; the set-based rows converge on {con_n} of "
        f"{len(feas)} at a median {np.median(con_r):.1f}x",
        "(the thrust, held only by constraint rows, is not moved by the refinement). So `torchplan",
        "solve` saturates bounds by default (`--bound-method saturation`); the set-based rows remain",
        "for plans that must stay in the basis' span, and they are the only way to keep a route out of",
        "a disc.",
    ]))


def section_sat_rounding():
    """Section (a): the largest thrust coefficient of the oracle runs' saturated plans and what it reads
    (``constraints_oracle.json``), and one float64 spacing of the rudder bound (arithmetic, not a run)."""
    data = load("constraints_oracle")
    if not data:
        return
    rows = [r for r in data["rows"] if r["case"]["thrust"] == "fixed" and r.get("torchplan")]
    r = max(rows, key=lambda r: r["torchplan"]["lam"][0])
    bound = min(c["case"]["bound"] for c in data["rows"])
    print("about 1e8, `z / sqrt(1 + z²)` rounds to ±1 and `u` *is* the bound (the oracle runs' thrust,\n"
          f"boxed into {r['case']['thrust_value'] / 1e3:.0f} kN ± 1 N, reads {r['torchplan']['thrust']:.1f} N at "
          f"λ₀ ≈ {short_exp(r['torchplan']['lam'][0])} in `constraints_oracle.json`), and the last rounding of\n"
          "`c + h z / sqrt(1 + z²)` can put `u` one spacing of max(|lo|, |hi|) outside "
          f"(−{bound:g} − {short_exp(np.spacing(bound))}\n"
          "rad for the bound of the table), far below the 1e-9 tolerance of the checks.")


def section_sat_rounding_paragraph():
    """``section_sat_rounding`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    section_sat_rounding()
    print('The formula is evaluated without overflow\n(`z` passes through `z / (1 + |z|/2^511)` first, the identity for |z| < 2^457), so huge or\ninfinite `v` give the bound, not the box centre. The wrapped\nsystem is traced symbolically like any other: the generated derivatives, the C++ kernel and\nthe CasADi models all see `F(x, sat(v))`, and the end-point Jacobian contains\n`dsat/dv = (1 + z²)^(−3/2)` (tests: `tests/systems/test_bounded.py`, kernel and fused\nbackends against torchdiffeq to 1e-12, variational against autograd Jacobian to 1e-9).\nWhat it costs: the applied control is no longer in the basis\' span (a saturated series),\nthe energy task acts on `λ` (the virtual control, an upper bound of the applied energy; a\nresult row\'s `lam` is that virtual control\'s coefficients and its `saturation` field names the\nboxes, `{"Gamma": [lo, hi], "delta": [-b, b]}`, so the row alone reproduces the plan, see\n[cli.md](cli.md)), and\na target that the bounds make unreachable drives `v` into the flat part of `sat`; the plan\nthen ends `max_iter` with a message naming the control that sat at its bound.')


def section_saturated_plans():
    """The cases where IPOPT found no plan in the basis and torchplan's saturated plans converged
    (``constraints_oracle.json``)."""
    data = load("constraints_oracle")
    if not data:
        return
    rows = [r for r in data["rows"] if r["ipopt"]["verdict"] != "feasible"
            and (r.get("torchplan") or {}).get("status") == "converged"]
    if not rows:
        return
    groups = sorted({(r["case"]["variant"], r["case"]["thrust"], r["case"]["bound"]) for r in rows})
    bases = sorted({r["case"]["basis"] for r in rows}, key=str)
    deltas = [r["torchplan"]["max_abs_delta"] for r in rows]
    where = "; ".join(f"{v}, {'300 kN' if th == 'fixed' else 'free thrust'}, bound {b:g} rad" for v, th, b in groups)
    tags = " or ".join(str(b) if b != "paper" else "the paper basis" for b in bases)
    dl = f"{max(deltas):.4f}" if f"{min(deltas):.4f}" == f"{max(deltas):.4f}" else f"{min(deltas):.4f}-{max(deltas):.4f}"
    words = {1: "One", 2: "Two", 3: "Three", 4: "Four"}
    print(f"above are the measurements on the ship. {words.get(len(rows), len(rows))} cases go the other way: {where} with {tags}\n"
          f"harmonics, where IPOPT finds no plan, torchplan's saturated plans converge with max |δ|\n"
          f"{dl} rad (`constraints_oracle.json`).")


def section_saturated_plans_paragraph():
    """``section_saturated_plans`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    section_saturated_plans()
    print('They are not in IPOPT\'s search space: the applied rudder `sat(Ψ λ)` is not a\nseries of that basis (it is flattened near the bound), so the oracle\'s verdict "not found\nin this basis" and these plans do not contradict each other. On variant `paper` every\ntorchplan run stops unconverged at its iteration budget with the rudder at its bound (the\nmessage says so), as the oracle predicts. The issue\'s command,\n`torchplan solve --variant son-nomoto --rudder-bound 0.06`, is the paper-basis, free-thrust,\n0.06 rad row of the table (the CLI\'s default thrust range is the study\'s), tested in\n`tests/cli/test_constraints_cli.py`.')


def section_torchplan_caption():
    """The caption of ``constraints_torchplan.png`` (the rows that ``_figures_constraints.torchplan_plans`` draws)."""
    data = load("constraints_oracle")
    if not data:
        return
    free = [r["torchplan"]["max_abs_delta"] for r in data["rows"] if r["case"]["variant"] == "son-nomoto"
            and r["case"]["bound"] == 0.06 and r["case"]["thrust"] == "free" and r.get("torchplan")]
    thrust = {r["torchplan"]["thrust"] for r in data["rows"] if r["case"]["variant"] == "son-nomoto"
              and r["case"]["bound"] == 0.06 and r["case"]["thrust"] == "free" and r.get("torchplan")}
    ip = [r["ipopt"]["max_abs_delta"] for r in data["rows"] if r["case"]["variant"] == "son-nomoto"
          and r["case"]["bound"] == 0.06 and r["case"]["thrust"] == "free" and r["ipopt"]["verdict"] == "feasible"]
    # the rows of both files, as _figures_constraints.torchplan_plans reads them
    both = [r for name in ("constraints_oracle_obstacles_fixed", "constraints_oracle_obstacles_fixed_part100-200")
            for r in (load(name) or {}).get("rows", [])]
    obs = sorted((r for r in both if (r["ipopt"].get("unconstrained_clearance") or 1) < 0 and r.get("torchplan")),
                 key=lambda r: r["case"]["obstacle"]["radius"])
    pick = [obs[int(i)] for i in np.linspace(0, len(obs) - 1, min(6, len(obs)))] if obs else []
    clear = min(r["torchplan"]["min_clearance"] for r in pick)
    th = " / ".join(f"{t / 1e6:.1f} MN" for t in sorted(thrust))
    print("Left: with the thrust free, torchplan's plans (priority with refinement) go to " + th + " and\n"
          f"keep the rudder within {min(free):.3f}-{max(free):.3f} rad (IPOPT: {min(ip):.3f}-{max(ip):.3f} rad); at 300 kN "
          "the saturated rudder rides the\n"
          "bound for most of the horizon (the 2- and 4-harmonic plans converge, the paper basis stops\n"
          f"at its budget). Right: {len(pick)} of the {len(obs)} blocking discs at 300 kN (IPOPT routed around "
          f"{sum(r['ipopt']['verdict'] == 'feasible' for r in obs)}), each route keeping >= "
          f"{clear:.1f} m\n"
          "of clearance (the figure's legend; 5 m planning clearance) on the 1 s grid (`python experiments/constraints.py\n"
          "figures`).")


def section_priority():
    """The priority rule on the oracle's case sets (``results/constraints_oracle*_priority.json``)."""
    print("| case set | run | statuses (all cases) | reached and respected (IPOPT feasible) | evaluations median / p90 "
          "| energy / IPOPT median | within 1 % of IPOPT (of IPOPT feasible) | worst | thrust median [MN] |")
    print("|---|---|---|---|---|---|---|---|---|")
    files = []
    for base, set_label in PRIORITY_SETS:
        data = load(base + STEP_SUFFIX)
        if not data:
            continue
        files.append(base + STEP_SUFFIX)
        for label in ("adaptive",) + tuple(r[0] for r in PRIORITY_RUNS):
            if label != "adaptive" and label not in data["rows"][0]["torchplan"]:
                continue
            q = priority_stats(data["rows"], label)
            st = ", ".join(f"{k} {v}" for k, v in sorted(q["statuses"].items()))
            good = f"{q['good']}/{q['feasible']}" + (f" ({q['goodblocking']}/{q['blocking']} blocking)" if q["blocking"] else "")
            ev = "–" if q["ev_median"] is None else f"{q['ev_median']:.0f} / {q['ev_p90']:.0f}"
            th = "–" if q["thrust_median"] is None else f"{q['thrust_median'] / 1e6:.2f}"
            print(f"| {set_label} | {PRIORITY_LABELS[label]} | {st} | {good} | {ev} | {fmt(q['ratio_median'], '.3f')} | "
                  f"{q['within']}/{q['feasible']} ({100 * q['within'] / max(q['feasible'], 1):.0f} %) | {fmt(q['worst'], '.3g')} | {th} |")
    print()
    print("From the paper's `lam0` (embedded in the case's basis), priority mode (end point > rudder energy, gains "
          "0.08, 0.04), dt = 5 s, no refinement (it follows the adaptive rule only), the discrete problem as IPOPT "
          "solves it (`discretisation_tol=inf`); the cases and IPOPT's verdicts are those of the tables above "
          "(regenerated cases identical). For the discs, \"saturation\" / \"ControlBound rows\" is how the thrust range "
          "is kept (the 300 kN thrust is a saturation into 300 kN ± 1 N in both). A plan counts when it is `converged` "
          "and the independent checks hold (`torchplan/studies/constraint_planner.py`); the share within 1 % counts ratios "
          "≤ 1.01 (a saturated plan is outside IPOPT's search space and can be lower) among all IPOPT-feasible cases ("
          + ", ".join(f"`experiments/results/{f}.json`" for f in files) + ").")


def section_priority_findings():
    """The bullets under the priority-rule table (``results/constraints_oracle*_priority.json``)."""
    mc, fx = load("constraints_oracle_mc" + STEP_SUFFIX), load("constraints_oracle_obstacles_fixed" + STEP_SUFFIX)
    paper = load("constraints_oracle" + STEP_SUFFIX)
    if not (mc and fx and paper):
        return
    R = mc["rows"]
    feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
    q, qa, qf = (priority_stats(R, k) for k in ("saturation/priority", "adaptive", "saturation/priority-rows-free"))
    at_max = sum(abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) < 1.0 for r in feas)
    sat = [r["torchplan"]["saturation/priority"] for r in feas if respects(r["case"], r["torchplan"]["saturation/priority"])]
    held = sum(not t["freed"] for t in sat)
    at_lim = sum(t["thrust"] >= THRUST_RANGE[1] - 1.0 for t in sat)
    refused = {r["torchplan"]["constraint/priority"]["error"] for r in R if r["torchplan"]["constraint/priority"]["status"] == "refused"}
    n_ref_paper = sum(r["torchplan"]["constraint/priority"]["status"] == "refused" for r in paper["rows"])
    # ControlBound rows with the patch: converged plans on the bound, stationarity, the samples that never leave lam0
    rows_c = [r["torchplan"]["constraint/priority-rows"] for r in R]
    conv_c = [t for t in rows_c if t["status"] == "converged"]
    on_bound = sum(t["max_abs_delta"] >= R[0]["case"]["bound"] - 2e-4 for t in conv_c)
    zero_stat = sum(t["stationarity"] == 0.0 for t in conv_c)
    rudder0 = list(PAPER["lam0"][1:])  # the paper basis: lam0's rudder coefficients
    stuck = [t for t in rows_c if t["status"] != "converged" and t["lam"][1:] == rudder0]
    qc = priority_stats(R, "constraint/priority-rows")
    # discs at 300 kN with the patch: the blocking placements
    F = fx["rows"]
    blk = [r for r in F if blocking(r) and r["ipopt"]["verdict"] == "feasible"]
    tb = [r["torchplan"]["saturation/priority-rows"] for r in blk]
    qx = priority_stats(F, "saturation/priority-rows")
    nb = [r for r in F if not blocking(r)]
    nb_bad = [r for r in nb if r["torchplan"]["saturation/priority-rows"]["status"] != "converged"]
    evs = sorted({t["evaluations"] for t in tb})
    err_b = np.array([t["endpoint_error"] for t in tb])
    rat_b = np.array([t["energy"] / r["ipopt"]["energy"] for t, r in zip(tb, blk)])
    stat_b = np.array([t["stationarity"] for t in tb])
    print("\n".join([
        f"* **The issue's target is missed on the {len(R)} random targets.** Energy within 1 % of IPOPT's on "
        f"{q['within']} of the {len(feas)} IPOPT-feasible",
        f"  problems ({100 * q['within'] / len(feas):.0f} %; target ≥ 90 %), worst {q['worst']:.1f}x (target ≤ 1.5x), "
        f"median {q['ratio_median']:.2f}x, although the rule reaches and respects {q['good']} of them in "
        f"{q['ev_median']:.0f} / {q['ev_p90']:.0f} evaluations",
        f"  (median / p90; the adaptive rule with the refinement: {qa['ev_median']:.0f} / {qa['ev_p90']:.0f}, "
        f"{qa['within']} within 1 %). The gap is the thrust: IPOPT's optimum has it at "
        f"{THRUST_RANGE[1] / 1e6:g} MN on {at_max} of the {len(feas)}, and",
        "  the priority rule never moves it to lower the energy: the rudder energy does not weigh the thrust, so the "
        "thrust is held",
        f"  ({held} of the {q['good']} plans keep 300 kN) or, once freed, moves only as far as the primary step needs "
        f"(median {q['thrust_median'] / 1e6:.2f} MN; {at_lim} plans at {THRUST_RANGE[1] / 1e6:g} MN).",
        f"  Letting the energy move a freed thrust (`secondary_free`, `reg` 0.01) gives {qf['within']} within 1 % "
        f"(median {qf['ratio_median']:.2f}x): the",
        f"  regularisation towards `lam0`'s 300 kN holds the thrust at a median {qf['thrust_median'] / 1e6:.2f} MN.",
        "* **Constraint rows were refused** (the rows `.../priority`: the rule before the active-rows change). With "
        "`ControlBound` rows every random target was refused "
        f"({'; '.join(sorted(refused))}),",
        f"  so is every disc (phase 2: 3 end-point rows + 1 disc row against the 4 rudder coefficients), and "
        f"{n_ref_paper} of the {len(paper['rows'])} paper cases. The rule counts every",
        "  stacked row as one that takes a dimension of the null space; a set-based row is zero wherever its "
        "constraint holds. Where",
        "  it does not refuse, the same count makes the null space too small when a row is inactive (the rule keeps "
        "`|S| − r`",
        "  directions, `r` with the inactive rows), so it can call a non-stationary plan converged "
        "(`tests/planner/test_priority_systems.py`). The",
        "  *active-rows patch* (measured as a subclass, `experiments/_priority_rows.py`; now in the rule itself, "
        "`torchplan/planner/rules/priority.py`) counts only the end point's rows in the check and the",
        "  non-zero rows in the null space (all these runs predate the rule's restarts of a stalled freed search, "
        "`fallback`).",
        f"* **With the patch, ControlBound rows on the random targets:** {qc['good']} of {len(feas)} converge, "
        f"{on_bound} of the {len(conv_c)} converged plans on the bound,",
        f"  {zero_stat} with stationarity exactly 0: 3 end-point rows and the active bound row use up the 4 rudder "
        "coefficients (the thrust",
        "  held), so the second level is empty and the plan is the first point found on the bound "
        f"(median {qc['ratio_median']:.1f}x IPOPT's energy). {len(stuck)} of the",
        f"  {len(rows_c) - len(conv_c)} unconverged samples end with `lam0`'s rudder coefficients: its rudder "
        "amplitude is the bound (0.1 rad), the row is",
        "  active from the start, and every trial that moves the rudder fails the model test down to `alpha_min`, "
        "held and freed.",
        f"* **With the patch, discs at 300 kN:** {qx['good']} of {len(F) - 1} converge, all of them at IPOPT's energy; "
        f"they are the placements that do not block the route (all but {len(nb_bad)} of the {len(nb)}).",
        f"  None of the {len(blk)} blocking placements converges: each stops at the evaluation budget "
        f"({'–'.join(str(e) for e in evs)} evaluations, both phases) with an end-point error of "
        f"{np.median(err_b):.0e} (median, at most {err_b.max():.0e}; tol 1e-6),",
        f"  the disc kept (clearance ≥ {min(t['min_clearance'] for t in tb):.1f} m; planning margin 5 m), energy "
        f"{np.median(rat_b):.3f}x IPOPT's (median; at most {rat_b.max():.3f}x), but stationarity "
        f"{stat_b.min():.0e} to {stat_b.max():.2f}:",
        "  the disc row is active (4 rows for 4 rudder coefficients: no null space) or inactive (the tangent "
        "step leads back into the",
        "  disc). The two-level test is that of an equality-constrained problem: an inequality that binds at the "
        "optimum passes it",
        "  only from the violating side, with `ρ ≤ tol` and no null space left, and the rule has no multiplier sign "
        "to stop it",
        "  walking back in from the other side.",
    ]).replace("e-0", "e-"))


BLOCKS = {"planner_choices": section_choices, "constraints_which": section_which_prose,
          "constraints_sat_rounding": section_sat_rounding_paragraph,
          "oracle_saturated_plans": section_saturated_plans_paragraph,
          "constraints_torchplan_caption": section_torchplan_caption, "oracle_priority": section_priority,
          "oracle_priority_findings": section_priority_findings}

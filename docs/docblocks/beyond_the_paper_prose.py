"""docs/beyond_the_paper.md: the prose under the tables and the closing note, from the same result files as the
tables (``beyond_the_paper.py``)."""
from __future__ import annotations

import numpy as np

from ._beyond import e as _e, gap_numbers, ipopt_fixed_paper, load, m as _m, rows
from .beyond_the_paper import T_PAPER

DOC = "docs/beyond_the_paper.md"


def obstacle_prose():
    """The first sentence under the ship obstacle table (``obstacle.json``)."""
    o = load("obstacle")
    print(f"**Result: the ship cannot dodge with the paper's basis.** The route barely moves: the minimum\n"
          f"distance to the edge goes from {_m(o['baseline']['min_clearance'], '.1f')} m to {_m(o['obstacle']['min_clearance'], '.1f')} m, "
          f"and the penetration integral stays large.")


def obstacle_hovercraft_prose():
    """The paragraph under the hovercraft obstacle table (``obstacle_hovercraft*.json``)."""
    o, g = load("obstacle_hovercraft"), load("obstacle_hovercraft_g3small")
    b, s, t = o["baseline"], o["obstacle"], g["obstacle"]
    print(f"With a rich null space the task works. The route leaves the disc centre ({_m(b['min_clearance'], '.3f')} m, straight\n"
          f"through it) and passes the disc edge ({_m(s['min_clearance'], '.3f')} m), while the end point is still met\n"
          f"(||e₁|| = {_e(s['error_norm'])}); the energy rises from {b['energy']:.3f} to {s['energy']:.3f}. "
          f"The {o['clearance']:g} m clearance margin is not\n"
          f"fully kept (K = {s['task_value']:.2g}), for the same reason as the bound residual in §1: under the paper's\n"
          f"product of projectors, the energy term keeps pulling the route back. A smaller energy gain\n"
          f"shrinks that residual. At γ₃ = {g['energy_gain']:g} ({g['extra']} extra iterations) the route stays "
          f"{t['min_clearance']:.3f} m from the\n"
          f"disc edge, K = {_e(t['task_value'])}, nearly the full {g['clearance']:g} m clearance, at energy "
          f"{t['energy']:.3f}:")


def hover_prose():
    """The paragraph under the hovercraft Monte Carlo table (``hovercraft_mc.json``)."""
    h = load("hovercraft_mc")
    p, s = h["modes"]["priority"], h["modes"]["single"]
    bad = [(st, e) for st, e in zip(p["status"], p["error_norm"]) if st != "converged"]
    statuses = sorted({st for st, _ in bad})
    errs = " and ".join(_e(e, ".3g") if _e(e, ".2g") != _e(e, ".3g") and abs(e - 1e-6) < 1e-7 else _e(e, ".2g")
                        for _, e in bad)
    words = {1: "One", 2: "Two", 3: "Three"}
    print("The single-task algorithm converges linearly at the rate of its gain (||e₁|| halves every\n"
          "iteration). The energy term makes some samples stall between 1e-5 and 1e-6. Its step lies in\n"
          "ker J₁ only to first order, so each step adds a second-order end-point error that the\n"
          f"primary term must remove again. {words.get(len(bad), len(bad))} of {h['N']} samples end "
          f"{', '.join(f'`{x}`' for x in statuses)} at ||e₁|| = {errs}.\n"
          f"The priority plans use less energy than `lam*` (median ratio {p['energy_ratio_median']:.2f}, against "
          f"{s['energy_ratio_median']:.2f} for\nsingle-task).")


def bases_hard_prose():
    """The failure counts under the hard-bases table (``bases_hard.json``)."""
    b = load("bases_hard")
    by_d = {}
    for r in b["rows"]:
        by_d.setdefault(r["d"], []).append(r)
    name = {"fourier": "Fourier", "legendre": "Legendre", "piecewise": "piecewise"}
    parts = []
    for d in sorted(by_d):
        group = by_d[d]
        fails = sum(r["N"] - r["converged"] for r in group)
        short = ", ".join(f"{name.get(r['basis'], r['basis'])} {r['converged']}/{r['N']}" for r in group
                          if r["converged"] < r["N"])
        parts.append(f"{fails or 'none'} of {sum(r['N'] for r in group)} at d = {d}" + (f" ({short})" if short else ""))
    statuses = sorted({st for r in b["rows"] for st in r["status"] if st != "converged"})
    print(f"Failures (status {', '.join(f'`{x}`' for x in statuses)}) become rarer with the size of the basis but do not "
          f"vanish:\n" + ", ".join(parts[:-1]) + f" and {parts[-1]}\n(`experiments/results/bases_hard.json`).")


def rudder_prose():
    """The two variant bullets under the rudder-bound table (``rudder_bound_*.json``, ``metric_paper.json``,
    ``optimality_gap_paper_fixed_v1.json``)."""
    rb, me = rows("rudder_bound"), rows("metric")
    bound = next(k[1] for k in rb if k[1].startswith("end>bound>energy"))
    p, p0 = rb[("paper", bound)], rb[("paper", "priority")]
    sn, sn0 = rb[("son-nomoto", bound)], rb[("son-nomoto", "priority")]
    best, worse, starts = ipopt_fixed_paper()
    words = {2: "two", 3: "three", 4: "four", 5: "five"}
    print("\n".join([
        f"* **Variant `paper`, bound {p['bound']:g} rad: infeasible in practice.** The three-task stack converges",
        f"  ({p['iterations']} iterations, first ||e₁|| ≤ 1e-6 at {p['first_converged_iteration']}), but max |δ| stays at "
        f"{p['max_abs_rudder']:.3f} rad and the",
        f"  rudder is outside the band {100 * p['fraction_outside']:.1f} % of the time (K = {p['bound_value']:.1f} against "
        f"{p0['bound_value']:.1f} without the task).",
        "  With the Euclidean metric the thrust does not move, so the null space of the end point is",
        "  effectively one rudder direction. Along it the bound gradient is almost orthogonal to",
        "  ker J₁ (the ratio `|P₁ J₂ᵀ|² / |J₂|²` at the final plan is not in the result file), so each",
        "  bound step is scaled down by that factor. IPOPT finds no better plan at 300 kN: with the thrust fixed there, "
        "its best rudder",
        f"  energy from {words.get(starts, starts)} starts is {best:.4f}, equal to the task-priority energy "
        f"({p0['energy']:.4f}), reached from a",
        f"  random start (from the paper's `lam0` it ends in a worse local minimum, {worse:.2f}; §6). IPOPT",
        "  is a local solver, so this is evidence, not proof, that no better plan exists. Meeting the",
        "  bound needs a different thrust; the weighted metric of §3 moves it, and brings",
        f"  max |δ| down to {me[('paper', 'priority')]['max_abs_rudder']:.3f} rad.",
        f"* **Variant `son-nomoto`, bound {sn['bound']:g} rad: the bound task makes things slightly worse.**",
        f"  `K` goes from {sn0['bound_value']:.4f} (two-task plan) to {sn['bound_value']:.4f}, max |δ| from "
        f"{sn0['max_abs_rudder']:.4f} to {sn['max_abs_rudder']:.4f}, and energy",
        f"  from {sn0['energy']:.3f} to {sn['energy']:.3f}. Here the same ratio is not small (its value is not in the",
        "  result file either), so the bound can move. It settles",
        "  instead at the equilibrium with the energy term described above, reached from a different",
        "  transient: while the end point is still far off, the bound task pulls the plan, with",
        f"  K = {sn['bound_history'][10]:.1f} at iteration 10. The plan ends on a different, worse point of the solution set.",
    ]))


def metric_prose():
    """The two bullets under the metric table (``metric_*.json`` against the Euclidean ``rudder_bound_*.json``)."""
    rb, me = rows("rudder_bound"), rows("metric")
    vs = ("son-nomoto", "paper")
    dth = {v: (me[(v, "single")]["thrust"] - rb[(v, "single")]["thrust"]) / 1e3 for v in vs}
    eu = max(abs(rb[(v, m)]["thrust"] - 3e5) for v in vs for m in ("single", "priority"))
    its = [me[(v, "single")]["iterations"] for v in vs] + [rb[(v, "single")]["iterations"] for v in vs]
    ps, pp = me[("son-nomoto", "priority")], me[("paper", "priority")]
    conv = [me[(v, "priority")]["status"] == "converged" for v in vs]
    sgn = lambda x: f"{x:+.1f}".replace("-", "−")  # noqa: E731
    thr = lambda t: f"{t / 1e3:.0f} kN" if t < 1e6 else f"{t / 1e6:.2f} MN"  # noqa: E731
    print("\n".join([
        "* **Single-task.** The metric changes which end-point solution is reached, at the same",
        f"  iteration count ({min(its)}–{max(its)}). Thrust moves by {sgn(dth['son-nomoto'])} kN (`son-nomoto`) and "
        f"{sgn(dth['paper'])} kN (`paper`),",
        f"  against {eu:.1f} N in the Euclidean runs. For `paper`, the plan it finds uses less rudder",
        f"  (energy {me[('paper', 'single')]['energy']:.1f} against {rb[('paper', 'single')]['energy']:.1f}, max |δ| "
        f"{me[('paper', 'single')]['max_abs_rudder']:.3f} against {rb[('paper', 'single')]['max_abs_rudder']:.3f}).",
        "* **End point > energy.** The energy task can now trade rudder for thrust. Energy drops to",
        f"  {ps['energy']:.3f} (from {rb[('son-nomoto', 'priority')]['energy']:.3f}) for `son-nomoto` and to "
        f"{pp['energy']:.1f} (from {rb[('paper', 'priority')]['energy']:.1f}) for `paper`, with max |δ| "
        f"{ps['max_abs_rudder']:.3f}",
        f"  and {pp['max_abs_rudder']:.3f} rad, but the thrust climbs to {thr(ps['thrust'])} and {thr(pp['thrust'])}. "
        "Nothing in the energy task",
        "  (σ = diag(0, 1)) penalises thrust, so the secondary task keeps pushing it up. "
        + ("Neither run" if not any(conv) else "Not every run"),
        f"  reached ||e₁|| ≤ 1e-6 within {max(ps['iterations'], pp['iterations'])} iterations: ||e₁|| ended at "
        f"{_e(ps['error_history'][-1])} m and {_e(pp['error_history'][-1])} m, still",
        "  decreasing slowly. The large secondary steps create second-order end-point errors that the",
        "  primary term keeps removing, the same plateau seen on the hovercraft. A usable setting",
        "  needs σ to weight thrust too (e.g. σ = R), or a smaller γ₂.",
    ]))


def gap_prose():
    """The bullets under the optimality-gap tables."""
    n = gap_numbers()
    rb, free, fixed, R, conv, gf = n["rb"], n["free"], n["fixed"], n["R"], n["conv"], n["gf"]
    plan = {v: rb[(v, "priority")]["energy"] for v in ("son-nomoto", "paper")}
    th = {v: free[v]["ipopt_best"]["lam"][0] for v in free}
    gap_free = {v: 100 * (plan[v] - free[v]["ipopt_energy"]) / free[v]["ipopt_energy"] for v in free}
    ok = {v: sum(x["success"] for x in free[v]["ipopt_runs"]) for v in free}
    en = [x["energy"] for v in free for x in free[v]["ipopt_runs"] if x["success"]]
    fx = fixed[("son-nomoto", "priority")]
    single_gap = {v: 100 * (rb[(v, "single")]["energy"] - (fx["ipopt_energy"] if v == "son-nomoto" else n["best_p"]))
                  / (fx["ipopt_energy"] if v == "son-nomoto" else n["best_p"]) for v in ("son-nomoto", "paper")}
    prio_gap = {"son-nomoto": 100 * fx["gap"], "paper": 100 * (plan["paper"] - n["best_p"]) / n["best_p"]}
    worst10 = 1 + float(np.quantile(gf, 0.9))
    ratio_th = sorted(t / 3e5 for t in th.values())
    steps_random, steps_paper = n["g"]["random_T"] / n["g"]["dt"], T_PAPER / n["dt"]
    disc = max(r["discretisation_check"] for r in free.values())
    batch = R[0]["tp_wall_time_batch"]
    starts = len(free["son-nomoto"]["ipopt_runs"])
    fok = sum(x["success"] for x in fx["ipopt_runs"])
    print("\n".join([
        f"* **Exact same problem.** The CasADi end point equals the torch end point to {disc:.1f} m at the",
        "  paper's `lam0`. The gaps below therefore come from the algorithms, not from the",
        "  discretisation.",
        "* **Thrust free: the task-priority plans are far from the minimum.** On the paper case,",
        f"  IPOPT's best rudder energy is {free['son-nomoto']['ipopt_energy']:.3f} (`son-nomoto`, thrust "
        f"{th['son-nomoto'] / 1e6:.2f} MN) and {free['paper']['ipopt_energy']:.2f} (`paper`,",
        f"  thrust {th['paper'] / 1e6:.2f} MN), against {plan['son-nomoto']:.3f} and {plan['paper']:.1f} for the plans: "
        f"gaps of {gap_free['son-nomoto']:.0f} % and {gap_free['paper']:.0f} %. These",
        f"  minima are unrealistic ({ratio_th[0]:.0f}–{ratio_th[1]:.0f}× the design thrust). The free-thrust problem "
        "is also strongly",
        f"  non-convex: of {starts} starts, {ok['son-nomoto']} and {ok['paper']} succeeded, at energies from "
        f"{min(en):.2f} to {max(en):.0f}. On the random set,",
        f"  IPOPT from {len(R[0]['ipopt_runs'])} starts (`lam0`, `lam*` and the plan) sometimes ends *worse* than the plan",
        f"  (10 % quantile {_m(100 * np.quantile(n['gfree'], 0.1), '.1f')} %, `experiments/results/optimality_gap.json`), "
        "even when it starts *at* the plan, because the plan is not a KKT",
        "  point of the free-thrust problem and IPOPT leaves it.",
        "* **Thrust fixed at the plan's value (the problem the Euclidean planner solves): the end point >",
        f"  energy plan is a local minimum.** On the paper case the gap is {prio_gap['son-nomoto']:.2f} % / "
        f"{prio_gap['paper']:.2f} %: IPOPT's",
        f"  best is {fx['ipopt_energy']:.5f} / {n['best_p']:.5f}, equal to the plan to all printed digits. This shows "
        "that the",
        "  plans are KKT points of the fixed-thrust problem, not that no better plan exists: for",
        f"  `son-nomoto` both IPOPT successes ({fok}/{len(fx['ipopt_runs'])}) started from the planner's own plans "
        "(single and",
        "  priority), while from `lam0` and two random starts IPOPT failed (infeasible, iteration",
        f"  limit) (`experiments/results/optimality_gap_paper_fixed.json`); for `paper` the {n['best_p']:.5f}",
        f"  was also reached from a random start, and `lam0` led to a worse local minimum, {n['worse_p']:.2f}",
        "  (`experiments/results/optimality_gap_paper_fixed_v1.json`). The single-task plans",
        f"  are {single_gap['son-nomoto']:.1f} % (`son-nomoto`) and {single_gap['paper']:.2f} % (`paper`) above the "
        f"minimum. On the {len(R)} random problems",
        f"  (T = {n['g']['random_T']:g} s), {len(conv)} task-priority runs converged (the other {len(R) - len(conv)} ended",
        f"  max_iter). Among those {len(conv)}, {100 * np.mean(gf < 0.01):.0f} % have a gap below 1 % and the median is "
        f"{100 * np.median(gf):.2f} %, but the",
        f"  worst 10 % use {worst10:.0f}× the minimum energy or more. There the plan converged to another branch of the",
        "  one-dimensional solution set, whose energy minimum it then found.",
        f"* **Wall time.** One IPOPT start takes {np.median(n['starts_random']):.2f} s (median; random problems, "
        f"{steps_random:.0f} steps, quiet",
        f"  machine; max {max(n['starts_random']):.0f} s) and {min(n['starts_paper']):.1f}–{max(n['starts_paper']):.0f} s "
        f"on the paper case ({steps_paper:.0f} steps, overloaded machine). The",
        f"  task-priority batch of {len(R)} took {batch:.1f} s ({batch / len(R):.2f} s per problem, most of it in the "
        f"{len(R) - len(conv)} problems",
        "  that ran to max_iter). Per converged plan",
        "  the two are within an order of magnitude. IPOPT needs several starts; the batched planner",
        "  needs none, but stays on the branch it starts on.",
    ]))


def closing_note():
    """The closing note's figures (every one also in a section above), from the same files."""
    rb, me = rows("rudder_bound"), rows("metric")
    bound = next(k[1] for k in rb if k[1].startswith("end>bound>energy"))
    p, p0, sn, sn0 = rb[("paper", bound)], rb[("paper", "priority")], rb[("son-nomoto", bound)], rb[("son-nomoto", "priority")]
    best, _, starts = ipopt_fixed_paper()
    o, oh, og = load("obstacle"), load("obstacle_hovercraft"), load("obstacle_hovercraft_g3small")
    h = load("hovercraft_mc")
    hs, hp = h["modes"]["single"], h["modes"]["priority"]
    stall = " and ".join(_e(e, ".3g") if abs(e - 1e-6) < 1e-7 else _e(e, ".2g")
                         for st, e in zip(hp["status"], hp["error_norm"]) if st != "converged")
    b, bh = load("bases"), load("bases_hard")
    b_conv = {r["converged"] for r in b["rows"]}
    b_rate = [r["rate_median"] for r in b["rows"]]
    fails6 = [r["N"] - r["converged"] for r in bh["rows"] if r["d"] == 6]
    big = [r["converged"] for r in bh["rows"] if r["d"] >= 18]
    n = gap_numbers()
    gf = n["gf"]
    th = sorted(n["free"][v]["ipopt_best"]["lam"][0] / 3e5 for v in n["free"])
    red = sorted(rb[(v, "priority")]["energy"] / n["free"][v]["ipopt_energy"] for v in n["free"])
    dth = {v: (me[(v, "single")]["thrust"] - rb[(v, "single")]["thrust"]) / 1e3 for v in ("son-nomoto", "paper")}
    eu = max(abs(rb[(v, m)]["thrust"] - 3e5) for v in ("son-nomoto", "paper") for m in ("single", "priority"))
    sgn = lambda x: f"{x:+.1f}".replace("-", "−")  # noqa: E731
    thr = lambda t: f"{t / 1e3:.0f} kN" if t < 1e6 else f"{t / 1e6:.2f} MN"  # noqa: E731
    ps, pp = me[("son-nomoto", "priority")], me[("paper", "priority")]
    print("\n".join([
        "* **Bounds and obstacles as tasks.** Both are smooth penalties that are zero iff satisfied,",
        "  with exact Jacobians (autograd, checked against central differences). When satisfied they",
        "  drop out of the stack automatically (J = 0, so J# = 0 and P = I; the update is bitwise the",
        "  two-task one). Under the paper's update law they are weak at priority 2. On the ship, the",
        f"  {p['bound']:g} rad bound is infeasible for variant `paper` at the fixed 300 kN thrust",
        f"  (max |δ| {p0['max_abs_rudder']:.3f} → {p['max_abs_rudder']:.3f}, K {p0['bound_value']:.1f} → "
        f"{p['bound_value']:.1f}; IPOPT from {starts} starts finds nothing below {best:.4f}",
        f"  there). For `son-nomoto` with {sn['bound']:g} rad, the energy term holds the bound at a residual",
        f"  (K {sn0['bound_value']:.4f} → {sn['bound_value']:.4f}). On the unicycle the violation drops more than 10× "
        "(`tests/test_tasks.py`). The ship route",
        f"  hardly moves off two on-route discs (edge distance {_m(o['baseline']['min_clearance'], '.0f')} → "
        f"{_m(o['obstacle']['min_clearance'], '.0f')} m). The hovercraft, with",
        f"  d = {oh['d']}, goes around its disc: edge distance {_m(oh['baseline']['min_clearance'], '.2f')} → "
        f"{_m(oh['obstacle']['min_clearance'], '.3f')} m at γ₃ = {oh.get('energy_gain', 0.02):g}, and → "
        f"+{og['obstacle']['min_clearance']:.3f} m",
        f"  (clearance {og['clearance']:g} m) at γ₃ = {og['energy_gain']:g}, with the end point kept to 1e-6.",
        "  Inequality tasks need null-space directions that reach them, and the paper's 5-coefficient",
        "  ship basis with the Euclidean metric has almost none.",
        f"* **Metric.** `W = gram(R, T)` makes the thrust move: {sgn(dth['son-nomoto'])} / {sgn(dth['paper'])} kN "
        "single-task, against",
        f"  {eu:.1f} N in the Euclidean runs. With the energy task it cuts rudder energy "
        f"{rb[('son-nomoto', 'priority')]['energy']:.3f} → {ps['energy']:.3f}",
        f"  (`son-nomoto`) and {rb[('paper', 'priority')]['energy']:.1f} → {pp['energy']:.1f} (`paper`, max |δ| "
        f"{rb[('paper', 'priority')]['max_abs_rudder']:.3f} → {pp['max_abs_rudder']:.3f}), but by raising thrust",
        f"  to {thr(ps['thrust'])} / {thr(pp['thrust'])}, and without reaching 1e-6 in "
        f"{max(ps['iterations'], pp['iterations'])} iterations.",
        f"* **Hovercraft.** The planner works unchanged: {hs['converged']}/{h['N']} single-task runs converge "
        f"(median {hs['iter_median']:.0f}",
        f"  iterations) and {hp['converged']}/{h['N']} priority runs ({h['N'] - hp['converged']} stall at {stall}). "
        "The closed-form",
        "  linearisation matches autograd to 1e-12.",
        "* **Bases.** At moderate targets, basis type and size do not change convergence: "
        + "/".join(f"{c}" for c in sorted(b_conv)) + f"/{b['rows'][0]['N']} for",
        f"  every basis, contraction ≈ {np.median(b_rate):.2f} = 1 − γ. At {bh['amp']:g}× targets with "
        f"γ = {bh['gain']:g}, the d = 6 bases fail on",
        f"  {min(fails6)}–{max(fails6)} of {bh['rows'][0]['N']} targets, and the d ≥ 18 bases succeed on "
        f"{min(big)}–{max(big)}.",
        "* **Optimality.** The Euclidean end point > energy plan is the minimum-energy plan *at its",
        f"  thrust*: gap {100 * (p0['energy'] - best) / best:.2f} % on the paper case in both variants, median "
        f"{100 * np.median(gf):.2f} % ({100 * np.mean(gf < 0.01):.0f} % below 1 %) on",
        f"  {len(n['conv'])} converged random problems, with a tail of plans on worse branches "
        f"(≥ {1 + np.quantile(gf, 0.9):.0f}× for the worst",
        f"  10 %). With thrust free, IPOPT finds {red[0]:.0f}–{red[1]:.0f}× lower rudder energy, at "
        f"{th[0]:.0f}–{th[1]:.0f}× the thrust.",
    ]))


BLOCKS = {"rudder_prose": rudder_prose, "gap_prose": gap_prose, "closing_note": closing_note, "metric_prose": metric_prose,
          "obstacle_prose": obstacle_prose, "obstacle_hovercraft_prose": obstacle_hovercraft_prose,
          "hovercraft_prose": hover_prose, "bases_hard_prose": bases_hard_prose}

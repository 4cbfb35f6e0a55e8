"""docs/constraints.md, the oracle's sections: the paper-case table, the random targets, the discs, torchplan
against the oracle, what it means, and the model checks (``experiments/constraints.py`` writes the
``constraints_oracle*.json`` files they read)."""
from __future__ import annotations

import numpy as np

from torchplan.ship.problem import PAPER
from torchplan.studies.constraint_cases import CLEAR_TOL, THRUST_RANGE

from ._constraints import basis_tag, fmt, load, load_groups, plain_exp, result_files, short_exp, tp_cells, tp_good

DOC = "docs/constraints.md"


def section_table():
    data = load("constraints_oracle")
    if not data:
        return
    m = data["meta"]
    print(f"RK4 3/8, dt = {m['dt']} s, T = {PAPER['T']:g} s; bound on the {m['grid']:g} s grid; IPOPT max_iter {m['max_iter']}, "
          f"starts: lam0 + {m['random_starts']} random (seed {m['seed']}) + the nested cases' plans; "
          f"CasADi {m['casadi']}; all {len(data['rows'])} cases took {m['wall_time']:.0f} s of wall time "
          f"(`experiments/results/constraints_oracle.json`).\n")
    print("| variant | bound [rad] | thrust | basis | IPOPT | feasible starts | energy | max abs delta [rad] | bound active | "
          "thrust [N] | IPOPT status (best) | IPOPT wall [s] | smallest max abs delta [rad] (at thrust [N]) | "
          "torchplan status | max abs delta | energy | thrust [N] | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in data["rows"]:
        c, ip = r["case"], r["ipopt"]
        th = "300 kN" if c["thrust"] == "fixed" else "0.1-1.5 MN"
        status = ip.get("status") or ", ".join(ip["statuses"])
        active = "–" if ip["verdict"] != "feasible" else ("yes" if ip["max_abs_delta"] >= c["bound"] - 1e-6 else "no")
        mm = ip.get("minimax") or {}
        mms = "–" if mm.get("value") is None else f"{mm['value']:.4f} ({mm['thrust']:.3g})"
        cells = [c["variant"], f"{c['bound']:g}", th, basis_tag(c["basis"]), f"**{ip['verdict']}**",
                 f"{ip['starts_feasible']}/{ip['starts']}", fmt(ip.get("energy"), ".4g"), fmt(ip.get("max_abs_delta"), ".4f"),
                 active, fmt(ip.get("thrust"), ".4g"), status, f"{ip['wall_time']:.1f}", mms] + tp_cells(r.get("torchplan"))
        print("| " + " | ".join(str(x) for x in cells) + " |")


def section_table_prose():
    """The bullets under the paper-case table (``constraints_oracle.json``)."""
    data = load("constraints_oracle")
    if not data:
        return
    R = data["rows"]
    order = sorted({basis_tag(r["case"]["basis"]) for r in R}, key=lambda t: (t != "paper basis", t))
    km = lambda v: f"{v:.0f} m" if v < 1000 else f"{v / 1e3:.1f} km"  # noqa: E731
    P = [r for r in R if r["case"]["variant"] == "paper"]
    runs = [(r, x) for r in P for x in r["ipopt"]["runs"]]
    resp = [(r, x) for r, x in runs if x["max_abs_delta"] <= r["case"]["bound"] + 1e-3]
    brk = [(r, x) for r, x in runs if x["max_abs_delta"] > r["case"]["bound"] + 1e-3]
    thr = [x["thrust"] for r, x in resp if r["case"]["thrust"] == "free"]
    st = {}
    for _, x in runs:
        st[x["status"]] = st.get(x["status"], 0) + 1
    main = max(st, key=st.get)
    rest = "; " + ", ".join(f"{'one' if n == 1 else n} `{k}`" for k, n in st.items() if k != main) if len(st) > 1 else ""
    mm = lambda rows, th: " / ".join(  # noqa: E731
        f"{next(r['ipopt']['minimax']['value'] for r in rows if basis_tag(r['case']['basis']) == b and r['case']['thrust'] == th):.2f}"
        for b in order)
    feas_p = sum(r["ipopt"]["verdict"] == "feasible" for r in P)
    lines = [
        f"* **Variant `paper`: " + ("no feasible plan in any" if feas_p == 0 else f"{feas_p} feasible plans in") + f" of the {len(P)} cases.**"
        f" That includes bound",
        f"  {max(r['case']['bound'] for r in P):g} rad with {order[-1]} and thrust free up to "
        f"{THRUST_RANGE[1] / 1e6:g} MN. Every start ends in",
        f"  IPOPT's local-infeasibility exit (`{main}`{rest}).",
        f"  Of the {len(runs)} runs, {len(resp)} stop at points that respect the bound (to 1e-3 rad) and miss the target",
        f"  by {km(min(x['endpoint_error'] for _, x in resp))} to {km(max(x['endpoint_error'] for _, x in resp))}; "
        f"in the free-thrust ones among them the thrust has drifted down to",
        f"  {min(thr) / 1e6:.2f}–{max(thr) / 1e6:.2f} MN. The other {len(brk)} break the bound, while they miss the "
        "target by between",
        f"  {min(x['endpoint_error'] for _, x in brk):.2f} m and {km(max(x['endpoint_error'] for _, x in brk))}. "
        "The least peak rudder that IPOPT finds reaching the target is",
        f"  {mm(P, 'fixed')} rad at 300 kN and {mm(P, 'free')} rad with thrust free ("
        + " / ".join(o.replace(" harmonics", "") for o in order) + " harmonics).",
        f"  All of these are above {max(r['case']['bound'] for r in P):g} rad. More thrust and more",
        "  harmonics lower the peak, but not far enough."]
    S = [r for r in R if r["case"]["variant"] == "son-nomoto"]
    fixed = [r for r in S if r["case"]["thrust"] == "fixed"]
    loose = max(r["case"]["bound"] for r in S)
    tight = min(r["case"]["bound"] for r in S)
    binds = sorted({r["case"]["bound"] for r in fixed if r["ipopt"]["verdict"] == "feasible"}, reverse=True)
    row = lambda rows, b, bound: next(r for r in rows if basis_tag(r["case"]["basis"]) == b and r["case"]["bound"] == bound)  # noqa: E731
    lo = [row(fixed, b, loose)["ipopt"] for b in order]
    stuck = [row(fixed, b, tight)["ipopt"] for b in order]
    best_runs = [min(ip["runs"], key=lambda x: x["endpoint_error"]) for ip in stuck]
    minimax = [row(fixed, b, tight)["ipopt"]["minimax"]["value"] for b in order]
    found = [r for r in fixed if r["case"]["bound"] == tight and r["ipopt"]["verdict"] == "feasible"]
    short = order
    lines += [
        f"* **Variant `son-nomoto`, thrust fixed at 300 kN: the bounds {' and '.join(f'{b:g}' for b in binds)} rad do not bind,",
        f"  and {tight:g} rad is " + ("not found in any basis.**" if not found else "found in some bases.**")
        + f" The minimum-energy plans have max |δ| {lo[0]['max_abs_delta']:.4f}",
        f"  ({short[0]}, energy {lo[0]['energy']:.4f}, the task-priority plan's energy), "
        f"{lo[1]['max_abs_delta']:.4f} ({short[1]},",
        f"  {lo[1]['energy']:.4f}) and {lo[2]['max_abs_delta']:.4f} ({short[2]}, {lo[2]['energy']:.4f}). "
        "A richer basis lowers the energy but *raises*",
        f"  the peak rudder. At {tight:g} rad, IPOPT's closest stopping point in each basis (max |δ| "
        + ", ".join(f"{x['max_abs_delta']:.4f}" for x in best_runs) + ")",
        "  misses the target by " + ", ".join(f"{x['endpoint_error']:.2f}" for x in best_runs[:-1])
        + f" and {best_runs[-1]['endpoint_error']:.2f} (largest component of the end-point error, m or rad). The",
        "  \"smallest max abs δ\" column gives the least peak rudder that still reaches the target at",
        f"  300 kN: {minimax[0]:.4f} rad ({short[0]}), {minimax[1]:.4f} ({short[1]}) and {minimax[2]:.4f} ({short[2]}), all",
        f"  above {tight:g}. These are the dashed curves in the figure."]
    free = [row([r for r in S if r["case"]["thrust"] == "free"], b, tight)["ipopt"] for b in order]
    all_free = [r for r in S if r["case"]["thrust"] == "free"]
    at_max = all(abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) < 1.0 for r in all_free if r["ipopt"]["verdict"] == "feasible")
    lines += [
        "* **Variant `son-nomoto`, thrust free: " + ("feasible in every case" if all(r["ipopt"]["verdict"] == "feasible" for r in all_free)
                                                     else "feasible in some cases") + ", and no bound binds.** The",
        "  minimum-energy plan puts the thrust at its upper limit of "
        + (f"{THRUST_RANGE[1] / 1e6:g} MN" if at_max else "the range (not in every case)") + ". Its rudder then stays",
        f"  within {free[0]['max_abs_delta']:.4f} rad ({short[0]}, energy {free[0]['energy']:.4f}), "
        f"{free[1]['max_abs_delta']:.4f} ({short[1]}, {free[1]['energy']:.4f}) or {free[2]['max_abs_delta']:.4f}",
        f"  ({short[2]}, {free[2]['energy']:.4f}). All three bounds are far above that. So for this variant a bounded",
        "  rudder is a question of *thrust*, not of the bound or the basis. A planner that keeps",
        f"  300 kN cannot meet {tight:g} rad; one that may raise the thrust meets it with the rudder used",
        "  well below the bound."]
    feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
    end = max(r["ipopt"]["check"]["endpoint_error"] for r in feas)
    over = max(r["ipopt"]["check"]["max_abs_delta_fine"] - r["ipopt"]["check"]["max_abs_delta"] for r in feas)
    lines += [
        "* Every feasible IPOPT plan was rolled out again by torchplan: the end-point error is",
        f"  ≤ {plain_exp(end, '.1e')}, and max |δ| on a 0.1 s grid exceeds the {data['meta']['grid']:g} s-grid value by "
        f"at most {plain_exp(over, '.1e')} rad",
        f"  (`ipopt.check`). A bound imposed on the {data['meta']['grid']:g} s grid can therefore be overshot between grid",
        "  points by that much."]
    print("\n".join(lines))


def section_mc():
    names = [n for n in result_files() if n.startswith("constraints_oracle_mc")]
    if not names:
        return
    print("| basis | thrust | problems | IPOPT feasible | bound active at the optimum | max abs delta median / max [rad] | thrust at 1.5 MN "
          "| energy median | energy 90 % | IPOPT wall per problem median / max [s] "
          "| torchplan converged within the bound (where IPOPT feasible) | energy ratio torchplan / IPOPT median / max (problem) "
          "| torchplan plans > 10 % above IPOPT |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        data = load(name)
        R, m = data["rows"], data["meta"]
        feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
        E = np.array([r["ipopt"]["energy"] for r in feas])
        at_max = sum(abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) < 1.0 for r in feas)
        wt = np.array([r["ipopt"]["wall_time"] for r in R])
        tp_ok, ratio, above = "–", "–", "–"
        with_tp = [r for r in feas if r.get("torchplan")]
        if with_tp:
            good = [r for r in with_tp if r["torchplan"].get("status") == "converged"
                    and r["torchplan"]["max_abs_delta"] <= r["case"]["bound"] + 1e-9]
            tp_ok = f"{len(good)}/{len(with_tp)}"
            if good:
                rat = np.array([r["torchplan"]["energy"] / r["ipopt"]["energy"] for r in good])
                worst = good[int(rat.argmax())]["case"]["index"]
                ratio = f"{np.median(rat):.3f} / {rat.max():.1f} (problem {worst})"
                above = f"{int((rat > 1.1).sum())} of {len(good)}"
        dmax = np.array([r["ipopt"]["max_abs_delta"] for r in feas])
        active = sum(r["ipopt"]["max_abs_delta"] >= r["case"]["bound"] - 1e-6 for r in feas)
        dcell = f"{np.median(dmax):.4f} / {dmax.max():.4f}" if dmax.size else "–"
        print(f"| {basis_tag(m['basis'])} | {m.get('thrust', 'free')} | {len(R)} | {len(feas)}/{len(R)} | {active} | {dcell} | {at_max} | "
              f"{fmt(float(np.median(E)) if E.size else None)} | {fmt(float(np.quantile(E, 0.9)) if E.size else None)} | "
              f"{np.median(wt):.1f} / {wt.max():.1f} | {tp_ok} | {ratio} | {above} |")
    print(f"\nson-nomoto, bound {data['meta']['bound']} rad on the 1 s grid, thrust free in [0.1, 1.5] MN or fixed at 300 kN, targets of "
          f"`SamplerConfig()` (seed {data['meta']['sampler_seed']}, T = 1500 s), starts: lam0 + {data['meta']['random_starts']} random "
          f"(`experiments/results/{names[0]}.json`" + "".join(f", `{n}.json`" for n in names[1:]) + ").")


def section_mc_prose():
    """The first bullet under the random-target table (``constraints_oracle_mc.json``, thrust free)."""
    data = load("constraints_oracle_mc")
    if not data:
        return
    R = data["rows"]
    feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
    active = [r for r in feas if r["ipopt"]["max_abs_delta"] >= r["case"]["bound"] - 1e-6]
    at_max = [r for r in feas if abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) < 1.0]
    rest = [r["ipopt"]["thrust"] for r in feas if abs(r["ipopt"]["thrust"] - THRUST_RANGE[1]) >= 1.0]
    dmax = np.array([r["ipopt"]["max_abs_delta"] for r in feas])
    bound = R[0]["case"]["bound"]
    origins = {}
    for r in feas:
        origins[r["ipopt"]["best_origin"]] = origins.get(r["ipopt"]["best_origin"], 0) + 1
    end = max(r["ipopt"]["check"]["endpoint_error"] for r in feas)
    over = max(r["ipopt"]["check"]["max_abs_delta_fine"] - r["ipopt"]["check"]["max_abs_delta"] for r in feas)
    words = {1: "one", 2: "two", 3: "three", 4: "four"}
    lines = [f"* **Thrust free: {len(feas)} of {len(R)} targets are feasible, and the bound binds on "
             + ("only one.**" if len(active) == 1 else f"{len(active)}.**")
             + f" At",
             f"  the minimum-energy plan the thrust sits at its {THRUST_RANGE[1] / 1e6:g} MN limit for {len(at_max)} targets."]
    if rest:
        lines.append(f"  Near targets want less: {len(rest)} plans use {min(rest) / 1e6:.2f}–{max(rest) / 1e6:.2f} MN.")
    lines.append(f"  The rudder stays small: max |δ| has a median of {np.median(dmax):.3f} rad; "
                 + ("only the one active case reaches" if len(active) == 1 else f"{len(active)} active cases reach")
                 + f" the {bound:g} rad bound.")
    for r in R:
        if r["ipopt"]["verdict"] == "feasible":
            continue
        c, ip = r["case"], r["ipopt"]
        dn, de = c["target"][0] - c["x0"][0], c["target"][1] - c["x0"][1]
        lines.append(f"  IPOPT did not reach problem {c['index']} ({dn:.0f}, {de:.0f}) m with heading "
                     f"{c['target'][2]:.2f} rad: {', '.join(f'`{x}`' for x in ip['statuses'])} from all "
                     f"{words.get(ip['starts'], ip['starts'])} starts.".replace("heading -", "heading −"))
    lines.append(f"  Of the {len(feas)} best plans, " + " and ".join(
        f"{n} came from {'`lam0`' if o == 'lam0' else 'the ' + o + ' start'}" for o, n in sorted(origins.items())) + ".")
    lines.append(f"  The torchplan rollout of every best plan meets the end point to {end:.1e}. Between the "
                 f"{data['meta']['grid']:g} s grid points")
    lines.append(f"  its max |δ| exceeds the grid value by at most {over:.1e} rad.")
    print("\n".join(lines).replace("e-10", "e-10").replace("e-07", "e-7"))


def section_obstacles():
    groups = load_groups("constraints_oracle_obstacles")
    if not groups:
        return
    print("| basis | thrust | placements | blocking the unconstrained optimum | IPOPT feasible | feasible among blocking | "
          "energy median (feasible) | energy median (blocking, feasible) | min clearance of IPOPT's plans, torch dt = 1 s [m] | IPOPT wall per placement median [s] "
          "| torchplan converged with clearance (where IPOPT feasible) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for data in groups.values():
        R, m = data["rows"], data["meta"]
        feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
        block = [r for r in R if (r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL]
        fb = [r for r in block if r["ipopt"]["verdict"] == "feasible"]
        E = np.array([r["ipopt"]["energy"] for r in feas])
        cl = [r["ipopt"]["check"]["min_clearance"] for r in feas]
        wt = np.array([r["ipopt"]["wall_time"] for r in R])
        with_tp = [r for r in feas if r.get("torchplan")]
        tp_ok = "–"
        if with_tp:
            good = [r for r in with_tp if r["torchplan"].get("status") == "converged" and r["torchplan"]["min_clearance"] >= -1e-9]
            tp_ok = f"{len(good)}/{len(with_tp)}"
        print(f"| {basis_tag(m['basis'])} | {m['thrust']} | {len(R)} | {len(block)} | {len(feas)}/{len(R)} | {len(fb)}/{len(block)} | "
              f"{fmt(float(np.median(E)) if E.size else None)} | "
              f"{fmt(float(np.median([r['ipopt']['energy'] for r in fb])) if fb else None)} | {fmt(min(cl) if cl else None, '.3f')} | {np.median(wt):.1f} | {tp_ok} |")
    un = data["meta"].get("unconstrained") or {}
    print(f"\nson-nomoto, paper case start and target; unconstrained minimum-energy plan of the last row: energy "
          f"{fmt(un.get('energy'))}, thrust {fmt(un.get('thrust'))} N ("
          + ", ".join(f"`experiments/results/{n}.json`" for d in groups.values() for n in d["files"]) + ").")


def section_obstacles_prose():
    """The bullets under the obstacle table: the fixed-thrust run, then the free-thrust one."""
    groups = load_groups("constraints_oracle_obstacles")
    fixed, free = groups.get("constraints_oracle_obstacles_fixed"), groups.get("constraints_oracle_obstacles")
    if not fixed or not free:
        return
    R, m = fixed["rows"], fixed["meta"]
    un = m["unconstrained"]
    block = [r for r in R if (r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL]
    fb = [r for r in block if r["ipopt"]["verdict"] == "feasible"]
    lost = [r for r in block if r["ipopt"]["verdict"] != "feasible"]
    fr = [r["case"]["obstacle"]["fraction"] for r in block]
    rise = np.array([r["ipopt"]["energy"] / un["energy"] - 1 for r in fb])
    torch_cl = min(r["ipopt"]["check"]["min_clearance"] for r in fb)
    origins = {}
    for r in fb:
        origins[r["ipopt"]["best_origin"]] = origins.get(r["ipopt"]["best_origin"], 0) + 1
    name = {"unconstrained optimum": "the unobstructed optimum", "random": "the random start", "lam0": "`lam0`"}
    order = sorted(origins.items(), key=lambda t: -t[1])
    parts = [f"{n} from {name.get(o, o)}" for o, n in order]
    parts[0] = parts[0].replace(" from ", " came from ", 1)
    starts = ", ".join(parts[:-1]) + " and " + parts[-1] if len(parts) > 1 else parts[0]
    lam0_limit = sum(any(x["origin"] == "lam0" and x["status"] == "Maximum_Iterations_Exceeded" for x in r["ipopt"]["runs"])
                     for r in block)
    wb = np.median([r["ipopt"]["wall_time"] for r in block])
    wn = np.median([r["ipopt"]["wall_time"] for r in R if r not in block])
    lines = [
        f"* **Most discs are not in the way.** The minimum-energy route (energy {un['energy']:.4f}, the",
        "  task-priority plan's) is an S-curve. It crosses the straight line once. Only the discs centred at fractions",
        f"  {min(fr):.2f}–{max(fr):.2f} of the segment block it ({len(block)} of the {len(R)}",
        "  placements). For the other discs the unobstructed plan is already the answer. So a",
        "  planner passes them without doing anything, and only the blocking placements test",
        "  obstacle avoidance.",
        f"* **Blocking discs: IPOPT finds a route round {len(fb)} of the {len(block)}.**"]
    for r in lost:
        o, ip = r["case"]["obstacle"], r["ipopt"]
        why = ("all three starts hit the iteration limit" if len(ip["runs"]) == 3 and set(ip["statuses"]) == {"Maximum_Iterations_Exceeded"}
               else ", ".join(f"`{x}`" for x in ip["statuses"]))
        lines.append(f"  It fails on a {o['radius']:.0f} m disc at {o['fraction']:.2f} of the segment, which the unobstructed "
                     f"route enters {-ip['unconstrained_clearance']:.0f} m deep ({why}).")
    lines += [
        f"  The energy rises by {100 * np.median(rise):.1f} % (median) and at most {100 * rise.max():.1f} %. The IPOPT plans",
        f"  touch the disc edge on the {m['grid']:g} s grid (clearance ≥ −{plain_exp(m['tolerances']['clearance'])} m). "
        "A torchplan rollout at",
        f"  dt = 1 s puts them at ≥ {plain_exp(torch_cl, '.1e').replace('-', '−', 1)} m. The route dodges by sliding the "
        "crossing point along",
        "  the line. With the thrust fixed, the paper basis leaves a one-parameter family of plans",
        "  that reach the target, and that freedom is enough here.",
        f"* **Starts matter.** Of the {len(fb)} routes found, {starts}. From `lam0` IPOPT ran into its",
        f"  {m['max_iter']}-iteration limit on {lam0_limit} of the {len(block)} blocking discs. A blocking placement cost "
        f"about {wb:.0f} s of wall time (median, three starts),",
        f"  a non-blocking one about {wn:.0f} s."]
    fun = free["meta"]["unconstrained"]
    cl = np.array([r["ipopt"]["unconstrained_clearance"] for r in free["rows"]])
    fblock = int((cl < CLEAR_TOL).sum())
    lines += [
        ("* **With thrust free, no disc blocks.**" if fblock == 0 else f"* **With thrust free, {fblock} discs block.**")
        + f" The minimum-energy plan (energy {fun['energy']:.4f}, thrust",
        f"  {fun['thrust'] / 1e6:.1f} MN) runs on a wide loop and stays at least {cl.min():.0f} m from every disc edge "
        f"(median",
        f"  {np.median(cl):.0f} m). So the free-thrust placements do not test obstacle avoidance at all."]
    print("\n".join(lines))


def section_versus():
    """The table of "torchplan against the oracle": per case set, IPOPT's feasible cases and torchplan's plans on them."""
    sets = [("paper case, {n} cases", "constraints_oracle", load("constraints_oracle"), "`constraints_oracle.json`")]
    mc = load("constraints_oracle_mc")
    if mc:
        sets.append((f"{len(mc['rows'])} random targets, bound {mc['meta']['bound']:g} rad, thrust free", None, mc,
                     "`constraints_oracle_mc.json`"))
    groups = load_groups("constraints_oracle_obstacles")
    for base, label, files in (("constraints_oracle_obstacles_fixed", "300 kN", "`constraints_oracle_obstacles_fixed*.json`"),
                               ("constraints_oracle_obstacles", "thrust free", "`constraints_oracle_obstacles.json`")):
        if base in groups:
            sets.append((f"{len(groups[base]['rows'])} discs on the straight route, {label}", None, groups[base], files))
    print("| case set | IPOPT feasible | torchplan reached and respected, among them | energy torchplan / IPOPT, median (max) "
          "| result file |")
    print("|---|---|---|---|---|")
    for label, _, data, files in sets:
        R = data["rows"]
        feas = [r for r in R if r["ipopt"]["verdict"] == "feasible"]
        good = [r for r in feas if tp_good(r)]
        rat = np.array([r["torchplan"]["energy"] / r["ipopt"]["energy"] for r in good])
        cell_f, cell_g = f"{len(feas)}", f"{len(good)}/{len(feas)}"
        if R and R[0]["case"].get("obstacle"):
            block = [r for r in R if (r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL]
            fb = [r for r in block if r["ipopt"]["verdict"] == "feasible"]
            gb = [r for r in fb if tp_good(r)]
            cell_f += f" ({len(fb)} of the {len(block)} blocking)" if block else " (none blocking)"
            cell_g += f" ({len(gb)}/{len(fb)} blocking)" if block else ""
        ratio = "–" if not rat.size else f"{np.median(rat):.3f} ({rat.max():.3g})"
        print(f"| {label.format(n=len(R))} | {cell_f} | {cell_g} | {ratio} | {files} |")


def section_meaning():
    """"What this means for the planner": the figures of the three result sets above, once more."""
    data, mc = load("constraints_oracle"), load("constraints_oracle_mc")
    groups = load_groups("constraints_oracle_obstacles")
    fixed, free = groups.get("constraints_oracle_obstacles_fixed"), groups.get("constraints_oracle_obstacles")
    if not (data and mc and fixed and free):
        return
    R = data["rows"]
    order = sorted({basis_tag(r["case"]["basis"]) for r in R}, key=lambda t: (t != "paper basis", t))
    S = [r for r in R if r["case"]["variant"] == "son-nomoto"]
    tight = min(r["case"]["bound"] for r in S)
    at = lambda th: [r for r in S if r["case"]["bound"] == tight and r["case"]["thrust"] == th]  # noqa: E731
    none_fixed = all(r["ipopt"]["verdict"] != "feasible" for r in at("fixed"))
    mm = " / ".join(f"{next(r for r in at('fixed') if basis_tag(r['case']['basis']) == b)['ipopt']['minimax']['value']:.4f}"
                    for b in order)
    fd = [r["ipopt"]["max_abs_delta"] for r in at("free") if r["ipopt"]["verdict"] == "feasible"]
    P = [r for r in R if r["case"]["variant"] == "paper"]
    mf = [r for r in mc["rows"] if r["ipopt"]["verdict"] == "feasible"]
    active = sum(r["ipopt"]["max_abs_delta"] >= r["case"]["bound"] - 1e-6 for r in mf)
    block = [r for r in fixed["rows"] if (r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL]
    fb = [r for r in block if r["ipopt"]["verdict"] == "feasible"]
    rise = max(r["ipopt"]["energy"] / fixed["meta"]["unconstrained"]["energy"] - 1 for r in fb)
    fblock = sum((r["ipopt"].get("unconstrained_clearance") or 1.0) < CLEAR_TOL for r in free["rows"])
    print("\n".join([
        f"* `--variant son-nomoto --rudder-bound {tight:g}` has " + ("no plan" if none_fixed else "plans in some bases")
        + " at the paper's 300 kN in any of",
        f"  the {len(order)} bases. The least peak rudder that reaches the target there is {mm} rad.",
        "  A planner that returns `converged` for this case at 300 kN is wrong. With",
        f"  thrust free up to {THRUST_RANGE[1] / 1e6:g} MN, every basis has a plan with max |δ| ≈ "
        f"{min(fd):.3f}–{max(fd):.3f} rad, well",
        "  inside the bound. The planner must move the thrust to get there.",
        "* `--variant paper` had " + ("no feasible plan in any case" if all(r["ipopt"]["verdict"] != "feasible" for r in P)
                                      else "feasible plans in some cases") + " of the table, so",
        "  \"infeasible in this basis\" (a non-`converged` status) is the answer IPOPT supports.",
        f"* The random-target Monte Carlo with thrust free is feasible for {len(mf)} of {len(mc['rows'])} targets, and",
        "  the bound is active at the optimum on " + ("only one" if active == 1 else f"{active}")
        + ". So its ≥ 95 % target measures whether the",
        "  planner finds the high-thrust solutions, more than whether it enforces a bound.",
        f"* Of the {len(fixed['rows'])} obstacle placements, only {len(block)} (thrust 300 kN) block the unobstructed",
        "  minimum-energy route. " + ("None block" if fblock == 0 else f"{fblock} block") + " it with thrust free. "
        f"IPOPT routes round {len(fb)} of the {len(block)} at",
        f"  an energy cost of ≤ {100 * rise:.1f} %. A clearance score over all {len(fixed['rows'])} placements is "
        "dominated by",
        f"  discs that are not in the way; the {len(block)} blocking ones are the real test.",
    ]))


def section_nonblocking():
    """How the fixed-thrust run settled the non-blocking discs (``constraints_oracle_obstacles_fixed*.json``)."""
    fixed = load_groups("constraints_oracle_obstacles").get("constraints_oracle_obstacles_fixed")
    if not fixed:
        return
    un = fixed["meta"]["unconstrained"]["energy"]
    nb = [r for r in fixed["rows"] if (r["ipopt"].get("unconstrained_clearance") or 1.0) >= CLEAR_TOL]
    same = [r for r in nb if r["ipopt"].get("best_origin") == "unconstrained optimum"
            and abs(r["ipopt"]["energy"] - un) <= 5e-11 * un]
    print("* **Thrust fixed** (the first run, `constraints_oracle_obstacles_fixed*.json`): one IPOPT\n"
          "  run starts from the unobstructed plan. It returned that plan in "
          + (f"all {len(nb)}" if len(same) == len(nb) else f"{len(same)} of the {len(nb)}") + " non-blocking\n"
          f"  cases (energy {un:.10f} to 11 digits).")


def section_checks_endpoint():
    """The CasADi model against torchplan's rollouts: end points (``constraints_oracle_checks.json``)."""
    c = load("constraints_oracle_checks")
    if not c:
        return
    variants = sorted({r["variant"] for r in c["rows"]})
    bases = {str(r["basis"]) for r in c["rows"]}
    print("  (`experiments/results/constraints_oracle_checks.json`): the end points agree to\n"
          f"  {short_exp(c['worst']['endpoint'])} m for " + ("both variants" if len(variants) == 2 else ", ".join(variants))
          + f" and all {dict(enumerate(('zero', 'one', 'two', 'three', 'four'))).get(len(bases), len(bases))} bases.")


def section_checks_route():
    """The Hermite-interpolated route against a dt = 1 s rollout (``constraints_oracle_checks.json``)."""
    c = load("constraints_oracle_checks")
    if not c:
        return
    print(f"  agree to {short_exp(c['worst']['route_dt1'])} m.")


BLOCKS = {"oracle_table": section_table, "oracle_table_prose": section_table_prose, "oracle_mc": section_mc,
          "oracle_mc_prose": section_mc_prose, "oracle_obstacles": section_obstacles,
          "oracle_obstacles_prose": section_obstacles_prose, "oracle_versus": section_versus,
          "constraints_meaning": section_meaning, "oracle_nonblocking": section_nonblocking,
          "oracle_checks_endpoint": section_checks_endpoint, "oracle_checks_route": section_checks_route}

"""docs/beyond_the_paper.md: the tables and the run descriptions (the prose under the tables is in
``beyond_the_paper_prose.py``), from ``experiments/results/`` (``rudder_bound_*``, ``metric_*``, ``obstacle*``,
``hovercraft_mc``, ``bases*``, ``optimality_gap*``, ``priority_systems``)."""
from __future__ import annotations

import numpy as np

from ._beyond import e, fmt, load, m, rows

DOC = "docs/beyond_the_paper.md"
T_PAPER = 1500.0  # the paper's horizon [s] (torchplan.ship.constants.PAPER["T"])
THRUST_0 = 300000.0  # the paper's lam0[0], the thrust [N]


def outside(variant: str, lam, bound: float, samples: int = 6001) -> float:
    """The fraction of ``samples`` equally spaced times in ``[0, T]`` with ``|delta(t)| > bound`` for the plan ``lam``
    (the paper's basis of ``variant``)."""
    import torch

    from torchplan.ship.problem import paper_problem

    t = torch.linspace(0, T_PAPER, samples, dtype=torch.float64)
    u = paper_problem(variant).basis.controls(torch.tensor([lam], dtype=torch.float64), t)[0, :, 1]
    return float((u.abs() > bound).double().mean())


def rudder():
    """The rudder-bound table (``rudder_bound_*.json``)."""
    rb = load("rudder_bound")
    print(f"\n### Rudder bound (dt = {rb.get('dt', 5.0)} s, bound gain {rb['bound_gain']})\n")
    print("| variant | bound [rad] | stack | status | iterations | first ||e1||<=1e-6 at | max abs delta [rad] | time outside "
          "bound | bound task K [rad^2 s] | rudder energy | thrust [N] | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rb["rows"]:
        print(f"| {r['variant']} | {r['bound']} | {r['stack']} | {r['status']} | {r['iterations']} | "
              f"{fmt(r.get('first_converged_iteration'))} | {r['max_abs_rudder']:.4f} | "
              f"{100 * outside(r['variant'], r['lam'], r['bound']):.1f} % | {fmt(r.get('bound_value'), '.3g')} | "
              f"{r['energy']:.4f} | {r['thrust']:.1f} | {r['wall_time']:.0f} |")


def metric():
    """The weighted-metric table (``metric_*.json`` with the Euclidean rows of ``rudder_bound_*.json``)."""
    me, rb = load("metric"), load("rudder_bound")
    print("\n### Metric W = gram(R, T), R = diag(1/(3e5 N)^2, 1/(0.175 rad)^2)\n")
    print("| variant | mode | metric | status | iterations | thrust [N] | thrust change [N] | max abs delta | rudder energy |")
    print("|---|---|---|---|---|---|---|---|---|")
    out = [dict(r, mode=r["stack"], metric="Euclidean") for r in rb["rows"] if r["stack"] in ("single", "priority")]
    out = sorted(out + me["rows"], key=lambda r: (r["variant"], r["mode"], r["metric"]))
    for r in out:
        print(f"| {r['variant']} | {r['mode']} | {r['metric']} | {r['status']} | {r['iterations']} | {r['thrust']:.1f} | "
              f"{r['thrust'] - THRUST_0:+.1f} | {r['max_abs_rudder']:.4f} | {r['energy']:.4f} |")


def obstacle():
    """The ship obstacle tables (``obstacle.json``, ``obstacle_straight.json`` where present)."""
    for name in ("obstacle", "obstacle_straight"):
        o = load(name)
        if not o:
            continue
        centres = [[round(c, 1) for c in cc] for cc in o["centers"]]
        print(f"\n### {name} (variant {o['variant']}, dt = {o['dt']} s, centres {centres}, r = {o['radius']} m, "
              f"clearance {o['clearance']} m)\n")
        print("| stack | status | iterations | min distance to obstacle edge [m] | obstacle task K [m^2 s] | rudder energy | "
              "max abs delta | thrust [N] |")
        print("|---|---|---|---|---|---|---|---|")
        b, s = o["baseline"], o["obstacle"]
        print(f"| end point > energy | converged | {b['iterations']} | {b['min_clearance']:.1f} | – | {b['energy']:.4f} | "
              f"{b['max_abs_rudder']:.4f} | {b['thrust']:.1f} |")
        print(f"| end point > obstacle > energy | {s['status']} | {s['iterations']} | {s['min_clearance']:.1f} | "
              f"{s['task_value']:.3g} | {s['energy']:.4f} | {s['max_abs_rudder']:.4f} | {s['thrust']:.1f} |")


def obstacle_hovercraft():
    """The hovercraft obstacle table (``obstacle_hovercraft.json``, ``obstacle_hovercraft_g3small.json``)."""
    print("| stack | gamma_3 (energy) | extra iterations | status | iterations | min distance to disc edge [m] | "
          "obstacle task K [m^2 s] | energy | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k, name in enumerate(("obstacle_hovercraft", "obstacle_hovercraft_g3small")):
        o = load(name)
        b, s = o["baseline"], o["obstacle"]
        if k == 0:
            print(f"| end point > energy | 0.02 | 50 | {b['status']} | {b['iterations']} | {b['min_clearance']:.3f} | – | "
                  f"{b['energy']:.4f} | {b['wall_time']:.0f} |")
        print(f"| end point > obstacle > energy | {o.get('energy_gain', 0.02)} | {o.get('extra', 100)} | {s['status']} | "
              f"{s['iterations']} | {s['min_clearance']:.3f} | {s['task_value']:.3g} | {s['energy']:.4f} | "
              f"{s['wall_time']:.0f} |")


def hover():
    """The hovercraft Monte Carlo table (``hovercraft_mc.json``)."""
    h = load("hovercraft_mc")
    print(f"\n### Hovercraft Monte Carlo (N = {h['N']}, T = {h['T']} s, dt = {h['dt']} s, batch wall "
          f"{h['wall_time']:.0f} s)\n")
    print("| mode | converged | median iterations | max iterations | median energy / energy of lam* |")
    print("|---|---|---|---|---|")
    for mode, r in h["modes"].items():
        print(f"| {mode} | {r['converged']}/{h['N']} | {fmt(r['iter_median'])} | {fmt(r['iter_max'])} | "
              f"{fmt(r['energy_ratio_median'], '.3f')} |")


def bases(name: str = "bases"):
    """The bases table (``bases.json``; ``bases_hard.json`` by :func:`bases_hard`)."""
    b = load(name)
    print(f"\n### Bases {name} (hovercraft, T = {b['T']} s, dt = {b['dt']} s, single-task gain {b['gain']}, target "
          f"amplitude x{b.get('amp', 1.0)})\n")
    print("| basis | size | d | converged | median iterations | max iterations | median contraction per iteration | "
          "wall [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for r in b["rows"]:
        print(f"| {r['basis']} | {r['size']} | {r['d']} | {r['converged']}/{r['N']} | {fmt(r['iter_median'])} | "
              f"{fmt(r['iter_max'])} | {fmt(r['rate_median'], '.3f')} | {r['wall_time']:.0f} |")


def bases_hard():
    bases("bases_hard")


def _gap_paper_rows():
    """The paper-case optimality-gap file with the fixed-thrust rows appended (the newer run first, then the
    variants only the first run has)."""
    p = load("optimality_gap_paper")
    new, old = load("optimality_gap_paper_fixed"), load("optimality_gap_paper_fixed_v1")
    fixed_rows = new["paper"] if new else []
    have = {r["variant"] for r in fixed_rows}
    fixed_rows += [r for r in (old["paper"] if old else []) if r["variant"] not in have]
    if fixed_rows:
        p = dict(p or dict(dt=(new or old)["dt"], paper=[]))
        p["paper"] = p["paper"] + fixed_rows
    return p


def gap():
    """The optimality-gap tables: the paper case, then the random problems (``optimality_gap*.json``)."""
    p = _gap_paper_rows()
    print(f"\n### Optimality gap, paper case (dt = {p['dt']} s)\n")
    print("| variant | IPOPT thrust | plan | task-priority energy | best IPOPT energy | gap | IPOPT starts succeeded | "
          "IPOPT wall (all starts) [s] | CasADi vs torch end point [m] |")
    print("|---|---|---|---|---|---|---|---|---|")
    rb = load("rudder_bound") or dict(rows=[])
    for r in p["paper"]:
        ok = sum(1 for x in r["ipopt_runs"] if x["success"])
        wt = sum(x["wall_time"] for x in r["ipopt_runs"])
        E_opt = r["ipopt_energy"]
        if r["mode"] is not None:
            plans = [(r["mode"], r["tp_energy"])]
        else:
            plans = [(q["stack"], q["energy"]) for q in rb["rows"] if q["variant"] == r["variant"]]
        for mode, E in plans:
            g = (E - E_opt) / E_opt if E_opt else None
            th = "free" if not r.get("fixed_thrust") else f"fixed {r['fixed_thrust']:.0f} N"
            if r["ipopt_best"]:
                th += f" (best {r['ipopt_best']['lam'][0]:.3g} N)"
            print(f"| {r['variant']} | {th} | {mode} | {E:.5f} | {fmt(E_opt, '.5f')} | "
                  f"{fmt(100 * g if g is not None else None, '.2f')} % | {ok}/{len(r['ipopt_runs'])} | {wt:.1f} | "
                  f"{r['discretisation_check']:.1e} |")
    R = load("optimality_gap")
    dt, T, R = R["dt"], R.get("random_T"), R["random"]
    gaps = np.array([r["gap"] for r in R if r["gap"] is not None])
    gfix = np.array([r["gap_fixed"] for r in R if r.get("gap_fixed") is not None])
    conv = sum(r["tp_status"] == "converged" for r in R)
    ip_ok = sum(r["ipopt_best"] is not None for r in R)
    ip_t = np.array([sum(x["wall_time"] for x in r["ipopt_runs"]) for r in R])
    ip_t1 = np.array([x["wall_time"] for r in R for x in r["ipopt_runs"] + r.get("ipopt_fixed_runs", [])])
    print(f"\n### Optimality gap, {len(R)} random reachable ship problems (T = {T} s, dt = {dt} s)\n")
    print(f"task priority converged: {conv}/{len(R)}; IPOPT feasible optimum found: {ip_ok}/{len(R)}; "
          f"task-priority batch wall time {R[0]['tp_wall_time_batch']:.1f} s for all {len(R)}.\n")
    print("| gap quantile | min | 10 % | median | 90 % | max | share with gap < 1 % |")
    print("|---|---|---|---|---|---|---|")
    for label, x in (("IPOPT thrust free", gaps), ("IPOPT thrust fixed to the plan's", gfix)):
        q = np.quantile(x, [0, 0.1, 0.5, 0.9, 1.0]) * 100
        print(f"| {label} | " + " | ".join(f"{v:.2f} %" for v in q) + f" | {100 * np.mean(x < 0.01):.0f} % |")
    print(f"\nIPOPT wall time per start: median {np.median(ip_t1):.2f} s, max {ip_t1.max():.2f} s; per problem (all "
          f"starts) median {np.median(ip_t):.2f} s.")


# --------------------------------------------------------------------------- run descriptions
def step_sizes():
    """The "Step sizes" paragraph: the son-nomoto baselines of the rudder-bound runs (``rudder_bound_*.json``)."""
    rb, dt = rows("rudder_bound"), load("rudder_bound")["dt"]
    sg, pr = rb[("son-nomoto", "single")], rb[("son-nomoto", "priority")]
    print("\n".join([
        f"**Step sizes.** Every ship experiment here uses the RK4 step `dt = {dt:g} s` ({T_PAPER / dt:.0f} steps per",
        "rollout) because the machine was overloaded. The baselines still match the dt = 2 s paper case "
        "(`docs/paper_reproduction.md`): at",
        f"dt = {dt:g} s the `son-nomoto` single / priority plans take {sg['iterations']} / {pr['iterations']} iterations "
        "and reach",
        f"max |δ| {sg['max_abs_rudder']:.4f} / {pr['max_abs_rudder']:.4f} and rudder energy {sg['energy']:.3f} / "
        f"{pr['energy']:.3f} (`rudder_bound_son-nomoto.json`). A check",
        "run at dt = 5 s agreed, but its output was not kept. The IPOPT comparison always uses the same `dt` as the",
        "plan it is compared with.",
    ]))


def rudder_intro_paragraph():
    """The paragraph before the rudder-bound table: the son-nomoto two-task plan's peak rudder."""
    rb = rows("rudder_bound")
    pr, paper = rb[("son-nomoto", "priority")], rb[("paper", "priority")]
    print(f"`son-nomoto`, the end point > energy plan already stays inside {paper['bound']:g} rad "
          f"(max |δ| {pr['max_abs_rudder']:.4f}), so")
    print("the 0.175 bound would never activate there; that variant uses 0.06 rad instead, to exercise\nthe task.")


def obstacle_intro_paragraph():
    """The run description before the ship obstacle table (``obstacle.json``)."""
    o = load("obstacle")
    eh = o["obstacle"]["error_history"]
    back = next(i for i, x in enumerate(eh) if i > 0 and x <= 1e-6)
    print("\n".join([
        f"**Ship (variant `{o['variant']}`, dt = {o['dt']:g} s).** The end point > energy route is the baseline. "
        + {1: "One", 2: "Two", 3: "Three"}.get(len(o["centers"]), str(len(o["centers"]))),
        f"discs of radius {o['radius']:g} m are placed *on that route* at t = 0.35 T and 0.7 T, so both block it",
        f"(minimum distance to the disc edge {m(o['baseline']['min_clearance'], '.0f')} m). The paper's start–target "
        "straight line is drawn for",
        "reference: the route is an S-curve that crosses it only once, so discs on the line itself would",
        f"hardly be in the way. Stack: end point > obstacle > energy, gains (0.08, {o['gain']:g}, 0.04),",
        f"clearance {o['clearance']:g} m, `extra_iterations = {o['extra']}`. The run is warm-started from the baseline "
        "plan, so",
        f"the end point is met at iteration 0 (‖e₁‖ = {e(eh[0])}), but the first obstacle update moves it",
        f"off (‖e₁‖ = {e(eh[1])} m at iteration 1); the primary task brings it back to ≤ 1e-6 at",
        f"iteration {back}, where the run ends (`experiments/results/obstacle.json`, `error_history`). A",
    ]))
    print("cold start from the paper's `lam0` was tried with 1000 iterations and not finished; there is\nno result file "
          "for it.")


def bases_intro():
    """The sentence under the moderate bases table: the contraction per iteration (``bases.json``)."""
    b = load("bases")
    rates = [r["rate_median"] for r in b["rows"] if r["rate_median"] is not None]
    n = {r["N"] for r in b["rows"]}
    rng = f"{min(rates):.3f}" if f"{min(rates):.3f}" == f"{max(rates):.3f}" else f"{min(rates):.3f}–{max(rates):.3f}"
    h = load("bases_hard") or {}
    every = all(r["converged"] == r["N"] for r in b["rows"])
    print(f"At gain {b['gain']:g} and moderate targets, the basis does not matter: "
          + ("every" if every else "nearly every") + " basis and size converges on\n"
          f"all {max(n)} targets at about the rate set by the gain, 1 − γ = {1 - b['gain']:g} (median contraction "
          f"{rng} per iteration; the end-point map is\n"
          f"nearly linear along the path). Making the problem harder, with {h.get('amp', 1.0):g}× the target amplitude and\n"
          f"a full Newton step (γ = {h.get('gain', 1.0):g}), separates them:")


NUMBERS = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten")


def gap_intro_paragraph():
    """The paragraph before the optimality-gap tables: IPOPT's free-thrust son-nomoto plan (``optimality_gap_paper.json``)."""
    sn = {r["variant"]: r for r in load("optimality_gap_paper")["paper"]}["son-nomoto"]
    th = sn["ipopt_best"]["lam"][0]
    times = dict(enumerate(NUMBERS)).get(round(th / 3e5), round(th / 3e5))
    print(f"optimisation. IPOPT exploits this. Its best son-nomoto plan uses {th / 1e6:.1f}e6 N, {times} times the\n"
          f"paper's thrust, to reach the target with a rudder energy of {sn['ipopt_energy']:.2f}. The Euclidean "
          "task-priority")
    print("plans never move thrust (§3). The fair comparison is therefore against IPOPT with thrust fixed\nat the plan's "
          "value, the problem the planner actually solves; both are reported.")


# --------------------------------------------------------------------------- the priority rule on two more systems
LABELS = {"hovercraft": "hovercraft, pose, energy on both controls",
          "hovercraft-position": "hovercraft, position, energy on τ_r only (τ_u held)",
          "unicycle": "unicycle, energy on both controls"}


def priority_systems():
    """The step rules in priority mode on the hovercraft and the unicycle (``priority_systems.json``, summarised by
    :func:`torchplan.studies.priority_systems.summary`)."""
    from torchplan.studies.priority_systems import summary

    from ._results import load_result

    data = load_result("priority_systems")
    print("| problems | step | converged | both levels (stationarity ≤ 1e-6, independent) | evaluations median / p90 "
          "| stationarity median / max | energy / energy of lam* median | held coefficients freed | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, c in data["cases"].items():
        for step, run in c["runs"].items():
            q = summary(run)
            ev = "–" if q["ev_median"] is None else f"{q['ev_median']:.0f} / {q['ev_p90']:.0f}"
            sm = "–" if q["stat_median"] is None else f"{q['stat_median']:.1e} / {q['stat_max']:.1e}"
            er = "–" if q["energy_ratio"] is None else f"{q['energy_ratio']:.3f}"
            fr = "–" if q["freed"] is None or not c.get("held") else f"{q['freed']}/{c['N']}"
            print(f"| {LABELS.get(name, name)}, {c['N']} | {step} | {q['converged']}/{c['N']} | {q['both']}/{c['N']} | "
                  f"{ev} | {sm} | {er} | {fr} | {q['wall']:.1f} |")
    print()
    cs = data["cases"]
    refused = [f"{r['output']} output with energy weights {tuple(r['sigma'])}" for r in data["refusals"] if r["refused"]]
    fails = []
    for name, c in cs.items():
        run = c["runs"]["priority"]
        for b, st in enumerate(run["status"]):
            if st != "converged":
                fails.append(f"{LABELS.get(name, name).split(',')[0]}{' (position)' if 'position' in name else ''} "
                             f"sample {b}: `{st}` after {run['evaluations'][b]} evaluations ({run['iterations'][b]} "
                             f"accepted), end-point error {run['endpoint_error'][b]:.1e}")
    print(f"Priority mode, gains {tuple(cs['hovercraft']['gains'])} (hovercraft) and {tuple(cs['unicycle']['gains'])} "
          f"(unicycle; the priority rule uses only whether the second gain is > 0), max_iter {data['max_iter']} "
          "(the priority rule: 300 evaluations); evaluations, stationarity and energy over the converged plans; the "
          "stationarity `||Z^T g|| / ||g_W||` is recomputed at every plan (null space of the end-point Jacobian over "
          "the weighted coefficients by SVD, `experiments/priority_systems.py`). "
          + (f"The priority rule refuses the {' and the '.join(refused)} (3 weighted coefficients, 3 rows). " if refused else "")
          + ("Its unconverged plans: " + "; ".join(fails) + ". " if fails else "")
          + "(`experiments/results/priority_systems.json`)")


BLOCKS = {"rudder": rudder, "obstacle": obstacle, "obstacle_hovercraft": obstacle_hovercraft, "metric": metric,
          "hovercraft": hover, "bases": bases, "bases_hard": bases_hard, "gap": gap, "step_sizes": step_sizes,
          "rudder_intro": rudder_intro_paragraph, "obstacle_intro": obstacle_intro_paragraph, "bases_intro": bases_intro,
          "gap_intro": gap_intro_paragraph, "priority_systems": priority_systems}

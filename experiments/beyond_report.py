"""Tables (markdown, stdout) and the rudder figure for docs/beyond_the_paper.md from results/*.json.

    PYTHONPATH=$PWD python experiments/beyond_report.py > /tmp/tables.md
"""
from __future__ import annotations


import numpy as np
import torch

import _common
from _common import pyplot, save_figure
from torchplan.ship.problem import PAPER, paper_problem


def load(name):
    """``results/<name>.json``; for rudder_bound and metric, the per-variant files merged."""
    if name in ("rudder_bound", "metric"):
        parts = [load1(f"{name}_{v}") for v in ("son-nomoto", "paper")]
        parts = [p for p in parts if p]
        if parts:
            out = dict(parts[0])
            out["rows"] = [r for p in parts for r in p["rows"]]
            return out
    return load1(name)


load1 = _common.load_result


def outside(variant, lam, bound, samples=6001):
    basis = paper_problem(variant).basis
    t = torch.linspace(0, PAPER["T"], samples, dtype=torch.float64)
    u = basis.controls(torch.tensor([lam], dtype=torch.float64), t)[0, :, 1]
    return float((u.abs() > bound).double().mean())


def fmt(x, spec=".4g"):
    if x is None:
        return "–"
    if isinstance(x, float):
        return format(x, spec)
    return str(x)


def rudder():
    rb = load("rudder_bound")
    if not rb:
        return
    print(f"\n### Rudder bound (dt = {rb.get('dt', 5.0)} s, bound gain {rb['bound_gain']})\n")
    print("| variant | bound [rad] | stack | status | iterations | first ||e1||<=1e-6 at | max abs delta [rad] | time outside bound | bound task K [rad^2 s] | rudder energy | thrust [N] | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rb["rows"]:
        print(f"| {r['variant']} | {r['bound']} | {r['stack']} | {r['status']} | {r['iterations']} | {fmt(r.get('first_converged_iteration'))} | "
              f"{r['max_abs_rudder']:.4f} | {100 * outside(r['variant'], r['lam'], r['bound']):.1f} % | {fmt(r.get('bound_value'), '.3g')} | "
              f"{r['energy']:.4f} | {r['thrust']:.1f} | {r['wall_time']:.0f} |")
    plt = pyplot()
    variants = sorted({r["variant"] for r in rb["rows"]})
    fig, axes = plt.subplots(1, len(variants), figsize=(5 * len(variants), 3.4), squeeze=False)
    t = torch.linspace(0, PAPER["T"], 1501, dtype=torch.float64)
    for ax, v in zip(axes[0], variants):
        basis = paper_problem(v).basis
        for r in rb["rows"]:
            if r["variant"] == v:
                u = basis.controls(torch.tensor([r["lam"]], dtype=torch.float64), t)[0, :, 1]
                ax.plot(t.numpy(), u.numpy(), label=r["stack"])
        bnd = [r["bound"] for r in rb["rows"] if r["variant"] == v][0]
        for s in (1, -1):
            ax.axhline(s * bnd, color="k", ls=":", lw=0.8)
        ax.set_title(f"variant {v}, bound {bnd} rad")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("delta [rad]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, "rudder_bound")


def metric():
    m, rb = load("metric"), load("rudder_bound")
    if not m:
        return
    print("\n### Metric W = gram(R, T), R = diag(1/(3e5 N)^2, 1/(0.175 rad)^2)\n")
    print("| variant | mode | metric | status | iterations | thrust [N] | thrust change [N] | max abs delta | rudder energy |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = []
    if rb:
        rows += [dict(r, mode=r["stack"], metric="Euclidean") for r in rb["rows"] if r["stack"] in ("single", "priority")]
    rows += m["rows"]
    rows.sort(key=lambda r: (r["variant"], r["mode"], r["metric"]))
    for r in rows:
        print(f"| {r['variant']} | {r['mode']} | {r['metric']} | {r['status']} | {r['iterations']} | {r['thrust']:.1f} | "
              f"{r['thrust'] - PAPER['lam0'][0]:+.1f} | {r['max_abs_rudder']:.4f} | {r['energy']:.4f} |")


def obstacle():
    for name in ("obstacle", "obstacle_straight"):
        o = load(name)
        if not o:
            continue
        print(f"\n### {name} (variant {o['variant']}, dt = {o['dt']} s, centres {[[round(c, 1) for c in cc] for cc in o['centers']]}, r = {o['radius']} m, clearance {o['clearance']} m)\n")
        print("| stack | status | iterations | min distance to obstacle edge [m] | obstacle task K [m^2 s] | rudder energy | max abs delta | thrust [N] |")
        print("|---|---|---|---|---|---|---|---|")
        b, s = o["baseline"], o["obstacle"]
        print(f"| end point > energy | converged | {b['iterations']} | {b['min_clearance']:.1f} | – | {b['energy']:.4f} | {b['max_abs_rudder']:.4f} | {b['thrust']:.1f} |")
        print(f"| end point > obstacle > energy | {s['status']} | {s['iterations']} | {s['min_clearance']:.1f} | {s['task_value']:.3g} | {s['energy']:.4f} | {s['max_abs_rudder']:.4f} | {s['thrust']:.1f} |")


def hover():
    h = load("hovercraft_mc")
    if not h:
        return
    print(f"\n### Hovercraft Monte Carlo (N = {h['N']}, T = {h['T']} s, dt = {h['dt']} s, batch wall {h['wall_time']:.0f} s)\n")
    print("| mode | converged | median iterations | max iterations | median energy / energy of lam* |")
    print("|---|---|---|---|---|")
    for mode, r in h["modes"].items():
        print(f"| {mode} | {r['converged']}/{h['N']} | {fmt(r['iter_median'])} | {fmt(r['iter_max'])} | {fmt(r['energy_ratio_median'], '.3f')} |")


def bases(name="bases"):
    b = load(name)
    if not b:
        return
    print(f"\n### Bases {name} (hovercraft, T = {b['T']} s, dt = {b['dt']} s, single-task gain {b['gain']}, target amplitude x{b.get('amp', 1.0)})\n")
    print("| basis | size | d | converged | median iterations | max iterations | median contraction per iteration | wall [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for r in b["rows"]:
        print(f"| {r['basis']} | {r['size']} | {r['d']} | {r['converged']}/{r['N']} | {fmt(r['iter_median'])} | {fmt(r['iter_max'])} | "
              f"{fmt(r['rate_median'], '.3f')} | {r['wall_time']:.0f} |")


def gap():
    p = load("optimality_gap_paper")
    new, old = load("optimality_gap_paper_fixed"), load("optimality_gap_paper_fixed_v1")
    fixed_rows = (new["paper"] if new else [])
    have = {r["variant"] for r in fixed_rows}
    fixed_rows += [r for r in (old["paper"] if old else []) if r["variant"] not in have]  # first run: lam0 + random starts
    if fixed_rows:
        p = dict(p or dict(dt=(new or old)["dt"], paper=[]))
        p["paper"] = p["paper"] + fixed_rows
    if p:
        print(f"\n### Optimality gap, paper case (dt = {p['dt']} s)\n")
        print("| variant | IPOPT thrust | plan | task-priority energy | best IPOPT energy | gap | IPOPT starts succeeded | IPOPT wall (all starts) [s] | CasADi vs torch end point [m] |")
        print("|---|---|---|---|---|---|---|---|---|")
        rb = load("rudder_bound") or dict(rows=[])
        for r in p["paper"]:
            ok = sum(1 for x in r["ipopt_runs"] if x["success"])
            wt = sum(x["wall_time"] for x in r["ipopt_runs"])
            Eopt = r["ipopt_energy"]
            if r["mode"] is not None:
                plans = [(r["mode"], r["tp_energy"])]
            else:
                plans = [(q["stack"], q["energy"]) for q in rb["rows"] if q["variant"] == r["variant"]]
            for mode, E in plans:
                g = (E - Eopt) / Eopt if Eopt else None
                th = "free" if not r.get("fixed_thrust") else f"fixed {r['fixed_thrust']:.0f} N"
                if r["ipopt_best"]:
                    th += f" (best {r['ipopt_best']['lam'][0]:.3g} N)"
                print(f"| {r['variant']} | {th} | {mode} | {E:.5f} | {fmt(Eopt, '.5f')} | "
                      f"{fmt(100 * g if g is not None else None, '.2f')} % | {ok}/{len(r['ipopt_runs'])} | {wt:.1f} | {r['discretisation_check']:.1e} |")
    g = load("optimality_gap")
    if g and g.get("random"):
        R = g["random"]
        gaps = np.array([r["gap"] for r in R if r["gap"] is not None])
        gfix = np.array([r["gap_fixed"] for r in R if r.get("gap_fixed") is not None])
        conv = sum(r["tp_status"] == "converged" for r in R)
        ip_ok = sum(r["ipopt_best"] is not None for r in R)
        ip_t = np.array([sum(x["wall_time"] for x in r["ipopt_runs"]) for r in R])
        ip_t1 = np.array([x["wall_time"] for r in R for x in r["ipopt_runs"] + r.get("ipopt_fixed_runs", [])])
        print(f"\n### Optimality gap, {len(R)} random reachable ship problems (T = {g.get('random_T')} s, dt = {g['dt']} s)\n")
        print(f"task priority converged: {conv}/{len(R)}; IPOPT feasible optimum found: {ip_ok}/{len(R)}; "
              f"task-priority batch wall time {R[0]['tp_wall_time_batch']:.1f} s for all {len(R)}.\n")
        if gaps.size:
            q = np.quantile(gaps, [0, 0.1, 0.5, 0.9, 1.0]) * 100
            print("| gap quantile | min | 10 % | median | 90 % | max | share with gap < 1 % |")
            print("|---|---|---|---|---|---|---|")
            print("| IPOPT thrust free | " + " | ".join(f"{x:.2f} %" for x in q) + f" | {100 * np.mean(gaps < 0.01):.0f} % |")
        if gfix.size:
            q = np.quantile(gfix, [0, 0.1, 0.5, 0.9, 1.0]) * 100
            print("| IPOPT thrust fixed to the plan's | " + " | ".join(f"{x:.2f} %" for x in q) + f" | {100 * np.mean(gfix < 0.01):.0f} % |")
        print(f"\nIPOPT wall time per start: median {np.median(ip_t1):.2f} s, max {ip_t1.max():.2f} s; per problem (all starts) median {np.median(ip_t):.2f} s.")


def obstacle_hovercraft():
    print("| stack | gamma_3 (energy) | extra iterations | status | iterations | min distance to disc edge [m] | obstacle task K [m^2 s] | energy | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k, name in enumerate(("obstacle_hovercraft", "obstacle_hovercraft_g3small")):
        o = load(name)
        if not o:
            continue
        b, s = o["baseline"], o["obstacle"]
        if k == 0:
            print(f"| end point > energy | 0.02 | 50 | {b['status']} | {b['iterations']} | {b['min_clearance']:.3f} | – | {b['energy']:.4f} | {b['wall_time']:.0f} |")
        print(f"| end point > obstacle > energy | {o.get('energy_gain', 0.02)} | {o.get('extra', 100)} | {s['status']} | {s['iterations']} | {s['min_clearance']:.3f} | {s['task_value']:.3g} | {s['energy']:.4f} | {s['wall_time']:.0f} |")


def bases_hard():
    bases("bases_hard")


# --------------------------------------------------------------------------- prose under the tables
def _e(v, spec=".1e"):
    """``v`` in ``spec`` with the exponent's leading zero dropped (7.8e-07 -> 7.8e-7)."""
    return format(v, spec).replace("e-0", "e-").replace("e+0", "e+")


def _m(v, spec) -> str:
    """``v`` in ``spec`` with a typographic minus sign."""
    return format(v, spec).replace("-", "−")


def obstacle_prose():
    """The first sentence under the ship obstacle table (``obstacle.json``)."""
    o = load("obstacle")
    if not o:
        return
    print(f"**Result: the ship cannot dodge with the paper's basis.** The route barely moves: the minimum\n"
          f"distance to the edge goes from {_m(o['baseline']['min_clearance'], '.1f')} m to {_m(o['obstacle']['min_clearance'], '.1f')} m, "
          f"and the penetration integral stays large.")


def obstacle_hovercraft_prose():
    """The paragraph under the hovercraft obstacle table (``obstacle_hovercraft*.json``)."""
    o, g = load("obstacle_hovercraft"), load("obstacle_hovercraft_g3small")
    if not o or not g:
        return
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
    if not h:
        return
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
    if not b:
        return
    by_d = {}
    for r in b["rows"]:
        by_d.setdefault(r["d"], []).append(r)
    name = {"fourier": "Fourier", "legendre": "Legendre", "piecewise": "piecewise"}
    parts = []
    for d in sorted(by_d):
        rows = by_d[d]
        fails = sum(r["N"] - r["converged"] for r in rows)
        short = ", ".join(f"{name.get(r['basis'], r['basis'])} {r['converged']}/{r['N']}" for r in rows if r["converged"] < r["N"])
        parts.append(f"{fails or 'none'} of {sum(r['N'] for r in rows)} at d = {d}" + (f" ({short})" if short else ""))
    statuses = sorted({st for r in b["rows"] for st in r["status"] if st != "converged"})
    print(f"Failures (status {', '.join(f'`{x}`' for x in statuses)}) become rarer with the size of the basis but do not "
          f"vanish:\n" + ", ".join(parts[:-1]) + f" and {parts[-1]}\n(`experiments/results/bases_hard.json`).")


def _rows(name) -> dict:
    """(variant, stack or mode) -> row of the merged ``rudder_bound`` / ``metric`` files."""
    return {(r["variant"], r.get("stack", r["mode"])): r for r in (load(name) or dict(rows=[]))["rows"]}


def _ipopt_fixed_paper():
    """The first fixed-thrust IPOPT run on the paper case, variant ``paper`` (``optimality_gap_paper_fixed_v1.json``):
    its best energy, the worse local minimum that another start reached, and the number of starts."""
    v1 = load("optimality_gap_paper_fixed_v1")
    r = next(r for r in v1["paper"] if r["variant"] == "paper")
    others = [x["energy"] for x in r["ipopt_runs"] if x["success"] and x["energy"] > r["ipopt_energy"] * (1 + 1e-9)]
    return r["ipopt_energy"], max(others), len(r["ipopt_runs"])


def rudder_prose():
    """The two variant bullets under the rudder-bound table (``rudder_bound_*.json``, ``metric_paper.json``,
    ``optimality_gap_paper_fixed_v1.json``)."""
    rb, me = _rows("rudder_bound"), _rows("metric")
    bound = next(k[1] for k in rb if k[1].startswith("end>bound>energy"))
    p, p0 = rb[("paper", bound)], rb[("paper", "priority")]
    sn, sn0 = rb[("son-nomoto", bound)], rb[("son-nomoto", "priority")]
    best, worse, starts = _ipopt_fixed_paper()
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
    rb, me = _rows("rudder_bound"), _rows("metric")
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


def _gap_numbers() -> dict:
    """The figures of the optimality-gap bullets, from the ``optimality_gap*.json`` files and the rudder-bound rows."""
    rb = _rows("rudder_bound")
    free = {r["variant"]: r for r in load("optimality_gap_paper")["paper"]}
    fixed = {(r["variant"], r["mode"]): r for r in load("optimality_gap_paper_fixed")["paper"]}
    best_p, worse_p, _ = _ipopt_fixed_paper()
    g = load("optimality_gap")
    R = g["random"]
    conv = [r for r in R if r["tp_status"] == "converged"]
    gf = np.array([r["gap_fixed"] for r in R if r.get("gap_fixed") is not None])
    gfree = np.array([r["gap"] for r in R if r["gap"] is not None])
    starts_random = [x["wall_time"] for r in R for x in r["ipopt_runs"] + r.get("ipopt_fixed_runs", [])]
    paper_files = [load("optimality_gap_paper"), load("optimality_gap_paper_fixed"), load("optimality_gap_paper_fixed_v1")]
    starts_paper = [x["wall_time"] for f in paper_files for r in f["paper"] for x in r["ipopt_runs"]]
    return dict(rb=rb, free=free, fixed=fixed, best_p=best_p, worse_p=worse_p, g=g, R=R, conv=conv, gf=gf, gfree=gfree,
                starts_random=starts_random, starts_paper=starts_paper, dt=load("optimality_gap_paper")["dt"])


def gap_prose():
    """The bullets under the optimality-gap tables."""
    n = _gap_numbers()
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
    steps_random, steps_paper = n["g"]["random_T"] / n["g"]["dt"], PAPER["T"] / n["dt"]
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
    rb, me = _rows("rudder_bound"), _rows("metric")
    bound = next(k[1] for k in rb if k[1].startswith("end>bound>energy"))
    p, p0, sn, sn0 = rb[("paper", bound)], rb[("paper", "priority")], rb[("son-nomoto", bound)], rb[("son-nomoto", "priority")]
    best, _, starts = _ipopt_fixed_paper()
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
    n = _gap_numbers()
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


def step_sizes():
    """The "Step sizes" paragraph: the son-nomoto baselines of the rudder-bound runs (``rudder_bound_*.json``)."""
    rb, dt = _rows("rudder_bound"), load("rudder_bound")["dt"]
    sg, pr = rb[("son-nomoto", "single")], rb[("son-nomoto", "priority")]
    print("\n".join([
        f"**Step sizes.** Every ship experiment here uses the RK4 step `dt = {dt:g} s` ({PAPER['T'] / dt:.0f} steps per",
        "rollout) because the machine was overloaded. The baselines still match the dt = 2 s paper case "
        "(`docs/paper_reproduction.md`): at",
        f"dt = {dt:g} s the `son-nomoto` single / priority plans take {sg['iterations']} / {pr['iterations']} iterations "
        "and reach",
        f"max |δ| {sg['max_abs_rudder']:.4f} / {pr['max_abs_rudder']:.4f} and rudder energy {sg['energy']:.3f} / "
        f"{pr['energy']:.3f} (`rudder_bound_son-nomoto.json`). A check",
        "run at dt = 5 s agreed, but its output was not kept. The IPOPT comparison always uses the same `dt` as the",
        "plan it is compared with.",
    ]))


def rudder_intro():
    """The sentence before the rudder-bound table: the son-nomoto two-task plan's peak rudder."""
    rb = _rows("rudder_bound")
    pr, paper = rb[("son-nomoto", "priority")], rb[("paper", "priority")]
    print(f"`son-nomoto`, the end point > energy plan already stays inside {paper['bound']:g} rad "
          f"(max |δ| {pr['max_abs_rudder']:.4f}), so")


def obstacle_intro():
    """The run description before the ship obstacle table (``obstacle.json``)."""
    o = load("obstacle")
    if not o:
        return
    eh = o["obstacle"]["error_history"]
    back = next(i for i, e in enumerate(eh) if i > 0 and e <= 1e-6)
    print("\n".join([
        f"**Ship (variant `{o['variant']}`, dt = {o['dt']:g} s).** The end point > energy route is the baseline. "
        + {1: "One", 2: "Two", 3: "Three"}.get(len(o["centers"]), str(len(o["centers"]))),
        f"discs of radius {o['radius']:g} m are placed *on that route* at t = 0.35 T and 0.7 T, so both block it",
        f"(minimum distance to the disc edge {_m(o['baseline']['min_clearance'], '.0f')} m). The paper's start–target "
        "straight line is drawn for",
        "reference: the route is an S-curve that crosses it only once, so discs on the line itself would",
        f"hardly be in the way. Stack: end point > obstacle > energy, gains (0.08, {o['gain']:g}, 0.04),",
        f"clearance {o['clearance']:g} m, `extra_iterations = {o['extra']}`. The run is warm-started from the baseline "
        "plan, so",
        f"the end point is met at iteration 0 (‖e₁‖ = {_e(eh[0])}), but the first obstacle update moves it",
        f"off (‖e₁‖ = {_e(eh[1])} m at iteration 1); the primary task brings it back to ≤ 1e-6 at",
        f"iteration {back}, where the run ends (`experiments/results/obstacle.json`, `error_history`). A",
    ]))


def bases_intro():
    """The sentence under the moderate bases table: the contraction per iteration (``bases.json``)."""
    b = load("bases")
    if not b:
        return
    rates = [r["rate_median"] for r in b["rows"] if r["rate_median"] is not None]
    n = {r["N"] for r in b["rows"]}
    rng = f"{min(rates):.3f}" if f"{min(rates):.3f}" == f"{max(rates):.3f}" else f"{min(rates):.3f}–{max(rates):.3f}"
    h = load("bases_hard") or {}
    every = all(r["converged"] == r["N"] for r in b["rows"])
    print("At gain " f"{b['gain']:g} and moderate targets, the basis does not matter: "
          + ("every" if every else "nearly every") + " basis and size converges on\n"
          f"all {max(n)} targets at about the rate set by the gain, 1 − γ = {1 - b['gain']:g} (median contraction "
          f"{rng} per iteration; the end-point map is\n"
          f"nearly linear along the path). Making the problem harder, with {h.get('amp', 1.0):g}× the target amplitude and\n"
          f"a full Newton step (γ = {h.get('gain', 1.0):g}), separates them:")


def gap_intro():
    """The sentence before the optimality-gap tables: IPOPT's free-thrust son-nomoto plan (``optimality_gap_paper.json``)."""
    free = {r["variant"]: r for r in load("optimality_gap_paper")["paper"]}
    sn = free["son-nomoto"]
    th = sn["ipopt_best"]["lam"][0]
    print(f"optimisation. IPOPT exploits this. Its best son-nomoto plan uses {th / 1e6:.1f}e6 N, "
          f"{dict(enumerate(('zero', 'one', 'two', 'three', 'four', 'five', 'six', 'seven', 'eight', 'nine', 'ten'))).get(round(th / 3e5), round(th / 3e5))} times the\n"
          f"paper's thrust, to reach the target with a rudder energy of {sn['ipopt_energy']:.2f}. The Euclidean "
          "task-priority")


def fill_doc(path=None):
    """Rewrite the generated blocks of ``docs/beyond_the_paper.md`` (``_common.DOC_BLOCKS``)."""
    _common.fill_docs("beyond_report", globals(), only=path)


def rudder_intro_paragraph():
    """``rudder_intro`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    rudder_intro()
    print('the 0.175 bound would never activate there; that variant uses 0.06 rad instead, to exercise\nthe task.')


def obstacle_intro_paragraph():
    """``obstacle_intro`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    obstacle_intro()
    print("cold start from the paper's `lam0` was tried with 1000 iterations and not finished; there is\nno result file for it.")


def gap_intro_paragraph():
    """``gap_intro`` and the rest of its paragraph (fixed text), so that the block is a whole paragraph."""
    gap_intro()
    print("plans never move thrust (§3). The fair comparison is therefore against IPOPT with thrust fixed\nat the plan's value, the problem the planner actually solves; both are reported.")


if __name__ == "__main__":
    import sys

    if len(sys.argv) >= 2 and sys.argv[1] == "--doc":
        fill_doc(sys.argv[2] if len(sys.argv) > 2 else None)
    else:
        for ref in _common.DOC_BLOCKS["docs/beyond_the_paper.md"].values():
            globals()[ref.split(".", 1)[1]]()

"""docs/sensitivity.md, "Warm starts from a dataset" (``experiments/amortized.py``,
``experiments/results/amortized.json``)."""
from __future__ import annotations

from ._results import load_result

DOC = "docs/sensitivity.md"


def _cell(s: dict) -> str:
    return f"{s['converged']} / {s['n']} | {s['median']:g} | {s['p90']:.3g}"


def amortized_table():
    """One row per variant, mode and start: converged, median and p90 evaluations, energy against the cold start."""
    r = load_result("amortized")
    v0 = next(iter(r["variants"].values()))
    print(f"{v0['n_data']:,} dataset problems and {v0['n_test']:,} held-out problems per variant, from the default "
          f"distribution with the default rule (seeds {v0['seed']} and {v0['test_seed']}); {r['cpu']}, one thread "
          "(`experiments/results/amortized.json`). Evaluations count the Newton steps and the planner's.")
    print()
    print("| variant | mode | start | converged | median evaluations | p90 | energy within 1 % of cold | "
          "energy at most 1 % above cold | thrust as cold |")
    print("|" + "---|" * 9)
    for v, st in r["variants"].items():
        for mode, rec in st["modes"].items():
            print(f"| {v} | {mode} | cold (`lam0`) | {_cell(rec['cold'])} | | | |")
            for k, w in rec["warm"].items():
                start = "nearest + sensitivity"
                if mode == "priority":
                    start += (f" + {w['newton']} Newton" if w["newton"] else "") + (
                        ", `hessian0`" if w["hessian0"] else ", energy's Hessian")
                energy = ("| | | |" if mode == "single" else
                          f"| {w['energy_within_1pct']} / {w['energy_compared']} | "
                          f"{w['energy_at_most_1pct_above']} / {w['energy_compared']} | "
                          f"{w['thrust_as_cold']} / {w['energy_compared']} |")
                print(f"| {v} | {mode} | {start} | {_cell(w)} {energy}")


def amortized_cost():
    """What the dataset and the lookup cost."""
    r = load_result("amortized")
    parts = []
    for v, st in r["variants"].items():
        for mode, rec in st["modes"].items():
            d = rec["dataset"]
            w = rec["warm"]["0"]
            parts.append(f"{v} {mode}: the dataset took {d['solve_seconds']:.0f} s of planner time "
                         f"({d['converged']:,} of {d['n']:,} converged) and {d['sensitivity_seconds']:.2g} s for the "
                         f"sensitivities; the lookup and prediction of the {w['n']:,} held-out problems took "
                         f"{w['lookup_and_newton_seconds']:.2f} s")
    print("Cost: " + "; ".join(parts) + " (`experiments/results/amortized.json`).")


def amortized_thrust():
    """Per variant, how many warm plans share their cold plan's thrust and their energy (no Newton step, the
    neighbour's Hessian as ``hessian0``)."""
    r = load_result("amortized")
    parts = []
    for v, st in r["variants"].items():
        w = st["modes"]["priority"]["warm"]["0"]
        parts.append(f"`{v}`: {w['thrust_as_cold']} of {w['energy_compared']} warm plans end at their cold plan's "
                     f"thrust and {w['energy_within_1pct']} are within 1 % of its energy")
    print("; ".join(parts) + " (`experiments/results/amortized.json`).")


def energy_selection():
    """The start of least predicted energy among the k nearest plans: evaluations, energies against the cold
    plans', thrusts."""
    r = load_result("amortized_energy")
    v0 = next(iter(r["variants"].values()))
    print(f"Priority mode, the datasets and held-out problems of the table above ({v0['n_data']:,} and "
          f"{v0['n_test']:,}); {r['cpu']}, one thread (`experiments/results/amortized_energy.json`). Thrusts: "
          "5, 50 and 95 % quantiles.")
    print()
    print("| variant | start | converged | median evaluations | p90 | energy within 1 % of cold | at most 1 % above | "
          "more than 1 % below | median energy ratio | thrust [kN] |")
    print("|" + "---|" * 10)
    for v, st in r["variants"].items():
        c = st["cold"]
        first = next(iter(st["k"].values()))
        tc = ", ".join(f"{t:.0f}" for t in first["thrust_cold_kN"])
        print(f"| {v} | cold (`lam0`) | {c['converged']} / {c['n']} | {c['median']:g} | {c['p90']:.3g} | | | | | {tc} |")
        for k, w in st["k"].items():
            name = "nearest + sensitivity" if k == "1" else f"least predicted energy of the {k} nearest"
            tw = ", ".join(f"{t:.0f}" for t in w["thrust_warm_kN"])
            n = w["energy_compared"]
            print(f"| {v} | {name} | {w['converged']} / {w['n']} | {w['median']:g} | {w['p90']:.3g} | "
                  f"{w['energy_within_1pct']} / {n} | {w['energy_at_most_1pct_above']} / {n} | "
                  f"{w['energy_more_than_1pct_below']} / {n} | {w['energy_ratio_median']:.3f} | {tw} |")
    print()
    parts = []
    for v, st in r["variants"].items():
        ks = list(st["k"])
        a, b = st["k"][ks[0]], st["k"][ks[-1]]
        parts.append(f"{v}: {b['energy_at_most_1pct_above']} of {b['energy_compared']} at most 1 % above the cold "
                     f"plan's energy with {ks[-1]} neighbours against {a['energy_at_most_1pct_above']} of "
                     f"{a['energy_compared']} from the nearest, but {b['energy_within_1pct']} within 1 % against "
                     f"{a['energy_within_1pct']}, at a median of {b['median']:g} evaluations against {a['median']:g}; "
                     f"median thrust {b['thrust_warm_kN'][1]:.0f} kN against the cold plans' "
                     f"{b['thrust_cold_kN'][1]:.0f}, 5 % quantile {b['thrust_warm_kN'][0]:.0f} against "
                     f"{b['thrust_cold_kN'][0]:.0f}")
    print("; ".join(parts) + ".")


def sensitivity_cost():
    """The backward pass's cost against one evaluation, both modes and both routes."""
    r = load_result("sensitivity_cost")
    p, s = r["priority"], r["single"]
    print(f"At B = {r['B']:,} (son-nomoto, one thread, {r['cpu']}), against one batched evaluation of the plans "
          f"on their own steps (a rollout with its Jacobian; priority mode {p['evaluation_own_steps_seconds']:.3f} s "
          f"for {p['valid']:,} plans with a sensitivity, {p['same_step']:,} of them at {p['step']:g} s; single mode "
          f"{s['evaluation_own_steps_seconds']:.3f} s for {s['valid']:,}):")
    print()
    print("| what | priority mode | single mode |")
    print("|---|---|---|")
    print(f"| backward pass, target only, `plan_vjp(res, g, start=False)` | {p['backward_target_ratio_own_steps']:.1f} "
          f"evaluations' time ({p['backward_target_evaluations_per_sample']} evaluation per sample) | "
          f"{s['backward_target_ratio_own_steps']:.2f} (the planner's own Jacobian) |")
    print(f"| backward pass with `x0`, `plan_vjp(res, g)`: reverse passes (the default) | "
          f"**{p['backward_x0_ratio_own_steps']:.1f}** ({p['backward_x0_reverse_per_sample']} reverse passes per "
          f"sample) | **{s['backward_x0_ratio_own_steps']:.2f}** ({s['backward_x0_reverse_per_sample']} reverse pass) |")
    print(f"| the same by differences (no reverse kernel) | {p['backward_x0_differences_ratio_own_steps']:.1f} "
          f"({p['backward_x0_differences_evaluations_per_sample']} evaluations per sample) | "
          f"{s['backward_x0_differences_ratio_own_steps']:.1f} "
          f"({s['backward_x0_differences_rollouts_per_sample']} state-only rollouts per sample) |")
    print(f"| the whole `S_x0`, `res.sensitivity(hessian=False)`: reverse passes | {p['whole_x0_ratio_own_steps']:.1f} "
          f"({p['whole_x0_reverse_per_sample']} passes per sample) | |")
    print(f"| the same by evaluations | {p['whole_x0_differences_ratio_own_steps']:.1f} "
          f"({p['whole_x0_differences_evaluations_per_sample']} per sample; `1 + 2n + q` = 14 without the pose "
          "symmetry) | |")
    print(f"| `res.sensitivity()`, with the whole Hessian: reverse passes | {p['sensitivity_ratio_own_steps']:.1f} "
          f"({p['sensitivity_reverse_per_sample']} passes per sample) | {s['sensitivity_ratio_own_steps']:.2f} "
          f"({s['sensitivity_reverse_per_sample']} pass) |")
    print(f"| the same by evaluations | {p['sensitivity_differences_ratio_own_steps']:.1f} "
          f"({p['sensitivity_differences_evaluations_per_sample']} per sample) | "
          f"{s['sensitivity_differences_ratio_own_steps']:.1f} ({s['sensitivity_differences_evaluations_per_sample']} "
          "per sample) |")
    print()
    print(f"Against the one evaluation at {p['step']:g} s (every plan on it), the priority mode's pass with `x0` "
          f"takes {p['backward_x0_ratio']:.2f} evaluations' time (the {p['valid'] - p['same_step']} plans at finer steps cost more than on it). "
          "One reverse pass with one cotangent costs "
          f"{p['reverse_pass_ratio']:.2f} of that evaluation, a state-only rollout {p['state_ratio']:.2f}.")
    print()
    print(f"Accuracy. Against the whole sensitivity `res.sensitivity()` (its default route: reverse passes, the whole "
          f"Hessian by central differences) contracted with the same random gradient `g`, priority mode's start "
          f"products differ by {p['backward_x0_median_rel_difference_x0']:.0e} (median) relative on the reverse route "
          f"({p['backward_x0_differences_median_rel_difference_x0']:.0e} on the difference route), and at most by "
          f"{p['backward_x0_max_scaled_difference_x0']:.0e} of `||S_x0|| ||g||` "
          f"({p['backward_x0_differences_max_scaled_difference_x0']:.0e}); a product that cancels to near zero "
          f"has a larger relative difference ({p['backward_x0_max_rel_difference_x0']:.0e} at most). The target's "
          f"products differ by {p['backward_target_max_scaled_difference_target']:.0e} of `||S_target|| ||g||` at "
          "most (the Hessian along `Z` alone). In single mode, against the exact products `-(dy/dx0)^T b` "
          "(`dy/dx0` by autograd through the eager rollout), the reverse route differs by "
          f"{s['backward_x0_max_rel_difference_x0_exact']:.0e} relative at most, the difference route by "
          f"{s['backward_x0_differences_max_rel_difference_x0_exact']:.0e}. The difference route's `dy/dx0` (central "
          "differences of end points) differs from autograd's, per start component, by at most "
          + ", ".join(f"{v:.0e}" for v in p["start_jacobian_differences_max_rel"])
          + " relative (median " + ", ".join(f"{v:.0e}" for v in p["start_jacobian_differences_median_rel"])
          + ") on the priority plans, and the two routes' whole sensitivities differ by at most "
          f"{p['sensitivity_max_rel_difference_between_routes_target']:.0e} (target) and "
          f"{p['sensitivity_max_rel_difference_between_routes_x0']:.0e} (start) relative in priority mode, "
          f"{s['sensitivity_max_rel_difference_between_routes_x0']:.0e} (start) in single mode: the central "
          "differences, which a product of them that cancels magnifies (`experiments/results/sensitivity_cost.json`).")


def learned_table():
    """The learned warm start (plain and Sobolev-trained MLP) against the nearest plan moved by its sensitivity."""
    r = load_result("amortized_learned")
    v0 = next(iter(r["variants"].values()))
    print(f"The datasets and held-out problems of the table above ({v0['n_data']:,} and {v0['n_test']:,}; "
          f"{', '.join(r['variants'])}), the MLP of `torchplan warmstart train` ({v0['epochs']} epochs, full batch); "
          f"{r['cpu']}, one thread, other jobs on the two cores (training times inflated) "
          "(`experiments/results/amortized_learned.json`).")
    print()
    print("| variant | mode | start | converged | median evaluations | p90 | the start's median miss [m] | "
          "validation loss (standardised) | training [s] |")
    print("|" + "---|" * 9)
    for v, st in r["variants"].items():
        for mode, rec in st["modes"].items():
            for key, w in rec.items():
                name = ("nearest + sensitivity" if key == "nearest_sensitivity" else
                        "MLP" if w["sobolev"] == 0 else f"MLP, Sobolev weight {w['sobolev']:g}")
                fit = ("| | |" if key == "nearest_sensitivity" else
                       f"| {w['val_loss']:.3g} | {w['train_seconds']:.0f} |")
                print(f"| {v} | {mode} | {name} | {w['converged']} / {w['n']} | {w['median']:g} | {w['p90']:.3g} | "
                      f"{w['miss_median']:.3g} {fit}")


def replanning_table():
    """Per variant: the replannings' evaluations (from the shifted previous plan and cold), convergence, final miss."""
    r = load_result("replanning")
    v0 = next(iter(r["variants"].values()))
    print(f"{v0['B']} disturbance realisations per variant (seed {v0['seed']}), a replanning every {v0['every']:g} s "
          f"up to {v0['until']:g} s, {v0['basis']}; disturbance standard deviations (n, e, phi, u, v, r) = "
          f"{tuple(v0['sigma'])}; {r['cpu']}, one thread (`experiments/results/replanning.json`).")
    print()
    print("| variant | replannings | converged | evaluations per replanning, median (max) | from `lam0`, median | "
          "shifted plan's miss, median [m] | final miss, replanned: max position [m], heading [rad] | "
          "open loop: median position [m] |")
    print("|" + "---|" * 8)
    for v, st in r["variants"].items():
        reps = st["replans"]
        conv = sum(p["converged"] for p in reps)
        med = sorted(p["evaluations"]["median"] for p in reps)[len(reps) // 2]
        mx = max(p["evaluations"]["max"] for p in reps)
        cold = sorted(p["cold"]["evaluations"]["median"] for p in reps)[len(reps) // 2]
        miss = sorted(p["shifted_miss"]["median"] for p in reps)[len(reps) // 2]
        f = st["final"]
        print(f"| {v} | {len(reps)} | {conv} / {len(reps) * st['B']} | {med:g} ({mx:g}) | {cold:g} | {miss:.3g} | "
              f"{f['replanned']['position_max']:.2g}, {f['replanned']['heading_max']:.2g} | "
              f"{f['open_loop']['position_median']:.3g} |")


def scaling_table():
    """Per variant and mode and dataset size: the first-order start's miss and the planner's evaluations from it."""
    r = load_result("amortized_scaling")
    v0 = next(iter(r["variants"].values()))
    print("The first `N` rows of one dataset per variant and mode (its size the largest `N`), the "
          f"{v0['n_test']:,} held-out problems of the table above (seeds {v0['seed']} and {v0['test_seed']}), the "
          f"nearest plan moved by its sensitivity (priority mode: with its Hessian as `hessian0`); {r['cpu']}, one "
          "thread (`experiments/results/amortized_scaling.json`).")
    print()
    print("| variant | mode | N | start's miss, median [m] | p90 [m] | converged | median evaluations | p90 | "
          "converged within the goal | energy within 1 % of cold |")
    print("|" + "---|" * 10)
    for v, st in r["variants"].items():
        for mode, rec in st["modes"].items():
            for n, w in rec["sizes"].items():
                energy = (f"{w['energy_within_1pct']} / {w['energy_compared']}" if "energy_within_1pct" in w else "")
                print(f"| {v} | {mode} | {int(n):,} | {w['miss_median']:.3g} | {w['miss_p90']:.3g} | "
                      f"{w['converged']} / {w['n']} | {w['median']:g} | {w['p90']:.3g} | "
                      f"{w['at_goal']} / {w['n']} within {rec['goal']} | {energy} |")
    print()
    cost = [f"{v} {mode}: {rec['dataset']['solve_seconds']:.0f} s of planner time and "
            f"{rec['dataset']['sensitivity_seconds']:.0f} s for the sensitivities of {rec['dataset']['n']:,} problems"
            for v, st in r["variants"].items() for mode, rec in st["modes"].items()]
    print("Cost of the largest datasets (one variant per core, the two run side by side): " + "; ".join(cost)
          + ".")


def scaling_median():
    """Per variant, the smallest dataset at which priority mode's median evaluations reach the goal."""
    r = load_result("amortized_scaling")
    parts = []
    for v, st in r["variants"].items():
        rec = st["modes"].get("priority")
        if rec is None:
            continue
        hit = [int(n) for n, w in rec["sizes"].items() if w["median"] <= rec["goal"]]
        parts.append(f"from `N` = {min(hit):,} on {v}" if hit
                     else f"at no size up to {max(map(int, rec['sizes'])):,} on {v}")
    goal = next(st["modes"]["priority"]["goal"] for st in r["variants"].values() if "priority" in st["modes"])
    print(f"In priority mode the median reaches {goal} evaluations " + " and ".join(parts)
          + " (`experiments/results/amortized_scaling.json`).")


def scaling_bound():
    """Per variant and mode: the contraction constant, the start miss the goal asks for, the fitted slope and the
    dataset size it extrapolates to."""
    r = load_result("amortized_scaling")
    parts = []
    for v, st in r["variants"].items():
        for mode, rec in st["modes"].items():
            c = rec["contraction"]
            size, n_max = c["size_for_goal"], max(int(n) for n in rec["sizes"])
            last = rec["sizes"][str(n_max)]["miss_median"]
            where = (f"the largest dataset's ({last:.2g} m at `N` = {n_max:,}) is within it"
                     if last <= c["miss_for_goal"] else f"it reaches that at `N` = {size:.2g}")
            parts.append(f"{v} {mode}: `c` = {c['median']:.2g} per metre (p10 {c['p10']:.2g}, p90 {c['p90']:.2g}, "
                         f"{c['samples']} steps), so {rec['goal']} evaluations ask for a start within "
                         f"{c['miss_for_goal']:.2g} m; the median miss falls as `N^{c['miss_slope']:.2f}`, and "
                         + where if size is not None else
                         f"{v} {mode}: `c` = {c['median']:.2g} per metre; no extrapolation")
            parts[-1] += (f"; of {c['history']} held-out problems re-solved from the largest dataset, "
                          f"{c['primary_met_at_goal']} meet `tol` at the end point by evaluation {rec['goal']} and "
                          f"{c['converged_at_goal']} converge at both levels by it" if mode == "priority" else "")
    print(".\n- ".join(["- " + parts[0]] + parts[1:]) + " (`experiments/results/amortized_scaling.json`).")


BLOCKS = {"energy_selection": energy_selection, "amortized_table": amortized_table, "amortized_cost": amortized_cost, "amortized_thrust": amortized_thrust,
          "scaling_table": scaling_table, "scaling_bound": scaling_bound, "scaling_median": scaling_median,
          "sensitivity_cost": sensitivity_cost,
          "replanning_table": replanning_table, "learned_table": learned_table}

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
                start = "nearest + sensitivity" + (f" + {k} Newton" if mode == "priority" else "")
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
            w = rec["warm"][min(rec["warm"], key=int)]
            parts.append(f"{v} {mode}: the dataset took {d['solve_seconds']:.0f} s of planner time "
                         f"({d['converged']:,} of {d['n']:,} converged) and {d['sensitivity_seconds']:.0f} s for the "
                         f"sensitivities; the lookup and prediction of the {w['n']:,} held-out problems took "
                         f"{w['lookup_and_newton_seconds']:.2f} s")
    print("Cost: " + "; ".join(parts) + " (`experiments/results/amortized.json`).")


def amortized_thrust():
    """Per variant, how many warm plans share their cold plan's thrust and their energy (no Newton step)."""
    r = load_result("amortized")
    parts = []
    for v, st in r["variants"].items():
        w = st["modes"]["priority"]["warm"]["0"]
        parts.append(f"`{v}`: {w['thrust_as_cold']} of {w['energy_compared']} warm plans end at their cold plan's "
                     f"thrust and {w['energy_within_1pct']} are within 1 % of its energy")
    print("; ".join(parts) + " (`experiments/results/amortized.json`).")


def sensitivity_cost():
    """The backward pass's cost against one evaluation."""
    r = load_result("sensitivity_cost")
    print(f"At B = {r['B']:,} (son-nomoto, priority mode, {r['valid']:,} plans with a sensitivity, one thread, "
          f"{r['cpu']}), `res.sensitivity()` (what the layer's backward pass computes) took "
          f"{r['sensitivity_seconds']:.2f} s against {r['evaluation_seconds']:.3f} s for one batched evaluation: "
          f"{r['ratio']:.1f} evaluations' time ({r['evaluations_per_sample']} evaluations per sample; "
          "`experiments/results/sensitivity_cost.json`).")


BLOCKS = {"amortized_table": amortized_table, "amortized_cost": amortized_cost, "amortized_thrust": amortized_thrust,
          "sensitivity_cost": sensitivity_cost}

"""docs/reliability.md, "A step that meets the tolerance": the automatic discretisation's Monte Carlo
studies, study speed and datasets (``experiments/discretisation.py``, ``experiments/discretisation_dataset.py``)."""
from __future__ import annotations

from ._results import load_result

DOC = "docs/reliability.md"


def _load(name: str = "discretisation_montecarlo") -> dict:
    return load_result(name)


def doc_table():
    """The Monte Carlo table of docs/reliability.md ("A step that meets the tolerance")."""
    r = _load()
    print(f"`torchplan montecarlo --n {r['n']} --mode both` with the defaults, each converged plan integrated again by "
          f"scipy's DOP853 at rtol = atol = {r.get('rtol', 1e-12):g} (`experiments/results/discretisation_montecarlo.json`; "
          f"{r['cpu']}, one thread):")
    print()
    print("| variant | mode | converged | `discretisation` | other | step median [s] | finest step [s] | "
          "estimate p99 [m] | continuous: within 1e-6 m | max continuous miss (DOP853) [m] |")
    print("|" + "---|" * 10)
    for variant, st in r["studies"].items():
        for mode, s in st["summary"].items():
            c, cc = s["status_counts"], st["continuous"][mode]
            other = s["n"] - s["converged"] - c.get("discretisation", 0)
            est = s.get("discretisation_error_converged") or {}
            p99 = est.get("0.99", est.get(0.99))
            radau = f" (+{cc['within_tol_radau']} by Radau)" if cc.get("within_tol_radau") else ""
            print(f"| {variant} | {mode} | {s['converged']} / {s['n']} | {c.get('discretisation', 0)} | {other} | "
                  f"{s['step_size_converged']['median']:.3g} | {s['step_size_converged']['min']:.3g} | "
                  f"{p99:.1e} | {cc['within_tol']} / {cc['checked']}{radau} | {cc['miss_max']:.2e} |")
    for variant, st in r["studies"].items():
        for mode, cc in st["continuous"].items():
            for m in cc["missing"]:
                print()
                print(f"{variant}, {mode}, problem {m['problem_id']}: DOP853 puts its end point {m['miss']:.2g} m from "
                      f"the target; scipy's implicit Radau (rtol {m['radau_rtol']:g}) puts it at {m['miss_radau']:.2g} m: "
                      "the two independent integrators disagree by more than the tolerance on this plan, so the "
                      "reference, not the plan, is in doubt there.")


def doc_speed():
    """The study-speed sentence of docs/reliability.md."""
    r = _load()["speed"]
    new, old = r["default"], r["rk4_2s_check_off"]
    print(f"Study speed (`torchplan montecarlo --n {new['n']} --mode priority --variant son-nomoto`, the same problems, "
          f"alternating runs, the minimum of {len(new['wall_times'])} each, one thread): the planner's time "
          f"(`solve_time_all_shards` of `summary.json`) was {new['solve_time_min']:.1f} s with the defaults "
          f"({new['converged']} converged) against {old['solve_time_min']:.1f} s for RK4 at 2 s with the check off "
          f"({old['converged']} converged, none of them checked): {r['ratio_solve_default_over_rk4']:.2f}x; the "
          f"whole command, start-up and files included, {new['wall_time_min']:.1f} s against "
          f"{old['wall_time_min']:.1f} s ({r['ratio_default_over_rk4']:.2f}x; "
          "`experiments/results/discretisation_montecarlo.json`).")


def doc_dataset():
    """The dataset and warm-start sentence of docs/reliability.md."""
    r = load_result("discretisation_dataset")
    d, w = r["datasets"], r["warmstart"]

    def ws(name):
        return w[name]

    print(f"Datasets (`torchplan dataset --n {r['n']} --mode priority --variant son-nomoto`): with the defaults "
          f"{d['default']['status_counts'].get('converged', 0)} of {d['default']['rows']} rows converged "
          f"({100 * d['default']['converged_fraction']:.1f} %), with RK4 at 2 s "
          f"{d['rk4_2s']['status_counts'].get('converged', 0)} ({100 * d['rk4_2s']['converged_fraction']:.1f} %; the "
          f"rest {', '.join(f'{k} {v}' for k, v in d['rk4_2s']['status_counts'].items() if k != 'converged')}). "
          f"The nearest-neighbour first-order warm start on {r['held_out']} held-out problems, from each dataset "
          f"with its own settings: {_ws_line(ws('default'))} (defaults) against {_ws_line(ws('rk4_2s'))} "
          f"(RK4 at 2 s; most of the others end `discretisation`); from the default `lam0`, "
          f"{ws('default')['starts']['default']['evaluations_converged']['median']:g} and "
          f"{ws('rk4_2s')['starts']['default']['evaluations_converged']['median']:g} (median) "
          "(`experiments/results/discretisation_dataset.json`).")


def _ws_line(rep: dict) -> str:
    warm = rep["starts"]["learned"]
    ev = warm["evaluations_converged"]
    return f"{warm['converged']} of {warm['n']} converged, median {ev['median']:g} evaluations (p90 {ev['p90']:.3g})"


BLOCKS = {"discretisation_table": doc_table, "discretisation_speed": doc_speed,
          "discretisation_dataset": doc_dataset}

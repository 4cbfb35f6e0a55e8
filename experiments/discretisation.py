"""The automatic discretisation measured: Monte Carlo studies with the defaults, judged on the continuous system.

Regenerates ``experiments/results/discretisation_montecarlo.json`` (``docs/reliability.md``, "A step that
meets the tolerance"):

1. ``torchplan montecarlo --n N`` with the defaults (``--integrator auto``), both modes, both ship variants;
   every converged plan integrated again by scipy's DOP853 at ``rtol = atol = 1e-13`` (:data:`RTOL`)
   (:func:`torchplan.studies.continuous.continuous_check`).
2. Study speed: the default priority study against the former default (RK4 at 2 s with the half-step check
   off, ``--discretisation-tol inf``), the same problems, alternating, one thread each.

Usage: ``python experiments/discretisation.py [--n 1000] [--out runs/discretisation]`` (resumable: the
studies keep their finished batches; the timing runs are redone).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

from torchplan.atomic import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "experiments" / "results" / "discretisation_montecarlo.json"
#: the tolerances of the independent integration (scipy's DOP853): at 1e-12 its own end points scattered by
#: up to 2.6e-6 m on 3 of the 1,992 converged paper-variant plans (not monotone in rtol: 1e-10, 1e-11, 1e-12,
#: 1e-13 gave 1.5e-6, 3.2e-7, 1.7e-6, 4.5e-7 m for one of them, whose miss a fixed-step dop853 at 0.25 s and
#: 0.125 s puts at 4.98e-7 and 4.99e-7 m); at 1e-13 they agree with those to ~3e-8 m
RTOL = 1e-13
ENV = dict(os.environ, OMP_NUM_THREADS="1", TORCHPLAN_KERNEL_THREADS="1", PYTHONPATH=str(ROOT))


def study(out: Path, *args) -> float:
    """Run one ``torchplan montecarlo``; returns its wall time [s]."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "torchplan", "montecarlo", "--no-plots", "--quiet", "--out", str(out), *args],
                   check=True, env=ENV, cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "runs" / "discretisation"))
    ap.add_argument("--rounds", type=int, default=3, help="alternating timing rounds of the priority study")
    ap.add_argument("--part", choices=["all", "studies", "speed", "confirm"], default="all",
                    help="run the studies, the timing, or both (a part run alone keeps the other's results in the "
                         "file); confirm: only the second opinion (scipy's Radau) on the rows that missed")
    args = ap.parse_args()
    out = Path(args.out)
    import pyarrow.parquet as pq

    from torchplan.ship.problem import ShipProblem
    from torchplan.studies.continuous import continuous_check

    common = ["--n", str(args.n), "--seed", str(args.seed)]
    res = dict(n=args.n, seed=args.seed, machine=platform.machine(), cpu=_cpu(), threads=1, rtol=RTOL, studies={},
               speed={})
    if args.part != "all" and RESULT.exists():
        old = json.loads(RESULT.read_text())
        res.update({k: old[k] for k in ("studies", "speed") if k in old and k != args.part})
    if args.part == "confirm":  # the rows that missed in DOP853, again by Radau (continuous_check does it too)
        from torchplan.studies.continuous import _second_opinion

        res = json.loads(RESULT.read_text())
        for variant, st in res["studies"].items():
            d = pq.read_table(out / f"default_{variant}" / "results.parquet").to_pydict()
            for mode, c in st["continuous"].items():
                for m in c["missing"]:
                    i = next(k for k in range(len(d["mode"])) if d["mode"][k] == mode and d["problem_id"][k] == m["problem_id"])
                    m.update(_second_opinion(d, i, lambda v, T: ShipProblem(variant=v, T=T), RTOL))
                c["within_tol_radau"] = sum(m["miss_radau"] <= 1e-6 for m in c["missing"])
        atomic_write_json(RESULT, res)
        print(f"wrote {RESULT}")
        return
    for variant in (("son-nomoto", "paper") if args.part != "speed" else ()):
        folder = out / f"default_{variant}"
        wall = study(folder, *common, "--variant", variant, "--mode", "both")
        summary = json.loads((folder / "summary.json").read_text())["modes"]
        table = pq.read_table(folder / "results.parquet")
        t0 = time.perf_counter()
        check = continuous_check(table, lambda v, T: ShipProblem(variant=v, T=T), tol=1e-6, rtol=RTOL, atol=RTOL,
                                 workers=2)
        res["studies"][variant] = dict(wall_time_first_run=wall, summary=summary, continuous=check,
                                       continuous_check_seconds=time.perf_counter() - t0)
        print(variant, {m: (s["converged"], s["n"], s["status_counts"]) for m, s in summary.items()},
              {m: (c["within_tol"], c["checked"], c["miss_max"]) for m, c in check.items()}, flush=True)
    runs = {"default": ["--mode", "priority"],
            "rk4_2s_check_off": ["--mode", "priority", "--integrator", "rk4", "--dt", "2", "--discretisation-tol", "inf"]}
    times, solve = {k: [] for k in runs}, {k: [] for k in runs}
    for r in range(args.rounds if args.part != "studies" else 0):
        for name, extra in (runs.items() if r % 2 == 0 else reversed(runs.items())):
            folder = out / f"speed_{name}"
            shutil.rmtree(folder, ignore_errors=True)
            times[name].append(study(folder, *common, "--variant", "son-nomoto", *extra))
            summary = json.loads((folder / "summary.json").read_text())
            solve[name].append(summary["config"]["solve_time_all_shards"])
            s = summary["modes"]["priority"]
            res["speed"].setdefault(name, {}).update(converged=s["converged"], n=s["n"],
                                                    status_counts=s["status_counts"])
            print(name, times[name][-1], s["status_counts"], flush=True)
    if args.part != "studies":
        for name in runs:
            res["speed"][name].update(wall_times=times[name], wall_time_min=min(times[name]), solve_times=solve[name],
                                      solve_time_min=min(solve[name]))
        sp = res["speed"]
        sp["ratio_default_over_rk4"] = sp["default"]["wall_time_min"] / sp["rk4_2s_check_off"]["wall_time_min"]
        sp["ratio_solve_default_over_rk4"] = sp["default"]["solve_time_min"] / sp["rk4_2s_check_off"]["solve_time_min"]
        sp["load_average_after"] = os.getloadavg()
    atomic_write_json(RESULT, res)
    print(f"wrote {RESULT}")


def _cpu() -> str:
    sys.path.insert(0, str(ROOT / "experiments"))
    from _common import cpu_model

    return cpu_model() or platform.processor()


if __name__ == "__main__":
    main()

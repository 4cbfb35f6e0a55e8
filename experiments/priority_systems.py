"""The step rules in priority mode (end point > control energy) on the hovercraft and the unicycle.

Regenerates ``experiments/results/priority_systems.json`` (``docs/beyond_the_paper.md``, section 4, the table of the
priority rule): ``step="priority"`` against ``"adaptive"`` and ``"fixed"`` on

* ``hovercraft``: the 64 problems of the hovercraft Monte Carlo
  (:func:`torchplan.studies.priority_systems.hovercraft_case`; Fourier basis with 1 harmonic, d = 6, T = 5 s, dt = 0.1 s, ``lam0 = 0``, gains (0.5, 0.02), energy weights (1, 1));
* ``hovercraft-position``: the same controls and starts with the ``"position"`` output (r = 2) and the energy on the
  yaw torque only (weights (0, 1)): the priority rule then *holds* the surge force's three coefficients;
* ``unicycle``: 64 reachable targets of the unicycle (:func:`torchplan.testing.problems.reachable_unicycle`, seed 7:
  d = 6, T = 1 s, dt = 0.05 s, ``lam0 = (0.5, 0, 0, 0.1, 0, 0)``), gains (0.3, 0.05), energy weights (1, 1).

Every plan is checked independently of the rules (:func:`torchplan.studies.priority_systems.run_case`: a fresh
rollout and the stationarity ``||Z^T g|| / ||g_W||``); the refusals of the priority rule are recorded too.  The table:
``python experiments/render_docs.py docs/beyond_the_paper.md``.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/priority_systems.py run [--cases hovercraft unicycle]
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import RESULTS, to_jsonable  # noqa: E402

import torchplan as tp  # noqa: E402
from torchplan.atomic import atomic_write_json  # noqa: E402
from torchplan.studies.priority_systems import (MAX_ITER, STAT_TOL, STEPS, hovercraft_case, refusals,  # noqa: E402
                                                run_case, summary)
from torchplan.testing.problems import UNICYCLE_LAM0, reachable_unicycle  # noqa: E402


def unicycle_case(N: int = 64, T: float = 1.0, dt: float = 0.05, seed: int = 7) -> dict:
    """Reachable unicycle problems (:func:`torchplan.testing.problems.reachable_unicycle`)."""
    integrator = tp.Integrator(step_size=dt)
    basis, x0, lam_star, target = reachable_unicycle(N, seed, T=T, integrator=integrator)
    lam0 = torch.tensor(UNICYCLE_LAM0, dtype=torch.float64).expand(N, -1).clone()
    return dict(system=tp.Unicycle(), basis=basis, integrator=integrator, T=T, x0=x0, target=target,
                lam_star=lam_star, lam0=lam0, gains=(0.3, 0.05), sigma=(1.0, 1.0))


CASES = {"hovercraft": lambda: hovercraft_case(),
         "hovercraft-position": lambda: hovercraft_case(output="position", sigma=(0.0, 1.0)),
         "unicycle": lambda: unicycle_case()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run", help="run the cases, write priority_systems.json")
    p.add_argument("--cases", nargs="+", choices=tuple(CASES), default=list(CASES))
    p.add_argument("--results", default=RESULTS, help="folder of the result file (default experiments/results)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = dict(steps=list(STEPS), max_iter=MAX_ITER, stationarity_tol=STAT_TOL, torch=torch.__version__, cases={},
               refusals=refusals())
    for name in args.cases:
        c = CASES[name]()
        held = int((c["basis"].gram(list(c["sigma"]), c["T"]).abs().sum(1) == 0).sum())
        case = out["cases"][name] = dict(N=int(c["x0"].shape[0]), T=c["T"], dt=c["integrator"].step_size,
                                         d=c["basis"].d, r=c["system"].r, gains=list(c["gains"]), sigma=list(c["sigma"]), held=held,
                                         runs={})
        for step in STEPS:
            case["runs"][step] = run_case(c, step)
            print(name, step, summary(case["runs"][step]), flush=True)
    atomic_write_json(Path(args.results) / "priority_systems.json", to_jsonable(out))


if __name__ == "__main__":
    main()

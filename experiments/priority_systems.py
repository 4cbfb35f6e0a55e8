"""The step rules in priority mode (end point > control energy) on the hovercraft and the unicycle.

``step="priority"`` (``torchplan/planner/rules/priority.py``) against ``"adaptive"`` and ``"fixed"`` on

* ``hovercraft``: the Monte Carlo of ``experiments/hovercraft.py mc`` (64 reachable targets
  ``y_d = h(x(T; x0, lam*))``, Fourier basis with 1 harmonic, d = 6, T = 5 s, dt = 0.1 s, from
  ``lam0 = 0`` and a moving start u = 0.5 m/s, gains (0.5, 0.02), energy weights (1, 1));
* ``hovercraft-position``: the same controls and starts with the ``"position"`` output (r = 2) and the
  energy on the yaw torque only (weights (0, 1)): the priority rule then *holds* the surge force's
  three coefficients (the energy does not weigh them) and frees them only when the held search is slow;
* ``unicycle``: 64 reachable targets of the unicycle (the generator of ``tests/helpers.py``,
  ``reachable_unicycle_problem``, seed 7: Fourier basis with 1 harmonic, d = 6, T = 1 s, dt = 0.05 s,
  ``lam0 = (0.5, 0, 0, 0.1, 0, 0)``), gains (0.3, 0.05), energy weights (1, 1).

Every plan is checked independently of the rules: the end-point error of a fresh rollout and the
first-order stationarity of the energy on the end-point manifold, ``||Z^T g|| / ||g_W||`` with ``Z`` an
orthonormal basis (SVD) of the null space of the end-point Jacobian over the coefficients the energy
weighs, the held ones fixed, and ``g = Q lam`` (``stationarity_of``).  "Both levels" means
``converged`` and that stationarity <= 1e-6.  The priority rule refuses a secondary that weighs no
more coefficients than the primary has rows (``refusals``: the pose output with the energy on one
control, 3 coefficients against 3 rows).

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/priority_systems.py run    # results/priority_systems.json
    PYTHONPATH=$PWD python experiments/priority_systems.py --doc                    # docs/beyond_the_paper.md blocks
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

import _common
from _common import load_result, setup, write_json
from _hovercraft import hovercraft_mc_problems
import torchplan as tp
from torchplan.testing.problems import UNICYCLE_LAM0, reachable_unicycle
from torchplan.studies.summary import percentile

F64 = torch.float64
STEPS = ("priority", "adaptive", "fixed")
STAT_TOL = 1e-6
MAX_ITER = 300


def hovercraft_case(output="pose", sigma=(1.0, 1.0), N=64, T=5.0, dt=0.1):
    """The problems of ``experiments/hovercraft.py mc`` (same seed, scales and start)."""
    hc, basis, integ, x0, lam_star, y = hovercraft_mc_problems(N, T, dt, output=output)
    return dict(system=hc, basis=basis, integrator=integ, T=T, x0=x0, target=y, lam_star=lam_star,
                lam0=torch.zeros(N, basis.d, dtype=F64), gains=(0.5, 0.02), sigma=sigma)


def unicycle_case(N=64, T=1.0, dt=0.05, seed=7):
    """Reachable unicycle problems (:func:`torchplan.testing.problems.reachable_unicycle`)."""
    integ = tp.Integrator(step_size=dt)
    basis, x0, lam_star, target = reachable_unicycle(N, seed, T=T, integrator=integ)
    lam0 = torch.tensor(UNICYCLE_LAM0, dtype=F64).expand(N, -1).clone()
    return dict(system=tp.Unicycle(), basis=basis, integrator=integ, T=T, x0=x0, target=target, lam_star=lam_star,
                lam0=lam0, gains=(0.3, 0.05), sigma=(1.0, 1.0))


CASES = {"hovercraft": lambda: hovercraft_case(),
         "hovercraft-position": lambda: hovercraft_case(output="position", sigma=(0.0, 1.0)),
         "unicycle": lambda: unicycle_case()}


def stationarity_of(system, basis, x0, lam, T, integrator, Q, weighted):
    """``||Z^T g|| / ||g_W||`` per sample: ``Z`` the null space of ``J1[:, W]`` (SVD, rank from the singular values),
    ``g = (Q lam)_W``; the coefficients outside ``W`` (held by the priority rule) stay fixed."""
    ep = tp.endpoint_jacobian(system, basis, x0, lam, T, integrator=integrator)
    J = ep.J[:, :, weighted]
    g = (lam @ Q)[:, weighted]
    U, S, Vh = torch.linalg.svd(J, full_matrices=True)
    rank = (S > 1e-10 * S[:, :1]).sum(1)
    out = torch.empty(lam.shape[0], dtype=lam.dtype)
    for b in range(lam.shape[0]):
        Z = Vh[b, int(rank[b]):, :].T
        out[b] = (Z.T @ g[b]).norm() / g[b].norm().clamp_min(1e-300)
    return out


def run_case(name, step):
    c = CASES[name]()
    system, basis, T, integ = c["system"], c["basis"], c["T"], c["integrator"]
    energy = tp.ControlEnergyTask(list(c["sigma"]))
    Q = basis.gram(list(c["sigma"]), T)
    weighted = Q.abs().sum(1) > 0
    t0 = time.perf_counter()
    res = tp.plan(system, basis, [tp.EndpointTask(c["target"]), energy], c["x0"], c["lam0"], T, gains=c["gains"],
                  step=step, max_iter=MAX_ITER, integrator=integ, discretisation_tol=float("inf"))
    wall = time.perf_counter() - t0
    y = tp.endpoint_map(system, basis, c["x0"], res.lam, T, integrator=integ)
    err = (y - c["target"]).norm(dim=1)
    stat = stationarity_of(system, basis, c["x0"], res.lam, T, integ, Q, weighted)
    E = 0.5 * ((res.lam @ Q) * res.lam).sum(1)
    E_star = 0.5 * ((c["lam_star"] @ Q) * c["lam_star"]).sum(1)
    info = {k: res.info[k] for k in ("stationarity", "freed", "held_drift") if isinstance(res.info.get(k), torch.Tensor)}
    return dict(step=step, wall_time=wall, status=res.status_labels(), iterations=res.iterations,
                evaluations=res.evaluations, endpoint_error=err, stationarity=stat, energy=E, energy_star=E_star,
                held=int((~weighted).sum()), lam=res.lam, rule_info=info)


def refusals():
    """What the priority rule refuses: a secondary that weighs no more coefficients than the primary has rows."""
    out = []
    for output, sigma in (("pose", (1.0, 0.0)), ("pose", (0.0, 1.0)), ("position", (0.0, 1.0))):
        c = hovercraft_case(output=output, sigma=sigma, N=2)
        try:
            res = tp.plan(c["system"], c["basis"], [tp.EndpointTask(c["target"]), tp.ControlEnergyTask(list(sigma))],
                          c["x0"], c["lam0"], c["T"], gains=c["gains"], step="priority", max_iter=5,
                          integrator=c["integrator"], discretisation_tol=float("inf"))
            out.append(dict(output=output, sigma=list(sigma), refused=False, statuses=res.status_labels()))
        except ValueError as exc:
            out.append(dict(output=output, sigma=list(sigma), refused=True, error=str(exc)))
    return out


def cmd_run(args):
    setup()
    out = dict(steps=list(STEPS), max_iter=MAX_ITER, stationarity_tol=STAT_TOL, torch=torch.__version__, cases={},
               refusals=refusals())
    for name in args.cases:
        c = CASES[name]()
        held = int((c["basis"].gram(list(c["sigma"]), c["T"]).abs().sum(1) == 0).sum())
        out["cases"][name] = dict(N=int(c["x0"].shape[0]), T=c["T"], dt=c["integrator"].step_size, d=c["basis"].d,
                                  r=c["system"].r, gains=list(c["gains"]), sigma=list(c["sigma"]), held=held, runs={})
        for step in STEPS:
            r = run_case(name, step)
            out["cases"][name]["runs"][step] = r
            print(name, step, summary(r, out["cases"][name]["N"]), flush=True)
    write_json("priority_systems", out)


def summary(run, N) -> dict:
    """Counts and medians of one run (``run_case``'s dict, tensors or lists)."""
    st = list(run["status"])
    conv = np.array([s == "converged" for s in st])
    stat = np.asarray(run["stationarity"], dtype=float)
    both = conv & (stat <= STAT_TOL)
    ev = np.asarray(run["evaluations"], dtype=float)
    E, Es = np.asarray(run["energy"], dtype=float), np.asarray(run["energy_star"], dtype=float)
    freed = run.get("rule_info", {}).get("freed")
    return dict(N=N, converged=int(conv.sum()), both=int(both.sum()),
                freed=None if freed is None else int(np.asarray(freed, dtype=bool).sum()),
                statuses={s: st.count(s) for s in sorted(set(st))},
                ev_median=percentile(ev[conv], 50), ev_p90=percentile(ev[conv], 90),
                stat_median=percentile(stat[conv], 50), stat_max=float(stat[conv].max()) if conv.any() else None,
                energy_ratio=percentile((E / Es)[conv], 50), wall=run["wall_time"])


LABELS = {"hovercraft": "hovercraft, pose, energy on both controls",
          "hovercraft-position": "hovercraft, position, energy on τ_r only (τ_u held)",
          "unicycle": "unicycle, energy on both controls"}


def doc_priority_systems():
    """The step rules in priority mode on the hovercraft and the unicycle (``priority_systems.json``)."""
    data = load_result("priority_systems")
    if not data:
        return
    print("| problems | step | converged | both levels (stationarity ≤ 1e-6, independent) | evaluations median / p90 "
          "| stationarity median / max | energy / energy of lam* median | held coefficients freed | wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, c in data["cases"].items():
        for step, run in c["runs"].items():
            q = summary(run, c["N"])
            ev = "–" if q["ev_median"] is None else f"{q['ev_median']:.0f} / {q['ev_p90']:.0f}"
            sm = "–" if q["stat_median"] is None else f"{q['stat_median']:.1e} / {q['stat_max']:.1e}"
            er = "–" if q["energy_ratio"] is None else f"{q['energy_ratio']:.3f}"
            fr = "–" if q["freed"] is None or not c.get("held") else f"{q['freed']}/{c['N']}"
            print(f"| {LABELS.get(name, name)}, {c['N']} | {step} | {q['converged']}/{c['N']} | {q['both']}/{c['N']} | {ev} | "
                  f"{sm} | {er} | {fr} | {q['wall']:.1f} |")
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


def fill_doc():
    return _common.fill_docs("priority_systems", globals())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--doc", action="store_true", help="rewrite the generated blocks of docs/beyond_the_paper.md")
    sub = ap.add_subparsers(dest="cmd")
    p = sub.add_parser("run")
    p.add_argument("--cases", nargs="+", choices=tuple(CASES), default=list(CASES))
    args = ap.parse_args(argv)
    if args.doc:
        print(fill_doc())
    elif args.cmd == "run":
        cmd_run(args)
    else:
        ap.error("give run or --doc")


if __name__ == "__main__":
    main()

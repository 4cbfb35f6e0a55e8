"""Warm starts compared on held-out problems: the paper's lam0, the MLP, k nearest neighbours, the nearest solution.

Training data: ``torchplan dataset`` of ``--n-train`` problems of the Monte Carlo distribution
(``SamplerConfig()`` defaults, seed 1), both modes, solved with each step rule, written to
``--out/train_<rule>_<variant>`` (resumable, checked with ``verify``); with ``--train-step same``
(default) a cell of the fixed rule looks up solutions of the fixed rule and a cell of the
adaptive rule those of the adaptive rule (``--train-step adaptive``: adaptive-rule solutions
for every cell, result ``warmstart_compare_adaptive_data.json``).  Held-out: ``--n-test``
problems of the same distribution with seed 12345 (ids 0 .. n-1; the default seed of
``torchplan warmstart eval``).  Same ``dt`` (default 5 s) for training and evaluation.

Starts (``torchplan.studies.warmstart``), each built from the converged rows of the mode being
solved:

- ``lam0``: the paper's ``(300000, 0, 0.1, 0, 0)``;
- ``mlp``: :class:`WarmStartMLP` (2 x 64 tanh, 2000 epochs of full-batch Adam);
- ``knn``: :class:`NearestNeighbourWarmStart` with ``k = 8`` (inverse-distance weights);
- ``nearest``: the same with ``k = 1``;
- ``nearest_first_order``: ``k = 1`` plus the column-scaled Gauss-Newton correction from the
  neighbour's end-point Jacobian (computed once per dataset row).

For each variant, step rule (fixed, adaptive) and mode (single, priority) all five starts of all
held-out problems are solved in ONE planner batch (``compare_starts``).  Reported per start:
success with a 95 % Wilson interval, evaluations median / p90 over the converged problems, and
against ``lam0`` on the same problems: the success difference with Newcombe's paired score
interval and the per-problem relative evaluation saving ``1 - ev / ev_lam0`` (median over the
problems converged from both).  Also the end-point error ``||e1||`` of each start before the
first update (the fixed rule needs about ``log(||e1(lam0)|| / tol) / 0.083`` iterations).

Result: ``experiments/results/warmstart_compare.json`` (+ ``warmstart_compare_rows.parquet``,
one row per problem, start and cell), figure ``docs/figures/warmstart_compare.png``.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/warmstart_compare.py            # everything
    PYTHONPATH=$PWD python experiments/warmstart_compare.py --table                      # markdown of the result
    PYTHONPATH=$PWD python experiments/warmstart_compare.py --doc                        # docs/montecarlo.md's blocks
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from _common import RESULTS, pyplot, save_figure, setup, write_json
from torchplan.ship.batch import SolveConfig
from torchplan.studies import dataset as ds
from torchplan.studies.sampling import SamplerConfig, sample_problems
from torchplan.studies.summary import percentile
from torchplan.studies.warmstart import NearestNeighbourWarmStart, compare_starts, train, training_data

TRAIN_SEED, TEST_SEED = 1, 12345
STARTS = ("lam0", "mlp", "knn", "nearest", "nearest_first_order")
NAME = "warmstart_compare"


def initial_errors(starts: dict, problems, solver) -> dict:
    """``{start: ||e1(lam0)|| (N,)}``: the end-point error of each guess before the first update."""
    from torchplan.jacobian import endpoint_map
    from torchplan.ship.problem import ShipProblem

    out = {}
    for name, lam0 in starts.items():
        err = np.empty(len(problems))
        for T in sorted(set(problems.T.tolist())):
            sel = problems.T == T
            prob = ShipProblem(variant=solver.variant, T=float(T))
            y = endpoint_map(prob.system, prob.basis, torch.as_tensor(problems.x0[sel]), torch.as_tensor(lam0[sel]),
                             float(T), integrator=solver.integrator())
            err[sel] = (y - torch.as_tensor(problems.target[sel])).norm(dim=1).numpy()
        out[name] = err
    return out




def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    ap.add_argument("--n-train", type=int, default=4000)
    ap.add_argument("--n-test", type=int, default=1000)
    ap.add_argument("--dt", type=float, default=5.0)
    ap.add_argument("--max-iter", type=int, default=500)
    ap.add_argument("--k", type=int, default=8, help="neighbours of the knn start")
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--out", default="runs/warmstart", help="folder of the training datasets")
    ap.add_argument("--train-step", choices=["same", "adaptive", "fixed"], default="same",
                    help="step rule of the training solves: same (each cell looks up solutions of its own rule) "
                         "or one rule for every cell")
    ap.add_argument("--name", default=None, help=f"result name (default: {NAME}, {NAME}_<rule>_data for one rule)")
    ap.add_argument("--table", action="store_true", help="print the markdown tables of the result file and exit")
    ap.add_argument("--compact", action="store_true", help="with --table: one row per cell, one column per start")
    ap.add_argument("--plot-only", action="store_true", help="redraw the figure from the result file and exit")
    args = ap.parse_args()
    args.name = args.name or (NAME if args.train_step == "same" else f"{NAME}_{args.train_step}_data")
    path = os.path.join(RESULTS, args.name + ".json")
    if args.table:
        print((compact if args.compact else markdown)(json.load(open(path))))
        return
    if args.plot_only:
        plot(json.load(open(path)), args.name)
        return
    setup(1)
    import pyarrow as pa
    import pyarrow.parquet as pq

    test = sample_problems(SamplerConfig(), TEST_SEED, np.arange(args.n_test))
    config = dict(n_train=args.n_train, train_seed=TRAIN_SEED, n_test=args.n_test, test_seed=TEST_SEED,
                  sampler="SamplerConfig() defaults", dt=args.dt, max_iter=args.max_iter, tol=1e-6, k=args.k,
                  mlp=dict(hidden=64, layers=2, epochs=args.epochs, lr=3e-3, val_fraction=0.1, seed=0),
                  training_solver="both modes; step rule: see train_step", backend="auto (compile=True): kernel", threads=1)
    config["train_step"] = args.train_step
    cells, rows = [], []
    for variant in args.variants:
        tables, solvers, build_s = {}, {}, {}
        for data_step in (("fixed", "adaptive") if args.train_step == "same" else (args.train_step,)):
            solvers[data_step] = SolveConfig(variant=variant, modes=("single", "priority"), step=data_step, dt=args.dt,
                                             max_iter=args.max_iter, compile=True)
            spec = ds.DatasetSpec(sampler=SamplerConfig(), solver=solvers[data_step], seed=TRAIN_SEED, n=args.n_train,
                                  shard_size=1000)
            folder = os.path.join(args.out, f"train_{data_step}_{variant}")
            t0 = time.perf_counter()
            ds.build(spec, folder, progress=False)
            bad = ds.verify(folder)
            if bad:
                raise SystemExit(f"{folder}: {bad}")
            tables[data_step] = ds.read_dataset(folder)
            build_s[data_step] = time.perf_counter() - t0
        for mode in ("single", "priority"):
            for step in ("fixed", "adaptive"):
                data_step = step if args.train_step == "same" else args.train_step
                table, train_solver = tables[data_step], solvers[data_step]
                z, lam = training_data(table, mode=mode)
                t0 = time.perf_counter()
                fit = train(z, lam, epochs=args.epochs, seed=0)
                mlp_s = time.perf_counter() - t0
                t0 = time.perf_counter()
                lookups = dict(knn=NearestNeighbourWarmStart.from_table(table, mode=mode, k=args.k),
                               nearest=NearestNeighbourWarmStart.from_table(table, mode=mode, k=1),
                               nearest_first_order=NearestNeighbourWarmStart.from_table(
                                   table, mode=mode, k=1, first_order=True, solver=train_solver))
                lookup_s = time.perf_counter() - t0
                starts = dict(lam0=test.lam0, mlp=fit.model.predict(test.x0, test.target, test.T),
                              **{n: m.predict(test.x0, test.target, test.T) for n, m in lookups.items()})
                e0 = initial_errors(starts, test, train_solver)
                solver = SolveConfig(variant=variant, modes=(mode,), step=step, dt=args.dt, max_iter=args.max_iter,
                                     compile=True)
                rep = compare_starts(starts, test, solver, mode=mode, seed=TEST_SEED, reference="lam0")
                t = rep.pop("table")
                d = t.to_pydict()
                cell = dict(variant=variant, mode=mode, step=step, training_data_step=data_step, n_train_rows=len(z),
                            wall_s=rep["wall_time"], dataset_build_s=build_s[data_step], mlp_train_s=mlp_s,
                            lookup_build_s=lookup_s,
                            mlp_loss=dict(train=fit.loss[-1], validation=fit.val_loss[-1], n_train=fit.n_train,
                                          n_val=fit.n_val),
                            backend=sorted(set(d["backend"])), starts={}, paired=rep["paired"])
                for name in starts:
                    s = rep["starts"][name]
                    cell["starts"][name] = dict(
                        n=s["n"], converged=s["converged"], success_rate=s["success_rate"],
                        wilson95=s["success_rate_wilson95"], status_counts=s["status_counts"],
                        evaluations=s["evaluations_converged"], iterations=s["iterations_converged"],
                        initial_error=dict(median=percentile(e0[name], 50), p10=percentile(e0[name], 10), p90=percentile(e0[name], 90)))
                cells.append(cell)
                rows.append(pa.table(dict(variant=[variant] * t.num_rows, step=[step] * t.num_rows,
                                          mode=d["mode"], start=d["start"], problem_id=d["problem_id"],
                                          status=d["status"], iterations=d["iterations"],
                                          evaluations=d["evaluations"], energy=d["energy"])))
                a = cell["starts"]
                print(f"{variant:10s} {mode:8s} {step:8s} (data: {data_step}) {rep['wall_time']:6.1f} s | "
                      + " | ".join(f"{n} {a[n]['converged']} ev {a[n]['evaluations'].get('median')}" for n in starts),
                      flush=True)
                write_json(args.name, dict(config=config, cells=cells, best=pick_best(cells)))
    pq.write_table(pa.concat_tables(rows), os.path.join(RESULTS, args.name + "_rows.parquet"), compression="zstd")
    plot(json.load(open(path)), args.name)


def pick_best(cells) -> dict:
    """Per (variant, step, mode): the warm start with the highest success; ties (success within one
    problem) go to the lower median of evaluations."""
    best = {}
    for c in cells:
        cand = [(n, s) for n, s in c["starts"].items() if n != "lam0"]
        top = max(s["converged"] for _, s in cand)
        tied = [(n, s) for n, s in cand if s["converged"] >= top - 1]
        name = min(tied, key=lambda ns: (ns[1]["evaluations"].get("median", np.inf), -ns[1]["converged"]))[0]
        best[f"{c['variant']}/{c['step']}/{c['mode']}"] = name
    return best


def markdown(res) -> str:
    lines = ["| variant | step | data | mode | start | converged | 95 % Wilson | evaluations median / p90 | "
             "success - lam0 [95 % Newcombe paired] | evaluations saved vs lam0, median (both converged) | "
             "initial ‖e1‖ median [m] |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in res["cells"]:
        for name, s in c["starts"].items():
            lo, hi = s["wilson95"]
            ev = s["evaluations"]
            p = c["paired"].get(name)
            diff = (f"{100 * p['success_difference']['difference']:+.1f} pp [{100 * p['success_difference']['low']:+.1f}, "
                    f"{100 * p['success_difference']['high']:+.1f}]" if p else "-")
            saved = f"{100 * p['evaluations_saved']['median_relative']:.0f} % (n = {p['both_converged']})" if p else "-"
            data = c.get("training_data_step", res["config"].get("train_step", "adaptive"))
            lines.append(f"| {c['variant']} | {c['step']} | {data} | {c['mode']} | {name} | {s['converged']}/{s['n']} | "
                         f"{100 * lo:.1f}-{100 * hi:.1f} % | {ev.get('median', float('nan')):.0f} / "
                         f"{ev.get('p90', float('nan')):.0f} | {diff} | {saved} | {s['initial_error']['median']:.3g} |")
    lines += ["", "Best per cell: " + ", ".join(f"{k}: {v}" for k, v in res["best"].items())]
    return "\n".join(lines)


def compact(res) -> str:
    """One row per (variant, step, mode); per start: success, median evaluations and the median
    per-problem evaluation saving against lam0 (problems converging from both)."""
    cells = res["cells"]
    names = list(cells[0]["starts"])
    lines = ["| variant | step | data | mode | " + " | ".join(names) + " |", "|" + "---|" * (4 + len(names))]
    for c in cells:
        data = c.get("training_data_step", res["config"].get("train_step", "adaptive"))
        out = []
        for n in names:
            s = c["starts"][n]
            p = c["paired"].get(n)
            saved = f", -{100 * p['evaluations_saved']['median_relative']:.0f} %" if p else ""
            out.append(f"{100 * s['success_rate']:.1f} % / {s['evaluations'].get('median', float('nan')):.0f}{saved}")
        lines.append(f"| {c['variant']} | {c['step']} | {data} | {c['mode']} | " + " | ".join(out) + " |")
    return "\n".join(lines)


def plot(res, name=NAME):
    plt = pyplot()
    variants = list(dict.fromkeys(c["variant"] for c in res["cells"]))
    fig, axes = plt.subplots(len(variants), 2, figsize=(12, 3.6 * len(variants)), squeeze=False)
    combos = [(s, m) for s in ("fixed", "adaptive") for m in ("single", "priority")]
    width = 0.8 / len(combos)
    for row, variant in zip(axes, variants):
        cells = {(c["step"], c["mode"]): c for c in res["cells"] if c["variant"] == variant}
        names = list(next(iter(cells.values()))["starts"])
        x = np.arange(len(names))
        for j, combo in enumerate(combos):
            if combo not in cells:
                continue
            st = cells[combo]["starts"]
            rate = np.array([st[n]["success_rate"] for n in names])
            lo = np.array([st[n]["wilson95"][0] for n in names])
            hi = np.array([st[n]["wilson95"][1] for n in names])
            med = np.array([st[n]["evaluations"].get("median", np.nan) for n in names])
            off = (j - (len(combos) - 1) / 2) * width
            row[0].bar(x + off, rate, width, yerr=[rate - lo, hi - rate], capsize=2, label=f"{combo[0]}, {combo[1]}")
            row[1].bar(x + off, med, width, label=f"{combo[0]}, {combo[1]}")
        for ax in row:
            ax.set_xticks(x, [n.replace("_", "\n") for n in names], fontsize=8)
            ax.grid(alpha=0.3, axis="y")
        row[0].set_ylabel("success rate [-] (95 % Wilson)"), row[0].set_ylim(0, 1.05)
        row[0].set_title(f"{variant}: converged (||e1|| <= 1e-6 m, {res['config']['max_iter']} iterations)")
        row[1].set_yscale("log"), row[1].set_ylabel("end-point evaluations, median [-]")
        row[1].set_title(f"{variant}: evaluations of the converged problems")
        row[0].legend(fontsize=7, loc="lower right")
    rule = res["config"].get("train_step", "adaptive")
    fig.suptitle("warm starts from solutions of " + ("the same step rule" if rule == "same" else f"the {rule} rule")
                 + f" ({res['config']['n_train']} training problems, {res['config']['n_test']} held out, "
                   f"dt = {res['config']['dt']:g} s)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, name)


def _load(name: str) -> dict:
    with open(os.path.join(RESULTS, name + ".json"), encoding="utf-8") as fh:
        return json.load(fh)


def doc_compact_same():
    """docs/montecarlo.md: the compact table of ``warmstart_compare.json`` (each rule looks up its own solutions)."""
    print(compact(_load(NAME)))


def doc_compact_adaptive_data():
    """docs/montecarlo.md: the fixed-rule cells of ``warmstart_compare_adaptive_data.json``."""
    res = _load(NAME + "_adaptive_data")
    print(compact(dict(res, cells=[c for c in res["cells"] if c["step"] == "fixed"])))


def _pp(p) -> str:
    d = p["success_difference"]
    return f"{100 * d['difference']:+.1f} pp [{100 * d['low']:+.1f}, {100 * d['high']:+.1f}]"


def findings_gain(same: dict, adata: dict) -> str:
    """The first two bullets under the tables: what a warm start buys with each rule."""
    import math

    cell = {(c["variant"], c["step"], c["mode"]): c for c in same["cells"]}
    acell = {(c["variant"], c["step"], c["mode"]): c for c in adata["cells"]}
    ad = [c for c in same["cells"] if c["step"] == "adaptive"]
    fx = [c for c in same["cells"] if c["step"] == "fixed"]
    sv = lambda c, n: 100 * c["paired"][n]["evaluations_saved"]["median_relative"]  # noqa: E731
    sr = lambda c, n: 100 * c["starts"][n]["success_rate"]  # noqa: E731
    ev = lambda c, n: c["starts"][n]["evaluations"]["median"]  # noqa: E731
    ie = lambda c, n: c["starts"][n]["initial_error"]["median"]  # noqa: E731
    all_ad = [sv(c, n) for c in ad for n in c["paired"]]
    nfo = [sv(c, "nearest_first_order") for c in ad]
    ev_s = sorted({ev(c, "nearest_first_order") for c in ad if c["mode"] == "single"})
    ev_p = sorted({ev(c, "nearest_first_order") for c in ad if c["mode"] == "priority"})
    rng = lambda v, f="{:.0f}": f.format(v[0]) if f.format(v[0]) == f.format(v[-1]) else f"{f.format(v[0])}-{f.format(v[-1])}"  # noqa: E731
    pa_s, pa_p = cell[("paper", "adaptive", "single")], cell[("paper", "adaptive", "priority")]
    sn_s = cell[("son-nomoto", "adaptive", "single")]
    best_fx = [max(sv(c, n) for n in c["paired"]) for c in fx]
    k = -math.log(0.92)  # the fixed gain contracts ||e1|| by 1 - gamma_1 = 0.92 per iteration
    tol = same["config"]["tol"]
    e0 = {v: ie(cell[(v, "fixed", "single")], "lam0") for v in ("son-nomoto", "paper")}
    cm = sorted(100 * math.sqrt(e * tol) for e in e0.values())
    nfo_ie = sorted(ie(c, "nearest_first_order") for c in same["cells"])
    fs = cell[("son-nomoto", "fixed", "single")]
    e_nfo = ie(fs, "nearest_first_order")
    its = math.log(e0["son-nomoto"] / e_nfo) / k
    lam0_ev = ev(fs, "lam0")
    afs = acell[("son-nomoto", "fixed", "single")]
    pfp, pfs = cell[("paper", "fixed", "priority")], cell[("paper", "fixed", "single")]
    return "\n".join([
        f"- **With the adaptive rule a warm start pays**: every lookup saves {rng(sorted(all_ad))} % of",
        f"  the evaluations (median per problem), `nearest_first_order` the most ({rng(sorted(nfo))} %;",
        f"  {rng(ev_s)} evaluations median for the single task, {rng(ev_p)} for task priority). On",
        f"  variant `paper` the lookups also raise the success rate: `nearest` {sr(pa_s, 'nearest'):.1f} % /",
        f"  {sr(pa_p, 'nearest'):.1f} % against {sr(pa_s, 'lam0'):.1f} % / {sr(pa_p, 'lam0'):.1f} % from `lam0`, "
        f"{_pp(pa_s['paired']['nearest'])} and",
        f"  {_pp(pa_p['paired']['nearest'])} (95 % Newcombe paired); the first-order guess reaches",
        f"  {sr(pa_s, 'nearest_first_order'):.1f} % / {sr(pa_p, 'nearest_first_order'):.1f} % "
        f"({_pp(pa_s['paired']['nearest_first_order'])} and {_pp(pa_p['paired']['nearest_first_order'])}). "
        "On `son-nomoto` the",
        f"  paper's `lam0` already converges on {sr(sn_s, 'lam0'):.1f} %, so no success gain can be shown",
        f"  ({_pp(sn_s['paired']['nearest'])}, `nearest`).",
        f"- **With the fixed rule the best saving is {rng(sorted(best_fx))} %** (the target of 50 %",
        f"  is missed): the fixed gain contracts `||e1||` by 0.92 per iteration, so the",
        f"  count is `log(||e1(lam0)|| / tol) / {k:.3f}` and halving it needs a guess within",
        f"  `sqrt(||e1(lam0)|| tol)` of the target, about {cm[0]:.0f}-{cm[1]:.0f} cm for the paper's `lam0`",
        f"  (median end-point error {e0['son-nomoto'] / 1e3:.2f} km on `son-nomoto`, {e0['paper'] / 1e3:.1f} km on "
        "`paper`). The best",
        f"  lookup, `nearest_first_order`, starts {nfo_ie[0]:.0f}-{nfo_ie[-1]:.0f} m away (median initial `||e1||`,",
        f"  `--table`); on `son-nomoto` single ({e_nfo:.0f} m) that predicts `log({e0['son-nomoto']:.0f} / {e_nfo:.0f}) / "
        f"{k:.3f}`, about {its:.0f} of ~{lam0_ev:.0f}",
        f"  iterations ({100 * its / lam0_ev:.0f} %; measured: {sv(fs, 'nearest_first_order'):.0f} %). What the warm "
        "start buys with the fixed rule",
        f"  is success: on `son-nomoto` {_pp(fs['paired']['nearest_first_order'])} (single, same-rule data)",
        f"  and {_pp(afs['paired']['nearest_first_order'])} (adaptive-rule data, {sr(afs, 'nearest_first_order'):.1f} % "
        f"against {sr(afs, 'lam0'):.1f} %); in",
        f"  task priority on `paper` {_pp(pfp['paired']['nearest'])} (`nearest`, {sr(pfp, 'nearest'):.1f} % against",
        f"  {sr(pfp, 'lam0'):.1f} %); on `paper` single, where `lam0` already converges on {sr(pfs, 'lam0'):.1f} %,",
        f"  `nearest_first_order` gives {sr(pfs, 'nearest_first_order'):.1f} %, {_pp(pfs['paired']['nearest_first_order'])}.",
    ])


def doc_findings_gain():
    print(findings_gain(_load(NAME), _load(NAME + "_adaptive_data")))


def findings_which(same: dict, adata: dict) -> str:
    """The last three bullets under the tables: which solutions, the MLP, the pick."""
    cell = {(c["variant"], c["step"], c["mode"]): c for c in same["cells"]}
    acell = {(c["variant"], c["step"], c["mode"]): c for c in adata["cells"]}
    sv = lambda c, n: c["paired"][n]["evaluations_saved"]["median_relative"]  # noqa: E731
    sr = lambda c, n: 100 * c["starts"][n]["success_rate"]  # noqa: E731
    ie = lambda c, n: c["starts"][n]["initial_error"]["median"]  # noqa: E731
    words = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven", 8: "eight"}
    apf = acell[("paper", "fixed", "single")]
    sfs, sfp = cell[("son-nomoto", "fixed", "single")], cell[("son-nomoto", "fixed", "priority")]
    afs = acell[("son-nomoto", "fixed", "single")]
    cells = same["cells"]
    lookups = [n for n in cells[0]["paired"]]
    mlp_fewest = sum(min(lookups, key=lambda n: sv(c, n)) == "mlp" for c in cells)
    mlp_lowest = sum(min(lookups, key=lambda n: c["starts"][n]["converged"]) == "mlp" for c in cells)
    mlp_ie = sorted(ie(c, "mlp") for c in cells)
    nfo_ie = sorted(ie(c, "nearest_first_order") for c in cells)
    val_ad = sorted(c["mlp_loss"]["validation"] for c in cells if c["training_data_step"] == "adaptive")
    val_sf = sorted(c["mlp_loss"]["validation"] for c in cells if c["training_data_step"] == "fixed" and c["variant"] == "son-nomoto")
    both = cells + adata["cells"]  # 16 cells (the adaptive cells of both files are the same runs)
    nfo_most = [c for c in both if max(lookups, key=lambda n: sv(c, n)) == "nearest_first_order"]
    exc = [c for c in both if c not in nfo_most]
    nfo_best = sum(v == "nearest_first_order" for v in same["best"].values())
    pap, pfp = cell[("paper", "adaptive", "single")], cell[("paper", "fixed", "priority")]
    if len(exc) == 1:
        e = exc[0]
        top = max(lookups, key=lambda n: sv(e, n))
        exc_text = (f" (the\n  exception: `{e['variant']}`, {e['step']}, {e['mode']}, "
                    f"{'same-rule' if any(e is c for c in cells) else 'adaptive-rule'} data, where `{top}` saves {100 * sv(e, top):.0f} %\n"
                    f"  and the first-order guess {100 * sv(e, 'nearest_first_order'):.0f} %)")
    else:
        exc_text = ""
    return "\n".join([
        "- **Which solutions to look up matters more than how**: the adaptive rule's",
        "  solutions are another family (thrust far from 300 kN, see the step-rule",
        "  study above), and the fixed rule, whose Euclidean `J1#` barely moves the",
        "  thrust, does worse from them on variant `paper` (single: "
        f"{sr(apf, 'nearest'):.1f} % from",
        f"  `nearest` against {sr(apf, 'lam0'):.1f} % from `lam0`, second table). On `son-nomoto` the",
        f"  fixed-rule dataset holds only the problems the fixed rule solves ({sfs['n_train_rows']:,} of",
        f"  {same['config']['n_train']:,} single, {sfp['n_train_rows']:,} priority), so the hard half of the "
        "distribution has no",
        "  close neighbour and the adaptive-rule solutions serve the fixed rule better",
        f"  ({sr(afs, 'nearest_first_order'):.1f} % against {sr(sfs, 'nearest_first_order'):.1f} % for "
        "`nearest_first_order`).",
        "- **The MLP is the weakest warm start**: in `warmstart_compare.json` it saves the",
        f"  fewest evaluations in {mlp_fewest} of the {len(cells)} cells and has the lowest success of the four",
        f"  in {mlp_lowest}; its guesses start {mlp_ie[0] / 1e3:.2f}-{mlp_ie[-1] / 1e3:.1f} km from the target "
        "(median initial `||e1||`,",
        f"  against {nfo_ie[0]:.0f}-{nfo_ie[-1]:.0f} m for `nearest_first_order`): the solutions are not a smooth",
        f"  function of the target (validation MSE {val_ad[0]:.2f}-{val_ad[-1]:.2f} in standardised units on the",
        f"  adaptive-rule data, {val_sf[0]:.1f}-{val_sf[-1]:.1f} on the `son-nomoto` fixed-rule data; `mlp_loss`",
        "  in the result file).",
        "- **Pick (by measurement)**: `nearest` with `--first-order` — the most",
        f"  evaluations saved in {len(nfo_most)} of the {len(both)} cells of the two result files{exc_text}",
        f"  and the highest success in {words.get(nfo_best, nfo_best)} of the {words.get(len(cells), len(cells))}",
        "  cells of `warmstart_compare.json` (`best` in the file; the rule: highest",
        "  success, ties within one problem broken by fewer evaluations); plain",
        "  `nearest` where the success counts most: with the adaptive rule on `paper`",
        f"  ({sr(pap, 'nearest'):.1f} % against {sr(pap, 'nearest_first_order'):.1f} %) and with the fixed rule in "
        "task priority on `paper`",
        f"  ({sr(pfp, 'nearest'):.1f} % against {sr(pfp, 'nearest_first_order'):.1f} %). Build the dataset with the "
        "step rule that",
        "  will use it (`--step` of `torchplan dataset`), except where that rule fails",
        "  on much of the distribution (the fixed rule on `son-nomoto`).",
    ])


def doc_findings_which():
    print(findings_which(_load(NAME), _load(NAME + "_adaptive_data")))


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["--doc"]:
        from _common import fill_docs

        print(", ".join(fill_docs("warmstart_compare", globals())))
    else:
        main()

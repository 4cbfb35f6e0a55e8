"""The studies of docs/beyond_the_paper.md: tasks beyond the paper on the ship, and the hovercraft.

Regenerates (``--results``, default ``experiments/results/``; figures in ``--figures``, default ``docs/figures/``):

* ``rudder-bound``: ``rudder_bound_<variant>.json`` (``--out``), figure ``rudder_bound.png`` (section 1, "Rudder
  bound as a task"; the stacks of :func:`torchplan.studies.ship_tasks.rudder_bound_rows`);
* ``metric``: ``metric_<variant>.json`` (section 3, "A metric on lam from the paper's inner product";
  :func:`~torchplan.studies.ship_tasks.metric_rows`);
* ``obstacle``: ``obstacle.json`` (``--straight``: ``obstacle_straight.json``), figure ``obstacle_route.png``
  (section 2, "Obstacles", the ship; baseline: the end point > energy row of ``rudder_bound*.json``);
* ``hovercraft-mc``: ``hovercraft_mc.json``, figure ``hovercraft_mc.png`` (section 4, "A second underactuated
  system: the hovercraft");
* ``hovercraft-obstacle``: ``obstacle_hovercraft.json`` (``--name``), figure ``<name>.png`` (section 2, the
  hovercraft);
* ``bases``: ``bases.json`` (``--name``), figure ``<name>_convergence.png`` (section 5, "Other bases").

Every run uses the paper's fixed-gain rule without the half-step check (``torchplan.studies.ship_tasks.PAPER_RULE``,
as when the committed files were made).  The study logic is in ``torchplan/studies/ship_tasks.py`` and
``torchplan/studies/hovercraft.py``; the page's tables are rendered from the result files by
``python experiments/render_docs.py docs/beyond_the_paper.md``.  The commands of the committed files are in the page's
"Reproduce" section, e.g.::

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python experiments/beyond_the_paper.py hovercraft-mc
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import FIGURES, RESULTS, pyplot, to_jsonable  # noqa: E402

from torchplan.atomic import atomic_savefig, atomic_write_json  # noqa: E402
from torchplan.ship.constants import PAPER  # noqa: E402


def write(args, name: str, data) -> None:
    atomic_write_json(Path(args.results) / f"{name}.json", to_jsonable(data))


def save(args, fig, name: str) -> None:
    atomic_savefig(fig, Path(args.figures) / f"{name}.png", dpi=90, bbox_inches="tight")


def cmd_rudder_bound(args):
    from torchplan.studies.ship_tasks import rudder_bound_rows

    rows = []
    for variant in args.variants:
        for row in rudder_bound_rows(variant, dt=args.dt, bound=args.bound, bound_gain=args.bound_gain,
                                     max_iter=args.max_iter, extra=args.extra):
            rows.append(row)
            write(args, args.out, dict(dt=args.dt, bound=args.bound, bound_gain=args.bound_gain, rows=rows))
            print(variant, row["stack"], {k: row[k] for k in ("status", "iterations", "energy", "max_abs_rudder")},
                  flush=True)
    rudder_figure(args)


def rudder_figure(args):
    """``rudder_bound.png``: the rudder angle of every row of ``rudder_bound_son-nomoto.json`` and
    ``rudder_bound_paper.json`` in ``--results`` (where neither exists: of ``<--out>.json``)."""
    from torchplan.ship.problem import paper_problem

    paths = [Path(args.results) / f"rudder_bound_{v}.json" for v in ("son-nomoto", "paper")]
    paths = [p for p in paths if p.exists()] or [Path(args.results) / f"{getattr(args, 'out', 'rudder_bound')}.json"]
    rows = [r for p in paths for r in json.loads(p.read_text())["rows"]]
    plt = pyplot()
    variants = sorted({r["variant"] for r in rows})
    fig, axes = plt.subplots(1, len(variants), figsize=(5 * len(variants), 3.4), squeeze=False)
    t = torch.linspace(0, PAPER["T"], 1501, dtype=torch.float64)
    for ax, v in zip(axes[0], variants):
        basis = paper_problem(v).basis
        mine = [r for r in rows if r["variant"] == v]
        for r in mine:
            u = basis.controls(torch.tensor([r["lam"]], dtype=torch.float64), t)[0, :, 1]
            ax.plot(t.numpy(), u.numpy(), label=r["stack"])
        for s in (1, -1):
            ax.axhline(s * mine[0]["bound"], color="k", ls=":", lw=0.8)
        ax.set(title=f"variant {v}, bound {mine[0]['bound']} rad", xlabel="t [s]", ylabel="delta [rad]")
        ax.legend(fontsize=7)
    fig.tight_layout()
    save(args, fig, "rudder_bound")


def cmd_metric(args):
    from torchplan.studies.ship_tasks import DELTA_REF, GAMMA_REF, metric_rows

    rows = []
    for variant in args.variants:
        rows += metric_rows(variant, dt=args.dt, max_iter=args.max_iter)
        write(args, args.out, dict(dt=args.dt, R=[1.0 / GAMMA_REF**2, 1.0 / DELTA_REF**2], rows=rows))
        print([{k: r[k] for k in ("variant", "mode", "status", "iterations", "energy", "thrust")} for r in rows[-2:]])


def cmd_obstacle(args):
    from torchplan.studies.ship_tasks import obstacle_study

    baseline = None
    for name in ("rudder_bound", f"rudder_bound_{args.variant}"):
        path = Path(args.results) / f"{name}.json"
        rb = json.loads(path.read_text()) if path.exists() else dict(rows=[])
        for r in rb["rows"]:
            if r["variant"] == args.variant and r["stack"] == "priority" and rb.get("dt", 5.0) == args.dt:
                baseline = dict(lam=r["lam"], iterations=r["iterations"], source=name + ".json")
    out, routes = obstacle_study(args.variant, baseline=baseline, dt=args.dt, radius=args.radius,
                                 clearance=args.clearance, at=args.at, straight=args.straight, gain=args.gain,
                                 extra=args.extra, max_iter=args.max_iter, warm=args.warm)
    name = "obstacle" + ("_straight" if args.straight else "")
    write(args, name, out)
    print(out["obstacle"]["status"], out["obstacle"]["iterations"], out["baseline"]["min_clearance"],
          out["obstacle"]["min_clearance"], flush=True)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 5))
    for label, key, style in (("end point > energy", "baseline", "tab:blue"),
                              ("end point > obstacle > energy", "obstacle", "tab:green")):
        x = routes[key][1]
        ax.plot(x[:, 1], x[:, 0], style, label=label)  # east on the abscissa, north up
    for cn, ce in out["centers"]:
        ax.add_patch(plt.Circle((ce, cn), args.radius, color="tab:red", alpha=0.4))
        ax.add_patch(plt.Circle((ce, cn), args.radius + args.clearance, color="tab:red", fill=False, ls=":"))
    target = PAPER["target"]
    ax.plot([0, target[1]], [0, target[0]], "k--", lw=0.8, label="straight line")
    ax.plot(0, 0, "ko")
    ax.plot(target[1], target[0], "k*", ms=10)
    ax.set(xlabel="east [m]", ylabel="north [m]", aspect="equal",
           title=f"ship ({args.variant}), obstacles r = {args.radius:g} m, clearance {args.clearance:g} m")
    ax.legend(loc="best", fontsize=8)
    save(args, fig, "obstacle_route" + ("_straight" if args.straight else ""))


def cmd_hovercraft_mc(args):
    from torchplan.studies.hovercraft import monte_carlo

    out, H = monte_carlo(N=args.N, T=args.T, dt=args.dt, max_iter=args.max_iter)
    write(args, "hovercraft_mc", out)
    print({m: (r["converged"], r["iter_median"]) for m, r in out["modes"].items()}, flush=True)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for k, (mode, c) in enumerate((("single", "tab:blue"), ("priority", "tab:orange"))):
        for b in range(k * args.N, (k + 1) * args.N):
            ax.semilogy(H[:, b].numpy(), color=c, alpha=0.25, lw=0.8, label=mode if b == k * args.N else None)
    ax.axhline(1e-6, color="k", ls=":", lw=0.8)
    ax.set(xlabel="iteration", ylabel="||e_1||",
           title=f"hovercraft, {args.N} random reachable targets (T = {args.T:g} s)")
    ax.legend()
    save(args, fig, "hovercraft_mc")


def cmd_hovercraft_obstacle(args):
    from torchplan.studies.hovercraft import obstacle_study

    out, routes = obstacle_study(energy_gain=args.energy_gain, extra=args.extra)
    write(args, args.name, out)
    print({k: out[k]["min_clearance"] for k in ("baseline", "obstacle")}, out["obstacle"]["status"], flush=True)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    xb, xo, c, r, target = routes["baseline"], routes["obstacle"], out["center"], out["radius"], out["target"]
    ax.plot(xb[:, 0], xb[:, 1], "tab:blue", label="end point > energy")
    ax.plot(xo[:, 0], xo[:, 1], "tab:green", label="end point > obstacle > energy")
    ax.add_patch(plt.Circle(tuple(c), r, color="tab:red", alpha=0.4))
    ax.add_patch(plt.Circle(tuple(c), r + out["clearance"], color="tab:red", fill=False, ls=":"))
    ax.plot([0, target[0]], [0, target[1]], "k--", lw=0.8, label="straight line")
    ax.plot(0, 0, "ko")
    ax.plot(target[0], target[1], "k*", ms=10)
    ax.set(aspect="equal", xlabel="x [m]", ylabel="y [m]", title=f"hovercraft, d = {out['d']}, r = {r} m, clearance "
           f"{out['clearance']} m, gamma_3 = {args.energy_gain:g}")
    ax.legend(fontsize=8)
    save(args, fig, args.name)


def cmd_bases(args):
    from torchplan.studies.hovercraft import bases_study

    rows, hists = [], {}
    for row, median in bases_study(N=args.N, max_iter=args.max_iter, gain=args.gain, amp=args.amp):
        rows.append(row)
        hists[f"{row['basis']}-{row['size']}"] = median
        print({k: v for k, v in row.items() if k not in ("status", "max_abs_control")}, flush=True)
        write(args, args.name, dict(T=6.0, dt=0.1, gain=args.gain, amp=args.amp, rows=rows))
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.8))
    styles = {"fourier": "-", "legendre": "--", "piecewise": ":"}
    for key, h in hists.items():
        ax.semilogy(h, styles[key.split("-")[0]], label=key)
    ax.axhline(1e-6, color="k", lw=0.6)
    ax.set(xlabel="iteration", ylabel="median ||e_1|| over active samples",
           title=f"hovercraft, {args.N} fixed targets (amplitude x{args.amp:g}), single-task, gain {args.gain:g}")
    ax.legend(fontsize=7, ncol=3)
    save(args, fig, args.name + "_convergence")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", default=RESULTS, help="folder of the result files (default experiments/results)")
    ap.add_argument("--figures", default=FIGURES, help="folder of the figures (default docs/figures)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    ship = argparse.ArgumentParser(add_help=False)
    ship.add_argument("--dt", type=float, default=5.0, help="RK4 step [s] (the paper case: 2 s)")
    ship.add_argument("--max-iter", type=int, default=1500)
    p = sub.add_parser("rudder-bound", parents=[ship], help="end point > rudder bound > energy")
    p.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    p.add_argument("--bound", type=float, default=0.175, help="|delta| bound [rad] (the paper's 0.175)")
    p.add_argument("--bound-gain", type=float, default=0.1)
    p.add_argument("--extra", type=int, default=300)
    p.add_argument("--out", default="rudder_bound", help="result name")
    p = sub.add_parser("metric", parents=[ship], help="the weighted metric W = gram(R, T)")
    p.add_argument("--variants", nargs="+", default=["son-nomoto", "paper"])
    p.add_argument("--out", default="metric", help="result name")
    p = sub.add_parser("obstacle", parents=[ship], help="discs on the ship's route")
    p.add_argument("--variant", default="son-nomoto")
    p.add_argument("--radius", type=float, default=80.0)
    p.add_argument("--clearance", type=float, default=20.0)
    p.add_argument("--at", type=float, nargs="+", default=[0.35, 0.7], help="disc positions (fractions of T)")
    p.add_argument("--straight", action="store_true", help="discs on the start-target segment instead")
    p.add_argument("--gain", type=float, default=0.1)
    p.add_argument("--extra", type=int, default=300)
    p.add_argument("--warm", action="store_true", help="start from the baseline plan instead of the paper's lam0")
    p = sub.add_parser("hovercraft-mc", help="random reachable hovercraft targets")
    p.add_argument("--N", type=int, default=64)
    p.add_argument("--T", type=float, default=5.0)
    p.add_argument("--dt", type=float, default=0.1)
    p.add_argument("--max-iter", type=int, default=300)
    p = sub.add_parser("hovercraft-obstacle", help="a disc on the hovercraft's route")
    p.add_argument("--energy-gain", type=float, default=0.02)
    p.add_argument("--extra", type=int, default=100)
    p.add_argument("--name", default="obstacle_hovercraft")
    p = sub.add_parser("bases", help="basis type and size against convergence (hovercraft)")
    p.add_argument("--N", type=int, default=32)
    p.add_argument("--max-iter", type=int, default=200)
    p.add_argument("--gain", type=float, default=0.5)
    p.add_argument("--amp", type=float, default=1.0, help="scale of the random target-generating controls")
    p.add_argument("--name", default="bases")
    sub.add_parser("rudder-figure", help="redraw rudder_bound.png from the result files")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    os.makedirs(args.results, exist_ok=True)
    os.makedirs(args.figures, exist_ok=True)
    cmds = dict(metric=cmd_metric, obstacle=cmd_obstacle, bases=cmd_bases, **{
        "rudder-bound": cmd_rudder_bound, "rudder-figure": rudder_figure, "hovercraft-mc": cmd_hovercraft_mc,
        "hovercraft-obstacle": cmd_hovercraft_obstacle})
    cmds[args.cmd](args)


if __name__ == "__main__":
    main()

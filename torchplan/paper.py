"""The paper's container-ship experiment: ``torchplan paper`` (DESIGN.md §2).

Both algorithms run in ONE batch of two samples with per-sample gains
``[[0.08, 0], [0.08, 0.04]]``: sample 0 is the single-task (Jacobian
pseudo-inverse) algorithm (``gamma_2 = 0`` removes the energy term exactly),
sample 1 the task-priority algorithm (end point > rudder energy).

:func:`run_paper` solves and keeps, per iteration, ``||e_1||``, the rudder
energy and ``lam``; :meth:`PaperRun.rows` gives the figures of merit per
algorithm, either at the end of the run or at the iteration where the
primary task first met the tolerance (the paper's stopping rule; with
``extra_iterations = 0`` the two coincide).  :func:`write_outputs` writes the
six figures of the paper, a convergence figure, ``results.json`` and
``results.md``, every file atomically (temporary file + rename).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from dataclasses import dataclass, field

import torch

from .atomic import atomic_savefig, atomic_write_text
from .planner import PlannerSettings, plan
from .problems import PAPER, ShipProblem
from .result import PlanResult
from .rollout import Integrator, rollout
from .tasks import ControlEnergyTask, EndpointTask

__all__ = ["ALGORITHMS", "LABELS", "GAINS", "PaperRun", "run_paper", "write_outputs", "write_figures",
           "trajectories", "results_markdown", "add_parser", "FIGURES", "EXTRA_FIGURES",
           "atomic_write_text", "atomic_savefig"]

#: sample order of the batch
ALGORITHMS = ("single", "priority")
LABELS = {"single": "single-task (Jacobian pseudo-inverse)", "priority": "task-priority (end point > rudder energy)"}
SHORT = {"single": "single-task", "priority": "task-priority"}
#: per-sample gains (gamma_1, gamma_2); gamma_2 = 0 is the single-task algorithm
GAINS = ((PAPER["gains"][0], 0.0), tuple(PAPER["gains"]))
#: file names written by :func:`write_outputs` (the paper's Figs 1-6 + convergence)
FIGURES = {
    "fig1": "fig1_route_single.png",
    "fig2": "fig2_route_priority.png",
    "fig3": "fig3_states_single.png",
    "fig4": "fig4_states_priority.png",
    "fig5": "fig5_rudder_single.png",
    "fig6": "fig6_rudder_priority.png",
    "convergence": "convergence.png",
}
FIGSIZE = (7.0, 5.0)
DPI = 100  # every PNG is FIGSIZE * DPI = 700 x 500 pixels


class _RecordingEnergyTask(ControlEnergyTask):
    """The rudder-energy task that also records ``lam`` of the active samples
    at every evaluation (one evaluation per planner iteration)."""

    name = "energy"

    def __init__(self, sigma):
        super().__init__(sigma)
        self.records: list[tuple[torch.Tensor, torch.Tensor]] = []

    def evaluate(self, ctx):
        self.records.append((ctx.index.clone(), ctx.lam.detach().clone()))
        return super().evaluate(ctx)

    def lam_history(self, B: int, d: int, *, dtype, device) -> torch.Tensor:
        """``(I+1, B, d)``, NaN where a sample was not active."""
        H = torch.full((len(self.records), B, d), float("nan"), dtype=dtype, device=device)
        for k, (idx, lam) in enumerate(self.records):
            H[k, idx] = lam
        return H


@dataclass
class PaperRun:
    """One batched solve of both algorithms (sample order :data:`ALGORITHMS`).

    ``lam_history (I+1, 2, d)``, ``error_history (I+1, 2)`` and
    ``energy_history (I+1, 2)`` hold the iterate before each update (NaN once
    a sample stopped).
    """

    problem: ShipProblem
    settings: PlannerSettings
    result: PlanResult
    lam_history: torch.Tensor
    wall_time: float
    config: dict = field(default_factory=dict)

    @property
    def error_history(self) -> torch.Tensor:
        return self.result.history.error_norm

    @property
    def energy_history(self) -> torch.Tensor:
        return self.result.history.task_values[1][..., 0]

    def first_convergence(self) -> list[int | None]:
        """Per algorithm: the first iteration with ``||e_1|| <= tol`` (None: never)."""
        out = []
        met = self.error_history <= self.settings.tol  # NaN compares False
        for b in range(len(ALGORITHMS)):
            hit = torch.nonzero(met[:, b]).flatten()
            out.append(int(hit[0]) if hit.numel() else None)
        return out

    def lam_at(self, reading: str) -> torch.Tensor:
        """``(2, d)``: ``lam`` at the end of the run (``"final"``) or at the
        first primary convergence (``"stop"``; the final ``lam`` where the
        primary task never converged)."""
        if reading == "final":
            return self.result.lam
        if reading != "stop":
            raise ValueError(f"reading: expected 'final' or 'stop', got {reading!r}")
        lam = self.result.lam.clone()
        for b, k in enumerate(self.first_convergence()):
            if k is not None:
                lam[b] = self.lam_history[k, b]
        return lam

    def rows(self, reading: str = "final") -> list[dict]:
        """Figures of merit per algorithm (see the module docstring)."""
        lam = self.lam_at(reading)
        met = self.problem.metrics(lam)
        first = self.first_convergence()
        res = self.result
        out = []
        for b, alg in enumerate(ALGORITHMS):
            if reading == "stop" and first[b] is not None:
                k = first[b]
                iterations, err, status = k, float(self.error_history[k, b]), "converged"
            else:
                iterations, err, status = int(res.iterations[b]), float(res.error_norm[b]), res.status_labels()[b]
            out.append(dict(
                algorithm=alg,
                label=LABELS[alg],
                gains=list(GAINS[b]),
                status=status,
                iterations=iterations,
                first_convergence=first[b],
                error_norm=err,
                lam=lam[b].tolist(),
                thrust=float(met.thrust[b]),
                max_abs_rudder=float(met.max_abs_rudder[b]),
                energy=float(met.energy[b]),
                fraction_outside_bound=float(met.fraction_outside[b]),
                y_T=res.y_T[b].tolist() if reading == "final" or first[b] is None else None,
                wall_time=self.wall_time,
            ))
        return out

    def history_dict(self) -> dict:
        """Per algorithm: ``error_norm`` and ``energy`` lists per iteration (None after stopping)."""
        def clean(col):
            return [None if not math.isfinite(v) else v for v in col.tolist()]

        return {alg: dict(error_norm=clean(self.error_history[:, b]), energy=clean(self.energy_history[:, b]))
                for b, alg in enumerate(ALGORITHMS)}


def run_paper(variant: str = "paper", *, omega: float | None = None, max_iter: int = 1000, extra_iterations: int = 0,
              tol: float = 1e-6, jacobian: str = "variational", dt: float = 2.0, progress: bool = False,
              compile: bool = False) -> PaperRun:
    """Solve the paper's experiment with both algorithms in one batch of two.

    ``omega`` defaults to ``2 pi / T``; ``dt`` is the RK4 step [s]; ``compile``
    runs the fused RK4 step through ``torch.compile``.  The other
    options are :class:`~torchplan.planner.PlannerSettings` fields.
    """
    problem = ShipProblem(variant=variant, omega=omega)
    settings = PlannerSettings(gains=torch.tensor(GAINS, dtype=torch.float64), tol=tol, max_iter=max_iter,
                               jacobian=jacobian, integrator=Integrator(step_size=dt, compile=compile), history=True,
                               extra_iterations=extra_iterations)
    energy = _RecordingEnergyTask(problem.sigma)
    tasks = [EndpointTask(problem.target), energy]
    x0 = torch.tensor([problem.x0] * 2, dtype=torch.float64)
    lam0 = torch.tensor([problem.lam0] * 2, dtype=torch.float64)
    t0 = time.perf_counter()
    res = plan(problem.system, problem.basis, tasks, x0, lam0, problem.T, settings=settings, progress=progress)
    wall = time.perf_counter() - t0
    lam_hist = energy.lam_history(2, lam0.shape[1], dtype=lam0.dtype, device=lam0.device)
    config = dict(variant=variant, omega=problem.basis.omega, omega_default=omega is None, T=problem.T,
                  x0=list(problem.x0), target=list(problem.target), lam0=list(problem.lam0),
                  gains=[list(g) for g in GAINS], sigma=list(problem.sigma), tol=tol, max_iter=max_iter,
                  extra_iterations=extra_iterations, jacobian=jacobian, dt=dt,
                  rudder_bound=PAPER["rudder_bound"], torch=torch.__version__, python=platform.python_version())
    return PaperRun(problem=problem, settings=settings, result=res, lam_history=lam_hist, wall_time=wall,
                    config=config)


# ----------------------------------------------------------------------------- outputs
EXTRA_FIGURES = {"route_both": "route_both.png", "rudder_both": "rudder_both.png"}
COLORS = {"single": "tab:blue", "priority": "tab:orange"}


def trajectories(problem: ShipProblem, lam: torch.Tensor, *, integrator: Integrator = Integrator(),
                 points: int | None = None):
    """States and rudder of ``lam (B, d)`` for ``problem``.

    Returns ``(t (K,), x (B, K, n), t_u (K_u,), u (B, K_u, m))``; the state
    grid is the RK4 step grid (at most 1501 points), the control grid has
    3001 points.
    """
    T = problem.T
    if points is None:
        steps = round(T / integrator.step_size) if integrator.fixed_step else 750
        points = min(steps, 1500) + 1
    t = torch.linspace(0.0, T, points, dtype=lam.dtype)
    x0 = torch.tensor([problem.x0] * lam.shape[0], dtype=lam.dtype)
    tr = rollout(problem.system, problem.basis, x0, lam, T, integrator=integrator, times=t)
    t_u = torch.linspace(0.0, T, 3001, dtype=lam.dtype)
    u = problem.basis.controls(lam, t_u)
    return tr.times, tr.x, t_u, u


def _close(fig):
    import matplotlib.pyplot as plt

    plt.close(fig)


def write_figures(out: str, *, problem: ShipProblem, lam: torch.Tensor, history: dict | None = None,
                  integrator: Integrator = Integrator(), tol: float = 1e-6, names: dict | None = None,
                  tag: str | None = None) -> list[str]:
    """Write the paper's Figs 1-6, the two comparison figures and (with
    ``history``, as :meth:`PaperRun.history_dict`) the convergence figure to
    ``out`` as 700 x 500 px PNGs.  ``lam (2, d)`` in :data:`ALGORITHMS` order;
    ``names`` maps the keys of :data:`FIGURES`/:data:`EXTRA_FIGURES` to file
    names (default: those dicts).  Returns the paths written.
    """
    from . import plotting

    names = {**FIGURES, **EXTRA_FIGURES, **(names or {})}
    t, x, t_u, u = trajectories(problem, lam, integrator=integrator)
    target = problem.target
    bound = PAPER["rudder_bound"]
    if tag is None:
        tag = f"(variant {problem.variant}, omega = {problem.basis.omega:.3g} rad/s)"
    paths = []

    def save(fig, key):
        fig.set_size_inches(*FIGSIZE)
        fig.tight_layout()
        path = os.path.join(out, names[key])
        atomic_savefig(fig, path, dpi=DPI)
        _close(fig)
        paths.append(path)

    for b, alg in enumerate(ALGORITHMS):
        no = 1 + b
        save(plotting.plot_route(t, x[b], label=SHORT[alg], color=COLORS[alg], target=target,
                                 title=f"Fig. {no}: route, {LABELS[alg]}\n{tag}"), f"fig{no}")
        save(plotting.plot_states(t, x[b], label=SHORT[alg], color=COLORS[alg], target=target,
                                  title=f"Fig. {no + 2}: position and heading, {LABELS[alg]}\n{tag}"), f"fig{no + 2}")
        save(plotting.plot_rudder(t_u, u[b, :, 1], label=SHORT[alg], color=COLORS[alg], bound=bound,
                                  title=f"Fig. {no + 4}: rudder angle, {LABELS[alg]}\n{tag}"), f"fig{no + 4}")
    fig = None
    for b, alg in enumerate(ALGORITHMS):
        fig = plotting.plot_route(t, x[b], label=SHORT[alg], color=COLORS[alg], target=target,
                                  ax=None if fig is None else fig.axes[0],
                                  title=f"Route, single-task vs task-priority\n{tag}")
    save(fig, "route_both")
    fig = None
    for b, alg in enumerate(ALGORITHMS):
        fig = plotting.plot_rudder(t_u, u[b, :, 1], label=SHORT[alg], color=COLORS[alg], bound=bound,
                                   ax=None if fig is None else fig.axes[0],
                                   title=f"Rudder angle, single-task vs task-priority\n{tag}")
    save(fig, "rudder_both")
    if history is not None:
        fig = None
        for alg in ALGORITHMS:
            fig = plotting.plot_convergence(history[alg]["error_norm"], history[alg]["energy"], label=SHORT[alg],
                                            color=COLORS[alg], tol=tol, ax=None if fig is None else fig.axes,
                                            title=f"Convergence, single-task vs task-priority\n{tag}")
        save(fig, "convergence")
    return paths


def results_markdown(config: dict, rows: list[dict], *, stop_rows: list[dict] | None = None) -> str:
    """The ``results.md`` table (one row per algorithm)."""
    lines = [f"# torchplan paper: container ship, variant `{config['variant']}`", "",
             f"T = {config['T']:g} s, omega = {config['omega']:.6g} rad/s, RK4 dt = {config['dt']:g} s, "
             f"tol = {config['tol']:g}, max_iter = {config['max_iter']}, "
             f"extra_iterations = {config['extra_iterations']}, Jacobian: {config['jacobian']}; "
             f"both algorithms in one batch, gains {config['gains']}.", ""]

    def table(rows, heading):
        out = [heading, "",
               "| algorithm | status | iterations | final ‖e1‖ | λ | thrust [kN] | max abs δ [rad] | "
               "rudder energy ½λᵀQλ | time with abs δ > 0.175 | wall time [s] |",
               "|---|---|---:|---:|---|---:|---:|---:|---:|---:|"]
        for r in rows:
            lam = ", ".join(f"{v:.6g}" for v in r["lam"])
            out.append(f"| {SHORT[r['algorithm']]} | {r['status']} | {r['iterations']} | {r['error_norm']:.3e} | "
                       f"({lam}) | {r['thrust'] / 1e3:.6f} | {r['max_abs_rudder']:.4f} | {r['energy']:.4f} | "
                       f"{100 * r['fraction_outside_bound']:.1f} % | {r['wall_time']:.1f} |")
        return out + [""]

    if stop_rows is not None:
        lines += table(stop_rows, "## Stopped at primary convergence (||e1|| <= tol, the paper's rule)")
        lines += table(rows, f"## After up to {config['extra_iterations']} extra iterations")
    else:
        lines += table(rows, "## Results")
    lines += ["Wall time is that of the batched solve of both algorithms together.", "",
              "Figures: " + ", ".join(f"[{n}]({n})" for n in list(FIGURES.values()) + list(EXTRA_FIGURES.values())),
              ""]
    return "\n".join(lines)


def write_outputs(run: PaperRun, out: str) -> list[str]:
    """Figures, ``results.json`` and ``results.md`` of ``run`` into ``out``; returns the paths."""
    os.makedirs(out, exist_ok=True)
    paths = write_figures(out, problem=run.problem, lam=run.result.lam, history=run.history_dict(),
                          integrator=run.settings.integrator, tol=run.settings.tol)
    rows = run.rows("final")
    stop_rows = run.rows("stop") if run.config["extra_iterations"] > 0 else None
    doc = dict(config=run.config, results=rows, stop_at_primary=stop_rows, history=run.history_dict(),
               figures={**FIGURES, **EXTRA_FIGURES})
    jpath, mpath = os.path.join(out, "results.json"), os.path.join(out, "results.md")
    atomic_write_text(jpath, json.dumps(doc, indent=1) + "\n")
    atomic_write_text(mpath, results_markdown(run.config, rows, stop_rows=stop_rows))
    return paths + [jpath, mpath]


# ----------------------------------------------------------------------------- CLI
def add_parser(sub) -> None:
    """Register ``torchplan paper``."""
    p = sub.add_parser("paper", help="regenerate the paper's ship experiment (figures + results table)",
                       description="Run the single-task and the task-priority algorithm on the paper's "
                                   "container-ship case (one batch) and write Figs 1-6, a convergence figure, "
                                   "results.json and results.md.")
    p.add_argument("--out", default=os.path.join("results", "paper"), help="output folder (default results/paper)")
    p.add_argument("--variant", choices=["paper", "son-nomoto"], default="paper")
    p.add_argument("--omega", type=float, default=None, help="basis frequency [rad/s] (default 2*pi/T)")
    p.add_argument("--max-iter", type=int, default=1000)
    p.add_argument("--extra-iterations", type=int, default=0,
                   help="keep iterating up to N more times after primary convergence (default 0: the paper's rule)")
    p.add_argument("--tol", type=float, default=1e-6)
    p.add_argument("--jacobian", choices=["variational", "autograd"], default="variational")
    p.add_argument("--dt", type=float, default=2.0, help="RK4 step [s]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=True,
                   help="torch.compile the fused RK4 step (default; the first call compiles for ~10-30 s, then "
                        "~10x faster than eager; falls back to eager with a warning where compiling fails); "
                        "--no-compile: torchdiffeq's rk4, eager")
    p.set_defaults(func=cmd_paper)


def cmd_paper(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from .cli import CLIError

    if args.omega is not None and not (math.isfinite(args.omega) and args.omega > 0):
        raise CLIError(f"--omega: must be a positive frequency in rad/s, got {args.omega}; e.g. {2 * math.pi / PAPER['T']:.6g}")
    if args.max_iter < 0 or args.extra_iterations < 0:
        raise CLIError("--max-iter/--extra-iterations: must be non-negative integers")
    if not (math.isfinite(args.dt) and 0 < args.dt <= PAPER["T"]):
        raise CLIError(f"--dt: must be a step in (0, {PAPER['T']:g}] s, got {args.dt}")
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", torch.get_num_threads())))
    try:
        run = run_paper(args.variant, omega=args.omega, max_iter=args.max_iter,
                        extra_iterations=args.extra_iterations, tol=args.tol, jacobian=args.jacobian, dt=args.dt, compile=args.compile,
                        progress=not args.no_progress)
    except ValueError as exc:
        raise CLIError(str(exc).splitlines()[0]) from None
    paths = write_outputs(run, args.out)
    print(f"torchplan paper: variant {args.variant}, omega {run.config['omega']:.6g} rad/s, "
          f"RK4 dt = {args.dt:g} s, {run.wall_time:.1f} s")
    hdr = f"{'algorithm':<14} {'status':<10} {'iter':>5} {'||e1||':>10} {'thrust [N]':>12} {'max|delta|':>11} {'energy':>9} {'outside':>8}"
    print(hdr)
    print("-" * len(hdr))
    for r in run.rows("final"):
        print(f"{SHORT[r['algorithm']]:<14} {r['status']:<10} {r['iterations']:>5} {r['error_norm']:>10.3e} "
              f"{r['thrust']:>12.6g} {r['max_abs_rudder']:>11.4f} {r['energy']:>9.4f} "
              f"{100 * r['fraction_outside_bound']:>7.1f}%")
    print(f"wrote {len(paths)} files to {args.out}")
    return 0

"""The paper's container-ship experiment: ``torchplan paper`` (``docs/method.md``).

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

import json
import math
import os
import platform
from dataclasses import dataclass, field

import torch

from ..atomic import atomic_savefig, atomic_write_text
from ..integrate import Integrator, rollout
from ..planner import PlannerSettings
from ..result import PlanResult
from .batch import SolveConfig, paper_problem_set, solve_batch
from .problem import MODE_GAINS, PAPER, ShipProblem

__all__ = ["ALGORITHMS", "LABELS", "GAINS", "PaperRun", "run_paper", "write_outputs", "write_figures",
           "trajectories", "results_markdown", "FIGURES", "EXTRA_FIGURES"]

#: sample order of the batch
ALGORITHMS = ("single", "priority")
LABELS = {"single": "single-task (Jacobian pseudo-inverse)", "priority": "task-priority (end point > rudder energy)"}
SHORT = {"single": "single-task", "priority": "task-priority"}
#: per-sample gains (gamma_1, gamma_2); gamma_2 = 0 is the single-task algorithm
GAINS = tuple(MODE_GAINS[a] for a in ALGORITHMS)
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
              compile: bool = False, backend: str = "auto", device: str = "cpu") -> PaperRun:
    """Solve the paper's experiment with both algorithms in one batch of two.

    ``omega`` defaults to ``2 pi / T``; ``dt`` is the RK4 step [s];
    ``backend``/``compile`` choose the integrator
    (:class:`~torchplan.integrate.Integrator`).  The other options are
    :class:`~torchplan.ship.batch.SolveConfig` fields.
    """
    solve = SolveConfig(variant=variant, modes=ALGORITHMS, omega=omega, max_iter=max_iter, tol=tol, jacobian=jacobian,
                        dt=dt, extra_iterations=extra_iterations, backend=backend, compile=compile, device=device,
                        step="fixed")  # the paper's rule, whatever the library default
    group = solve_batch(paper_problem_set(), solve, progress=progress, history_lam=True).groups[0]
    problem = ShipProblem(variant=variant, omega=omega)
    res = group.result
    config = dict(variant=variant, omega=problem.basis.omega, omega_default=omega is None, T=problem.T,
                  x0=list(problem.x0), target=list(problem.target), lam0=list(problem.lam0),
                  gains=[list(g) for g in GAINS], sigma=list(problem.sigma), tol=tol, max_iter=max_iter,
                  extra_iterations=extra_iterations, jacobian=jacobian, dt=dt, backend=res.backend,
                  compiled=res.compiled, backend_fallback=res.fallback,
                  rudder_bound=PAPER["rudder_bound"], torch=torch.__version__, python=platform.python_version())
    return PaperRun(problem=problem, settings=solve.settings(), result=res, lam_history=res.history.lam,
                    wall_time=group.wall_time, config=config)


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

    bound = config.get("rudder_bound", PAPER["rudder_bound"])

    def table(rows, heading):
        out = [heading, "",
               "| algorithm | status | iterations | final ‖e1‖ [m] | λ [N, rad, rad, rad, rad] | thrust [kN] | "
               f"max abs δ [rad] | rudder energy ½λᵀQλ [rad² s] | time with abs δ > {bound:g} rad [% of T] | "
               "wall time [s] |",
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
    lines += ["‖e1‖ [m] is the norm of the end-point error (n − n_d [m], e − e_d [m], φ − φ_d [rad]), the heading "
              "error counted as metres; the rudder energy ½λᵀQλ = ½∫₀ᵀ δ(t)² dt [rad² s]; thrust Γ = λ₁ [N], "
              "δ(t) = λ₂ + λ₃ sin ωt + λ₄ cos ωt + λ₅ sin 2ωt [rad].", "",
              "Wall time is that of the batched solve of both algorithms together.", "",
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

"""Time to solution: ``torchplan bench --tts`` (``docs/benchmarks.md``, "Time to solution").

The same problems, solved to the end, by torchplan's step rules and by CasADi + IPOPT:

* **problems**: the first ``batch`` problems of the Monte Carlo distribution
  (:class:`~torchplan.studies.sampling.SamplerConfig` defaults, ``seed`` 2026), a
  :class:`~torchplan.ship.problem.ShipProblem` of the ``son-nomoto`` variant in priority mode (end
  point > rudder energy), RK4 step ``dt = 5`` s and ``discretisation_tol = inf`` as the Monte Carlo
  studies of the step rules measure the discrete problem (:mod:`torchplan.studies.step_rules`);
* **torchplan**: each rule of :data:`RULES` (``"adaptive"``; ``"priority"``, what the default ``"auto"`` runs here; the paper's
  ``"fixed"`` rule with ``max_iter = 1000``) on the whole batch in ONE call, one torch thread and
  one kernel worker, timed in wall and process-CPU seconds (the kernel is compiled and loaded by a
  warm-up call first, not timed);
* **IPOPT**: :class:`~torchplan.ship.ipopt.MultipleShootingIpopt` (direct multiple shooting on the
  same RK4 discretisation, JIT-compiled where a C compiler works, single-threaded), one problem
  after another on the first ``ipopt`` problems, started from the planner's ``lam0`` with the thrust
  held at ``lam0``'s (the problem the planner's rules solve when they keep the thrust): its rate
  per problem is extrapolated to the batch; for the energy columns IPOPT solves each problem again
  with the thrust fixed to each rule's own plan (as ``experiments/optimality_gap.py`` does),
  reusing the first solve where the thrust is the same number.

Success of every solve (torchplan and IPOPT alike): ``||h(x(T; lam)) - y_d|| <= tol`` (1e-6) on the
planner's end-point map (:func:`torchplan.endpoint_map`, the same RK4), for IPOPT also IPOPT's own
success.  Rates are problems per second of one core: ``problems / CPU seconds`` (every problem
counts, solved or not; ``solved_per_cpu_s``: the converged ones only); the wall-clock figures are
kept too (the machine may be shared).

:func:`run_tts` returns a JSON-ready dict; :func:`tts_table` formats it as the markdown table.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

from .bench_timing import _kernel_threads, _uptime, machine_info
from .summary import wilson_interval

__all__ = ["RULES", "tts_problems", "run_tts", "tts_table", "IPOPT_MISSING"]

#: label -> :meth:`~torchplan.ship.problem.ShipProblem.solve` overrides of each timed rule
RULES = {
    "adaptive": dict(step="adaptive"),
    "priority": dict(step="priority"),
    "fixed": dict(step="fixed", max_iter=1000),
}

#: what the table and the command line say when casadi cannot be imported
IPOPT_MISSING = "IPOPT: casadi is not installed (pip install 'torchplan[bench]'); the IPOPT row and columns are left out"


def tts_problems(batch: int, *, seed: int = 2026, variant: str = "son-nomoto", dt: float = 5.0, first: int = 0):
    """Problems ``first .. first + batch - 1`` of the Monte Carlo distribution (``SamplerConfig()``, ``seed``) as
    one :class:`~torchplan.ship.problem.ShipProblem` (x0 ``(B, 6)``, target ``(B, 3)``, lam0 ``(B, 5)``, float64),
    RK4 step ``dt``, ``discretisation_tol = inf``."""
    import torch

    from ..integrate import Integrator
    from ..planner import PlannerSettings
    from ..ship.problem import ShipProblem
    from .sampling import SamplerConfig, sample_problems

    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch: expected a positive integer, got {batch!r}")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt: expected a positive step [s], got {dt!r}")
    if isinstance(first, bool) or not isinstance(first, (int, np.integer)) or first < 0:
        raise ValueError(f"first: expected a problem id >= 0, got {first!r}")
    ps = sample_problems(SamplerConfig(), seed, np.arange(first, first + batch))
    if not np.all(ps.T == ps.T[0]):
        raise ValueError("the sampler's horizons differ; one batch needs one T")
    settings = PlannerSettings(integrator=Integrator(step_size=float(dt)), discretisation_tol=float("inf"))
    return ShipProblem(settings=settings, variant=variant, T=float(ps.T[0]), x0=torch.tensor(ps.x0),
                       target=torch.tensor(ps.target), lam0=torch.tensor(ps.lam0))


def _rate(n: int, seconds: float) -> float | None:
    return n / seconds if seconds > 0 else None


def _endpoint_errors(problem, lam: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """``||h(x(T; lam_i)) - y_d,i||`` on the planner's end-point map for ``lam (k, d)``, problems ``idx (k,)``."""
    import torch

    from ..jacobian import endpoint_map

    lam_t = torch.as_tensor(lam, dtype=torch.float64)
    x0 = torch.as_tensor(problem.x0, dtype=torch.float64)[idx]
    y = endpoint_map(problem.system, problem.basis, x0, lam_t, problem.T, integrator=problem.settings.integrator)
    e = (y - torch.as_tensor(problem.target, dtype=torch.float64)[idx]).norm(dim=1)
    return torch.where(torch.isfinite(e), e, torch.full_like(e, float("inf"))).numpy()


def _share(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return dict(solved=int(k), n=int(n), share=k / n if n else None, wilson95=[lo, hi])


def run_tts(*, batch: int = 1024, ipopt: int = 48, seed: int = 2026, variant: str = "son-nomoto", dt: float = 5.0,
            first: int = 0, rules=tuple(RULES), jit: bool = True, tol: float = 1e-6, ipopt_options: dict | None = None,
            notes: str | None = None, json_path: str | None = None, log=print) -> dict:
    """Time to solution of ``rules`` on ``batch`` problems and of IPOPT on the first ``ipopt`` of them.

    Keyword-only.  batch: problems of the torchplan batch (``>= 1``; the table is meant for
    ``>= 1024``); ipopt: problems IPOPT solves one after another (``0``: none; at most ``batch``);
    seed, variant, dt, first: the problems (:func:`tts_problems`; IPOPT takes the first ``ipopt`` of them); rules: labels of :data:`RULES`; jit:
    compile IPOPT's NLP to C; tol: the success tolerance on ``||e1||`` (the planner's); ipopt_options:
    replace entries of :data:`torchplan.ship.ipopt.IPOPT_OPTIONS`; notes: stored as ``notes``;
    json_path: the figures so far are written there after every section.

    Returns a dict with ``machine`` (cpu count, torch threads and version, casadi version, load),
    ``config``, ``torchplan`` (per rule: timings, rates, statuses, per-problem ``energy`` ``(B,)``,
    ``thrust`` ``(B,)``, ``converged`` ``(B,)``), ``ipopt`` (``None`` when casadi is missing, with
    ``ipopt_missing`` set; else build time, the held-thrust solves and, per rule, the solves at the
    plan's thrust), ``rows`` (the table, :func:`tts_table`) and ``load``.
    """
    import torch

    from ..atomic import atomic_write_json

    for r in rules:
        if r not in RULES:
            raise ValueError(f"rules: unknown {r!r}; expected some of {list(RULES)}")
    if not rules:
        raise ValueError("rules: need at least one rule")
    if isinstance(ipopt, bool) or not isinstance(ipopt, (int, np.integer)) or not 0 <= ipopt:
        raise ValueError(f"ipopt: expected a number of problems >= 0, got {ipopt!r}")
    problem = tts_problems(batch, seed=seed, variant=variant, dt=dt, first=first)  # checks batch, dt and first
    if ipopt > batch:
        raise ValueError(f"ipopt: at most the batch ({batch}) problems, got {ipopt}")
    torch.set_num_threads(1)  # before machine_info, which records the thread count
    t_all = time.perf_counter()
    out = dict(machine=machine_info("cpu"),
               config=dict(batch=int(batch), ipopt=int(ipopt), seed=int(seed), first=int(first), variant=variant, dt=float(dt),
                           T=float(problem.T), rules=list(rules), rule_settings={r: RULES[r] for r in rules},
                           mode="priority", tol=float(tol), discretisation_tol="inf", sampler="SamplerConfig()",
                           jit=bool(jit), kernel_threads=1),
               notes=notes, torchplan={}, ipopt=None, ipopt_missing=None, rows=[], load=[])
    out["machine"]["omp_num_threads"] = os.environ.get("OMP_NUM_THREADS")

    def load(section):
        try:
            out["load"].append(dict(section=section, time=time.perf_counter() - t_all, uptime=_uptime(),
                                    load_average=list(os.getloadavg())))
        except OSError:
            pass

    def save():
        out["total_time"] = time.perf_counter() - t_all
        if json_path:
            atomic_write_json(json_path, out)

    load("start")
    Q = problem.basis.gram(problem.sigma, problem.T)
    lam0 = problem.initial_lam().expand(batch, -1).numpy()
    # warm-up: the kernel is generated / loaded and the rules' code paths run once (not timed)
    with _kernel_threads("kernel/variational"):
        w0 = time.perf_counter()
        small = tts_problems(min(batch, 8), seed=seed, variant=variant, dt=dt, first=first)
        for r in rules:
            small.solve("priority", **dict(RULES[r], max_iter=2))
        out["warmup_wall"] = time.perf_counter() - w0
    for r in rules:
        with _kernel_threads("kernel/variational"):
            w0, c0 = time.perf_counter(), time.process_time()
            res = problem.solve("priority", **RULES[r])
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        lam = res.lam
        conv = (res.status == 0) & (res.error_norm <= tol)
        k = int(conv.sum())
        labels = res.status_labels()
        out["torchplan"][r] = dict(
            wall=wall, cpu=cpu, problems=int(batch), **_share(k, batch),
            problems_per_cpu_s=_rate(batch, cpu), problems_per_wall_s=_rate(batch, wall),
            solved_per_cpu_s=_rate(k, cpu), solved_per_wall_s=_rate(k, wall),
            statuses={s: labels.count(s) for s in sorted(set(labels))},
            evaluations_median=float(res.evaluations.double().median()) if res.evaluations is not None else None,
            evaluations_total=int(res.evaluations.sum()) if res.evaluations is not None else None,
            backend=res.backend, compiled=res.compiled, fallback=res.fallback,
            converged=conv.tolist(), energy=(0.5 * ((lam @ Q) * lam).sum(1)).tolist(), thrust=lam[:, 0].tolist(),
            error_norm=res.error_norm.tolist(), lam=lam[:ipopt].tolist())
        log(f"tts torchplan {r:<9} B={batch}: {wall:7.2f} s wall {cpu:7.2f} s cpu, solved {k}/{batch}, "
            f"{batch / cpu:8.1f} problems/s/core (cpu)")
        load(f"torchplan {r}")
        save()

    if ipopt > 0:
        try:
            import casadi
        except ImportError:
            casadi = None
        if casadi is None:
            out["ipopt_missing"] = IPOPT_MISSING
            log(IPOPT_MISSING)
        else:
            out["ipopt"] = _run_ipopt(problem, out, lam0, n=ipopt, jit=jit, tol=tol, ipopt_options=ipopt_options,
                                      log=log, save=save, load=load)
    out["rows"] = _rows(out)
    load("end")
    save()
    return out


def _run_ipopt(problem, out, lam0, *, n, jit, tol, ipopt_options, log, save, load) -> dict:
    from ..ship.ipopt import MultipleShootingIpopt

    ms = MultipleShootingIpopt(problem.system, problem.basis, problem.T, problem.settings.integrator.step_size,
                               sigma=problem.sigma, jit=jit, ipopt_options=ipopt_options)
    log(f"tts IPOPT: multiple shooting, {ms.steps} steps, {'JIT-compiled' if ms.compiled else 'CasADi VM'}, "
        f"build {ms.build_time:.1f} s")
    x0 = np.asarray(problem.x0, dtype=float)
    tg = np.asarray(problem.target, dtype=float)
    ip = dict(compiled=ms.compiled, build_time=ms.build_time, jit_error=getattr(ms, "jit_error", None),
              steps=ms.steps, options=ms.ipopt_options, problems=int(n), held=[], at_plan_thrust={})

    def finish(runs, idx):
        e = _endpoint_errors(problem, np.stack([r.lam for r in runs]), idx)
        rows = []
        for r, err in zip(runs, e):
            d = r.to_dict()
            d.update(endpoint_error=float(err), solved=bool(r.success and err <= tol))
            rows.append(d)
        return rows

    runs = []
    for i in range(n):  # the standalone solves: thrust held at lam0's
        runs.append(ms.solve(x0[i], tg[i], lam0[i]))
        log(f"tts IPOPT {i:>3}: {runs[-1].status} ({runs[-1].iterations} it, {runs[-1].cpu_time:.2f} s cpu)")
    ip["held"] = finish(runs, np.arange(n))
    held_thrust = lam0[:n, ms.held]
    k = sum(r["solved"] for r in ip["held"])
    cpu = sum(r["cpu_time"] for r in ip["held"])
    wall = sum(r["wall_time"] for r in ip["held"])
    ip.update(wall=wall, cpu=cpu, **_share(k, n), problems_per_cpu_s=_rate(n, cpu), problems_per_wall_s=_rate(n, wall),
              solved_per_cpu_s=_rate(k, cpu), solved_per_wall_s=_rate(k, wall))
    log(f"tts IPOPT held thrust: solved {k}/{n}, {cpu / n:.2f} s cpu per problem")
    load("ipopt held")
    out["ipopt"] = ip
    save()
    for rule, t in out["torchplan"].items():  # the energy reference: thrust fixed to each plan's own
        lam_p = np.asarray(t["lam"], dtype=float)
        conv = np.asarray(t["converged"][:n], dtype=bool)
        rows = []
        for i in range(n):
            if not conv[i]:
                rows.append(None)
                continue
            if np.array_equal(lam_p[i, ms.held], held_thrust[i]):
                rows.append(dict(ip["held"][i], reused_held=True))
                continue
            run = ms.solve(x0[i], tg[i], lam0[i], held=lam_p[i, ms.held])
            rows.append(dict(finish([run], np.array([i]))[0], reused_held=False))
        ip["at_plan_thrust"][rule] = rows
        log(f"tts IPOPT at the thrust of the {rule} plans: {sum(r is not None and r['solved'] for r in rows)} solved of "
            f"{int(conv.sum())} converged plans")
        load(f"ipopt {rule}")
        save()
    return ip


def _rows(out) -> list[dict]:
    """The table rows: one per rule, then IPOPT (its energy columns empty)."""
    ip = out["ipopt"]
    rows = []
    for rule, t in out["torchplan"].items():
        row = dict(solver=f"torchplan {rule}", problems=t["problems"], solved=t["solved"], share=t["share"],
                   wilson95=t["wilson95"], problems_per_cpu_s=t["problems_per_cpu_s"],
                   problems_per_wall_s=t["problems_per_wall_s"], solved_per_cpu_s=t["solved_per_cpu_s"],
                   energy_n=None, energy_ratio_median=None, energy_share_within_1pct=None,
                   energy_share_below=None, rate_ratio_cpu=None, rate_ratio_wall=None)
        if ip is not None:
            E = np.asarray(t["energy"])
            pairs = [(E[i], r["energy"]) for i, r in enumerate(ip["at_plan_thrust"].get(rule, [])) if r is not None and r["solved"]]
            if pairs:
                ratio = np.array([a / b for a, b in pairs])
                row.update(energy_n=len(pairs), energy_ratio_median=float(np.median(ratio)),
                           energy_share_within_1pct=float((ratio <= 1.01).mean()),
                           energy_share_below=float((ratio < 1.0 - 1e-6).mean()))
            else:
                row.update(energy_n=0)
            if ip["problems_per_cpu_s"]:
                row["rate_ratio_cpu"] = t["problems_per_cpu_s"] / ip["problems_per_cpu_s"]
                row["rate_ratio_wall"] = t["problems_per_wall_s"] / ip["problems_per_wall_s"]
        rows.append(row)
    if ip is not None:
        rows.append(dict(solver="IPOPT (multiple shooting" + (", JIT)" if ip["compiled"] else ", VM)"),
                         problems=ip["n"], solved=ip["solved"], share=ip["share"], wilson95=ip["wilson95"],
                         problems_per_cpu_s=ip["problems_per_cpu_s"], problems_per_wall_s=ip["problems_per_wall_s"],
                         solved_per_cpu_s=ip["solved_per_cpu_s"], energy_n=None, energy_ratio_median=None,
                         energy_share_within_1pct=None, energy_share_below=None, rate_ratio_cpu=1.0, rate_ratio_wall=1.0))
    return rows


def _f(v, fmt):
    return "—" if v is None else format(v, fmt)


def _pct(v):
    return "—" if v is None else f"{100 * v:.0f} %"


def tts_table(out: dict) -> str:
    """The markdown table of a :func:`run_tts` result (its ``rows``); a last line says when IPOPT is missing.

    Columns: problems; success (share with ``||e1|| <= tol``, 95 % Wilson interval); problems per CPU
    second (every problem, one core) and per wall second; solved problems per CPU second; on the
    problems of IPOPT's subset where the plan converged and IPOPT, with the plan's thrust, solved too:
    the median of ``E_plan / E_IPOPT`` (and how many), the share with ``E_plan <= 1.01 E_IPOPT``, the
    share with ``E_plan < (1 - 1e-6) E_IPOPT`` (IPOPT stopped at a worse local minimum); the rule's
    problems per CPU second over IPOPT's (thrust held at ``lam0``'s).
    """
    lines = ["| solver | problems | success (95 % Wilson) | problems / s / core (CPU) | problems / s (wall) | "
             "solved / s / core (CPU) | energy / IPOPT's, median (n) | within 1 % of IPOPT | below IPOPT | "
             "x IPOPT problems / s / core |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in out["rows"]:
        lo, hi = r["wilson95"]
        en = "—" if r["energy_n"] is None else (f"{_f(r['energy_ratio_median'], '.4f')} ({r['energy_n']})"
                                                 if r["energy_n"] else "— (0)")
        lines.append(f"| {r['solver']} | {r['problems']} | {r['solved']} = {100 * r['share']:.1f} % "
                     f"({100 * lo:.1f}-{100 * hi:.1f} %) | {_f(r['problems_per_cpu_s'], '.3g')} | "
                     f"{_f(r['problems_per_wall_s'], '.3g')} | {_f(r['solved_per_cpu_s'], '.3g')} | {en} | "
                     f"{_pct(r['energy_share_within_1pct'])} | {_pct(r['energy_share_below'])} | "
                     f"{_f(r['rate_ratio_cpu'], '.3g')} |")
    if out.get("ipopt_missing"):
        lines.append("")
        lines.append(out["ipopt_missing"])
    return "\n".join(lines)

"""The CasADi side of the benchmark (:mod:`torchplan.studies.bench`):
:class:`~torchplan.ship.baseline.CasadiShipPlanner` (compiled CasADi, per problem, plain loop)
on the paper problem and on the benchmark's random problems.
"""
from __future__ import annotations

from .bench_timing import sample_problems


def _baseline(dt, *, n_problems, iters, w1_iter, log):
    from ..ship.baseline import CasadiShipPlanner
    from ..ship.problem import paper_problem

    pp = paper_problem()
    cp = CasadiShipPlanner(pp.system, pp.basis, pp.T, dt, jit=True)
    log(f"baseline: CasADi {'JIT-compiled' if cp.compiled else 'VM (no compiler)'}, build {cp.build_time:.1f} s")
    out = dict(compiled=cp.compiled, build_time=cp.build_time, w1={}, w2={})
    for mode, gains in (("single", (0.08, 0.0)), ("priority", (0.08, 0.04))):
        r = cp.solve(list(pp.x0), list(pp.target), list(pp.lam0), gains, max_iter=w1_iter)
        out["w1"][mode] = dict(iterations=r.iterations, converged=r.converged, error_norm=r.error_norm,
                               wall=r.wall_time, cpu=r.cpu_time)
        log(f"  W1 {mode}: {r.iterations} it, ||e1|| {r.error_norm:.2e}, {r.wall_time:.2f} s wall, {r.cpu_time:.2f} s cpu")
    prob = sample_problems(n_problems, seed=0)
    x0, tg, l0 = prob.x0.numpy(), prob.target.numpy(), prob.lam0.numpy()
    w = c = 0.0
    it = 0
    for i in range(n_problems):
        r = cp.solve(x0[i], tg[i], l0[i], (0.08, 0.04), tol=1e-300, max_iter=iters)
        w, c, it = w + r.wall_time, c + r.cpu_time, it + r.iterations
    out["w2"] = dict(problems=n_problems, sample_iterations=it, wall=w, cpu=c,
                     rate_wall=it / w, rate_cpu=it / c)
    log(f"  W2 throughput: {it / w:.0f} sample-it/s wall, {it / c:.0f} cpu ({n_problems} problems x {iters} it)")
    return out, cp


def _baseline_converge(cp, n, max_iter):
    prob = sample_problems(n, seed=0)
    x0, tg, l0 = prob.x0.numpy(), prob.target.numpy(), prob.lam0.numpy()
    runs = [cp.solve(x0[i], tg[i], l0[i], (0.08, 0.04), max_iter=max_iter) for i in range(n)]
    return dict(problems=n, wall_per_problem=sum(r.wall_time for r in runs) / n,
                cpu_per_problem=sum(r.cpu_time for r in runs) / n,
                iterations_mean=sum(r.iterations for r in runs) / n,
                converged_fraction=sum(r.converged for r in runs) / n)


"""The small-batch path (``torchplan/planner/small.py``) against the batched rules, and what it serves.

The two paths take the same decisions, compared exactly (statuses, counters, freeing, restarts, which
history rows exist), but they do not round alike: NumPy's and torch's small solves, SVDs and products
differ in the last bits, and how they differ depends on the CPU (the BLAS/LAPACK kernels, the generated
C++ kernel's ``-march``).  So a plan is held not to a tolerance calibrated on one machine but to one
derived per sample from the conditioning of what is compared (:func:`_tolerances`):

* the *spread* of the batched rule itself: the same problems with ``lam0`` moved by whole ulps in
  :data:`K` directions (every coefficient +1 ulp, every coefficient -1 ulp, four random patterns of
  -2..2 ulps; one batched solve of ``K B`` samples), the largest deviation of each compared quantity
  over the directions, times :data:`SAFETY`.  It measures how much the search amplifies a
  rounding-sized change: a freed, restarted search up to ~1e-8 relative, a plain descent ~1e-15;
* plus a floor for a search that does not amplify (its spread can fall below its own rounding):
  ``SAFETY * eps * evaluations * kappa``, ``kappa`` the condition number of the row-weighted end-point
  Jacobian in relative coefficients, ``R J diag|lam|``, at the plan: one evaluation's rounding (~eps
  relative in the end point) moves a plan by up to ``kappa eps`` relative, and a search that does not
  amplify adds these up at most linearly over its evaluations.

The end point, the history rows and the held drift are held to what the coefficients' tolerance moves
them by (through ``|J| |lam|``, the quantity's scale, ``|lam|``), plus their own spread.  Comparisons of
the same arithmetic (a prepared rollout against the rollout, the state handed to a callback) stay exact.
"""
from dataclasses import dataclass, replace

import pytest
import torch
import torchplan as tp
from torchplan.integrate import PreparedRollout, rollout
from torchplan.jacobian import endpoint_jacobian
from torchplan.planner import PriorityStep, small
from torchplan.ship.problem import paper_problem
from torchplan.studies.bench_timing import sample_problems

from ..test_planner import UNI_INTEG, UNI_T, uni_setup

EPS = torch.finfo(torch.float64).eps
#: the margin on the measured spread and on the conditioning floor
SAFETY = 10.0
#: the directions of the ulp moves of lam0 (:func:`_moved`)
K = 6


def _moved(lam0: torch.Tensor, *, k: int = 2, seed: int = 0) -> torch.Tensor:
    """``(K B, d)``, direction-major: ``lam0 (B, d)`` with every coefficient moved by +1 ulp, by -1 ulp, then
    by ``K - 2`` random patterns of -k..k ulps (a zero coefficient stays zero: its ulp is a denormal)."""
    g = torch.Generator().manual_seed(seed)
    one = torch.ones(lam0.shape, dtype=torch.long)
    out = []
    for steps in [one, -one] + [torch.randint(-k, k + 1, lam0.shape, generator=g) for _ in range(K - 2)]:
        x = lam0.clone()
        for _ in range(int(steps.abs().max())):
            toward = steps.sign().to(x) * float("inf")
            x = torch.where((steps != 0) & (lam0 != 0), torch.nextafter(x, toward), x)
            steps = steps - steps.sign()
        out.append(x)
    return torch.cat(out)


@dataclass
class _Case:
    """``B`` planning problems for both paths: ``solve(x0, target, lam0)`` plans rows of them; the rest is
    for the end-point Jacobian at a plan (the conditioning floor)."""

    solve: object
    x0: torch.Tensor
    target: torch.Tensor
    lam0: torch.Tensor
    system: object
    basis: object
    T: float
    integrator: object

    def run(self):
        return self.solve(self.x0, self.target, self.lam0)

    def run_moved(self):
        return self.solve(self.x0.repeat(K, 1), self.target.repeat(K, 1), _moved(self.lam0))


def _ship_case(prob, mode, **kw):
    """``prob.solve(mode, **kw)`` (a :class:`~torchplan.ship.problem.ShipProblem`) as a :class:`_Case`."""
    rows = [torch.as_tensor(v, dtype=torch.float64) for v in (prob.x0, prob.target, prob.initial_lam())]
    B = max(t.shape[0] if t.dim() == 2 else 1 for t in rows)
    x0, target, lam0 = (t.expand(B, -1).clone() if t.dim() == 2 else t[None].expand(B, -1).clone() for t in rows)

    def solve(x0, target, lam0):
        return replace(prob, x0=x0, target=target, lam0=lam0).solve(mode, **kw)

    return _Case(solve, x0, target, lam0, prob.system, prob.basis, prob.T, prob.settings.integrator)


def _three(monkeypatch, case):
    """``(small path, batched path, batched path on the moved lam0)`` results of ``case``."""
    a = case.run()
    with monkeypatch.context() as m:
        m.setattr(small, "SMALL_BATCH", 0)
        b, c = case.run(), case.run_moved()
    return a, b, c


def _spread(x_c, x_b, scale=None):
    """``(B,)``: per sample the largest ``|x_c - x_b| / scale`` over the K directions (``x_c (K B, ...)``) and
    the trailing dimensions; NaN (a finished sample) counts 0."""
    dev = (x_c.reshape(K, *x_b.shape) - x_b).abs()
    if scale is not None:
        dev = dev / scale
    return dev.nan_to_num(0.0, posinf=float("inf")).reshape(K, x_b.shape[0], -1).amax(dim=(0, 2))


def _history_spread(h_c, h_b):
    """:func:`_spread` of a history quantity ``(I + 1, B, ...)``, over the rows both have."""
    n = min(h_c.shape[0], h_b.shape[0])
    B = h_b.shape[1]
    dev = (h_c[:n].reshape(n, K, B, -1) - h_b[:n].reshape(n, 1, B, -1)).abs()
    return dev.nan_to_num(0.0, posinf=float("inf")).permute(2, 0, 1, 3).reshape(B, -1).amax(1)


def _floor(case, b):
    """``(floor (B,), J (B, r, d))``: the conditioning floor (module docstring) and the end-point Jacobian at
    the plans of ``b``; no floor where ``kappa`` is not finite (a rank-deficient Jacobian: the spread alone)."""
    ev = endpoint_jacobian(case.system, case.basis, case.x0, b.lam, case.T, integrator=case.integrator)
    A = ev.J / ev.J.norm(dim=2, keepdim=True) * b.lam.abs()[:, None, :]
    s = torch.linalg.svdvals(A)
    kappa = s[:, 0] / s[:, -1]
    floor = SAFETY * EPS * b.evaluations.to(kappa) * kappa
    return torch.where(torch.isfinite(floor), floor, torch.zeros_like(floor)), ev.J


def _within(name, got, tol):
    assert (got <= tol).all(), f"{name}: path difference {got.tolist()} above the derived tolerance {tol.tolist()}"


def _tolerances(case, b, c):
    """``(lam (B,) relative, floor (B,), y (B, r) absolute, scale (B, d))``: the coefficients' tolerance
    ``SAFETY * spread + floor`` and what it moves the end point by (``|J| |lam|``) plus the end point's spread."""
    floor, J = _floor(case, b)
    scale = b.lam.abs().clamp_min(1e-300)
    lam = SAFETY * _spread(c.lam, b.lam, scale) + floor
    y_spread = (c.y_T.reshape(K, *b.y_T.shape) - b.y_T).abs().nan_to_num(0.0, posinf=float("inf")).amax(0)
    y = SAFETY * y_spread + (J.abs() @ b.lam.abs().unsqueeze(-1)).squeeze(-1) * lam[:, None]
    return lam, floor, y, scale


def _same_plan(a, b, c, case):
    """The same decisions (exactly) and the same plan within the derived tolerances; returns those."""
    assert a.status.tolist() == b.status.tolist()
    assert a.iterations.tolist() == b.iterations.tolist()
    assert a.evaluations.tolist() == b.evaluations.tolist()
    assert a.backend == b.backend and a.task_names == b.task_names
    lam, floor, y, scale = _tolerances(case, b, c)
    _within("lam", ((a.lam - b.lam).abs() / scale).amax(1).nan_to_num(0.0), lam)
    _within("y_T", (a.y_T - b.y_T).abs().nan_to_num(0.0), y)
    if b.history is not None:
        pairs = [(a.history.error_norm, b.history.error_norm, c.history.error_norm)]
        pairs += list(zip(a.history.task_values, b.history.task_values, c.history.task_values))
        for i, (x, z, w) in enumerate(pairs):
            assert torch.equal(torch.isnan(x), torch.isnan(z))
            size = z.abs().nan_to_num(0.0).reshape(z.shape[0], z.shape[1], -1).amax(dim=(0, 2))
            tol = SAFETY * _history_spread(w, z) + lam * size
            _within(f"history {i}", (x - z).abs().nan_to_num(0.0).reshape(z.shape[0], z.shape[1], -1)
                    .amax(dim=(0, 2)), tol)
    return lam, floor


def _same_priority_info(a, b, c, lam, floor):
    """Freeing, its time and the restarts exactly; the stationarity (a relative quantity) to its spread and
    the floor; the held drift ``lam - lam0`` to what the coefficients' tolerance allows."""
    for k in ("freed", "freed_at", "fallbacks"):
        assert torch.equal(a.info[k], b.info[k]), k
    sa, sb = a.info["stationarity"], b.info["stationarity"]
    assert torch.equal(torch.isnan(sa), torch.isnan(sb))
    _within("stationarity", (sa - sb).abs().nan_to_num(0.0), SAFETY * _spread(c.info["stationarity"], sb) + floor)
    da, db = a.info["held_drift"], b.info["held_drift"]  # |lam_H| <= max |lam|; each path rounds lam - lam0 once
    top = b.lam.abs().amax(1, keepdim=True)
    _within("held drift", (da - db).abs(), lam[:, None] * top + 2 * EPS * db.abs())


@pytest.mark.parametrize("step", ["adaptive", "fixed", "priority"])
@pytest.mark.parametrize("mode", ["priority", "single"])
def test_the_paper_case_plans_as_in_the_batched_rules(monkeypatch, step, mode):
    """B = 1, the three rules, both modes: the same decisions (statuses, updates, evaluations, history rows),
    the same plan to the derived tolerance (the priority rule: the same stationarity and held drift too)."""
    case = _ship_case(paper_problem("son-nomoto"), mode, step=step, history=True)
    a, b, c = _three(monkeypatch, case)
    assert a.converged.all()
    lam, floor = _same_plan(a, b, c, case)
    if step == "priority":
        _same_priority_info(a, b, c, lam, floor)


def _mc_case(variant, n, lo=0, **solve_kw):
    """The first ``n`` Monte Carlo problems (ids ``lo``...) that share the horizon of problem ``lo``, solved in
    priority mode with ``solve_kw``."""
    import numpy as np
    from torchplan.ship.batch import SolveConfig
    from torchplan.studies.sampling import SamplerConfig, sample_problems as draw

    cfg = SolveConfig(variant=variant)
    ps = draw(SamplerConfig(), 2026, np.arange(lo, lo + 3 * n))
    ps = ps.subset(ps.T == ps.T[0])
    T, settings = float(ps.T[0]), cfg.settings()

    def rows(a):
        return torch.tensor(a[:n], dtype=torch.float64)

    def solve(x0, target, lam0):
        return cfg.problem(T=T, x0=x0, target=target, lam0=lam0, settings=settings).solve("priority", **solve_kw)

    p = cfg.problem(T=T, x0=rows(ps.x0), target=rows(ps.target), lam0=rows(ps.lam0), settings=settings)
    return _Case(solve, rows(ps.x0), rows(ps.target), rows(ps.lam0), p.system, p.basis, T, settings.integrator)


@pytest.mark.slow
@pytest.mark.parametrize("rule", [
    dict(),  # the default: 7 of the 8 problems free the thrust
    dict(alpha_min=0.3),  # stalls: freed, then both restarts of the fallback, some end max_iter
    dict(alpha_min=0.3, fallback=("merit",)),
    dict(restart_on_free=False, kappa=None),
    dict(hold=False, quasi_newton=False, second_order_correction=False),
    dict(max_evaluations=25),  # budgets spent
    dict(free_after=8, window=0),  # freed by the clock, not by the progress test
])
def test_the_priority_rule_frees_and_restarts_as_in_the_batch(monkeypatch, rule):
    """Son-nomoto Monte Carlo problems (B = 8) under the priority rule and variants that exercise its
    branches: per sample the same decisions (statuses, updates, evaluations, freeing, restarts).  A freed
    search amplifies rounding (lam0 moved by a few ulps moves a plan by up to ~1e-8 relative in the batched
    rule itself, by how much depends on the direction and on the CPU's rounding), so each plan is held to
    the tolerance derived from that spread of the batched rule on its own sample (module docstring)."""
    step = PriorityStep(**rule)
    case = _mc_case("son-nomoto", 8, step=step, max_iter=500)
    a, b, c = _three(monkeypatch, case)
    lam, floor = _same_plan(a, b, c, case)
    _same_priority_info(a, b, c, lam, floor)
    if not rule:
        assert int(b.info["freed"].sum()) >= 6
    if rule.get("alpha_min"):
        assert int(b.info["fallbacks"].max()) == len(step.fallback)


def _uni_case(B, seed, lam0=None, **kw):
    """Unicycle problems (an end point, and a control energy with two gains) as a :class:`_Case`."""
    basis, x0, target, lam = uni_setup(B, seed=seed)
    lam = lam if lam0 is None else lam0
    lam = lam.expand(B, -1).clone() if lam.dim() == 2 else lam[None].expand(B, -1).clone()
    gains = kw.pop("gains")

    def solve(x0, target, lam0):
        tasks = [tp.EndpointTask(target), tp.ControlEnergyTask([1.0, 1.0])][: len(gains)]
        return tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, UNI_T, integrator=UNI_INTEG, gains=gains, **kw)

    return _Case(solve, x0, target, lam, tp.Unicycle(), basis, UNI_T, UNI_INTEG)


@pytest.mark.parametrize("step", ["adaptive", "fixed"])
def test_a_few_samples_plan_one_by_one_as_in_the_batch(monkeypatch, step):
    """Ship problems (B = 3) and unicycle problems with an energy task (B = 4, the fixed rule's first two
    ending max_iter): per sample as in the batch.  (A search that stalls until its budget runs out is
    no test: its accept/reject decisions follow the rounding, a 1-ulp change of lam0 moves them in
    either path.)"""
    ship = _ship_case(sample_problems(3, seed=5), "priority", step=step, history=True)
    a, b, c = _three(monkeypatch, ship)
    _same_plan(a, b, c, ship)
    uni = _uni_case(4, 2, step=step, gains=(0.3, 0.05), max_iter=60, history=True,
                    discretisation_tol=float("inf"))
    a, b, c = _three(monkeypatch, uni)
    _same_plan(a, b, c, uni)


def test_singular_and_diverged_samples_end_as_in_the_batch(monkeypatch):
    zero = torch.zeros(uni_setup(2, seed=6)[0].d, dtype=torch.float64)  # a rank-deficient start
    case = _uni_case(2, 6, lam0=zero, gains=(0.3,), step="fixed")
    a, b, c = _three(monkeypatch, case)
    assert a.status_labels() == b.status_labels() == ["singular", "singular"]
    _same_plan(a, b, c, case)
    assert torch.equal(a.lam, b.lam)  # neither path moved lam0: the same numbers by construction
    basis, x0, target, _ = uni_setup(2, seed=6)
    far = target.clone()
    far[1] = torch.tensor([1e200, 0.0, 0.0], dtype=torch.float64)  # an error that overflows: not finite
    with monkeypatch.context() as m:
        a = tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(far)], x0, zero + 0.3, UNI_T, integrator=UNI_INTEG,
                    gains=(0.3,), step="adaptive", max_iter=50)
        m.setattr(small, "SMALL_BATCH", 0)
        b = tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(far)], x0, zero + 0.3, UNI_T, integrator=UNI_INTEG,
                    gains=(0.3,), step="adaptive", max_iter=50)
    assert a.status_labels()[1] == b.status_labels()[1]
    assert a.status.tolist() == b.status.tolist() and a.evaluations.tolist() == b.evaluations.tolist()


def test_the_callback_sees_each_pass_with_copies(monkeypatch):
    prob = paper_problem("son-nomoto")
    seen = {}
    for path in ("small", "batched"):
        states = seen[path] = []
        with monkeypatch.context() as m:
            if path == "batched":
                m.setattr(small, "SMALL_BATCH", 0)
            res = tp.plan(prob.system, prob.basis, prob.tasks("priority"), prob.x0, prob.initial_lam(), prob.T,
                          settings=prob.settings.replace(step="adaptive"), gains=prob.gains, callback=states.append,
                          history_lam=True)
        assert [s.iteration for s in states] == list(range(int(res.evaluations[0])))
        assert all(s.index.tolist() == [0] for s in states)
        torch.testing.assert_close(states[0].lam, prob.initial_lam()[None])
        states[0].lam.add_(1.0)  # a copy: the plan does not change
        torch.testing.assert_close(res.history.lam[0], prob.initial_lam()[None])
    # the iterates of the two paths: to the spread of the batched rule's iterates and the floor (module docstring)
    case = _ship_case(prob, "priority", step="adaptive", history_lam=True)
    with monkeypatch.context() as m:
        m.setattr(small, "SMALL_BATCH", 0)
        c = case.run_moved()
    floor, _ = _floor(case, res)
    h_b, h_c = res.history.lam, c.history.lam  # (I + 1, 1, d), (I' + 1, K, d)
    n = min(h_b.shape[0], h_c.shape[0])
    spread = ((h_c[:n] - h_b[:n]).abs() / h_b[:n].abs().clamp_min(1e-300)).nan_to_num(0.0).amax()
    got_a, got_b = torch.cat([s.lam for s in seen["small"]]), torch.cat([s.lam for s in seen["batched"]])
    _within("iterates", ((got_a - got_b).abs() / got_b.abs().clamp_min(1e-300)).amax(), SAFETY * spread + floor)


def test_the_small_path_serves_only_what_it_implements(monkeypatch):
    """Constraint rows, another rule, a metric, a progress bar, float32, more than SMALL_BATCH samples: the
    batched path; the refinement after the adaptive rule runs as before."""
    taken = []
    real = small.small_batch_loop
    monkeypatch.setattr(small, "small_batch_loop", lambda *a, **k: taken.append(1) or real(*a, **k))
    prob = paper_problem("son-nomoto")
    prob.solve("priority", step="adaptive")
    assert taken == [1]
    prob.solve("priority")  # the default, auto: the priority rule here
    prob.solve("priority", step="priority")
    assert taken == [1, 1, 1]
    prob.solve("priority", step=PriorityStep(levenberg=True))  # a studied option: the batched rule only
    paper_problem("son-nomoto", rudder_bound=0.2, bound_method="constraint").solve("priority")
    prob.solve("priority", metric=torch.eye(prob.basis.d, dtype=torch.float64))
    sample_problems(small.SMALL_BATCH + 1, seed=1).solve("priority", max_iter=2)
    assert taken == [1, 1, 1]
    ref = prob.solve("priority", refine=3)
    assert taken == [1, 1, 1, 1] and ref.converged.all() and torch.isfinite(ref.info["stationarity"]).all()


def test_prepared_rollouts_are_the_rollouts():
    prob = paper_problem("son-nomoto")
    system, basis, integ = prob.system, prob.basis, prob.settings.integrator
    x0 = torch.tensor(prob.x0, dtype=torch.float64).repeat(3, 1)
    lam = prob.initial_lam().repeat(3, 1) * torch.tensor([[1.0], [1.01], [0.99]], dtype=torch.float64)
    for sens in (True, False):
        roll = PreparedRollout(system, basis, prob.T, integrator=integ, sensitivity=sens)
        for _ in range(2):  # the first call goes through rollout(), the second through the prepared kernel call
            got = roll(x0, lam)
            ref = rollout(system, basis, x0, lam, prob.T, integrator=integ, sensitivity=sens)
            assert torch.equal(got.x_T, ref.x_T) and got.backend == ref.backend == "kernel"
            assert (got.xi_T is None) == (not sens) and (not sens or torch.equal(got.xi_T, ref.xi_T))
        assert roll._fast is not None
    # autograd: not the kernel's, rollout() picks the reference (of dop853, the default's method: the fused backend)
    tr = roll(x0, lam.clone().requires_grad_(True))
    assert integ.resolved(prob.T).method == "dop853" and tr.backend == "fused"


def test_output_selection_only_where_h_is_the_declaring_class():
    ship = tp.ContainerShip("son-nomoto")
    assert ship.output_selection() == (0, 1, 2)
    assert tp.Unicycle().output_selection() == (0, 1, 2)

    class Other(tp.ContainerShip):
        def h(self, x):
            return x[:, 3:6]

    assert Other("son-nomoto").output_selection() is None
    assert paper_problem("son-nomoto", rudder_bound=0.2).system.output_selection() == (0, 1, 2)

"""The small-batch path (``torchplan/planner/small.py``) against the batched rules, and what it serves."""
import pytest
import torch
import torchplan as tp
from torchplan.integrate import PreparedRollout, rollout
from torchplan.planner import PriorityStep, small
from torchplan.ship.problem import paper_problem
from torchplan.studies.bench_timing import sample_problems

from ..test_planner import UNI_INTEG, UNI_T, uni_setup


def _both(monkeypatch, solve):
    """``(small path, batched path)`` results of ``solve()``."""
    a = solve()
    with monkeypatch.context() as m:
        m.setattr(small, "SMALL_BATCH", 0)
        b = solve()
    return a, b


def _same_plan(a, b, *, lam_rtol=1e-12):
    assert a.status.tolist() == b.status.tolist()
    assert a.iterations.tolist() == b.iterations.tolist()
    assert a.evaluations.tolist() == b.evaluations.tolist()
    torch.testing.assert_close(a.lam, b.lam, rtol=lam_rtol, atol=1e-14)
    torch.testing.assert_close(a.y_T, b.y_T, rtol=1e-12, atol=1e-10)
    assert a.backend == b.backend and a.task_names == b.task_names
    if b.history is not None:
        for x, y in [(a.history.error_norm, b.history.error_norm)] + list(zip(a.history.task_values,
                                                                              b.history.task_values)):
            assert torch.equal(torch.isnan(x), torch.isnan(y))
            torch.testing.assert_close(x, y, rtol=0, atol=lam_rtol * float(y[torch.isfinite(y)].abs().max()),
                                       equal_nan=True)


@pytest.mark.parametrize("step", ["adaptive", "fixed", "priority"])
@pytest.mark.parametrize("mode", ["priority", "single"])
def test_the_paper_case_plans_as_in_the_batched_rules(monkeypatch, step, mode):
    """B = 1, the three rules, both modes: the same decisions (statuses, updates, evaluations, history rows),
    the same plan to rounding (the priority rule: the same stationarity and held drift too)."""
    prob = paper_problem("son-nomoto")
    a, b = _both(monkeypatch, lambda: prob.solve(mode, step=step, history=True))
    assert a.converged.all()
    _same_plan(a, b)
    if step == "priority":
        _same_priority_info(a, b)


def _same_priority_info(a, b):
    for k in ("freed", "freed_at", "fallbacks"):
        assert torch.equal(a.info[k], b.info[k]), k
    torch.testing.assert_close(a.info["stationarity"], b.info["stationarity"], rtol=1e-6, atol=1e-12, equal_nan=True)
    torch.testing.assert_close(a.info["held_drift"], b.info["held_drift"], rtol=1e-6, atol=1e-6)


def _mc_problem(variant, n, lo=0):
    """The first ``n`` Monte Carlo problems (ids ``lo``...) that share the horizon of problem ``lo``."""
    import numpy as np
    from torchplan.ship.batch import SolveConfig
    from torchplan.studies.sampling import SamplerConfig, sample_problems as draw

    cfg = SolveConfig(variant=variant)
    ps = draw(SamplerConfig(), 2026, np.arange(lo, lo + 3 * n))
    ps = ps.subset(ps.T == ps.T[0])

    def rows(a, lam0_ulp=False):
        t = torch.tensor(a[:n], dtype=torch.float64)
        return torch.nextafter(t, 2 * t) if lam0_ulp else t

    return lambda ulp=False: cfg.problem(T=float(ps.T[0]), x0=rows(ps.x0), target=rows(ps.target),
                                         lam0=rows(ps.lam0, ulp), settings=cfg.settings())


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
    search is sensitive to rounding (a 1-ulp change of ``lam0`` moves a plan by up to 5e-7 relative in the
    batched rule itself), so each plan is held to ten times that spread of the batched rule on its own sample
    (and 1e-12 at least)."""
    make = _mc_problem("son-nomoto", 8)
    step = PriorityStep(**rule)
    a, b = _both(monkeypatch, lambda: make().solve("priority", step=step, max_iter=500))
    assert a.status.tolist() == b.status.tolist()
    assert a.iterations.tolist() == b.iterations.tolist() and a.evaluations.tolist() == b.evaluations.tolist()
    _same_priority_info(a, b)
    with monkeypatch.context() as m:
        m.setattr(small, "SMALL_BATCH", 0)
        c = make(ulp=True).solve("priority", step=step, max_iter=500)
    scale = b.lam.abs().clamp_min(1e-300)
    spread = ((c.lam - b.lam).abs() / scale).amax(1).nan_to_num(0.0)
    got = ((a.lam - b.lam).abs() / scale).amax(1).nan_to_num(0.0)
    assert (got <= 10 * spread + 1e-12).all(), (got, spread)
    if not rule:
        assert int(b.info["freed"].sum()) >= 6
    if rule.get("alpha_min"):
        assert int(b.info["fallbacks"].max()) == len(step.fallback)


@pytest.mark.parametrize("step", ["adaptive", "fixed"])
def test_a_few_samples_plan_one_by_one_as_in_the_batch(monkeypatch, step):
    """Ship problems (B = 3) and unicycle problems with an energy task (B = 4, the fixed rule's first two
    ending max_iter): per sample as in the batch.  (A search that stalls until its budget runs out is
    no test: its accept/reject decisions follow the rounding, a 1-ulp change of lam0 moves them in
    either path.)"""
    ship = sample_problems(3, seed=5)
    _same_plan(*_both(monkeypatch, lambda: ship.solve("priority", step=step, history=True)))
    basis, x0, target, lam0 = uni_setup(4, seed=2)
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask([1.0, 1.0])]

    def uni():
        return tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, UNI_T, integrator=UNI_INTEG, step=step,
                       gains=(0.3, 0.05), max_iter=60, history=True, discretisation_tol=float("inf"))

    a, b = _both(monkeypatch, uni)
    _same_plan(a, b, lam_rtol=1e-10)


def test_singular_and_diverged_samples_end_as_in_the_batch(monkeypatch):
    basis, x0, target, _ = uni_setup(2, seed=6)
    lam0 = torch.zeros(basis.d, dtype=torch.float64)  # a rank-deficient start
    a, b = _both(monkeypatch, lambda: tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(target)], x0, lam0, UNI_T,
                                              integrator=UNI_INTEG, gains=(0.3,), step="fixed"))
    assert a.status_labels() == b.status_labels() == ["singular", "singular"]
    _same_plan(a, b)
    far = target.clone()
    far[1] = torch.tensor([1e200, 0.0, 0.0], dtype=torch.float64)  # an error that overflows: not finite
    a, b = _both(monkeypatch, lambda: tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(far)], x0, lam0 + 0.3, UNI_T,
                                              integrator=UNI_INTEG, gains=(0.3,), step="adaptive", max_iter=50))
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
    torch.testing.assert_close(torch.cat([s.lam for s in seen["small"]]), torch.cat([s.lam for s in seen["batched"]]),
                               rtol=1e-12, atol=1e-12)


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
    # autograd: not the kernel's, rollout() picks the reference
    tr = roll(x0, lam.clone().requires_grad_(True))
    assert tr.backend == "torchdiffeq"


def test_output_selection_only_where_h_is_the_declaring_class():
    ship = tp.ContainerShip("son-nomoto")
    assert ship.output_selection() == (0, 1, 2)
    assert tp.Unicycle().output_selection() == (0, 1, 2)

    class Other(tp.ContainerShip):
        def h(self, x):
            return x[:, 3:6]

    assert Other("son-nomoto").output_selection() is None
    assert paper_problem("son-nomoto", rudder_bound=0.2).system.output_selection() == (0, 1, 2)

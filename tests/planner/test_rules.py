"""The step-rule interface: a new rule is one module plus one registry entry (``docs/architecture.md``)."""
import math
from dataclasses import dataclass

import pytest
import torch
import torchplan as tp
from torchplan.defaults import STEP_RULES
from torchplan.planner import AdaptiveStep, StepRule, make_rule
from torchplan.planner.update import priority_update
from torchplan.result import Status

from ..test_planner import UNI_INTEG, UNI_T, uni_setup


@dataclass(frozen=True)
class HalfNewton(StepRule):
    """A trivial rule: ``lam <- lam - step_length J1# e1`` (the primary task alone), every trial accepted."""

    name = "half-newton"
    step_length: float = 0.5

    def observe(self, problem, loop, active, z, ev):
        loop.accept(active, None, z, ev)
        go = loop.converge(active, ev.e1, ev.finite, problem.settings)
        if go.any():
            idx = active[go]
            step, _ = priority_update([t.select(go) for t in ev.tasks[:1]],
                                      torch.full((idx.numel(), 1), self.step_length, dtype=z.dtype))
            loop.trial[idx] = loop.lam[idx] - step
        return go


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(STEP_RULES, HalfNewton.name, HalfNewton)  # the one registry entry
    return HalfNewton


def _plan(basis, x0, target, lam0, **kw):
    return tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(target)], x0, lam0, UNI_T, integrator=UNI_INTEG,
                   max_iter=200, discretisation_tol=float("inf"), **kw)


def test_a_registered_rule_runs_in_the_planner_loop(registered, monkeypatch):
    """The trivial rule is the paper's single-task update with gain 0.5: the same plan to the last bit, the
    same counters, every sample converged; the callback sees one pass per iteration.  (The fixed rule on
    the batched path, as the registered rule runs: the small-batch path agrees to rounding only.)"""
    from torchplan.planner import small

    monkeypatch.setattr(small, "SMALL_BATCH", 0)
    basis, x0, target, lam0 = uni_setup(5, seed=3)
    seen = []
    mine = _plan(basis, x0, target, lam0, step="half-newton", gains=(1.0,), callback=lambda s: seen.append(s.iteration))
    fixed = _plan(basis, x0, target, lam0, step="fixed", gains=(0.5,))
    assert mine.converged.all(), mine.status_labels()
    assert torch.equal(mine.lam, fixed.lam) and torch.equal(mine.iterations, fixed.iterations)
    assert torch.equal(mine.evaluations, fixed.evaluations)
    assert seen == list(range(int(mine.iterations.max()) + 1))
    # a rule object with its own tuning, without the registry name
    slower = _plan(basis, x0, target, lam0, step=HalfNewton(step_length=0.25), gains=(1.0,))
    assert slower.converged.all() and (slower.iterations > mine.iterations).all()


def test_a_registered_rule_reaches_solve_config_and_the_command_line(registered, capsys):
    from torchplan.cli import main
    from torchplan.ship.batch import SolveConfig

    assert SolveConfig(step="half-newton").settings().rule == HalfNewton()
    argv = ["solve", "--T", "300", "--dt", "5", "--target", "991.5", "20", "0.02", "--no-compile", "--mode", "single",
            "--step", "half-newton", "--discretisation-tol", "1e-2", "--json"]
    assert main(argv) == 0
    import json

    row = json.loads(capsys.readouterr().out)["results"][0]
    assert row["status"] == "converged", row


def test_unknown_rules_and_bad_tuning_are_refused_with_the_argument_named():
    with pytest.raises(ValueError, match="step: expected one of .*'fixed', 'adaptive'"):
        tp.PlannerSettings(step="newton")
    with pytest.raises(ValueError, match="AdaptiveStep.kappa_primary: must be positive"):
        AdaptiveStep(kappa_primary=0.0)
    with pytest.raises(ValueError, match="AdaptiveStep.test: expected one of"):
        AdaptiveStep(test="armijo")
    with pytest.raises(ValueError, match="refine: the manifold refinement runs after the adaptive rule"):
        tp.PlannerSettings(step="fixed", refine=3)


def test_adaptive_tuning_is_a_field_that_changes_the_search():
    """``AdaptiveStep`` fields replace the former module constants: a stricter deviation test rejects more
    trials (more evaluations per accepted update) on the same problems; the default object is the default
    rule, bit for bit."""
    basis, x0, target, lam0 = uni_setup(6, seed=4)
    kw = dict(gains=(0.3,), column_scaling=False)
    default = _plan(basis, x0, target, lam0, step="adaptive", **kw)
    same = _plan(basis, x0, target, lam0, step=AdaptiveStep(), **kw)
    strict = _plan(basis, x0, target, lam0, step=AdaptiveStep(kappa_primary=0.01), **kw)
    assert default.converged.all() and strict.converged.all()
    assert torch.equal(default.lam, same.lam) and torch.equal(default.evaluations, same.evaluations)
    assert (strict.evaluations - strict.iterations).sum() > (default.evaluations - default.iterations).sum()


def test_a_rule_object_is_saved_and_rebuilt(tmp_path):
    basis, x0, target, lam0 = uni_setup(2, seed=5)
    res = _plan(basis, x0, target, lam0, step=AdaptiveStep(kappa_primary=0.3, fallback_evals=0), gains=(0.3,))
    path = tmp_path / "r.json"
    res.save(path)
    back = tp.PlanResult.load(path)
    settings = tp.PlannerSettings(**back.info["settings"])
    assert settings.rule == AdaptiveStep(kappa_primary=0.3, fallback_evals=0)
    assert make_rule({"rule": "fixed"}) == make_rule("fixed")
    assert set(back.status.tolist()) <= {int(s) for s in Status}


def test_auto_is_the_priority_rule_for_two_tasks_and_the_adaptive_rule_otherwise():
    """``step="auto"`` (the default): the priority rule for ``[primary, secondary]`` without refine / metric, else the
    adaptive rule; a default two-task solve reports the priority rule's per-sample info, a single-task one does not."""
    from torchplan.defaults import PLANNER
    from torchplan.planner.rules.fixed import FixedStep
    from torchplan.planner.rules.priority import PriorityStep

    assert PLANNER["step"] == "auto"
    s = tp.PlannerSettings()
    assert isinstance(s.rule_for(2), PriorityStep) and isinstance(s.rule_for(1), AdaptiveStep)
    assert isinstance(s.rule_for(3), AdaptiveStep) and isinstance(s.rule_for(2, secondary=False), AdaptiveStep)
    assert isinstance(tp.PlannerSettings(refine=5).rule_for(2), AdaptiveStep)
    assert isinstance(tp.PlannerSettings(metric=torch.eye(5, dtype=torch.float64)).rule_for(2), AdaptiveStep)
    assert isinstance(tp.PlannerSettings(step="fixed").rule_for(2), FixedStep)
    from torchplan.ship.problem import paper_problem

    prob = paper_problem("son-nomoto")
    two, one = prob.solve("priority"), prob.solve("single")
    assert two.converged.all() and one.converged.all()
    assert "freed" in two.info and float(two.info["stationarity"][0]) <= 1e-6
    assert "freed" not in one.info


def test_auto_on_a_batch_of_both_modes_gives_each_mode_its_own_rule():
    """Single-task rows (second gain 0) and priority rows in ONE ``step="auto"`` batch: each row gets what it gets
    alone (the adaptive rule / the priority rule): same lam, status, evaluations and history rows, the per-sample
    info scattered (the priority rule's stationarity on its rows, NaN on the others)."""
    from torchplan.ship.problem import paper_problem

    prob = paper_problem("son-nomoto")
    tasks = prob.tasks("priority")
    settings = dict(integrator=tp.Integrator(step_size=2.0), history=True)
    gains = torch.tensor([[0.08, 0.04], [0.08, 0.0], [0.08, 0.04]], dtype=torch.float64)
    both = tp.plan(prob.system, prob.basis, tasks, prob.x0, prob.initial_lam(), prob.T, gains=gains, **settings)
    alone = {g: tp.plan(prob.system, prob.basis, tasks, prob.x0, prob.initial_lam(), prob.T, gains=gains[[i]],
                        **settings) for i, g in enumerate(("p", "s"))}
    for i, key in ((0, "p"), (1, "s"), (2, "p")):
        a = alone[key]
        torch.testing.assert_close(both.lam[i], a.lam[0], rtol=1e-12, atol=0)
        assert int(both.status[i]) == int(a.status[0]) == int(Status.CONVERGED)
        assert int(both.evaluations[i]) == int(a.evaluations[0])
        rows = a.history.error_norm.shape[0]
        torch.testing.assert_close(both.history.error_norm[:rows, i], a.history.error_norm[:, 0], rtol=1e-9, atol=1e-10)
        assert torch.isnan(both.history.error_norm[rows:, i]).all()  # (batched vs single rounding near tol)
    assert int(alone["p"].evaluations[0]) < 40 < int(alone["s"].evaluations[0]) or "freed" in alone["p"].info
    assert "freed" not in alone["s"].info
    st = both.info["stationarity"]
    assert float(st[0]) <= 1e-6 and float(st[2]) <= 1e-6 and math.isnan(float(st[1]))
    assert both.info["settings"].step == "auto" and len(both.info["x0"]) == 3

"""The priority rule (``torchplan/planner/rules/priority.py``) on problems with known solutions."""
from __future__ import annotations

import math

import pytest
import torch

import torchplan as tp
from torchplan.defaults import STEP_RULES
from torchplan.jacobian import endpoint_jacobian
from torchplan.planner import make_rule
from torchplan.planner.rules.priority import PriorityStep
from torchplan.result import Status


class Linear(tp.AffineSystem):
    """``x1' = a x2 + c u1``, ``x2' = -k x1 - z x2 + u2`` (output the state): RK4's end point is affine in ``lam``."""

    n, m, r = 2, 2, 2

    def __init__(self, a: float, c: float, k: float = 0.0, z: float = 0.0):
        self.a, self.c, self.k, self.z = a, c, k, z

    def rhs(self, x, u, ops):
        return (self.a * x[1] + self.c * u[0], -self.k * x[0] - self.z * x[1] + u[1])

    def h(self, x):
        return x


T = 2.0
BASIS = tp.FourierBasis(2, 2, omega=2 * math.pi / T)  # d = 10: five coefficients per control
INTEG = tp.Integrator(step_size=0.05)
SIGMA = (0.0, 1.0)  # the energy weighs u2 only: u1's coefficients are the held set
W = BASIS.gram(SIGMA, T).abs().sum(1) > 0  # u2's five coefficients
RULE = PriorityStep(stationarity_tol=1e-10)


def _affine_map(system, x0):
    """``y(lam) = y0 + A lam`` of the discretised end point (exact: the system is linear)."""
    ep = endpoint_jacobian(system, BASIS, x0[None], torch.zeros(1, BASIS.d, dtype=torch.float64), T, integrator=INTEG)
    return ep.y[0], ep.J[0]


def _kkt(Q, A, b):
    """``argmin 1/2 lam^T Q lam  s.t.  A lam = b`` (``Q`` SPD, ``A`` full row rank) from the KKT system."""
    d, s = Q.shape[0], A.shape[0]
    K = torch.zeros(d + s, d + s, dtype=torch.float64)
    K[:d, :d], K[:d, d:], K[d:, :d] = Q, A.T, A
    return torch.linalg.solve(K, torch.cat([torch.zeros(d, dtype=torch.float64), b]))[:d]


def _plan(system, x0, target, lam0, **kw):
    return tp.plan(system, BASIS, [tp.EndpointTask(target), tp.ControlEnergyTask(SIGMA)], x0, lam0, T,
                   integrator=INTEG, step=kw.pop("step", RULE), tol=1e-10,
                   discretisation_tol=float("inf"), **kw)  # the discrete map's KKT point, not the continuous one


def test_registered_with_its_tuning_as_fields():
    assert STEP_RULES["priority"] == "torchplan.planner.rules.priority:PriorityStep"
    rule = make_rule("priority")
    assert isinstance(rule, PriorityStep) and make_rule(rule.spec()) == rule
    assert make_rule(dict(rule="priority", kappa=0.5)).kappa == 0.5
    with pytest.raises(ValueError, match="kappa"):
        PriorityStep(kappa=1.5)
    with pytest.raises(ValueError, match="window"):
        PriorityStep(window=-1)


def test_linear_quadratic_returns_the_kkt_solution_and_keeps_the_held_coefficients():
    """min 1/2 lam^T Q lam s.t. A lam = b with the unweighted (held) coefficients fixed at lam0: the closed-form
    KKT solution to 1e-10, stationarity reported, the held coefficients not moved at all, few evaluations."""
    system = Linear(a=1.0, c=0.5, k=1.5, z=0.2)
    x0 = torch.tensor([[0.3, -0.2], [0.0, 0.1]], dtype=torch.float64)
    target = torch.tensor([[1.0, 0.5], [-0.4, 1.2]], dtype=torch.float64)
    lam0 = torch.tensor([0.2, 0.1, -0.3, 0.05, 0.0] + [0.0] * 5, dtype=torch.float64)
    res = _plan(system, x0, target, lam0)
    assert res.converged.all(), res.status_labels()
    Q = BASIS.gram(SIGMA, T)
    for b in range(2):
        y0, A = _affine_map(system, x0[b])
        lam_w = _kkt(Q[W][:, W], A[:, W], target[b] - y0 - A[:, ~W] @ lam0[~W])
        torch.testing.assert_close(res.lam[b, W], lam_w, rtol=0, atol=1e-10)
    assert torch.equal(res.lam[:, ~W], lam0[~W].expand(2, -1))
    assert (res.info["stationarity"] <= 1e-10).all()
    assert not res.info["freed"].any() and torch.equal(res.info["held_drift"], torch.zeros(2, 5, dtype=torch.float64))
    assert (res.evaluations <= 6).all()  # Newton on a quadratic with linear constraints


@pytest.mark.parametrize("options", [
    dict(levenberg=True), dict(tangent_radius=0.1), dict(tangent_far=False), dict(alpha_far=0.25),
    dict(flow_steps=5, flow_max=2, window=2, progress=0.99), dict(free_weight_start=0.01, restart_on_free=False),
    dict(secondary_always=True, reg=1e4),
])
def test_the_studied_options_keep_the_kkt_solution_of_the_linear_quadratic_problem(options):
    """The options of the study (off by default) leave the answer of a well-posed problem as it was (to 1e-8; the
    ``secondary_always`` pull ``reg`` keeps the held coefficients within 1e-4 of ``lam0``)."""
    system = Linear(a=1.0, c=0.5, k=1.5, z=0.2)
    x0 = torch.tensor([[0.3, -0.2], [0.0, 0.1]], dtype=torch.float64)
    target = torch.tensor([[1.0, 0.5], [-0.4, 1.2]], dtype=torch.float64)
    lam0 = torch.tensor([0.2, 0.1, -0.3, 0.05, 0.0] + [0.0] * 5, dtype=torch.float64)
    res = _plan(system, x0, target, lam0, step=PriorityStep(stationarity_tol=1e-10, **options))
    assert res.converged.all(), res.status_labels()
    Q = BASIS.gram(SIGMA, T)
    for b in range(2):
        y0, A = _affine_map(system, x0[b])
        lam_w = _kkt(Q[W][:, W], A[:, W], target[b] - y0 - A[:, ~W] @ res.lam[b, ~W])
        torch.testing.assert_close(res.lam[b, W], lam_w, rtol=0, atol=1e-8)
    assert float((res.lam[:, ~W] - lam0[~W]).abs().max()) <= (1e-4 if options.get("secondary_always") else 0.0)


def test_held_coefficients_are_freed_only_where_the_primary_needs_them():
    """``x1' = u1``, ``x2' = -0.2 x2 + u2``: with u1 held, x1 cannot move.  The sample that asks x1 to stay frees u1 and
    moves only the coefficient the end point sees (u1's constant; its sin/cos integrate to zero); the one that
    asks nothing of x1 keeps u1 where it was.  Both weighted parts are the energy minimum given the held values."""
    system = Linear(a=0.0, c=1.0, z=0.2)
    x0 = torch.zeros(2, 2, dtype=torch.float64)
    target = torch.tensor([[0.7, -0.3], [0.0, 0.4]], dtype=torch.float64)
    lam0 = torch.zeros(10, dtype=torch.float64)
    res = _plan(system, x0, target, lam0)
    assert res.converged.all(), res.status_labels()
    assert res.info["freed"].tolist() == [True, False]
    assert abs(float(res.lam[0, 0]) - 0.7 / T) <= 1e-10 and float(res.lam[0, 1:5].abs().max()) <= 1e-12
    assert torch.equal(res.lam[1, ~W], lam0[~W])
    Q = BASIS.gram(SIGMA, T)
    for b in range(2):
        y0, A = _affine_map(system, x0[b])
        rows = A[:, W].norm(dim=1) > 1e-12  # u2 acts on x2 only
        rhs = (target[b] - y0 - A[:, ~W] @ res.lam[b, ~W])[rows]
        torch.testing.assert_close(res.lam[b, W], _kkt(Q[W][:, W], A[rows][:, W], rhs), rtol=0, atol=1e-10)


def test_a_zero_second_gain_asks_the_primary_only():
    system = Linear(a=1.0, c=0.5, k=1.5, z=0.2)
    x0 = torch.tensor([0.3, -0.2], dtype=torch.float64)
    target = torch.tensor([1.0, 0.5], dtype=torch.float64)
    lam0 = torch.tensor([0.2, 0.1, -0.3, 0.05, 0.0] + [0.0] * 5, dtype=torch.float64)
    res = _plan(system, x0.expand(2, -1), target, lam0, gains=torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=torch.float64))
    assert res.converged.all()
    assert math.isnan(float(res.info["stationarity"][0])) and float(res.info["stationarity"][1]) <= 1e-10
    E = 0.5 * ((res.lam @ BASIS.gram(SIGMA, T)) * res.lam).sum(1)
    assert float(E[1]) < float(E[0])  # only the second sample lowered its energy


@pytest.mark.parametrize("small_batch", [0, 8])
def test_a_sample_with_a_zero_second_gain_plans_as_alone_whatever_its_batch_mates(monkeypatch, small_batch):
    """A sample asking the primary only (second gain 0) has the merit theta, alone or next to samples that ask
    for the secondary task (before, its merit was the energy alone, and it took the penalty of its batch mates
    where it had some: alone it ended max_iter after 91 evaluations, next to one it converged in 20).  The same
    bits alone and in the batch; the single-task solve converges too."""
    from torchplan.planner import small
    from torchplan.ship.problem import paper_problem

    monkeypatch.setattr(small, "SMALL_BATCH", small_batch)
    prob = paper_problem("son-nomoto")
    g1, g2 = prob.gains[:2]

    def run(gains):
        B = len(gains)
        return tp.plan(prob.system, prob.basis, prob.tasks("priority"), torch.as_tensor(prob.x0, dtype=torch.float64).expand(B, -1),
                       prob.initial_lam().expand(B, -1), prob.T, settings=prob.settings.replace(step="priority"),
                       gains=torch.tensor(gains, dtype=torch.float64))

    mixed, alone = run([[g1, 0.0], [g1, g2]]), run([[g1, 0.0]])
    assert alone.status_labels() == ["converged"] and mixed.status_labels() == ["converged", "converged"]
    assert torch.equal(mixed.lam[:1], alone.lam) and mixed.evaluations[0] == alone.evaluations[0] == 20
    assert prob.solve("single", step="priority").status_labels() == ["converged"]


def test_more_than_two_tasks_are_refused():
    system = Linear(a=1.0, c=0.5)
    tasks = [tp.EndpointTask([1.0, 0.5]), tp.ControlEnergyTask(SIGMA), tp.ControlEnergyTask((1.0, 0.0))]
    with pytest.raises(ValueError, match="at most one secondary"):
        tp.plan(system, BASIS, tasks, [0.0, 0.0], torch.zeros(10), T, integrator=INTEG, step="priority",
                gains=(0.08, 0.04, 0.01))


@pytest.mark.parametrize("variant, energy", [("son-nomoto", 1.81885), ("paper", 102.6346)])
def test_paper_case_reaches_the_fixed_rules_energy_in_at_most_40_evaluations(variant, energy):
    """The fixed rule's (the paper's) energies, 1.81885 and 102.6346 at dt = 2 s, with the thrust at 300 kN."""
    from torchplan.ship.problem import paper_problem

    res = paper_problem(variant).solve("priority", step="priority", integrator=tp.Integrator(step_size=2.0))
    assert int(res.status[0]) == int(Status.CONVERGED)
    assert float(res.task_values[1][0, 0]) <= 1.0001 * energy
    assert int(res.evaluations[0]) <= 40
    assert float(res.info["held_drift"][0, 0]) == 0.0 and float(res.info["stationarity"][0]) <= 1e-6


def test_an_end_point_met_with_the_secondary_unfinished_is_its_own_status_never_converged():
    """A budget of 3 evaluations and a tangent step held to 1e-3 ||lam_W||: the (linear) end point is met exactly by
    the normal step, the energy is not stationary -> ``secondary_unmet`` with the stationarity in the message; the
    same problem with the budget the rule needs is ``converged``."""
    system = Linear(a=1.0, c=0.5, k=1.5, z=0.2)
    x0 = torch.tensor([0.3, -0.2], dtype=torch.float64)
    target = torch.tensor([1.0, 0.5], dtype=torch.float64)
    lam0 = torch.tensor([0.2, 0.1, -0.3, 0.05, 0.0] + [0.3] * 5, dtype=torch.float64)
    short = _plan(system, x0, target, lam0, step=PriorityStep(stationarity_tol=1e-10, max_evaluations=3,
                                                              tangent_radius=1e-3))
    assert short.status_labels() == ["secondary_unmet"], short.message
    assert float(short.error_norm[0]) <= 1e-10 and float(short.info["stationarity"][0]) > 1e-10
    assert "secondary_unmet" in short.message[0] and "stationarity" in short.message[0]
    assert not bool(short.converged[0])
    full = _plan(system, x0, target, lam0, step=PriorityStep(stationarity_tol=1e-10, max_evaluations=3))
    assert full.status_labels() == ["converged"], full.message


def test_a_stalled_freed_search_restarts_before_it_gives_up():
    """Ship problem 449 of the Monte Carlo distribution (son-nomoto, dt = 5 s): the freed search stalls; without
    restarts the sample ends ``max_iter``, with the default ``fallback`` it converges both levels, and the restarts
    it took are reported."""
    import numpy as np

    from torchplan.ship.problem import ShipProblem
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    ps = sample_problems(SamplerConfig(), 2026, np.array([449]))
    prob = ShipProblem(variant="son-nomoto", T=float(ps.T[0]), x0=torch.tensor(ps.x0), target=torch.tensor(ps.target),
                       lam0=torch.tensor(ps.lam0),
                       settings=tp.PlannerSettings(integrator=tp.Integrator(step_size=5.0), discretisation_tol=math.inf))
    none = prob.solve("priority", step=PriorityStep(fallback=()))
    assert none.status_labels() == ["max_iter"] and bool(none.info["freed"][0])
    assert int(none.info["fallbacks"][0]) == 0
    res = prob.solve("priority", step="priority")
    assert res.status_labels() == ["converged"], res.message
    assert int(res.info["fallbacks"][0]) >= 1 and float(res.info["stationarity"][0]) <= 1e-6
    with pytest.raises(ValueError, match="fallback"):
        PriorityStep(fallback=("again",))


def test_the_same_batch_gives_the_same_bits_twice():
    """32 Monte Carlo ship problems (son-nomoto, dt = 5 s) solved three times in one process: identical ``lam``
    (the default least-squares driver of the multipliers, ``gelsy``, varied in the last bits run to run)."""
    import numpy as np

    from torchplan.ship.problem import ShipProblem
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    ps = sample_problems(SamplerConfig(), 2026, np.arange(32))
    prob = ShipProblem(variant="son-nomoto", T=float(ps.T[0]), x0=torch.tensor(ps.x0), target=torch.tensor(ps.target),
                       lam0=torch.tensor(ps.lam0),
                       settings=tp.PlannerSettings(integrator=tp.Integrator(step_size=5.0), discretisation_tol=math.inf))
    runs = [prob.solve("priority", step="priority") for _ in range(3)]
    for r in runs[1:]:
        assert torch.equal(r.lam, runs[0].lam) and torch.equal(r.evaluations, runs[0].evaluations)


def _unicycle_priority(lam0, **kw):
    from torchplan.testing.problems import reachable_unicycle

    basis, x0, _, target = reachable_unicycle(2, 5, T=4.0, integrator=tp.Integrator(method="dop853", step_size=0.1))
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask((1.0, 1.0))]
    return tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, 4.0, integrator=tp.Integrator(method="dop853", step_size=0.1),
                   step=PriorityStep(stationarity_tol=1e-8), tol=1e-10, discretisation_tol=float("inf"), **kw)


def test_hessian0_starts_the_quasi_newton_model_and_nan_rows_or_the_objectives_hessian_change_nothing(monkeypatch):
    """``hessian0`` replaces the first quasi-Newton matrix: the energy's own Hessian (what the rule starts from
    without it) or NaN rows give the same bits as no ``hessian0``; a converged plan's Lagrangian Hessian
    (:attr:`Sensitivity.hessian`), given to a start moved off that plan, needs fewer evaluations than the
    energy's Hessian on both samples (here 7 and 5 against 12 and 7; started at the raw Lagrangian Hessian,
    indefinite off the solution set, the first sample took 268)."""
    from torchplan.planner import small
    from torchplan.testing.problems import UNICYCLE_LAM0

    monkeypatch.setattr(small, "SMALL_BATCH", 0)  # the batched rule: hessian0 always takes it
    lam0 = torch.tensor(UNICYCLE_LAM0, dtype=torch.float64)
    plain = _unicycle_priority(lam0)
    assert plain.converged.all()
    Q = tp.ControlEnergyTask((1.0, 1.0)).bind(tp.Unicycle(), plain.info["basis"], 4.0, batch_size=2,
                                               dtype=torch.float64, device="cpu").hessian()
    for H0 in (Q, torch.full((2,) + Q.shape, float("nan"), dtype=torch.float64)):
        same = _unicycle_priority(lam0, hessian0=H0)
        assert torch.equal(same.lam, plain.lam) and torch.equal(same.evaluations, plain.evaluations)
    moved = plain.lam + 0.01 * torch.randn(plain.lam.shape, generator=torch.Generator().manual_seed(1),
                                           dtype=torch.float64)
    cold = _unicycle_priority(moved)
    warm = _unicycle_priority(moved, hessian0=plain.sensitivity().hessian)
    assert cold.converged.all() and warm.converged.all()
    assert (warm.evaluations < cold.evaluations).all(), (warm.evaluations, cold.evaluations)
    assert torch.allclose(warm.lam, cold.lam, rtol=0, atol=1e-5 * float(cold.lam.abs().max()))


def test_a_bad_hessian0_is_refused_with_its_shape_or_samples():
    from torchplan.testing.problems import UNICYCLE_LAM0

    lam0 = torch.tensor(UNICYCLE_LAM0, dtype=torch.float64)
    d = lam0.shape[-1]
    with pytest.raises(ValueError, match=r"hessian0: expected shape \(2, %d, %d\)" % (d, d)):
        _unicycle_priority(lam0, hessian0=torch.eye(d + 1, dtype=torch.float64))
    bad = torch.eye(d, dtype=torch.float64).repeat(2, 1, 1)
    bad[1, 0, 0] = float("inf")
    with pytest.raises(ValueError, match=r"hessian0: infinite entries in samples \[1\]"):
        _unicycle_priority(lam0, hessian0=bad)

"""Planner: batch semantics, frozen samples, statuses, validation."""

import pytest
import torch
import torchplan as tp

from .helpers import reachable_unicycle_problem

UNI_T = 1.0
UNI_INTEG = tp.Integrator(step_size=0.05)


def uni_setup(B, seed=0):
    return reachable_unicycle_problem(B, seed, T=UNI_T, integrator=UNI_INTEG)


def uni_plan(basis, x0, target, lam0, **kw):
    kw.setdefault("gains", (0.3, 0.05))
    kw.setdefault("max_iter", 300)
    kw.setdefault("step", "fixed")  # the paper's rule unless a test asks for another
    kw.setdefault("discretisation_tol", float("inf"))  # the discrete algorithm on a coarse grid (check: planner/test_check.py)
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask([1.0, 1.0])]
    return tp.plan(tp.Unicycle(), basis, tasks[: len(kw["gains"])], x0, lam0, UNI_T, integrator=UNI_INTEG, **kw)


def test_unicycle_random_reachable_targets_converge():
    basis, x0, target, lam0 = uni_setup(16)
    res = uni_plan(basis, x0, target, lam0, gains=(0.5,))
    assert res.converged.all(), res.status_labels()
    assert (res.error_norm <= 1e-6).all()
    # the returned lam really reaches the target
    y = tp.rollout(tp.Unicycle(), basis, x0, res.lam, UNI_T, integrator=UNI_INTEG).x_T
    assert (y - target).norm(dim=1).max().item() <= 1e-6


@pytest.mark.parametrize("mode_gains", [(0.3,), (0.3, 0.05)], ids=["single", "priority"])
def test_batch_equals_single_solves(mode_gains):
    basis, x0, target, lam0 = uni_setup(8, seed=1)
    batch = uni_plan(basis, x0, target, lam0, gains=mode_gains)
    for k in range(8):
        one = uni_plan(basis, x0[k], target[k], lam0, gains=mode_gains)
        assert one.status[0] == batch.status[k]
        assert one.iterations[0] == batch.iterations[k]
        torch.testing.assert_close(one.lam[0], batch.lam[k], rtol=1e-9, atol=1e-12)


def test_converged_samples_are_frozen():
    basis, x0, target, lam0 = uni_setup(6, seed=2)
    res = uni_plan(basis, x0, target, lam0, history=True)
    assert res.converged.all()
    h = res.history.error_norm  # (I+1, B)
    assert h.shape == (int(res.iterations.max()) + 1, 6)
    for k in range(6):
        it = int(res.iterations[k])
        assert h[it, k].item() == res.error_norm[k].item() <= 1e-6
        assert torch.isnan(h[it + 1:, k]).all()  # not evaluated again
        assert (h[:it, k] > 1e-6).all()
    # a longer budget does not move converged samples
    res2 = uni_plan(basis, x0, target, lam0, max_iter=1000)
    torch.testing.assert_close(res.lam, res2.lam, rtol=0, atol=0)


def test_single_mode_is_priority_with_zero_secondary_gain():
    basis, x0, target, lam0 = uni_setup(3, seed=4)
    a = uni_plan(basis, x0, target, lam0, gains=(0.3,))
    b = uni_plan(basis, x0, target, lam0, gains=(0.3, 0.0))
    torch.testing.assert_close(a.lam, b.lam, rtol=0, atol=0)


def test_per_sample_gains():
    basis, x0, target, lam0 = uni_setup(2, seed=5)
    g = torch.tensor([[0.3, 0.0], [0.3, 0.05]], dtype=torch.float64)
    both = uni_plan(basis, x0, target, lam0, gains=g)
    single = uni_plan(basis, x0[0], target[0], lam0, gains=(0.3,))
    prio = uni_plan(basis, x0[1], target[1], lam0, gains=(0.3, 0.05))
    torch.testing.assert_close(both.lam[0], single.lam[0], rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(both.lam[1], prio.lam[0], rtol=1e-12, atol=1e-14)


def test_priority_update_formula_two_tasks():
    """The update equals g1 J1# e1 + g2 (I - J1# J1) J2# e2 written out with the SVD pseudo-inverse."""
    gen = torch.Generator().manual_seed(7)
    J1 = torch.randn(5, 3, 6, generator=gen, dtype=torch.float64)
    J2 = torch.randn(5, 1, 6, generator=gen, dtype=torch.float64)
    e1 = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    e2 = torch.randn(5, 1, generator=gen, dtype=torch.float64)
    evals = [tp.TaskEval(value=e1, error=e1, jacobian=J1), tp.TaskEval(value=e2, error=e2, jacobian=J2)]
    gains = torch.tensor([[0.08, 0.04]], dtype=torch.float64).expand(5, 2)
    step, singular = tp.priority_update(evals, gains)
    P1 = torch.eye(6, dtype=torch.float64) - torch.linalg.pinv(J1) @ J1
    ref = 0.08 * (torch.linalg.pinv(J1) @ e1[..., None])[..., 0] + 0.04 * (P1 @ torch.linalg.pinv(J2) @ e2[..., None])[..., 0]
    torch.testing.assert_close(step, ref, rtol=1e-10, atol=1e-12)
    assert not singular.any()
    # the secondary term lies in the null space of J1
    sec = step - 0.08 * (torch.linalg.pinv(J1) @ e1[..., None])[..., 0]
    assert (J1 @ sec[..., None]).abs().max().item() < 1e-12


def test_singular_status_at_zero_control_and_damping():
    """Unicycle with lam0 = 0: the end-point Jacobian is rank deficient."""
    basis, x0, target, _ = uni_setup(2, seed=6)
    lam0 = torch.zeros(basis.d, dtype=torch.float64)
    res = uni_plan(basis, x0, target, lam0, gains=(0.3,))
    assert res.status_labels() == ["singular", "singular"]
    assert res.iterations.tolist() == [0, 0]
    torch.testing.assert_close(res.lam, torch.zeros(2, basis.d, dtype=torch.float64))
    damped = uni_plan(basis, x0, target, lam0, gains=(0.3,), damping=1e-3, max_iter=600)
    assert damped.converged.all(), damped.status_labels()


def test_non_finite_sample_diverges_without_spoiling_others():
    class Blowup(tp.Unicycle):
        """NaN dynamics for states with x > 5 (sample 1 is pushed there)."""

        def linearize(self, x, u):
            F, A, G = super().linearize(x, u)
            bad = (x[:, 0] > 5.0)[:, None]
            return torch.where(bad, torch.nan, F), A, G

    basis, x0, target, lam0 = uni_setup(3, seed=8)
    target = target.clone()
    target[1] = torch.tensor([50.0, 0.0, 0.0])
    integ = tp.Integrator(step_size=0.05, backend="torchdiffeq")  # one backend for both (the kernel declines Blowup)
    res = tp.plan(Blowup(), basis, [tp.EndpointTask(target)], x0, lam0, UNI_T, gains=(0.3,), integrator=integ, max_iter=300,
                  step="fixed")
    ref = tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(target[[0, 2]])], x0[[0, 2]], lam0, UNI_T, gains=(0.3,),
                  integrator=integ, max_iter=300, step="fixed")
    assert res.status_labels()[1] == "diverged"
    torch.testing.assert_close(res.lam[[0, 2]], ref.lam, rtol=0, atol=0)


def test_max_iter_status():
    basis, x0, target, lam0 = uni_setup(2, seed=9)
    res = uni_plan(basis, x0, target, lam0, max_iter=3)
    assert res.status_labels() == ["max_iter", "max_iter"]
    assert res.iterations.tolist() == [3, 3]


def test_extra_iterations_keep_lowering_the_secondary_task():
    basis, x0, target, lam0 = uni_setup(2, seed=10)
    stop = uni_plan(basis, x0, target, lam0)
    more = uni_plan(basis, x0, target, lam0, extra_iterations=50, max_iter=1000)
    assert more.converged.all()
    assert (more.iterations == stop.iterations + 50).all()
    assert (more.task_values[1] < stop.task_values[1]).all()


# ------------------------------------------------------------------ validation
def _plan_ship(**kw):
    args = dict(system=tp.ContainerShip(), basis=tp.ShipBasis.for_horizon(100.0),
                tasks=[tp.EndpointTask([100.0, 0.0, 0.0])], x0=[0, 0, 0, 2.0, 0, 0], lam0=[3e5, 0, 0, 0, 0], T=100.0)
    settings = dict(max_iter=0, gains=(0.1,))
    settings.update(kw.pop("settings", {}))
    args.update(kw)
    return tp.plan(args.pop("system"), args.pop("basis"), args.pop("tasks"), args.pop("x0"), args.pop("lam0"),
                   args.pop("T"), **settings)


@pytest.mark.parametrize("kw,match", [
    (dict(x0=[0, 0, 0, 2.0, 0]), r"x0: expected 6 entries"),
    (dict(x0=[[0, 0, 0, 2.0, 0, 0], [0, 0, 0, 0, 0, 0]]), r"x0: .*zero speed.*samples \[1\]"),
    (dict(x0=[[0, 0, 0, 2.0, 0, 0], [0, float("nan"), 0, 2.0, 0, 0]]), r"x0: non-finite .*samples \[1\]"),
    (dict(lam0=[3e5, 0, 0, 0]), r"lam0: expected 5 entries"),
    (dict(lam0=[[3e5, 0, 0, 0, 0], [1, 2, 3, float("inf"), 0]]), r"lam0: non-finite .*samples \[1\]"),
    (dict(tasks=[tp.EndpointTask([[1.0, 2.0, 3.0]] * 3)], lam0=[[3e5, 0, 0, 0, 0]] * 2), r"batch size"),
    (dict(tasks=[tp.EndpointTask([1.0, 2.0])]), r"target: expected 3 entries"),
    (dict(T=0.0), r"T: must be positive"),
    (dict(T=-5.0), r"T: must be positive"),
    (dict(settings=dict(gains=(-0.1,))), r"gains: must be non-negative"),
    (dict(settings=dict(gains=(0.1, 0.2))), r"gains: expected one gain per task"),
    (dict(settings=dict(tol=0.0)), r"tol: must be positive"),
    (dict(settings=dict(max_iter=-1)), r"max_iter"),
    (dict(settings=dict(jacobian="fd")), r"jacobian"),
    (dict(tasks=[]), r"tasks"),
    (dict(basis=tp.FourierBasis(3, 0, omega=1.0)), r"basis: has 3 controls"),
])
def test_validation_errors_name_the_argument(kw, match):
    with pytest.raises(ValueError, match=match):
        _plan_ship(**kw)


def test_mixed_dtypes_rejected():
    with pytest.raises(ValueError, match="dtype"):
        _plan_ship(x0=torch.tensor([0, 0, 0, 2.0, 0, 0], dtype=torch.float32),
                   lam0=torch.tensor([3e5, 0, 0, 0, 0], dtype=torch.float64))


def test_float32_inputs_give_float32_result():
    basis, x0, target, lam0 = uni_setup(2, seed=11)
    res = tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(target.float())], x0.float(), lam0.float(), UNI_T,
                  gains=(0.3,), integrator=UNI_INTEG, max_iter=5, tol=1e-3)
    assert res.lam.dtype == torch.float32 and res.error_norm.dtype == torch.float32


# ------------------------------------------------------------------ adaptive step rule
def _accepted_errors(res, k):
    """The ||e1|| sequence of sample k's accepted iterates (adaptive history rows repeat on rejected trials)."""
    h = res.history.error_norm[:, k]
    h = h[~torch.isnan(h)].tolist()
    out = [h[0]]
    for v in h[1:]:
        if v != out[-1]:
            out.append(v)
    return out


def test_adaptive_converges_quadratically_near_the_solution():
    """Every accepted step, over the whole run (errors from 2 m down): ||e1|| decreases, and e_{k+1} <= C e_k^2
    with C = 10 /m (observed at most 6.9) down to the rounding floor (steps landing below 1e-14 m are not
    checked: there the error is rounding).  Far from the solution that bound is weak and the decrease is what
    counts; near it, it is Newton's quadratic rate, which the fixed gain (e_{k+1} / e_k = 0.5) breaks as soon as
    e_k < 0.05 m."""
    basis, x0, target, lam0 = uni_setup(8, seed=12)
    res = uni_plan(basis, x0, target, lam0, gains=(0.5,), step="adaptive", column_scaling=False, history=True, tol=1e-10)
    assert res.converged.all(), res.status_labels()
    near = 0
    for k in range(8):
        e = _accepted_errors(res, k)
        assert len(e) == int(res.iterations[k]) + 1
        assert e[-1] <= 1e-10
        for a, b in zip(e[:-1], e[1:]):
            assert b < a, (k, e)
            if b > 1e-14:
                assert b <= 10.0 * a * a, (k, a, b, e)
                near += a < 1e-2  # steps where the bound is far tighter than any linear rate
    assert near >= 8
    assert res.iterations.max().item() <= 9  # fixed gain 0.5 needs ~30 at tol 1e-10


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["son-nomoto", "paper"])
def test_adaptive_converges_quadratically_on_the_paper_ship_case(variant):
    """The paper's case (docs/paper_reproduction.md) with the adaptive rule and otherwise default settings
    (default backend, dt = 2 s, tol 1e-6): every accepted step of the single-task sample from an error below 60 m
    to the end (three steps: ~50 m, ~1 m, ~1e-4 m, to ~1e-11 m) satisfies e_{k+1} <= C e_k^2 with C = 2e-3 /m (observed 8e-5 .. 1.3e-3; the paper's fixed gain 0.08 gives
    e_{k+1} / e_k = 0.92, i.e. e_{k+1} / e_k^2 = 0.64 /m already at e_k = 1.44 m).  The priority sample's last
    step (the secondary part dropped) is quadratic too."""
    from torchplan.ship.problem import paper_problem

    prob = paper_problem(variant)
    gains = torch.tensor([[0.08, 0.0], [0.08, 0.04]], dtype=torch.float64)
    res = tp.plan(prob.system, prob.basis, prob.tasks("priority"), prob.x0, prob.lam0, prob.T, gains=gains,
                  step="adaptive", history=True)
    assert res.status_labels() == ["converged", "converged"]
    C = 2e-3
    e = _accepted_errors(res, 0)
    tail = [(a, b) for a, b in zip(e[:-1], e[1:]) if a <= 60.0]  # every step from below 60 m to the end
    assert len(tail) >= 2, e
    for a, b in tail:
        assert b <= C * a * a, (variant, a, b, e)
    e = _accepted_errors(res, 1)
    assert e[-1] <= C * e[-2] ** 2, (variant, e)


def test_adaptive_far_from_the_solution_decreases_monotonically():
    """Targets 20-40 m away (the unit-horizon unicycle moves ~1 m at lam0): no blow-up, ||e1|| never grows."""
    basis, x0, _, lam0 = uni_setup(6, seed=13)
    gen = torch.Generator().manual_seed(13)
    far = torch.cat([20 + 20 * torch.rand(6, 2, generator=gen, dtype=torch.float64),
                     torch.zeros(6, 1, dtype=torch.float64)], dim=1)
    fixed = uni_plan(basis, x0, far, lam0, gains=(1.0,), max_iter=60, history=True)
    res = uni_plan(basis, x0, far, lam0, gains=(1.0,), step="adaptive", column_scaling=False, history=True, max_iter=200)
    h = fixed.history.error_norm  # the full fixed step overshoots: ||e1|| grows somewhere in every sample
    assert all((h[1:, k] > h[:-1, k]).any() for k in range(6)), "the full fixed step should overshoot here"
    assert res.converged.all(), res.status_labels()
    for k in range(6):
        e = _accepted_errors(res, k)
        assert all(b < a for a, b in zip(e[:-1], e[1:])), e
    y = tp.rollout(tp.Unicycle(), basis, x0, res.lam, UNI_T, integrator=UNI_INTEG).x_T
    assert (y - far).norm(dim=1).max().item() <= 1e-6


def test_adaptive_counts_every_evaluation():
    """evaluations = number of batched evaluations each sample took part in (counted here from the callback)."""
    basis, x0, target, lam0 = uni_setup(5, seed=14)
    seen = torch.zeros(5, dtype=torch.long)

    def count(state):
        seen[state.index] += 1

    far = target.clone()
    far[:2, :2] += 8.0  # makes some trials fail
    res = uni_plan(basis, x0, far, lam0, gains=(0.3, 0.05), step="adaptive", column_scaling=False, callback=count)
    assert res.converged.all(), res.status_labels()
    assert res.evaluations.tolist() == seen.tolist()
    assert (res.evaluations >= res.iterations + 1).all()
    assert (res.evaluations > res.iterations + 1).any()  # rejected trials are counted too
    fixed = uni_plan(basis, x0, target, lam0, gains=(0.3,))
    assert (fixed.evaluations == fixed.iterations + 1).all()


@pytest.mark.parametrize("mode_gains", [(0.3,), (0.3, 0.05)], ids=["single", "priority"])
def test_adaptive_batch_equals_single_solves(mode_gains):
    basis, x0, target, lam0 = uni_setup(5, seed=15)
    batch = uni_plan(basis, x0, target, lam0, gains=mode_gains, step="adaptive", column_scaling=False)
    for k in range(5):
        one = uni_plan(basis, x0[k], target[k], lam0, gains=mode_gains, step="adaptive", column_scaling=False)
        assert one.status[0] == batch.status[k]
        assert one.iterations[0] == batch.iterations[k] and one.evaluations[0] == batch.evaluations[k]
        torch.testing.assert_close(one.lam[0], batch.lam[k], rtol=1e-9, atol=1e-12)


def test_adaptive_secondary_task_cannot_stop_the_primary():
    """A secondary gain far too large for the fixed rule: the adaptive rule shrinks it and still converges."""
    basis, x0, target, lam0 = uni_setup(8, seed=16)
    fixed = uni_plan(basis, x0, target, lam0, gains=(0.3, 3.0), max_iter=300)
    res = uni_plan(basis, x0, target, lam0, gains=(0.3, 3.0), step="adaptive", column_scaling=False, max_iter=300)
    assert fixed.converged.sum().item() < 8
    assert res.converged.all(), res.status_labels()
    single = uni_plan(basis, x0, target, lam0, gains=(0.3, 0.0), step="adaptive", column_scaling=False)
    # the secondary task did act: lower energy than the single-task plan on most samples
    assert (res.task_values[1] < single.task_values[1]).sum().item() >= 6


def test_step_rule_validated():
    with pytest.raises(ValueError, match="step: expected one of"):
        tp.PlannerSettings(step="newton")


@pytest.mark.slow
def test_adaptive_column_scaling_moves_the_thrust_on_the_ship():
    """Monte Carlo problems 0 and 5 (seed 2026, son-nomoto): the Euclidean Newton step leaves thrust (~3e5 N) near
    its start and stalls; the column-scaled one converges in a few evaluations (dt = 5 s to keep the test short)."""
    import numpy as np

    from torchplan.ship.problem import ShipProblem
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    P = sample_problems(SamplerConfig(), 2026, np.array([0, 5]))
    pr = ShipProblem(variant="son-nomoto", T=1500.0, x0=torch.tensor(P.x0), target=torch.tensor(P.target),
                     lam0=torch.tensor(P.lam0))
    kw = dict(gains=(0.08,), step="adaptive", integrator=tp.Integrator(step_size=5.0), max_iter=150,
              discretisation_tol=float("inf"))
    scaled = tp.plan(pr.system, pr.basis, pr.tasks("single"), pr.x0, pr.lam0, pr.T, **kw)
    plain = tp.plan(pr.system, pr.basis, pr.tasks("single"), pr.x0, pr.lam0, pr.T, column_scaling=False, **kw)
    assert scaled.status_labels() == ["converged"] * 2 and scaled.evaluations.max().item() <= 40
    assert (scaled.lam[:, 0] - pr.lam0[:, 0]).abs().min().item() > 1e4  # thrust moved
    assert not plain.converged.any() and plain.error_norm.min().item() > 0.1, plain.status_labels()


def _paper_variant_problems(ids):
    import numpy as np

    from torchplan.ship.problem import ShipProblem
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    P = sample_problems(SamplerConfig(), 2026, np.array(ids))
    return ShipProblem(variant="paper", T=1500.0, x0=torch.tensor(P.x0), target=torch.tensor(P.target),
                       lam0=torch.tensor(P.lam0))


_SHIP_KW = dict(gains=(0.08,), step="adaptive", integrator=tp.Integrator(step_size=5.0, compile=True), max_iter=500,
                discretisation_tol=float("inf"))  # the discrete algorithm at the Monte Carlo study's dt


@pytest.mark.slow
def test_adaptive_row_equilibrated_test_where_the_unweighted_one_crawls():
    """Monte Carlo problems 19 and 82 (seed 2026, variant paper).  With the model test in the raw output norm
    (1 rad of heading weighs as 1 m) and the step length as the only control (the first version of the rule), the
    iterate crawls for 500 accepted steps at ||e1|| > 100 m; with the rows of the scaled Jacobian equilibrated at
    lam0 (heading deviations count) the same iteration converges in a few dozen evaluations, without the fallback."""
    from torchplan.planner import AdaptiveStep

    pr = _paper_variant_problems([19, 82])
    kw = dict(_SHIP_KW, step=AdaptiveStep(fallback_evals=0))
    res = tp.plan(pr.system, pr.basis, pr.tasks("single"), pr.x0, pr.lam0, pr.T, **kw)
    assert res.status_labels() == ["converged"] * 2 and res.evaluations.max().item() <= 40, res.evaluations
    kw = dict(_SHIP_KW, step=AdaptiveStep(fallback_evals=0, row_weights=False, alpha_switch=0.0))
    raw = tp.plan(pr.system, pr.basis, pr.tasks("single"), pr.x0, pr.lam0, pr.T, **kw)
    assert not raw.converged.any() and raw.error_norm.min().item() > 100.0, raw.status_labels()


@pytest.mark.slow
def test_adaptive_falls_back_to_the_euclidean_step():
    """Problem 113 (variant paper): the column-scaled search alone does not converge within 500 updates; after 150
    evaluations the sample restarts from lam0 with the Euclidean step (thrust kept near 3e5 N) and converges."""
    from torchplan.planner import AdaptiveStep

    pr = _paper_variant_problems([113])
    res = tp.plan(pr.system, pr.basis, pr.tasks("single"), pr.x0, pr.lam0, pr.T, **_SHIP_KW)
    assert res.status_labels() == ["converged"] and res.evaluations.item() > 150
    assert abs(res.lam[0, 0].item() - 3e5) < 3e4  # the Euclidean run's thrust
    y = tp.endpoint_map(pr.system, pr.basis, pr.x0, res.lam, pr.T, integrator=_SHIP_KW["integrator"])
    assert (y - pr.target).norm().item() <= 1e-6
    scaled = tp.plan(pr.system, pr.basis, pr.tasks("single"), pr.x0, pr.lam0, pr.T,
                     **dict(_SHIP_KW, step=AdaptiveStep(fallback_evals=0)))
    assert not scaled.converged.any(), scaled.status_labels()


def _searches(pr, res, k, integrator):
    """Sample k's accepted iterates, split into its searches: ``[(merit ||R e1||, ||e1||), ...]``, one per search.

    Rebuilt here from ``history.lam`` (rows repeat on rejected trials; a fallback restart returns to lam0): the end
    point and Jacobian at each accepted lam, and the merit's row weights as the rule computes them at the
    search's lam0: R = 1 / (row norms of J1 M), M = diag(1 / ||J1[:, j]||) (column-scaled search) or I (the
    Euclidean restart).
    """
    H = res.history.lam[:, k]
    H = H[~torch.isnan(H[:, 0])]
    seq = [H[0]]
    for lam in H[1:]:
        if not torch.equal(lam, seq[-1]):
            seq.append(lam)
    L = torch.stack(seq)
    ep = tp.endpoint_jacobian(pr.system, pr.basis, pr.x0[k:k + 1].expand(len(L), -1), L, pr.T, integrator=integrator)
    e = ep.y - pr.target[k]
    J0 = ep.J[0]
    starts = [i for i in range(len(L)) if torch.equal(L[i], L[0])]  # 0, and the restart if there was one
    assert len(starts) <= 2, starts
    out = []
    for j, i0 in enumerate(starts):
        i1 = starts[j + 1] if j + 1 < len(starts) else len(L)
        M = torch.diag(1.0 / J0.norm(dim=0)) if j == 0 else torch.eye(J0.shape[1], dtype=J0.dtype)
        R = 1.0 / (J0 @ M).norm(dim=1)
        out.append(((R * e[i0:i1]).norm(dim=1), e[i0:i1].norm(dim=1)))
    return out


@pytest.mark.slow
def test_adaptive_merit_never_grows_within_a_search_but_the_plain_error_may():
    """What the adaptive rule's acceptance test keeps: along the accepted iterates of one search the row-weighted
    merit ||R e1|| (R fixed at the search's lam0) does not increase.  The Euclidean ||e1|| is not that merit and
    does grow on some steps (problems 7 and 9, variant paper, single: by up to 4.6 %), and a fallback restart
    returns to lam0, so ||e1|| over the whole run is not monotone either.  Monte Carlo problems 0-11 (seed 2026),
    both variants and modes, dt = 5 s; the merit is rebuilt from the history of lam (helper above)."""
    import numpy as np

    from torchplan.ship.problem import ShipProblem
    from torchplan.studies.sampling import SamplerConfig, sample_problems

    P = sample_problems(SamplerConfig(), 2026, np.arange(12))
    integ = _SHIP_KW["integrator"]
    grew, restarts = 0, 0
    for variant in ("paper", "son-nomoto"):
        pr = ShipProblem(variant=variant, T=1500.0, x0=torch.tensor(P.x0), target=torch.tensor(P.target),
                         lam0=torch.tensor(P.lam0))
        for mode, gains in (("single", (0.08,)), ("priority", (0.08, 0.04))):
            res = tp.plan(pr.system, pr.basis, pr.tasks(mode), pr.x0, pr.lam0, pr.T, **{**_SHIP_KW, "gains": gains},
                          history_lam=True)
            assert res.converged.all(), (variant, mode, res.status_labels())
            for k in range(12):
                searches = _searches(pr, res, k, integ)
                restarts += len(searches) - 1
                for merit, plain in searches:
                    assert len(merit) >= 2
                    # non-increasing, to rounding (the merit is recomputed here from a fresh end point)
                    assert (merit[1:] <= merit[:-1] * (1 + 1e-12)).all(), (variant, mode, k, merit.tolist())
                    grew += int((plain[1:] > plain[:-1]).sum())
    assert grew >= 2  # the plain error is not what the rule keeps monotone
    assert restarts >= 4  # and some samples did restart from lam0 (the Euclidean fallback)


def test_adaptive_first_step_with_a_metric_is_the_weighted_newton_step():
    """With metric W the primary step is W^-1 J^T (J W^-1 J^T)^-1 e1 (the W-minimum-norm Newton step), whatever
    its length: the first accepted update is parallel to it (reference computed here from the Jacobian at lam0)."""
    basis, x0, target, lam0 = uni_setup(3, seed=31)
    gen = torch.Generator().manual_seed(31)
    A = torch.randn(basis.d, basis.d, generator=gen, dtype=torch.float64)
    W = A @ A.T + basis.d * torch.eye(basis.d, dtype=torch.float64)
    res = uni_plan(basis, x0, target, lam0, gains=(0.3,), step="adaptive", metric=W, max_iter=1)
    assert (res.iterations == 1).all()
    L0 = lam0.expand(3, -1)
    ep = tp.endpoint_jacobian(tp.Unicycle(), basis, x0, L0, UNI_T, integrator=UNI_INTEG)
    J, e = ep.J, ep.y - target
    Wi = torch.linalg.inv(W)
    ref = -(Wi @ J.transpose(1, 2) @ torch.linalg.solve(J @ Wi @ J.transpose(1, 2), e.unsqueeze(-1))).squeeze(-1)
    step = res.lam - L0
    cos = (step * ref).sum(dim=1) / (step.norm(dim=1) * ref.norm(dim=1))
    assert (cos >= 1 - 1e-10).all(), cos
    plain = uni_plan(basis, x0, target, lam0, gains=(0.3,), step="adaptive", column_scaling=False, max_iter=1)
    cos_plain = ((plain.lam - L0) * ref).sum(dim=1) / ((plain.lam - L0).norm(dim=1) * ref.norm(dim=1))
    assert (cos_plain < 1 - 1e-3).all()  # the metric changes the direction

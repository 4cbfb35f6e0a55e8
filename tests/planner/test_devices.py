"""Every tensor a solve creates follows the device of its inputs (not torch's default device).

No GPU is needed: the inputs stay on the CPU and torch's *default* device is set to ``"meta"``
(shapes without data).  A tensor made without ``device=`` (``torch.zeros(...)``,
``torch.tensor(...)``, ``torch.as_tensor(tensor)``, which copies to the default device) then lands
on ``meta`` and fails at its first use: mixing it with a CPU tensor, reading a value (``.item()``,
``bool(...)``, ``nonzero``) or handing it to the C++ kernel (which refuses it instead of writing
through its pointer).  That is the bug which, on a GPU, creates CPU tensors next to CUDA inputs
(torch's default device is the CPU); the GPU path itself is checked under Triton's interpreter in
``tests/integrate/test_kernel.py``.  Each solve must give the very plan it gives without the
default device.
"""
import math

import pytest
import torch

from torchplan import ControlBoundTask, EndpointTask, FunctionTask, Integrator, ObstacleTask, plan
from torchplan.ship.problem import paper_problem

f64 = torch.float64
DT = 30.0  # 50 RK4 steps on the paper's horizon: the largest step on which the paper case converges
X0 = torch.tensor(paper_problem().x0, dtype=f64)


def _cases():
    I = Integrator(step_size=DT)
    pp = paper_problem(x0=X0)  # lam0 and target stay numbers: ShipProblem puts them on x0's device
    W = pp.basis.gram(torch.eye(2, dtype=f64), pp.T)
    lam0 = pp.initial_lam()
    po = paper_problem(x0=X0, obstacles=((1000.0, 1500.0, 150.0),))
    ocons = po.constraints()
    t = torch.linspace(0.0, pp.T, 31, dtype=f64)
    zoo = [EndpointTask(pp.target), ControlBoundTask(1, -0.1, 0.1, samples=101),
           ObstacleTask([[1000.0, 1500.0]], [100.0], times=t)]
    fn = [EndpointTask(pp.target), FunctionTask(lambda lam, tr: (tr.x[:, :, 2] ** 2).mean(1), 1, times=t)]
    x0b = X0.repeat(3, 1)
    x0b[1, 3] = 2.5
    gb = torch.tensor([[0.08, 0.04], [0.08, 0.0], [0.08, 0.04]], dtype=f64)
    return {
        "adaptive, refine, history (C++ kernel)": lambda: pp.solve("priority", integrator=I, refine=3, history_lam=True),
        "fixed (torchdiffeq)": lambda: pp.solve("single", step="fixed", max_iter=1,
                                                integrator=Integrator(step_size=DT, backend="torchdiffeq")),
        "priority rule": lambda: pp.solve("priority", step="priority", integrator=I, max_iter=3),
        "autograd Jacobian": lambda: pp.solve("priority", jacobian="autograd", step="fixed", integrator=I,
                                                      max_iter=1),
        "metric": lambda: pp.solve("priority", metric=W, integrator=I, max_iter=3),
        "rudder bound as a constraint": lambda: paper_problem(x0=X0, rudder_bound=0.1, bound_method="constraint")
        .solve("priority", integrator=I, max_iter=20),
        "rudder bound by saturation": lambda: paper_problem(x0=X0, rudder_bound=0.1)
        .solve("priority", integrator=I, max_iter=20),
        "obstacle constraint (phase after)": lambda: plan(po.system, po.basis, po.tasks("priority"), X0, lam0, po.T,
                                                          integrator=I, constraints=ocons, max_iter=30),
        "bound and obstacle tasks": lambda: plan(pp.system, pp.basis, zoo, X0, lam0, pp.T, integrator=I,
                                                 gains=(0.08, 0.04, 0.04), step="fixed", max_iter=2),
        "function task": lambda: plan(pp.system, pp.basis, fn, X0, lam0, pp.T, integrator=I, gains=(0.08, 0.04),
                                      step="fixed", max_iter=2),
        "batch, per-sample gains": lambda: plan(pp.system, pp.basis, pp.tasks("priority"), x0b, lam0, pp.T,
                                                integrator=I, gains=gb, max_iter=20),
    }


CASES = _cases()


@pytest.mark.parametrize("name", list(CASES))
def test_solve_follows_the_input_device(name):
    solve = CASES[name]
    ref = solve()
    with torch.device("meta"):  # torch's default device; the inputs stay on the CPU
        res = solve()
    assert res.lam.is_cpu and res.status.is_cpu and res.x_T.is_cpu
    assert torch.equal(res.status, ref.status) and torch.equal(res.evaluations, ref.evaluations)
    # the same arithmetic; 1 ulp of slack for the (rare) run-to-run rounding of a few solves
    assert ((res.lam - ref.lam).abs() <= 1e-14 * ref.lam.abs().clamp_min(1.0)).all(), (res.lam, ref.lam)
    assert res.lam.isfinite().all() and math.isfinite(float(res.error_norm.max()))


def test_ship_problem_puts_its_guess_on_the_device_of_x0():
    """``ShipProblem.initial_lam`` of a numeric ``lam0``: the device and dtype of a tensor ``x0`` (else float64, CPU)."""
    with torch.device("meta"):
        lam = paper_problem(x0=X0).initial_lam()
    assert lam.is_cpu and lam.dtype == f64
    assert paper_problem(x0=X0.float()).initial_lam().dtype == torch.float32
    assert paper_problem().initial_lam().dtype == f64


def test_a_result_saves_and_loads_under_another_default_device(tmp_path):
    """``PlanResult.save``/``load`` keep to the CPU (the target given as numbers included)."""
    from torchplan import PlanResult

    res = paper_problem(x0=X0).solve("priority", integrator=Integrator(step_size=DT), max_iter=3)
    with torch.device("meta"):
        res.save(tmp_path / "r.json")
        back = PlanResult.load(tmp_path / "r.json")
    assert back.lam.is_cpu and torch.equal(back.lam, res.lam) and torch.equal(back.status, res.status)

"""PlanResult: success/message, bit-exact JSON save/load, safe loading, trajectory() against scipy."""
import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
import torch
import torchplan as tp
from torchplan.result import FORMAT, PlanHistory, PlanResult, Status

from .helpers import reachable_unicycle_problem

UNI_T = 1.0
UNI_INTEG = tp.Integrator(step_size=0.01)


def uni_problem(B=4, seed=0, dtype=torch.float64):
    basis, x0, target, lam0 = reachable_unicycle_problem(B, seed, T=UNI_T, integrator=UNI_INTEG)
    return basis, x0.to(dtype), target.to(dtype), lam0.to(dtype)


def uni_plan(B=4, *, dtype=torch.float64, **kw):
    basis, x0, target, lam0 = uni_problem(B, dtype=dtype)
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask([1.0, 1.0])]
    kw.setdefault("gains", (0.3, 0.05))
    kw.setdefault("max_iter", 200)
    kw.setdefault("step", "fixed")
    kw.setdefault("tol", 1e-6 if dtype == torch.float64 else 1e-3)
    return tp.plan(tp.Unicycle(), basis, tasks, x0, lam0, UNI_T, integrator=UNI_INTEG, **kw)


def assert_bit_exact(a: torch.Tensor, b: torch.Tensor):
    """Same dtype, shape, NaN pattern and bits everywhere else (so -0.0 != 0.0)."""
    assert a.dtype == b.dtype and a.shape == b.shape
    if a.is_floating_point():
        na, nb = torch.isnan(a), torch.isnan(b)
        assert torch.equal(na, nb)
        bits = {torch.float64: torch.int64, torch.float32: torch.int32, torch.float16: torch.int16}[a.dtype]
        assert torch.equal(a[~na].view(bits), b[~nb].view(bits))
    else:
        assert torch.equal(a, b)


def assert_results_equal(r: PlanResult, s: PlanResult):
    for name in ("lam", "status", "iterations", "error_norm", "y_T", "x_T"):
        assert_bit_exact(getattr(r, name), getattr(s, name))
    assert len(r.task_values) == len(s.task_values)
    for a, b in zip(r.task_values, s.task_values):
        assert_bit_exact(a, b)
    assert r.task_names == s.task_names and r.backend == s.backend and r.compiled == s.compiled
    assert r.fallback == s.fallback and r.wall_time == s.wall_time
    assert (r.history is None) == (s.history is None)
    if r.history is not None:
        assert_bit_exact(r.history.error_norm, s.history.error_norm)
        for a, b in zip(r.history.task_values, s.history.task_values):
            assert_bit_exact(a, b)
        assert (r.history.lam is None) == (s.history.lam is None)
        if r.history.lam is not None:
            assert_bit_exact(r.history.lam, s.history.lam)


# ----------------------------------------------------------------------------- success / message
def test_success_and_messages_of_a_real_plan():
    # max_iter 3: nobody converges; max_iter 200: everybody does (unicycle, reachable targets)
    short = uni_plan(max_iter=3)
    assert short.success.tolist() == [False] * 4
    for msg, err in zip(short.message, short.error_norm.tolist()):
        assert msg.startswith("max_iter: iteration budget spent (max_iter = 3), ")
        m = re.search(r"\|\|e1\|\| = (\S+) > tol 1e-06 after 3 iterations$", msg)
        assert m, msg
        assert float(m.group(1)) == pytest.approx(err, rel=0.06)  # printed with 2 significant digits
    full = uni_plan()
    assert full.success.tolist() == [True] * 4 == (full.status == Status.CONVERGED).tolist()
    for msg, err, it in zip(full.message, full.error_norm.tolist(), full.iterations.tolist()):
        m = re.fullmatch(r"converged: \|\|e1\|\| = (\S+) <= tol 1e-06 after (\d+) iterations", msg)
        assert m, msg
        assert float(m.group(1)) == pytest.approx(err, rel=0.06) and float(m.group(1)) <= 1e-6
        assert int(m.group(2)) == it


def synthetic(status, dtype=torch.float64):
    B = len(status)
    t = lambda *shape: torch.arange(math.prod(shape), dtype=dtype).reshape(shape) / 7.0  # noqa: E731
    return PlanResult(lam=t(B, 2), status=torch.tensor(status), iterations=torch.tensor([1, 0, 12, 5][:B]),
                      error_norm=torch.tensor([3e-7, 2.5, float("nan"), 4.0][:B], dtype=dtype),
                      task_values=[t(B, 3)], task_names=["endpoint"], y_T=t(B, 3), x_T=t(B, 3),
                      info=dict(settings=tp.PlannerSettings(tol=1e-6, max_iter=12)))


def test_message_names_every_status():
    res = synthetic([Status.CONVERGED, Status.SINGULAR, Status.DIVERGED, Status.MAX_ITER])
    assert res.message == [
        "converged: ||e1|| = 3e-07 <= tol 1e-06 after 1 iteration",
        "singular: the primary Gram matrix J J^T became numerically singular after 0 iterations, ||e1|| = 2.5",
        "diverged: a value, a Jacobian or lam became non-finite after 12 iterations",
        "max_iter: stopped short of max_iter = 12 (the step rule's evaluation budget ran out, or its search "
        "stalled with its restarts spent), ||e1|| = 4 > tol 1e-06 after 5 iterations",
    ]
    res.iterations[3] = 12  # the budget itself spent
    assert res.message[3] == "max_iter: iteration budget spent (max_iter = 12), ||e1|| = 4 > tol 1e-06 after 12 iterations"
    assert res.success.tolist() == [True, False, False, False]


# ----------------------------------------------------------------------------- save / load
def test_save_load_round_trip_is_bit_exact(tmp_path):
    res = uni_plan(max_iter=40, history_lam=True)  # some samples converged, some not; NaN tails in the history
    assert torch.isnan(res.history.error_norm).any()
    path = tmp_path / "plan.json"
    res.save(path)
    back = PlanResult.load(path)
    assert_results_equal(res, back)
    assert back.info["T"] == UNI_T and isinstance(back.info["system"], tp.Unicycle)
    assert back.info["basis"].spec() == res.info["basis"].spec()
    assert_bit_exact(back.info["x0"], res.info["x0"])
    assert_bit_exact(back.info["target"], torch.as_tensor(res.info["target"]))
    st = back.info["settings"]
    assert st["integrator"] == res.info["settings"].integrator and st["tol"] == 1e-6 and st["max_iter"] == 40
    assert tp.PlannerSettings(**st) == res.info["settings"]  # the dict rebuilds the settings
    assert back.message == res.message
    # saving the loaded result writes the same file again
    back.save(tmp_path / "again.json")
    assert (tmp_path / "again.json").read_text() == path.read_text()


def test_round_trip_keeps_special_values_and_dtypes(tmp_path):
    for dtype in (torch.float64, torch.float32):
        res = synthetic([Status.CONVERGED, Status.DIVERGED, Status.SINGULAR], dtype=dtype)
        res.lam[0, 0] = -0.0
        res.lam[1] = torch.tensor([float("inf"), float("-inf")])
        res.lam[2, 1] = 1.0 / 3.0 + 1e-16 if dtype == torch.float64 else 1.0 / 3.0
        res.x_T[1, 2] = 5e-324 if dtype == torch.float64 else 1e-45  # subnormal
        res.history = PlanHistory(error_norm=torch.full((2, 3), float("nan"), dtype=dtype), task_values=[res.y_T[None]])
        res.save(tmp_path / "s.json")
        back = PlanResult.load(tmp_path / "s.json")
        assert_results_equal(res, back)
        assert torch.signbit(back.lam[0, 0]) and back.lam.dtype == dtype


def test_file_is_strict_json_and_to_dict_is_json_safe(tmp_path):
    res = synthetic([Status.CONVERGED, Status.MAX_ITER, Status.DIVERGED])
    d = res.to_dict()
    json.dumps(d, allow_nan=False)  # raises on NaN/inf literals or non-JSON objects
    assert d["format"] == FORMAT and d["success"] == [True, False, False]
    assert d["status_labels"] == ["converged", "max_iter", "diverged"] and d["message"] == res.message
    res.save(tmp_path / "r.json")

    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    doc = json.loads((tmp_path / "r.json").read_text(), parse_constant=refuse)
    assert doc["error_norm"]["data"][2] == "nan" and doc["error_norm"]["shape"] == [3]


def test_load_refuses_unknown_types_and_foreign_files(tmp_path):
    res = uni_plan(max_iter=2)
    d = res.to_dict()
    d["info"]["system"] = {"type": "os.system", "command": "echo owned"}
    (tmp_path / "evil.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match=r"info\['system'\]: unknown type 'os.system' .*system=\.\.\."):
        PlanResult.load(tmp_path / "evil.json")
    # the caller may supply the system instead
    back = PlanResult.load(tmp_path / "evil.json", system=tp.Unicycle())
    assert isinstance(back.info["system"], tp.Unicycle)
    (tmp_path / "other.json").write_text(json.dumps({"lam": [1.0]}))
    with pytest.raises(ValueError, match="not a saved PlanResult"):
        PlanResult.load(tmp_path / "other.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="is not JSON"):
        PlanResult.load(tmp_path / "bad.json")
    d = res.to_dict()
    d["lam"]["__tensor__"] = "onnx"  # only dtype names are looked up, never other attributes of torch
    (tmp_path / "dtype.json").write_text(json.dumps(d))
    code = ("import sys, torchplan; from torchplan.result import PlanResult\n"
            "try:\n    PlanResult.load(sys.argv[1])\nexcept ValueError as e:\n    print(str(e)[:17])\n"
            "print('torch.onnx' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "dtype.json")], capture_output=True, text=True,
                       check=True)
    assert p.stdout.split("\n")[:2] == ["tensor: expected ", "False"], p.stdout + p.stderr
    d = res.to_dict()
    d["version"] = 99
    (tmp_path / "new.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="version 99"):
        PlanResult.load(tmp_path / "new.json")


def test_system_without_spec_saves_and_needs_the_system_to_roll_out(tmp_path):
    class Mine(tp.Unicycle):
        def spec(self):
            return None

    basis, x0, target, lam0 = uni_problem(2)
    res = tp.plan(Mine(), basis, [tp.EndpointTask(target)], x0, lam0, UNI_T, integrator=UNI_INTEG, gains=(0.3,),
                  max_iter=2)
    res.save(tmp_path / "m.json")
    back = PlanResult.load(tmp_path / "m.json")
    with pytest.raises(ValueError, match=r"no system .*PlanResult.load\(path, system="):
        back.trajectory()
    back = PlanResult.load(tmp_path / "m.json", system=Mine())
    torch.testing.assert_close(back.trajectory().x[:, -1], res.x_T, rtol=0, atol=1e-12)


def test_a_result_that_holds_its_system_still_pickles():
    import pickle

    res = uni_plan(B=2, max_iter=3)
    back = pickle.loads(pickle.dumps(res))  # the system's generated code is a cache, rebuilt on demand
    assert_results_equal(res, back)
    assert torch.equal(back.trajectory().x, res.trajectory().x)


# ----------------------------------------------------------------------------- specs
def test_system_and_basis_specs_rebuild_equal_models():
    from torchplan.result import SPEC_TYPES

    ship = tp.ContainerShip("son-nomoto", tp.ShipParameters(L=160.0), min_speed=0.5)
    hov = tp.Hovercraft(tp.HovercraftParameters(m11=2.0), output="position")
    for sysm in (ship, hov, tp.Unicycle(), tp.ContainerShip()):
        spec = json.loads(json.dumps(sysm.spec()))
        back = SPEC_TYPES[spec["type"]].from_spec(spec)
        assert type(back) is type(sysm) and back.symbolic_key() == sysm.symbolic_key()
        x = torch.tensor([[1.0, 2.0, 0.3, 2.0, 0.1, 0.01]])[:, : sysm.n]
        u = torch.tensor([[1e5, 0.1]])
        assert torch.equal(back.dynamics(x, u), sysm.dynamics(x, u)) and torch.equal(back.h(x), sysm.h(x))
    assert back.min_speed == 1e-6 and SPEC_TYPES["ContainerShip"].from_spec(ship.spec()).min_speed == 0.5
    t = torch.linspace(0.0, 10.0, 17, dtype=torch.float64)
    for basis in (tp.ShipBasis(omega=0.0123), tp.FourierBasis(2, [1, 3], omega=0.7), tp.LegendreBasis(2, [2, 4], T=10.0),
                  tp.PiecewiseConstantBasis(3, 4, T=10.0)):
        spec = json.loads(json.dumps(basis.spec()))
        back = SPEC_TYPES[spec["type"]].from_spec(spec)
        assert type(back) is type(basis) and back.owner == basis.owner and torch.equal(back.psi(t), basis.psi(t))
    with pytest.raises(ValueError, match="spec: expected type 'ShipBasis'"):
        tp.ShipBasis.from_spec({"type": "FourierBasis", "omega": 1.0})


# ----------------------------------------------------------------------------- trajectory
def test_trajectory_matches_scipy_and_the_plans_end_point(tmp_path):
    from scipy.integrate import solve_ivp

    res = uni_plan(B=3)
    times = torch.linspace(0.0, UNI_T, 11, dtype=torch.float64)
    tr = res.trajectory(times)
    assert tr.x.shape == (3, 11, 3) and torch.equal(tr.times, times)
    # the last state is the plan's end point (same integrator, same grid)
    torch.testing.assert_close(tr.x[:, -1], res.x_T, rtol=0, atol=1e-12)
    # an independent reference: scipy's DOP853 on u(t) = Psi(t) lam
    basis, lam = res.info["basis"], res.lam
    for b in range(3):
        def f(t, x):
            v, w = basis.controls(lam[b : b + 1], torch.tensor([t], dtype=torch.float64))[0, 0].tolist()
            return [v * math.cos(x[2]), v * math.sin(x[2]), w]

        ref = solve_ivp(f, (0.0, UNI_T), res.info["x0"][b].tolist(), t_eval=times.numpy(), method="DOP853",
                        rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(tr.x[b].numpy(), ref.y.T, rtol=0, atol=1e-8)  # RK4 with dt = 0.01: ~1e-10
    # after a round trip through a file the same trajectory comes out
    res.save(tmp_path / "p.json")
    back = PlanResult.load(tmp_path / "p.json")
    assert torch.equal(back.trajectory(times).x, tr.x)
    # default grid: the integrator's steps; controls on a grid are Psi(t) lam
    assert res.trajectory().times.shape == (101,)
    torch.testing.assert_close(res.controls(times), basis.controls(lam, times), rtol=0, atol=0)


def test_trajectory_of_a_compiled_backend_plan_uses_a_grid_backend():
    basis, x0, target, lam0 = uni_problem(2)
    res = tp.plan(tp.Unicycle(), basis, [tp.EndpointTask(target)], x0, lam0, UNI_T, gains=(0.3,), max_iter=3,
                  integrator=tp.Integrator(step_size=0.01, backend="fused"))
    assert res.backend == "fused"
    tr = res.trajectory(torch.linspace(0.0, UNI_T, 5, dtype=torch.float64))
    assert tr.backend in ("kernel", "torchdiffeq")  # the backends that serve a time grid
    torch.testing.assert_close(tr.x[:, -1], res.x_T, rtol=0, atol=1e-12)

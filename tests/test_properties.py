"""Property-based tests (hypothesis): every input either raises a ValueError naming the
argument, or gives a result in which every sample has a final status and no sample
marked converged has a non-finite lam or an error above the tolerance."""
import math

import pytest
import torch
import torchplan as tp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from torchplan.result import Status

BASIS = tp.FourierBasis(2, 1, omega=2 * math.pi)
INTEG = tp.Integrator(step_size=0.1)
ARG_NAMES = ("x0", "lam0", "target", "gains", "T", "tol", "max_iter", "dtype", "batch size", "tasks")

floats = st.one_of(
    st.floats(min_value=-5, max_value=5, allow_nan=False),
    st.sampled_from([0.0, 1e-300, 1e150, -1e150, float("nan"), float("inf"), -float("inf")]),
)


def arrays(width):
    """(k,) or (B, k) nested lists, with occasional wrong widths."""
    w = st.one_of(st.just(width), st.integers(min_value=1, max_value=width + 1))
    return w.flatmap(lambda k: st.one_of(
        st.lists(floats, min_size=k, max_size=k),
        st.integers(min_value=1, max_value=4).flatmap(
            lambda B: st.lists(st.lists(floats, min_size=k, max_size=k), min_size=B, max_size=B)),
    ))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(x0=arrays(3), lam0=arrays(6), target=arrays(3),
       gains=st.lists(st.floats(min_value=-1, max_value=2, allow_nan=False), min_size=1, max_size=3),
       T=st.sampled_from([1.0, 0.5, 0.0, -1.0, float("nan")]),
       tol=st.sampled_from([1e-6, 1e-2, 0.0, -1.0]),
       max_iter=st.integers(min_value=-1, max_value=4),
       dtype=st.sampled_from([torch.float64, torch.float32, None]))
def test_planner_inputs(x0, lam0, target, gains, T, tol, max_iter, dtype):
    if dtype is not None:  # tensors (possibly mixed dtypes via target as list) instead of lists
        x0 = torch.tensor(x0, dtype=dtype)
        lam0 = torch.tensor(lam0, dtype=torch.float64 if dtype == torch.float32 and len(gains) == 2 else dtype)
    tasks = [tp.EndpointTask(target), tp.ControlEnergyTask([1.0, 1.0])][: max(1, min(2, len(gains)))]
    try:
        res = tp.plan(tp.Unicycle(), BASIS, tasks, x0, lam0, T, gains=tuple(gains), tol=tol, max_iter=max_iter,
                      integrator=INTEG)
    except ValueError as exc:
        msg = str(exc)
        assert any(msg.startswith(name) for name in ARG_NAMES), msg
        return
    assert (res.status != int(Status.RUNNING)).all()
    conv = res.converged
    assert torch.isfinite(res.lam[conv]).all()
    assert (res.error_norm[conv] <= tol).all()
    assert res.lam.shape[0] == res.status.shape[0] == len(res)


@settings(max_examples=40, deadline=None)
@given(lines=st.lists(st.one_of(
    st.fixed_dictionaries({}, optional={"target": st.lists(floats, min_size=2, max_size=4),
                                        "T": st.one_of(st.floats(allow_nan=True), st.text(max_size=3)),
                                        "x0": st.lists(floats, min_size=6, max_size=6)}),
    st.text(max_size=8)), min_size=1, max_size=4))
def test_problem_files_either_parse_or_name_the_line(tmp_path_factory, lines):
    import json

    from torchplan.cli import CLIError
    from torchplan.cli.solve import read_problems

    path = tmp_path_factory.mktemp("p") / "p.jsonl"
    text = "\n".join(json.dumps(x) if isinstance(x, dict) else x for x in lines)
    path.write_text(text)
    defaults = dict(x0=[0, 0, 0, 2.0, 0, 0], target=[1.0, 2.0, 3.0], T=10.0, lam0=[1.0] * 5)
    try:
        probs = read_problems(str(path), defaults)
    except CLIError as exc:
        assert "line " in str(exc) or "no problems" in str(exc)
        return
    for p in probs:
        assert len(p["target"]) == 3 and len(p["x0"]) == 6 and p["T"] > 0
        assert all(math.isfinite(v) for v in p["target"] + p["x0"])


@pytest.mark.parametrize("T", [30.0])
def test_unreachable_target_ends_in_bounded_time(T):
    """T far too short for the distance: the sample ends max_iter or diverged, never hangs."""
    prob = tp.paper_problem(T=T, target=[[5000.0, 5000.0, 0.0], [60.0, 0.5, 0.0]])
    res = prob.solve("single", max_iter=25, integrator=tp.Integrator(step_size=5.0), gains=(0.5,))
    labels = res.status_labels()
    assert labels[0] in ("max_iter", "diverged")
    assert res.error_norm[0] > 1.0 or labels[0] == "diverged"
    assert int(res.iterations.max()) <= 25

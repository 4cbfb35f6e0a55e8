"""Property-based tests (hypothesis): valid planner inputs give a result in which every sample
has a final status and no sample marked converged has a non-finite lam or an error above the
tolerance; an input with one spoilt argument raises a ValueError naming that argument."""
import math

import pytest
import torch
import torchplan as tp
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from torchplan.result import Status

BASIS = tp.FourierBasis(2, 1, omega=2 * math.pi)
INTEG = tp.Integrator(step_size=0.1)

# ----------------------------------------------------------------------------- planner inputs
# Valid and invalid inputs are generated separately: a strategy that mixes them sends almost every
# example into the first ValueError, so the planner itself is hardly ever reached.  hypothesis.event
# labels what each example reached; run ``pytest --hypothesis-show-statistics`` to see the counts.
finite = st.floats(min_value=-5, max_value=5, allow_nan=False, allow_infinity=False)
N_TASKS = st.integers(min_value=1, max_value=2)


@st.composite
def valid_problems(draw):
    """Planner inputs that must pass validation: one batch size B, each per-sample argument ``(k,)``
    (broadcast) or ``(B, k)``, finite numbers, T > 0, tol > 0, max_iter >= 0, gains >= 0."""
    B = draw(st.integers(min_value=1, max_value=4))
    dtype = draw(st.sampled_from([torch.float64, torch.float32, None]))  # None: nested lists

    def arg(width):
        row = st.lists(finite, min_size=width, max_size=width)
        v = draw(st.one_of(row, st.lists(row, min_size=B, max_size=B)))
        return v if dtype is None else torch.tensor(v, dtype=dtype)

    n_tasks = draw(N_TASKS)
    return dict(x0=arg(3), lam0=arg(6), target=arg(3), n_tasks=n_tasks,
                gains=tuple(draw(st.lists(st.floats(min_value=0, max_value=1), min_size=n_tasks, max_size=n_tasks))),
                T=draw(st.sampled_from([1.0, 0.5, 0.25])), tol=draw(st.sampled_from([1e-6, 1e-2, 0.5])),
                max_iter=draw(st.integers(min_value=0, max_value=4)), step=draw(st.sampled_from(["fixed", "adaptive"])))


def run_plan(p, callback=None):
    tasks = [tp.EndpointTask(p["target"]), tp.ControlEnergyTask([1.0, 1.0])][: p["n_tasks"]]
    return tp.plan(tp.Unicycle(), BASIS, tasks, p["x0"], p["lam0"], p["T"], gains=p["gains"], tol=p["tol"],
                   max_iter=p["max_iter"], integrator=INTEG, callback=callback, step=p.get("step", "fixed"))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(p=valid_problems())
def test_valid_inputs_reach_the_planner_and_end_with_a_status(p):
    """Every valid example is planned (a ValueError here fails the test): every sample ends with a
    final status, no sample marked converged has a non-finite lam or an error above tol."""
    seen = []
    res = run_plan(p, callback=lambda state: seen.append(state.iteration))
    event("reached the planner loop" if seen else "validated, no iteration")
    st_ = tp.PlannerSettings(step=p["step"], max_iter=p["max_iter"])
    passes = st_.rule.max_passes(st_)
    assert seen and seen[0] == 0 and len(seen) <= passes  # fixed: max_iter + 1; adaptive: its safety net
    assert (res.iterations <= p["max_iter"]).all()  # the budget counts accepted updates under either rule
    assert set(res.status.tolist()) <= {int(s) for s in Status}  # a final status, never the loop's internal one
    for label in set(res.status_labels()):
        event(f"status {label}")
    conv = res.converged
    assert torch.isfinite(res.lam[conv]).all()
    assert (res.error_norm[conv] <= p["tol"]).all()
    assert res.lam.shape[0] == res.status.shape[0] == len(res)
    assert (res.iterations <= p["max_iter"]).all()


def _wrong_width(v):
    return [row[:-1] for row in v] if isinstance(v[0], list) else v + [0.0]


# (mutation, the argument its ValueError must name first)
MUTATIONS = {
    "x0 width": (lambda p: dict(p, x0=_wrong_width(p["x0"])), "x0"),
    "lam0 width": (lambda p: dict(p, lam0=_wrong_width(p["lam0"])), "lam0"),
    "target width": (lambda p: dict(p, target=_wrong_width(p["target"])), "target"),
    "x0 nan": (lambda p: dict(p, x0=[float("nan")] + p["x0"][1:] if not isinstance(p["x0"][0], list)
                               else [[float("nan")] + p["x0"][0][1:]] + p["x0"][1:]), "x0"),
    "lam0 inf": (lambda p: dict(p, lam0=[float("inf")] + p["lam0"][1:] if not isinstance(p["lam0"][0], list)
                                 else [[float("inf")] + p["lam0"][0][1:]] + p["lam0"][1:]), "lam0"),
    "batch size": (lambda p: dict(p, x0=[[0.0, 0.0, 0.0]] * 2, lam0=[[0.1] * 6] * 3), "batch size"),
    "T zero": (lambda p: dict(p, T=0.0), "T"),
    "T negative": (lambda p: dict(p, T=-1.0), "T"),
    "T nan": (lambda p: dict(p, T=float("nan")), "T"),
    "tol negative": (lambda p: dict(p, tol=-1.0), "tol"),
    "max_iter negative": (lambda p: dict(p, max_iter=-1), "max_iter"),
    "gain negative": (lambda p: dict(p, gains=(-0.5,) + p["gains"][1:]), "gains"),
    "gains count": (lambda p: dict(p, gains=p["gains"] + (0.1,)), "gains"),
    "dtype mix": (lambda p: dict(p, x0=torch.tensor(p["x0"], dtype=torch.float32),
                                 lam0=torch.tensor(p["lam0"], dtype=torch.float64)), "dtype"),
}


@st.composite
def list_problems(draw):
    p = draw(valid_problems())
    return {k: (v.tolist() if isinstance(v, torch.Tensor) else v) for k, v in p.items()}


@pytest.mark.parametrize("which", sorted(MUTATIONS))
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(p=list_problems())
def test_one_invalid_argument_raises_a_value_error_naming_it(p, which):
    """A valid problem with exactly one argument spoilt: a ValueError whose message starts with that
    argument's name (the project's rule: name the argument, the sample and the fix)."""
    mutate, name = MUTATIONS[which]
    event(f"invalid {which}")
    with pytest.raises(ValueError) as info:
        run_plan(mutate(p))
    assert str(info.value).startswith(name), (which, str(info.value))


# ----------------------------------------------------------------------------- problem files
floats = st.one_of(
    st.floats(min_value=-5, max_value=5, allow_nan=False),
    st.sampled_from([0.0, 1e-300, 1e150, -1e150, float("nan"), float("inf"), -float("inf")]),
)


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
        event("rejected, naming the line" if "line " in str(exc) else "rejected: no problems")
        assert "line " in str(exc) or "no problems" in str(exc)
        return
    event("parsed")
    for p in probs:
        assert len(p["target"]) == 3 and len(p["x0"]) == 6 and p["T"] > 0
        assert all(math.isfinite(v) for v in p["target"] + p["x0"])


@settings(max_examples=30, deadline=None)
@given(lines=st.lists(st.fixed_dictionaries({}, optional={
    "target": st.lists(finite, min_size=3, max_size=3),
    "T": st.floats(min_value=1e-3, max_value=1e4),
    "x0": st.lists(finite, min_size=6, max_size=6)}), min_size=1, max_size=4))
def test_valid_problem_files_parse_to_what_they_say(tmp_path_factory, lines):
    """Valid lines (generated apart from the malformed ones above, so every example reaches the
    parsed branch): one problem per line, given keys as written, the others from the defaults."""
    import json

    from torchplan.cli.solve import read_problems

    path = tmp_path_factory.mktemp("p") / "p.jsonl"
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    defaults = dict(x0=[0, 0, 0, 2.0, 0, 0], target=[1.0, 2.0, 3.0], T=10.0, lam0=[1.0] * 5)
    probs = read_problems(str(path), defaults)
    event(f"{len(probs)} problem(s)")
    assert len(probs) == len(lines)
    for p, line in zip(probs, lines):
        assert p == dict(defaults, **{k: (float(v) if k == "T" else [float(a) for a in v]) for k, v in line.items()})


@pytest.mark.parametrize("gain", [0.5, 0.01])
def test_unreachable_target_ends_in_bounded_time(gain):
    """T = 30 s, far too short for the distance (5000, 5000) m: the sample ends max_iter or diverged, never hangs,
    and its counters say where it stopped.  A max_iter sample used exactly the 25 updates (26 evaluations, the
    fixed rule) and still misses by more than 1 m; a diverged one stopped earlier, and the lam it returns is the
    one whose end point is non-finite (checked here by a fresh rollout).  Gain 0.5: both samples diverge after
    one update; gain 0.01: the near target (60, 0.5) m ends max_iter."""
    prob = tp.paper_problem(T=30.0, target=[[5000.0, 5000.0, 0.0], [60.0, 0.5, 0.0]])
    integ = tp.Integrator(step_size=5.0)
    res = prob.solve("single", max_iter=25, integrator=integ, gains=(gain,), step="fixed")
    labels = res.status_labels()
    assert labels[0] in ("max_iter", "diverged")
    assert res.error_norm[0] > 1.0 or labels[0] == "diverged"
    x0 = torch.as_tensor(prob.x0, dtype=torch.float64).expand(2, -1)
    y = tp.endpoint_map(prob.system, prob.basis, x0, res.lam, prob.T, integrator=integ)
    for k, label in enumerate(labels):
        assert label in ("max_iter", "diverged"), labels
        if label == "max_iter":
            assert int(res.iterations[k]) == 25 and int(res.evaluations[k]) == 26
            assert torch.isfinite(y[k]).all() and res.error_norm[k] > 1.0
        else:
            assert int(res.iterations[k]) < 25 and int(res.evaluations[k]) == int(res.iterations[k]) + 1
            assert not torch.isfinite(y[k]).all() and torch.isnan(res.error_norm[k])
    assert ("max_iter" in labels) == (gain == 0.01)

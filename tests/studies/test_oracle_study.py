"""The oracle's runs (``torchplan/studies/oracle_study.py``): the model check on one variant and basis, and, with
a stand-in for IPOPT, the starts each case gets (the nested cases' plans, the unobstructed optimum) and the
shortcut for discs that do not block it."""
import numpy as np
import pytest

from torchplan.studies import constraint_cases as cc
from torchplan.studies import oracle_study as study


def test_check_model_passes_on_one_variant_and_basis():
    pytest.importorskip("casadi")
    out = study.check_model(dt=5.0, variants=("son-nomoto",), bases=(2,))
    assert out["passed"] and [r["lam"] for r in out["rows"]] == ["lam0", "random"]
    w = out["worst"]
    assert w["endpoint"] <= 1e-8 and w["nodes"] <= 1e-8 and w["rudder"] <= 1e-14
    assert 1e-7 < w["route_dt1"] <= 0.01  # the Hermite route against dt = 1 s: 4th order, not rounding


class StubOracle:
    """IPOPT's stand-in: every start is 'feasible'; the best run is the start ``pick`` moved by a rudder offset
    unique to the call (so that each case's plan is its own), energy: its index."""

    made: list = []
    pick = -1

    def __init__(self, variant, basis, kind, *, dt, max_iter, jit):
        self.variant, self.basis, self.kind = variant, basis, kind
        self.d = cc.problem_of(cc.make_case(kind, variant=variant, basis=basis)).basis.d
        self.compiled, self.build_time, self.calls, self.closed = False, 0.0, [], False
        self.t = np.arange(0.0, 1501.0)
        StubOracle.made.append(self)

    def solve(self, case, starts):
        self.calls.append((case, starts))
        shift = np.r_[0.0, np.full(self.d - 1, 1e-3 * len(self.calls))] if self.pick == -1 else 0.0
        runs = [dict(origin=o, start=list(s), lam=list(np.asarray(s, dtype=float) + shift), energy=float(k), status="Solve_Succeeded",
                     success=True, iterations=1, wall_time=0.0, endpoint_error=0.0, thrust=float(s[0]), max_abs_delta=0.0,
                     feasible=True) for k, (o, s) in enumerate(starts)]
        return dict(runs=runs, best=runs[self.pick], constraints=len(self.t))

    def clearance(self, case, lam):
        return cc.verify(case, lam)["min_clearance"]

    def close(self):
        self.closed = True


@pytest.fixture
def stub(monkeypatch):
    pytest.importorskip("casadi")  # study_meta reads CasADi's version
    StubOracle.made, StubOracle.pick = [], -1
    monkeypatch.setattr(study, "Oracle", StubOracle)
    return StubOracle


def test_table_study_starts_each_case_from_its_nested_cases(stub):
    *_, data = study.table_study(variants=["son-nomoto"], starts=1)
    assert len(data["rows"]) == 18 and all(o.closed for o in stub.made)
    assert {(o.variant, o.basis) for o in stub.made} == {("son-nomoto", b) for b in cc.BASES}
    calls = {(c["thrust"], c["basis"], c["bound"]): s for o in stub.made for c, s in o.calls}
    starts = calls[("free", 4, 0.06)]
    assert [o for o, _ in starts] == ["lam0", "random", "looser bound", "fixed thrust", "smaller basis"]
    best = {(c["thrust"], c["basis"], c["bound"]): r["ipopt"]["lam"] for c, r in ((r["case"], r) for r in data["rows"])}
    assert np.array_equal(starts[2][1], best[("free", 4, 0.1)]) and np.array_equal(starts[3][1], best[("fixed", 4, 0.06)])
    assert np.allclose(starts[4][1], cc.convert_lam(best[("free", 2, 0.06)], 2, 4))
    assert [o for o, _ in calls[("fixed", "paper", 0.175)]] == ["lam0", "random"]  # nothing nested in it
    assert data["meta"]["random_starts"] == 1 and set(data["meta"]["jit"]) == {"son-nomoto/paper", "son-nomoto/2",
                                                                              "son-nomoto/4"}


def test_obstacle_study_takes_the_unobstructed_plan_for_a_disc_that_does_not_block_it(stub):
    """The stand-in's 'unconstrained optimum' is its first start, ``lam0``; a disc away from that plan's route
    gets it without an IPOPT run, a disc on it (one of the first six) is solved from lam0 and that plan."""
    stub.pick = 0
    cases = cc.obstacle_cases(6)
    *_, data = study.obstacle_study(n=6, starts=1)
    orc = stub.made[0]
    free_lam = orc.calls[0][1][0][1]
    clear = [cc.verify(c, free_lam)["min_clearance"] for c in cases]
    assert any(c >= cc.CLEAR_TOL for c in clear) and any(c < cc.CLEAR_TOL for c in clear)
    solved = [c["index"] for c, _ in orc.calls[1:]]
    for case, row, cl in zip(cases, data["rows"], clear):
        assert abs(row["ipopt"]["unconstrained_clearance"] - cl) <= 1e-9
        if cl >= cc.CLEAR_TOL:
            assert case["index"] not in solved and row["ipopt"]["best_origin"] == "unconstrained optimum (not blocking)"
            assert row["ipopt"]["runs"][0]["wall_time"] == 0.0 and row["ipopt"]["verdict"] == "feasible"
        else:
            starts = dict(orc.calls[1 + solved.index(case["index"])][1][:2])
            assert list(starts) == ["lam0", "unconstrained optimum"] and np.array_equal(starts["unconstrained optimum"], free_lam)
    assert orc.closed and data["meta"]["placement_seed"] == 13 and study.obstacle_name("paper", "fixed", (0, 100)) == \
        "constraints_oracle_obstacles_fixed_part0-100"

"""torchplan.studies.step_rules and step_rules_mc against hand counts, closed forms, the committed study's
problems and tiny solves."""
import math

import numpy as np
import pytest
import torch

from torchplan.studies import step_rules as sr
from torchplan.studies import step_rules_mc as mc

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from pathlib import Path  # noqa: E402

COMMITTED = Path(__file__).resolve().parents[2] / "experiments" / "results" / "montecarlo_1000_results.parquet"


def _wilson(k, n, z=1.959963984540054):
    """The Wilson score interval in closed form."""
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return c - h, c + h


def _table(rows):
    """A results table ``d`` from ``(problem_id, mode, status, iterations, evaluations, energy)`` rows."""
    keys = ("problem_id", "mode", "status", "iterations", "evaluations", "energy")
    d = {k: [r[i] for r in rows] for i, k in enumerate(keys)}
    d["error_norm"] = [1e-7 if s == "converged" else 10.0 for s in d["status"]]
    return d


def test_the_problems_are_the_committed_studys_bit_for_bit():
    """problems_of(ids) are the rows of the committed 1,000-problem table; same_problems says so, and notices
    one ulp of ``lam0``."""
    if not COMMITTED.is_file():
        pytest.skip("committed study table missing")
    ids = np.array([0, 3, 17, 999])
    ps = sr.problems_of(ids)
    d = pq.read_table(COMMITTED, columns=["problem_id", "mode", "target", "T", "lam0"]).to_pydict()
    row = {p: i for i, (p, m) in enumerate(zip(d["problem_id"], d["mode"])) if m == "single"}
    for k, p in enumerate(ids):
        assert ps.target[k].tolist() == d["target"][row[p]] and ps.T[k] == d["T"][row[p]]
        assert ps.lam0[k].tolist() == d["lam0"][row[p]]
    got = mc.same_problems(ps, str(COMMITTED), label="x")
    assert got == dict(checked=True, problems_compared=4, bit_identical=True, table="x")
    ps.lam0[2, 1] = np.nextafter(ps.lam0[2, 1], np.inf)
    assert mc.same_problems(ps, str(COMMITTED))["bit_identical"] is False
    assert mc.same_problems(ps, str(COMMITTED.parent / "absent.parquet")) == dict(checked=False)


def test_short_summary_counts_by_hand():
    d = _table([(0, "single", "converged", 4, 5, 2.0), (0, "priority", "converged", 9, 12, 1.0),
                (1, "single", "converged", 6, 9, 4.0), (1, "priority", "max_iter", 500, 700, 3.0),
                (2, "single", "singular", 1, 2, 1.0), (2, "priority", "converged", 7, 10, 3.0),
                (3, "single", "converged", 2, 3, 1.0), (3, "priority", "converged", 3, 4, 1.5)])
    s = sr.short_summary(d)
    one = s["single"]
    assert (one["n"], one["converged"], one["success_rate"]) == (4, 3, 0.75)
    np.testing.assert_allclose(one["wilson95"], _wilson(3, 4), rtol=1e-12)
    assert one["statuses"] == {"converged": 3, "max_iter": 0, "singular": 1}
    assert one["evaluations_median"] == 5 and one["iterations_median"] == 4  # of 3, 5, 9 and 2, 4, 6
    assert one["evaluations_p90"] == pytest.approx(5 + 0.8 * 4)  # linear: position 1.8 of (3, 5, 9)
    two = s["priority"]
    assert (two["converged"], two["statuses"]["max_iter"], two["evaluations_median"]) == (3, 1, 10)
    er = s["energy_ratio_priority_single"]  # problems 0 and 3 converge in both: ratios 0.5 and 1.5
    assert er["n_both"] == 2 and er["median"] == 1.0 and er["fraction_le_1"] == 0.5
    d["thrust"] = [3e5] * 8
    assert list(sr.rows_of(d, extra=("thrust",))) == list(sr.ROW_COLUMNS) + ["thrust"]


def test_overrides_go_to_the_rule_or_to_the_settings():
    from torchplan.planner import AdaptiveStep, PlannerSettings

    ov = sr.parse_overrides(["kappa_primary=0.3", "fallback_evals=0", "column_scaling=FALSE", "refine=30",
                             "test=row"])
    assert ov == dict(kappa_primary=0.3, fallback_evals=0, column_scaling=False, refine=30, test="row")
    assert type(ov["fallback_evals"]) is int and type(ov["kappa_primary"]) is float
    base = PlannerSettings(max_iter=77)
    ov.pop("test")
    s = sr.tuned_settings(base, ov)
    assert s.step == AdaptiveStep(kappa_primary=0.3, fallback_evals=0)
    assert (s.column_scaling, s.refine, s.max_iter) == (False, 30, 77)
    with pytest.raises(ValueError, match="bogus"):
        sr.tuned_settings(base, {"bogus": 1})
    with pytest.raises(ValueError, match="NAME=VALUE"):
        sr.parse_overrides(["kappa_primary"])


def test_paired_and_energy_against_the_fixed_rule_by_hand():
    """Four problems, priority and single mode: the adaptive rule alone converges on 1 and 2, the fixed rule
    alone on 3; both on 0."""
    conv = {"fixed": {"single": [1, 0, 0, 1], "priority": [1, 0, 0, 1]},
            "adaptive": {"single": [1, 1, 1, 0], "priority": [1, 1, 1, 0]}}
    energy = {"fixed": [2.0, 1.0, 1.0, 1.0], "adaptive": [3.0, 1.0, 1.0, 1.0]}
    parts = []
    for step in ("fixed", "adaptive"):
        rows = [(p, m) for p in range(4) for m in ("single", "priority")]
        parts.append(pa.table(dict(variant=["v"] * 8, step=[step] * 8, problem_id=[p for p, _ in rows],
                                   mode=[m for _, m in rows],
                                   status=["converged" if conv[step][m][p] else "max_iter" for p, m in rows],
                                   energy=[energy[step][p] * (0.5 if m == "priority" else 1.0) for p, m in rows],
                                   max_abs_rudder=[0.1 * (1 + p) for p, _ in rows])))
    out = mc.paired([{"variant": "v"}], parts)
    assert set(out) == {"v/adaptive/single", "v/adaptive/priority"}  # no "auto" rows
    p = out["v/adaptive/priority"]
    assert (p["n"], p["rule_only"], p["fixed_only"]) == (4, 2, 1)
    assert p["difference"] == pytest.approx((2 - 1) / 4) and p["low"] < p["difference"] < p["high"]
    e = mc.energy_vs_fixed(pa.concat_tables(parts))
    assert list(e) == ["v/adaptive"] and e["v/adaptive"]["n_both"] == 1  # problem 0 only: 1.5 / 1.0
    assert e["v/adaptive"]["median"] == pytest.approx(1.5) and e["v/adaptive"]["fraction_le_1_01"] == 0.0
    r = mc.mc_ratios(parts[0].to_pydict())  # fixed: problems 0 and 3, priority = single / 2
    assert r["n_both"] == 2 and r["energy"]["median"] == pytest.approx(0.5) and r["max_abs_rudder"]["median"] == 1.0


def test_versus_committed_counts_the_same_statuses(tmp_path):
    ref = tmp_path / "ref.parquet"
    pq.write_table(pa.table(dict(problem_id=[0, 0, 1, 1], mode=["single", "priority"] * 2,
                                 status=["converged", "max_iter", "converged", "converged"],
                                 iterations=[5, 500, 7, 9])), ref)
    d = dict(problem_id=[0, 0, 1, 1, 2], mode=["single", "priority", "single", "priority", "single"],
             status=["converged", "converged", "converged", "converged", "converged"], iterations=[5, 80, 8, 9, 3])
    out = mc.versus_committed(d, str(ref))
    assert out["single"] == dict(compared=2, same_status=2, same_status_and_iterations=1)
    assert out["priority"] == dict(compared=2, same_status=1, same_status_and_iterations=1)
    assert mc.versus_committed(d, str(tmp_path / "none.parquet")) is None


def test_auto_runs_each_mode_as_its_own_rule_alone():
    """``auto``: the single rows are the adaptive rule's single-mode solve, the priority rows the priority rule's
    priority-mode solve, interleaved by problem."""
    from torchplan.ship.batch import SolveConfig, solve_batch

    ps = sr.problems_of([2, 5])
    kw = dict(variant="son-nomoto", dt=5.0, discretisation_tol=sr.DISCRETE, max_iter=60, compile=True)
    table, wall, cpu, rules = mc.solve_modes(ps, SolveConfig(step="auto", **kw))
    assert rules == {"single": "adaptive", "priority": "priority"} and wall > 0 and cpu > 0
    d = table.to_pydict()
    assert list(zip(d["problem_id"], d["mode"])) == [(2, "single"), (2, "priority"), (5, "single"), (5, "priority")]
    for mode, step in rules.items():
        ref = solve_batch(ps, SolveConfig(step=step, modes=(mode,), **kw), seed=sr.SEED).columns
        mine = [i for i, m in enumerate(d["mode"]) if m == mode]
        assert [d["evaluations"][i] for i in mine] == ref["evaluations"]
        assert [d["lam"][i] for i in mine] == ref["lam"]


def test_a_tiny_compare_and_the_diagnosis_of_its_failures():
    """The fixed rule at 30 iterations converges nowhere: every row is diagnosed, at the error the planner
    reports, with the singular values and the merit gradient of the column-scaled Jacobian recomputed here by
    central differences of the end point; the fixed rule evaluates once per iteration plus once."""
    from torchplan.jacobian import endpoint_jacobian
    from torchplan.ship.batch import SolveConfig

    ps = sr.problems_of([0, 1])
    run = sr.compare_run(ps, variant="paper", step="fixed", max_iter=30, compile=True, chunk=1)
    s = run["summary"]
    assert s["single"]["statuses"] == {"max_iter": 2} and s["priority"]["converged"] == 0
    assert run["rows"]["evaluations"] == [31] * 4 and run["rows"]["iterations"] == [30] * 4
    cfg = SolveConfig(variant="paper", step="fixed", dt=5.0, discretisation_tol=sr.DISCRETE, max_iter=30, compile=True)
    sols, table, _, _ = sr.solve(ps, cfg)
    d = table.to_pydict()
    diag = sr.diagnose(sols[0])
    assert [(x["problem_id"], x["mode"]) for x in diag] == [(0, "single"), (1, "single"), (0, "priority"),
                                                           (1, "priority")]
    pr = sols[0].groups[0].problem
    for x in diag:
        i = next(i for i, (p, m) in enumerate(zip(d["problem_id"], d["mode"])) if (p, m) == (x["problem_id"], x["mode"]))
        assert x["error_norm"] == pytest.approx(d["error_norm"][i], rel=1e-9) and x["status"] == "max_iter"
        assert x["thrust"] == d["lam"][i][0]
        lam = np.array(d["lam"][i])
        h = 1e-6 * np.abs(lam)
        pts = np.concatenate([lam + np.diag(h), lam - np.diag(h), lam[None]])  # (2 d + 1, d)
        y = endpoint_jacobian(pr.system, pr.basis, pr.x0[:1].expand(len(pts), -1), torch.tensor(pts), pr.T,
                              integrator=pr.settings.integrator).y.numpy()
        J = (y[:5] - y[5:10]).T / (2 * h)  # (r, d)
        Js = J / np.linalg.norm(J, axis=0)
        e = y[-1] - np.array(d["target"][i])
        sv = np.linalg.svd(Js, compute_uv=False)
        np.testing.assert_allclose(x["singular_values"], sv, rtol=1e-5, atol=1e-7 * sv[0])
        assert x["relative_gradient"] == pytest.approx(np.linalg.norm(Js.T @ e) / (sv[0] * np.linalg.norm(e)), rel=1e-6)
        assert 0 <= x["relative_gradient"] <= 1


def test_a_montecarlo_run_and_a_tuning_run_record_what_they_ran():
    """``adaptive+refine30``: the adaptive rule in both modes with 30 refinement steps (the priority plans' energy
    below the unrefined ones'); the part holds every row; a one-mode tuning run has no summary."""
    ps = sr.problems_of([4, 6])
    run, part = mc.montecarlo_run(ps, variant="son-nomoto", step="adaptive+refine30", max_iter=80)
    plain, _ = mc.montecarlo_run(ps, variant="son-nomoto", step="adaptive", max_iter=80)
    assert run["rules"] == {"single": "adaptive", "priority": "adaptive"} and "versus_committed_study" not in run
    assert part.column_names == ["variant", "step", *mc.MC_KEEP] and part.num_rows == 4
    d = part.to_pydict()
    assert set(d["step"]) == {"adaptive+refine30"} and run["sample_evaluations"] == sum(d["evaluations"])
    assert run["modes"]["single"] == plain["modes"]["single"]  # the single task has nothing to refine
    e, e0 = run["modes"]["priority"]["energy_converged"], plain["modes"]["priority"]["energy_converged"]
    assert e["max"] <= e0["max"] and e["median"] < 0.999 * e0["median"]
    assert run["modes"]["priority"]["converged"] == sum(s == "converged" for s, m in zip(d["status"], d["mode"])
                                                        if m == "priority")
    rec = mc.montecarlo_record({"n": 2}, [run], [part])
    assert list(rec) == ["config", "runs", "paired", "priority_energy_vs_fixed"] and rec["paired"] == {}
    t = sr.tune_run(ps, variant="paper", label="x", overrides={"fallback_evals": 0}, max_iter=40, modes=("single",))
    assert t["summary"] is None and t["diagnosis"] is None and t["ids"] == [4, 6] and set(t["rows"]["mode"]) == {"single"}

"""torchplan.studies.bench_overhead: the minimum of warm calls, plan fingerprints and a tiny overhead run
checked against direct solves."""
import pytest
import torch

from torchplan.ship.problem import paper_problem
from torchplan.studies import bench_overhead
from torchplan.studies.bench_overhead import best_time, fingerprint, git_commit, measure_overhead
from torchplan.studies.bench_timing import sample_problems


def test_best_time_is_the_minimum_of_the_timed_calls_after_one_warm_up(monkeypatch):
    """Scripted clocks: the warm-up call is not timed; CPU and wall minima are taken separately."""
    cpu = iter([0.0, 5.0, 10.0, 13.0, 20.0, 24.0])  # timed calls take 5, 3, 4 s of CPU
    wall = iter([0.0, 9.0, 10.0, 12.0, 20.0, 27.0])  # ... and 9, 2, 7 s of wall time
    monkeypatch.setattr(bench_overhead.time, "thread_time", lambda: next(cpu))
    monkeypatch.setattr(bench_overhead.time, "perf_counter", lambda: next(wall))
    calls = []
    c, w, out = best_time(lambda: calls.append(1) or len(calls), 3)
    assert (c, w) == (3.0, 2.0)
    assert len(calls) == 4 and out == 4  # warm-up + 3 timed; the last call's value


def test_fingerprint_holds_the_plan_to_the_bit():
    res = paper_problem("son-nomoto").solve("priority", step="adaptive")
    fp = fingerprint(res)
    lam = torch.tensor([float.fromhex(h) for h in fp["lam"]], dtype=torch.float64)
    assert torch.equal(lam, res.lam.flatten())
    assert fp["status"] == res.status.tolist() and fp["iterations"] == res.iterations.tolist()
    assert fp["evaluations"] == res.evaluations.tolist()


def test_git_commit_outside_a_repository_is_none(tmp_path):
    assert git_commit(str(tmp_path)) is None


def test_tiny_overhead_run_matches_direct_solves():
    rec = measure_overhead(reps=1, batch=2, iters=1, rules=("adaptive", "fixed"), log=lambda s: None)
    prob = paper_problem("son-nomoto")
    for rule in ("adaptive", "fixed"):
        direct = prob.solve("priority", step=rule)
        r = rec["rules"][rule]
        assert r["fingerprint"] == fingerprint(direct)  # the timed solve is the plan itself
        assert r["evaluations"] == int(direct.evaluations.sum()) and r["status"] == ["converged"]
        assert r["us_per_evaluation"] == pytest.approx(r["ms"] * 1e3 / r["evaluations"])
        assert r["overhead_us_per_evaluation"] == pytest.approx(r["us_per_evaluation"] - rec["kernel_us"]["cpu"])
    assert rec["kernel_us"]["cpu"] > 0 and rec["kernel_us"]["wall"] > 0
    b = rec["batch"]
    assert (b["B"], b["max_iter"], b["rule"]) == (2, 1, "fixed")
    assert b["updates"] == 2 and b["evaluations"] == 4  # one fixed-rule update each: 2 evaluations per sample
    direct = sample_problems(2, seed=0).solve("priority", step="fixed", max_iter=1)
    assert b["updates"] == int(direct.iterations.sum())
    assert b["sample_iterations_per_s"] == pytest.approx(b["updates"] / b["wall_s"])
    assert b["ms_per_pass"] == pytest.approx(b["wall_s"] / 2 * 1e3)
    assert rec["tree"] and rec["threads"] == torch.get_num_threads() and len(rec["load_average"]) == 3

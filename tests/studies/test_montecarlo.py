"""Tests of the Monte Carlo study (sampling, batch solve, statistics, CLI): sampler determinism and region, solving tables, statistics, CLI."""
import hashlib
import json
import math

import numpy as np
import pyarrow as pa
import pytest
import torch
from torchplan.ship.batch import COLUMNS, SolveConfig, solve_batch
from torchplan.studies.dataset import solve_shard
from torchplan.studies.montecarlo import summarize, summary_markdown, wilson_interval
from torchplan.studies.sampling import (
    SamplerConfig,
    problem_ids_of_shard,
    sample_problems,
)

from ..helpers import small_sampler, table_without_wall_time

torch.set_num_threads(1)

# Short, nearby problems: T = 300 s (60 RK4 steps of 5 s); the ship's free run ends near (991, 19).
SMALL = small_sampler()
FAST = SolveConfig(max_iter=40, dt=5.0, tol=2.0)


# ----------------------------------------------------------------------------- sampler
def test_same_seed_bit_identical_and_independent_of_grouping():
    cfg = SamplerConfig(lam0_spread=(1e4, 0.01, 0.01, 0.01, 0.01), T_range=(1200.0, 1800.0), T_step=300.0)
    a = sample_problems(cfg, 7, range(50))
    b = sample_problems(cfg, 7, range(50))
    for name in ("target", "T", "lam0", "x0"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    # a problem depends on (seed, id) only: drawing ids 20..29 alone gives the same rows
    c = sample_problems(cfg, 7, range(20, 30))
    assert np.array_equal(c.target, a.target[20:30]) and np.array_equal(c.lam0, a.lam0[20:30])
    d = sample_problems(cfg, 8, range(50))
    assert not np.any(d.target == a.target)


def test_stream_is_the_documented_seedsequence_stream():
    # Independent reconstruction of problem 5 of seed 3 from the documented recipe (box, no rejection).
    cfg = SamplerConfig(r_min=0.0, r_max=math.inf, box_n=(-100.0, 300.0), box_e=(0.0, 50.0), heading=(-1.0, 2.0))
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(3, spawn_key=(5,))))
    u = rng.random(2)
    phi = -1.0 + 3.0 * rng.random()
    p = sample_problems(cfg, 3, [5])
    assert p.target[0].tolist() == [-100.0 + 400.0 * u[0], 0.0 + 50.0 * u[1], phi]


def test_golden_problems_are_bit_identical_across_machines():
    # sha256 of the float64 bytes of the default sampler's first 20 problems, seed 0.
    p = sample_problems(SamplerConfig(), 0, range(20))
    h = hashlib.sha256(np.ascontiguousarray(np.concatenate([p.target.ravel(), p.T, p.lam0.ravel()])).tobytes())
    assert h.hexdigest() == GOLDEN


GOLDEN = "7dc7c369fbe6f118fb8538e0a689a865b2253e8207a01892c13584e906a89b06"


def test_region_heading_and_T_grid():
    cfg = SamplerConfig(r_min=1000.0, r_max=3000.0, box_n=(0.0, 3000.0), box_e=(-3000.0, 3000.0), heading=(-0.5, 0.5),
                        T_range=(1000.0, 2000.0), T_step=500.0, lam0_spread=(5e4, 0.0, 0.05, 0.0, 0.0))
    p = sample_problems(cfg, 1, range(2000))
    r = np.hypot(p.target[:, 0], p.target[:, 1])
    assert r.min() >= 1000.0 and r.max() <= 3000.0
    assert p.target[:, 0].min() >= 0.0
    assert p.target[:, 2].min() >= -0.5 and p.target[:, 2].max() < 0.5
    assert set(p.T.tolist()) == {1000.0, 1500.0, 2000.0}
    dev = p.lam0 - np.array(cfg.lam0_nominal)
    assert np.all(np.abs(dev[:, 0]) <= 5e4) and np.all(dev[:, [1, 3, 4]] == 0) and np.abs(dev[:, 2]).max() > 0.04
    # uniform in area: the fraction inside r < 2000 of the half annulus is (2000^2-1000^2)/(3000^2-1000^2) = 3/8
    assert abs(np.mean(r < 2000.0) - 3 / 8) < 0.04  # 2000 samples: sd ~0.011


def test_different_problems_are_independent_streams():
    cfg = SamplerConfig(r_min=0.0, r_max=math.inf, box_n=(0.0, 1.0), box_e=(0.0, 1.0), heading=(0.0, 1.0))
    p = sample_problems(cfg, 0, range(4000))
    u = p.target  # each column uniform(0, 1)
    for col in range(3):
        assert abs(np.corrcoef(u[:-1, col], u[1:, col])[0, 1]) < 0.06  # sd of r ~ 1/sqrt(4000) = 0.016
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 0.06
    # shards = contiguous id ranges
    assert problem_ids_of_shard(2, 3, 8).tolist() == [6, 7]
    with pytest.raises(ValueError, match="shard_index"):
        problem_ids_of_shard(3, 3, 8)


def test_sampler_rejects_bad_config():
    with pytest.raises(ValueError, match="r_min"):
        SamplerConfig(r_min=5000.0, r_max=6000.0, box_n=(-10.0, 10.0), box_e=(-10.0, 10.0))
    with pytest.raises(ValueError, match="T_step"):
        SamplerConfig(T_range=(1000.0, 2000.0))
    with pytest.raises(ValueError, match="lam0_spread"):
        SamplerConfig(lam0_spread=(-1.0, 0, 0, 0, 0))
    with pytest.raises(ValueError, match="seed"):
        sample_problems(SamplerConfig(), -1, [0])


# ----------------------------------------------------------------------------- statistics
def test_wilson_interval_against_scipy_and_closed_forms():
    scipy_stats = pytest.importorskip("scipy.stats")
    for k, n in ((8, 10), (0, 4), (37, 50), (1000, 1000)):
        ci = scipy_stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        lo, hi = wilson_interval(k, n)
        assert lo == pytest.approx(ci.low, abs=1e-9) and hi == pytest.approx(ci.high, abs=1e-9)
    z2 = 1.959963984540054 ** 2
    assert wilson_interval(0, 4)[1] == pytest.approx(z2 / (4 + z2), rel=1e-12)
    assert math.isnan(wilson_interval(0, 0)[0])


def test_wilson_fallback_without_scipy_matches_closed_forms(monkeypatch):
    """Without scipy the closed form is used: n = 1, k = 1 gives [1 / (1 + z^2), 1]; 99 % widens it."""
    import builtins

    real_import = builtins.__import__

    def no_scipy(name, *a, **kw):
        if name.startswith("scipy"):
            raise ImportError("no scipy")
        return real_import(name, *a, **kw)

    with_scipy = wilson_interval(37, 50)
    monkeypatch.setattr(builtins, "__import__", no_scipy)
    z2 = 1.959963984540054 ** 2
    lo, hi = wilson_interval(1, 1)
    assert lo == pytest.approx(1 / (1 + z2), rel=1e-12) and hi == 1.0
    assert wilson_interval(37, 50) == pytest.approx(with_scipy, abs=1e-12)
    lo99, hi99 = wilson_interval(37, 50, confidence=0.99)
    assert lo99 < with_scipy[0] and hi99 > with_scipy[1]
    with pytest.raises(ValueError, match="confidence"):
        wilson_interval(1, 2, confidence=1.0)


def test_summarize_counts_statuses_separately():
    rows = dict(mode=["single"] * 5 + ["priority"] * 3,
                status=["converged", "converged", "max_iter", "diverged", "singular", "converged", "max_iter", "max_iter"],
                iterations=[10, 30, 100, 3, 7, 20, 100, 100], error_norm=[1e-7, 2e-7, 1.0, math.nan, 5.0, 1e-7, 2.0, 3.0],
                max_abs_rudder=[0.1, 0.2, 0.5, math.nan, 1.0, 0.15, 0.3, 0.3], energy=[1.0] * 8)
    s = summarize(pa.table(rows))
    assert s["single"]["status_counts"] == dict(converged=2, max_iter=1, diverged=1, singular=1, discretisation=0)
    assert s["single"]["success_rate"] == pytest.approx(0.4)
    assert s["single"]["iterations_converged"]["median"] == 20.0 and s["single"]["iterations_converged"]["max"] == 30.0
    assert s["single"]["within_rudder_bound_converged"] == 0.5
    # the half-step check's status has its own column; one outside the five (a hard constraint) is counted too
    rows["status"][6] = "discretisation"
    rows["status"][7] = "constraint_violated"
    s = summarize(pa.table(rows))
    assert s["priority"]["status_counts"] == dict(converged=1, max_iter=0, diverged=0, singular=0, discretisation=1,
                                                  constraint_violated=1)
    assert s["priority"]["n"] == 3 and s["priority"]["converged"] == 1
    assert "evaluations_converged" not in s["single"]  # a table without the column (older studies)
    # end-point evaluations (rejected trials of the adaptive rule included) over the converged rows
    rows["evaluations"] = [14, 61, 300, 4, 9, 33, 200, 250]
    s = summarize(pa.table(rows))
    ev = s["single"]["evaluations_converged"]
    assert (ev["count"], ev["median"], ev["max"], ev["p90"]) == (2, 37.5, 61.0, pytest.approx(61 - 0.1 * 47))
    assert s["priority"]["evaluations_converged"]["median"] == 33.0
    md = summary_markdown(s)
    assert "| evaluations median | evaluations p90 |" in md and "| 38 | 56 |" in md  # 37.5 and 56.3, rounded


# ----------------------------------------------------------------------------- solving
def test_same_seed_identical_table_and_all_rows():
    a = solve_shard(SMALL, FAST, seed=11, n=5, shard_size=3, shard_index=1)
    b = solve_shard(SMALL, FAST, seed=11, n=5, shard_size=3, shard_index=1)
    assert a.column_names == list(COLUMNS)
    assert table_without_wall_time(a) == table_without_wall_time(b)
    d = a.to_pydict()
    assert d["problem_id"] == [3, 3, 4, 4] and d["mode"] == ["single", "priority"] * 2
    assert set(d["status"]) <= {"converged", "max_iter", "diverged", "singular"}
    assert "converged" in d["status"]  # this regime converges to tol 2 m within 40 iterations for most problems
    for k in range(4):
        assert (d["status"][k] == "converged") == (d["error_norm"][k] <= 2.0)


def test_single_mode_rows_equal_a_direct_single_task_solve():
    # Shared batch with per-sample gains (0.08, 0) must equal the single-task algorithm solved on its own.
    problems = sample_problems(SMALL, 4, range(3))
    table = solve_batch(problems, FAST, seed=4).table.to_pydict()
    from torchplan.integrate import Integrator
    from torchplan.planner import PlannerSettings
    from torchplan.ship.problem import ShipProblem

    prob = ShipProblem(T=300.0, x0=torch.tensor(problems.x0), target=torch.tensor(problems.target),
                       lam0=torch.tensor(problems.lam0),
                       settings=PlannerSettings(max_iter=40, tol=2.0, integrator=Integrator(step_size=5.0)))
    ref = prob.solve("single")
    single = [i for i, m in enumerate(table["mode"]) if m == "single"]
    lam = np.array([table["lam"][i] for i in single])
    # Equal in exact arithmetic; in floating point the batch composition changes kernel rounding (~1e-16),
    # which the ill-conditioned Jacobian (thrust column ~1e-3, rudder columns ~1e3) amplifies over 40
    # iterations to ~1e-8 rad in the rudder coefficients.
    assert np.allclose(lam, ref.lam.numpy(), rtol=1e-9, atol=1e-6)  # rudder coefficients to 1e-6 rad
    assert [table["status"][i] for i in single] == ref.status_labels()
    assert [table["iterations"][i] for i in single] == ref.iterations.tolist()
    met = prob.metrics(ref.lam)
    assert np.allclose([table["max_abs_rudder"][i] for i in single], met.max_abs_rudder.numpy(), rtol=1e-6)


def test_groups_per_T():
    cfg = SamplerConfig(r_min=0.0, r_max=2000.0, box_n=(950.0, 1030.0), box_e=(-30.0, 70.0), heading=(-0.2, 0.2),
                        T_range=(300.0, 330.0), T_step=30.0)
    problems = sample_problems(cfg, 0, range(6))
    assert len(set(problems.T.tolist())) == 2
    t = solve_batch(problems, SolveConfig(max_iter=2, dt=5.0, modes=("priority",)), seed=0).table.to_pydict()
    assert t["problem_id"] == list(range(6)) and t["T"] == problems.T.tolist()
    walls = {T: w for T, w in zip(t["T"], t["batch_wall_time"])}
    assert len(walls) == 2  # one batch (one wall time) per T


def test_cli_montecarlo_writes_table_summary_and_figures(tmp_path):
    from torchplan.cli import main

    out = tmp_path / "mc"
    rc = main(["montecarlo", "--n", "4", "--seed", "3", "--batch-size", "2", "--T", "300", "--r-min", "0",
               "--r-max", "2000", "--box-n", "950", "1030", "--box-e", "-30", "70", "--heading", "-0.2", "0.2",
               "--dt", "5", "--max-iter", "40", "--tol", "2", "--out", str(out)])
    assert rc == 0
    import pyarrow.parquet as pq

    t = pq.read_table(out / "results.parquet").to_pydict()
    assert sorted(zip(t["problem_id"], t["mode"])) == sorted((i, m) for i in range(4) for m in ("single", "priority"))
    s = json.loads((out / "summary.json").read_text())
    for mode in ("single", "priority"):
        conv = sum(1 for m, st in zip(t["mode"], t["status"]) if m == mode and st == "converged")
        assert s["modes"][mode]["converged"] == conv and s["modes"][mode]["n"] == 4
        assert sum(s["modes"][mode]["status_counts"].values()) == 4
    assert "Wilson" in (out / "summary.md").read_text()
    for f in ("iterations_hist.png", "success_vs_distance_heading.png", "targets_outcome.png", "max_rudder_hist.png"):
        assert (out / f).stat().st_size > 1000
    # same seed -> identical table (wall time aside), also through the CLI
    out2 = tmp_path / "mc2"
    assert main(["montecarlo", "--n", "4", "--seed", "3", "--batch-size", "4", "--T", "300", "--r-min", "0",
                 "--r-max", "2000", "--box-n", "950", "1030", "--box-e", "-30", "70", "--heading", "-0.2", "0.2",
                 "--dt", "5", "--max-iter", "2", "--tol", "2", "--no-plots", "--out", str(out2)]) == 0
    t2 = pq.read_table(out2 / "results.parquet").to_pydict()
    # a different batch size (and budget) changes the batches but not the problems
    assert t2["target"] == t["target"] and t2["lam0"] == t["lam0"]


def test_cli_rejects_bad_input(capsys):
    from torchplan.cli import main

    assert main(["montecarlo", "--n", "0", "--out", "/tmp/x"]) == 2
    assert "--n" in capsys.readouterr().err
    assert main(["montecarlo", "--n", "3", "--T", "1", "2", "--out", "/tmp/x"]) == 2
    assert "--T" in capsys.readouterr().err


def test_paired_difference_interval_against_a_published_example():
    """Newcombe's paired interval (method 10) on the paired table of Fagerland, Lydersen & Laake,
    *Statistical Analysis of Contingency Tables* (2017), ch. 8 (complete response before and after
    consolidation therapy, Cavo et al. 2012): a = 59, b = 6, c = 16, d = 80 gives the difference
    -0.0621 with the 95 % interval [-0.1186, -0.0046] (4 decimals, as printed)."""
    from torchplan.studies.montecarlo import paired_difference_interval

    diff, lo, hi = paired_difference_interval(59, 6, 16, 80)
    assert (round(diff, 4), round(lo, 4), round(hi, 4)) == (-0.0621, -0.1186, -0.0046)
    # swapping the two treatments mirrors the interval
    d2, lo2, hi2 = paired_difference_interval(59, 16, 6, 80)
    assert (d2, lo2, hi2) == pytest.approx((-diff, -hi, -lo), abs=1e-12)
    # no discordant pairs: difference 0, an interval around it
    d0, lo0, hi0 = paired_difference_interval(500, 0, 0, 500)
    assert d0 == 0.0 and lo0 < 0.0 < hi0
    assert all(math.isnan(v) for v in paired_difference_interval(0, 0, 0, 0))
    with pytest.raises(ValueError, match="counts must be >= 0"):
        paired_difference_interval(1, -1, 0, 0)

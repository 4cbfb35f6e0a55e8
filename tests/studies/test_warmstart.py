"""Tests of torchplan.warmstart: normalisation, training, checkpoint round trip, eval end to end."""
import json

import numpy as np
import pytest
import torch
from torchplan.ship.batch import SolveConfig, solve_batch
from torchplan.studies.sampling import sample_problems
from torchplan.studies.warmstart import (
    WarmStartMLP,
    eval_markdown,
    evaluate,
    features,
    iteration_savings,
    load_model,
    predict_lam0,
    save_model,
    train,
    training_data,
)

from ..helpers import small_sampler

torch.set_num_threads(1)

SMALL = small_sampler()


def synthetic(n=200, seed=0):
    """lam = a smooth function of the target (x0, T constant), scaled like ship coefficients."""
    g = np.random.default_rng(seed)
    target = np.column_stack([g.uniform(900, 1100, n), g.uniform(-50, 50, n), g.uniform(-0.3, 0.3, n)])
    x0 = np.tile([0.0, 0.0, 0.0, 2.0, 0.0, 0.0], (n, 1))
    T = np.full(n, 300.0)
    s = (target[:, 0] - 1000) / 100
    lam = np.column_stack([3e5 + 1e3 * s, 0.01 * target[:, 1] / 50, np.sin(target[:, 2] * 5), s * target[:, 2], 0.1 + 0 * s])
    return features(x0, target, T), torch.tensor(lam)


def test_features_and_normalisation():
    z, lam = synthetic(50)
    assert z.shape == (50, 10) and z.dtype == torch.float64
    m = WarmStartMLP(hidden=8, layers=1)
    m.set_normalisation(z, lam)
    # constant features (x0, T) and constant outputs keep std 1 (no division by zero)
    assert torch.all(m.in_std[[0, 1, 2, 3, 4, 5, 9]] == 1.0) and m.out_std[4] == 1.0
    assert torch.allclose(m.in_std[6], z[:, 6].std(unbiased=False))
    assert torch.allclose(((z - m.in_mean) / m.in_std)[:, 6:9].mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-12)
    with pytest.raises(ValueError, match="features"):
        features(np.zeros((3, 5)), np.zeros((3, 3)), np.zeros(3))


def test_training_lowers_the_loss_and_fits_a_known_function():
    z, lam = synthetic(300)
    res = train(z, lam, hidden=32, layers=2, epochs=600, lr=1e-2, val_fraction=0.2, seed=1)
    assert res.n_val == 60 and res.n_train == 240
    assert res.loss[-1] < 0.02 * res.loss[0]
    assert res.val_loss[-1] < 0.05  # standardised MSE on held-out rows (1.0 = predicting the mean)
    zt, lt = synthetic(100, seed=9)
    pred = res.model(zt).detach()
    # thrust coefficient to within 5 % of its spread (1e3 N per unit of s)
    assert (pred[:, 0] - lt[:, 0]).abs().mean() < 0.05 * lt[:, 0].std()


def test_checkpoint_round_trip_weights_only(tmp_path):
    z, lam = synthetic(40)
    res = train(z, lam, hidden=16, layers=1, epochs=20, seed=0)
    path = tmp_path / "m.pt"
    save_model(res.model, path, config=dict(mode="priority"))
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == "torchplan.warmstart/1" and "in_mean" in {k.split(".")[-1] for k in raw["state_dict"]}
    model, cfg = load_model(path)
    assert cfg == dict(mode="priority")
    assert torch.equal(model(z), res.model(z).detach())
    with pytest.raises(ValueError, match="does not exist"):
        load_model(tmp_path / "missing.pt")


def test_iterations_saved_by_hand_on_a_small_table():
    """Five problems, rows shuffled so that the default and learned rows of a problem are not in the
    same order: only problems converged from BOTH starts count, paired by problem_id.

    problem  default          learned          saving  saving / default
    0        converged 40     converged 25     15      0.375
    1        converged 30     max_iter 100     --
    2        diverged 7       converged 12     --
    3        converged 20     converged 26     -6      -0.3
    4        converged 0      converged 0      0       0 / max(0, 1) = 0
    mean (15 - 6 + 0) / 3 = 3, median 0, mean relative (0.375 - 0.3 + 0) / 3 = 0.025
    """
    import pyarrow as pa

    rows = [(3, "learned", "converged", 26), (0, "default", "converged", 40), (1, "learned", "max_iter", 100),
            (4, "default", "converged", 0), (2, "default", "diverged", 7), (0, "learned", "converged", 25),
            (3, "default", "converged", 20), (2, "learned", "converged", 12), (1, "default", "converged", 30),
            (4, "learned", "converged", 0)]
    table = pa.table({k: list(v) for k, v in zip(("problem_id", "start", "status", "iterations"), zip(*rows))})
    got = iteration_savings(table)
    assert got["both_converged"] == 3
    r = got["iteration_reduction_both_converged"]
    assert r["mean"] == pytest.approx(3.0, abs=1e-12)
    assert r["median"] == pytest.approx(0.0, abs=1e-12)
    assert r["mean_relative"] == pytest.approx(0.025, abs=1e-12)
    # the report prints these numbers
    starts = {s: dict(success_rate=0.8, success_rate_wilson95=[0.4, 0.9], iterations_converged={},
                      status_counts=dict(converged=4, max_iter=0, diverged=0, singular=0)) for s in ("default", "learned")}
    md = eval_markdown(dict(n=5, mode="priority", starts=starts, **got))
    assert "Converged from both starts: 3; iterations saved by the learned start: mean 3.0, median 0.0 (2.5 % " in md
    # nothing converged from both starts: NaN, not a crash
    none = iteration_savings(table.filter(pa.compute.equal(table["problem_id"], 1)))
    assert none["both_converged"] == 0 and np.isnan(none["iteration_reduction_both_converged"]["mean"])
    with pytest.raises(ValueError, match="two rows"):
        iteration_savings(pa.concat_tables([table, table.slice(0, 1)]))


def test_train_and_eval_end_to_end(tmp_path):
    solver = SolveConfig(max_iter=40, dt=5.0, tol=2.0, modes=("priority",))
    table = solve_batch(sample_problems(SMALL, 21, range(12)), solver, seed=21).table
    z, lam = training_data(table, mode="priority")
    assert 4 <= len(z) <= 12
    res = train(z, lam, hidden=16, layers=1, epochs=300, seed=0)
    assert res.loss[-1] < res.loss[0]
    held_out = sample_problems(SMALL, 22, range(4))
    rep = evaluate(res.model, held_out, solver)
    for start in ("default", "learned"):
        st = rep["starts"][start]
        assert st["n"] == 4 and sum(st["status_counts"].values()) == 4
    t = rep["table"].to_pydict()
    assert sorted(t["problem_id"]) == [0, 0, 1, 1, 2, 2, 3, 3]
    assert set(t["mode"]) == {"priority"}
    learned = [t["lam0"][i] for i in range(8) if t["start"][i] == "learned"]
    assert np.allclose(learned, predict_lam0(res.model, held_out.x0, held_out.target, held_out.T))
    # through the CLI
    import pyarrow.parquet as pq
    from torchplan.cli import main

    pq.write_table(table, tmp_path / "results.parquet")
    assert main(["warmstart", "train", "--data", str(tmp_path / "results.parquet"), "--out", str(tmp_path / "m.pt"),
                 "--epochs", "50", "--hidden", "8"]) == 0
    assert main(["warmstart", "eval", "--model", str(tmp_path / "m.pt"), "--n", "2", "--T", "300", "--r-min", "0",
                 "--r-max", "2000", "--box-n", "950", "1030", "--box-e", "-30", "70", "--heading", "-0.2", "0.2",
                 "--dt", "5", "--tol", "2", "--max-iter", "10", "--json", str(tmp_path / "eval.json")]) == 0
    rep = json.loads((tmp_path / "eval.json").read_text())
    assert rep["n"] == 2 and set(rep["starts"]) == {"default", "learned"}

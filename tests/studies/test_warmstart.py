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
    energy_comparison,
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


def test_energy_comparison_by_hand_on_a_small_table():
    """Four problems, rows shuffled; only problems converged from both starts count, paired by problem_id.

    problem  default (energy, thrust)   learned              ratio
    0        converged 2.0, 3e5         converged 2.01, 3e5  1.005  within 1 %, same thrust
    1        converged 1.0, 3e5         converged 0.5, 4e5   0.5    more than 1 % below
    2        converged 1.0, 3e5         max_iter             --
    3        converged 1.0, 3e5         converged 1.5, 3e5   1.5    more than 1 % above, same thrust
    """
    import pyarrow as pa

    rows = [(3, "learned", "converged", 1.5, 3e5), (0, "default", "converged", 2.0, 3e5),
            (2, "learned", "max_iter", 9.0, 3e5), (1, "default", "converged", 1.0, 3e5),
            (0, "learned", "converged", 2.01, 3e5), (2, "default", "converged", 1.0, 3e5),
            (3, "default", "converged", 1.0, 3e5), (1, "learned", "converged", 0.5, 4e5)]
    table = pa.table({k: list(v) for k, v in zip(("problem_id", "start", "status", "energy", "thrust"), zip(*rows))})
    got = energy_comparison(table)
    assert (got["n"], got["within_1pct"], got["at_most_1pct_above"], got["more_than_1pct_below"],
            got["same_thrust"]) == (3, 1, 2, 1, 2)
    assert got["median_ratio"] == pytest.approx(1.005)
    starts = {s: dict(success_rate=1.0, success_rate_wilson95=[0.4, 1.0], iterations_converged={},
                      status_counts=dict(converged=3, max_iter=0, diverged=0, singular=0)) for s in ("default", "learned")}
    md = eval_markdown(dict(n=4, mode="priority", starts=starts, both_converged=3, energy=got,
                            iteration_reduction_both_converged=dict(mean=0.0, median=0.0, mean_relative=0.0)))
    assert "(both converged, 3): within 1 % on 1, at most 1 % above on 2, more than 1 % below on 1" in md


def test_train_and_eval_end_to_end(tmp_path):
    solver = SolveConfig(max_iter=40, dt=5.0, tol=2.0, step="fixed", modes=("priority",))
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
    assert rep["energy"]["n"] == rep["both_converged"]  # priority mode: the energies of the same pairs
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


# ----------------------------------------------------------------------------- nearest-neighbour warm starts
from torchplan.studies.warmstart import NearestNeighbourWarmStart, compare_starts, relative_features  # noqa: E402


def _lookup_data(n=40, seed=3):
    g = np.random.default_rng(seed)
    x0 = np.tile([0.0, 0.0, 0.0, 2.0, 0.0, 0.0], (n, 1))
    target = np.column_stack([g.uniform(-3000, 3000, n), g.uniform(-3000, 3000, n), g.uniform(-3, 3, n)])
    T = np.full(n, 1500.0)
    lam = g.normal(size=(n, 5)) * [1e4, 0.1, 0.1, 0.1, 0.1] + [3e5, 0, 0, 0, 0]
    return x0, target, T, lam


def test_relative_features_are_invariant_under_rigid_motions():
    """A start at (100, -50) heading 0.7 rad and its target 300 m ahead, 200 m to port, 0.4 rad
    further: body-frame features (300, -200, 0.4, T), whatever the start's position and heading."""
    psi = 0.7
    x0 = np.array([[100.0, -50.0, psi, 2.0, 0.0, 0.0]])
    # ahead = (cos psi, sin psi) in (n, e); starboard = (-sin psi, cos psi); port = -starboard
    target = np.array([[100.0 + 300 * np.cos(psi) + 200 * np.sin(psi), -50.0 + 300 * np.sin(psi) - 200 * np.cos(psi),
                        psi + 0.4]])
    assert np.allclose(relative_features(x0, target, [1500.0]), [[300.0, -200.0, 0.4, 1500.0]], atol=1e-12)
    with pytest.raises(ValueError, match="x0, target, T"):
        relative_features(x0, target[:, :2], [1500.0])


def test_nearest_neighbour_lookup_against_brute_force():
    x0, target, T, lam = _lookup_data()
    knn = NearestNeighbourWarmStart(x0, target, T, lam, k=3)
    near = NearestNeighbourWarmStart(x0, target, T, lam, k=1)
    g = np.random.default_rng(11)
    q_target = np.column_stack([g.uniform(-3000, 3000, 7), g.uniform(-3000, 3000, 7), g.uniform(-3, 3, 7)])
    q_x0 = np.tile(x0[0], (7, 1))
    # brute force: distances in the features (dn, de, dphi) divided by their dataset std (T is constant: scale 1)
    sd = target.std(axis=0)
    D = np.sqrt((((q_target[:, None, :] - target[None]) / sd) ** 2).sum(-1))
    order = np.argsort(D, axis=1)
    assert np.array_equal(near.predict(q_x0, q_target, np.full(7, 1500.0)), lam[order[:, 0]])
    w = 1.0 / np.take_along_axis(D, order[:, :3], 1)
    want = (w[:, :, None] * lam[order[:, :3]]).sum(1) / w.sum(1, keepdims=True)
    assert np.allclose(knn.predict(q_x0, q_target, np.full(7, 1500.0)), want, rtol=1e-12, atol=1e-9)
    # a query on a dataset row returns that row's solution exactly (distance exactly 0, also in a
    # large dataset, where |a - b|^2 computed as |a|^2 + |b|^2 - 2 a.b would leave ~1e-8); a different
    # T is far from every row
    assert np.array_equal(knn.predict(x0[4:5], target[4:5], T[4:5]), lam[4:5])
    bx0, btarget, bT, blam = _lookup_data(n=3000, seed=8)
    big = NearestNeighbourWarmStart(bx0, btarget, bT, blam, k=4)
    assert np.array_equal(big.neighbours(bx0[:200], btarget[:200], bT[:200])[1][:, 0], np.zeros(200))
    assert np.array_equal(big.predict(bx0[:200], btarget[:200], bT[:200]), blam[:200])
    _, dist = knn.neighbours(x0[4:5], target[4:5], [1600.0])
    assert dist.min() >= 100.0
    with pytest.raises(ValueError, match="k: expected a positive integer"):
        NearestNeighbourWarmStart(x0, target, T, lam, k=0)
    with pytest.raises(ValueError, match="first_order needs"):
        NearestNeighbourWarmStart(x0, target, T, lam, first_order=True)


def test_first_order_correction_is_exact_for_a_linear_end_point_map():
    """y(lam) = y_j + J_j (lam - lam_j) with J_j of full row rank: the corrected guess hits the
    target exactly and is the minimum-norm step in the column-scaled coordinates."""
    x0, target, T, lam = _lookup_data(n=10)
    g = np.random.default_rng(5)
    J = g.normal(size=(10, 3, 5)) * [1e-3, 1e3, 1e3, 1e3, 1e3]  # thrust column 1e6 times weaker, like the ship's
    y = target + g.normal(size=(10, 3)) * [1e-7, 1e-7, 1e-9]
    nn = NearestNeighbourWarmStart(x0, target, T, lam, k=1, first_order=True, y=y, J=J)
    q = target + np.array([40.0, -25.0, 0.03])
    pred = nn.predict(x0, q, T)
    idx, _ = nn.neighbours(x0, q, T)
    j = idx[:, 0]
    step = pred - lam[j]
    assert np.allclose(np.einsum("nij,nj->ni", J[j], step), q - y[j], rtol=1e-9, atol=1e-9)
    s = 1.0 / np.linalg.norm(J[j], axis=1)
    want = s * np.einsum("nij,ni->nj", np.linalg.pinv(J[j] * s[:, None, :]).transpose(0, 2, 1), q - y[j])
    assert np.allclose(step, want, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_first_order_guess_is_second_order_accurate_on_the_ship():
    """One solved son-nomoto problem as the dataset; queries offset by h and h/2 from its target.
    Plain lookup: the guess's end-point error is ~h (ratio 2 when h halves); first order: ~h^2
    (ratio 4).  Measured ratios must be within [1.8, 2.2] and [3, 5]."""
    import dataclasses as dc

    from torchplan.jacobian import endpoint_map
    from torchplan.ship.problem import ShipProblem
    from torchplan.studies.sampling import SamplerConfig

    solver = SolveConfig(variant="son-nomoto", modes=("single",), step="adaptive", dt=5.0, max_iter=100, compile=True,
                         discretisation_tol=float("inf"))
    problems = sample_problems(SamplerConfig(), 2026, [0])
    table = solve_batch(problems, solver).table
    assert table["status"].to_pylist() == ["converged"]
    plain = NearestNeighbourWarmStart.from_table(table, mode="single", k=1)
    fo = NearestNeighbourWarmStart.from_table(table, mode="single", k=1, first_order=True, solver=solver)
    prob = ShipProblem(variant="son-nomoto", T=1500.0)

    def error(model, h):
        q = problems.target + h * np.array([[1.0, -0.6, 0.0004]])
        y = endpoint_map(prob.system, prob.basis, torch.as_tensor(problems.x0), torch.as_tensor(model.predict(
            problems.x0, q, problems.T)), 1500.0, integrator=dc.replace(solver.integrator()))
        return float((y - torch.as_tensor(q)).norm())

    h = 80.0
    r_plain = error(plain, h) / error(plain, h / 2)
    r_fo = error(fo, h) / error(fo, h / 2)
    assert abs(r_plain - 2.0) <= 0.2, r_plain
    assert 3.0 <= r_fo <= 5.0, r_fo
    assert error(fo, h) < 0.1 * error(plain, h)


@pytest.mark.parametrize("mode", ["single", "priority"])
def test_sensitivity_lookup_moves_the_neighbour_by_its_plans_sensitivity(mode):
    """One solved son-nomoto problem as the dataset, a query 40 m and 20 mrad from its target: the guess is the
    neighbour's plan plus ``S (y_q - y_j)`` with ``S`` the plan's own sensitivity (the re-solved plan within 1e-9 of
    the stored one), its end point misses the query's target by under 2 % of what the plain lookup misses (0.40 and
    0.22 m against 44.7 m here), and in priority mode by less than the Gauss-Newton first-order guess, which
    ignores the energy's stationarity (0.31 m)."""
    from torchplan.jacobian import endpoint_map
    from torchplan.ship.problem import ShipProblem
    from torchplan.studies.sampling import SamplerConfig

    solver = SolveConfig(variant="son-nomoto", modes=(mode,))
    problems = sample_problems(SamplerConfig(), 2026, [0])
    table = solve_batch(problems, solver).table
    assert table["status"].to_pylist() == ["converged"]
    plain = NearestNeighbourWarmStart.from_table(table, mode=mode, k=1)
    sens = NearestNeighbourWarmStart.from_table(table, mode=mode, k=1, sensitivity=True, solver=solver)
    assert len(sens) == 1 and np.allclose(sens.lam, plain.lam, rtol=1e-9)
    dy = np.array([[40.0, -20.0, 0.02]])
    q = problems.target + dy
    guess = sens.predict(problems.x0, q, problems.T)
    assert np.allclose(guess, sens.lam + sens.S[0] @ dy[0], rtol=1e-12, atol=0)
    prob = ShipProblem(variant="son-nomoto", T=1500.0)
    integ = __import__("torchplan").Integrator(method="dop853", step_size=5.0)

    def miss(model):
        y = endpoint_map(prob.system, prob.basis, torch.as_tensor(problems.x0),
                         torch.as_tensor(model.predict(problems.x0, q, problems.T)), 1500.0, integrator=integ)
        return float((y - torch.as_tensor(q)).norm())

    assert miss(sens) < 0.02 * miss(plain), (miss(sens), miss(plain))
    if mode == "priority":
        fo = NearestNeighbourWarmStart.from_table(table, mode=mode, k=1, first_order=True, solver=solver)
        assert miss(sens) < miss(fo), (miss(sens), miss(fo))
    with pytest.raises(ValueError, match="pick one"):
        NearestNeighbourWarmStart(problems.x0, problems.target, problems.T, plain.lam, first_order=True,
                                  sensitivity=True)


def test_compare_starts_pairs_each_start_with_the_reference():
    solver = SolveConfig(max_iter=40, dt=5.0, tol=2.0, step="fixed", modes=("single",))
    problems = sample_problems(SMALL, 21, range(6))
    table = solve_batch(problems, solver, seed=21).table
    nn = NearestNeighbourWarmStart.from_table(table, mode="single", k=1)
    # the dataset's own problems: the lookup returns their solutions, which converge at once
    rep = compare_starts(dict(default=problems.lam0, same=problems.lam0, nn=nn.predict(problems.x0, problems.target,
                                                                                        problems.T)),
                         problems, solver, mode="single")
    t = rep["table"].to_pydict()
    assert sorted(t["problem_id"]) == sorted(list(range(6)) * 3)
    assert rep["paired"]["same"]["success_difference"]["difference"] == 0.0
    assert rep["paired"]["same"]["evaluations_saved"]["median_relative"] == 0.0
    conv = [s == "converged" for s in table["status"].to_pylist()]
    assert 3 <= sum(conv) < 6  # problems the dataset did not solve are looked up at a neighbour
    ev_nn = {p: e for p, e, s in zip(t["problem_id"], t["evaluations"], t["start"]) if s == "nn"}
    assert all(ev_nn[p] == 1 for p in range(6) if conv[p])  # converged at the first evaluation
    assert rep["paired"]["nn"]["counts"]["only_reference"] == 0
    with pytest.raises(ValueError, match="reference"):
        compare_starts(dict(a=problems.lam0), problems, solver, mode="single")
    with pytest.raises(ValueError, match="'bad' has shape"):
        compare_starts(dict(default=problems.lam0, bad=problems.lam0[:2]), problems, solver, mode="single")


def test_eval_cli_nearest_and_knn(tmp_path, capsys):
    import pyarrow.parquet as pq
    from torchplan.cli import main

    solver = SolveConfig(max_iter=40, dt=5.0, tol=2.0, step="fixed", modes=("single", "priority"))
    pq.write_table(solve_batch(sample_problems(SMALL, 21, range(12)), solver, seed=21).table, tmp_path / "r.parquet")
    common = ["--n", "3", "--T", "300", "--r-min", "0", "--r-max", "2000", "--box-n", "950", "1030", "--box-e", "-30",
              "70", "--heading", "-0.2", "0.2", "--dt", "5", "--tol", "2", "--max-iter", "10"]
    for method, extra in (("nearest", ["--first-order"]), ("knn", ["--k", "3"]), ("nearest", ["--sensitivity"])):
        out = tmp_path / f"{method}.json"
        assert main(["warmstart", "eval", "--method", method, "--model", str(tmp_path / "r.parquet"), "--mode", "single",
                     *extra, *common, "--json", str(out)]) == 0
        rep = json.loads(out.read_text())
        assert rep["model_config"]["method"] == method and rep["model_config"]["k"] == (1 if method == "nearest" else 3)
        assert rep["n"] == 3 and "success_difference" in rep["paired"]
    out = tmp_path / "auto.json"  # the default method on a dataset: the nearest plan moved by its sensitivity
    assert main(["warmstart", "eval", "--model", str(tmp_path / "r.parquet"), "--mode", "single", *common,
                 "--json", str(out)]) == 0
    cfg = json.loads(out.read_text())["model_config"]
    assert cfg["method"] == "nearest" and cfg["sensitivity"] and not cfg["first_order"]
    capsys.readouterr()
    out = tmp_path / "priority.json"  # priority mode: the warm plans' energies against the default's too
    assert main(["warmstart", "eval", "--method", "nearest", "--model", str(tmp_path / "r.parquet"), "--mode",
                 "priority", *common, "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["energy"]["n"] == rep["both_converged"] and "Rudder energy of the learned start" in capsys.readouterr().out
    for argv, msg in ((["--method", "mlp", "--model", "a.pt", "b.pt"], "--model: --method mlp takes one model file"),
                      (["--model", "a.pt", "--first-order"], "--first-order: only with --method knn or nearest"),
                      (["--model", "a.pt", "--sensitivity"], "--sensitivity: only with --method knn or nearest"),
                      (["--method", "knn", "--model", "a.pt", "--sensitivity", "--first-order"],
                       "give --first-order or --sensitivity"),
                      (["--method", "knn", "--model", str(tmp_path / "missing")], "neither a dataset directory"),
                      (["--method", "knn", "--model", str(tmp_path / "r.parquet"), "--k", "0"], "--k: must be >= 1"),
                      (["--method", "mlp", "--model", str(tmp_path)], "is a folder, not a model file"),
                      (["--model", str(tmp_path / "missing.pt")], "does not exist; train one")):
        capsys.readouterr()
        assert main(["warmstart", "eval", *argv, "--n", "1"]) == 2
        assert msg in capsys.readouterr().err


def test_the_mlps_target_jacobian_is_its_derivative():
    """``WarmStartMLP.target_jacobian`` (forward mode through the layers) against central differences of the
    model in the target's three features: 1e-8 relative."""
    from torchplan.studies.warmstart_mlp import TARGET_COLUMNS, WarmStartMLP

    torch.manual_seed(0)
    model = WarmStartMLP(hidden=16, layers=2)
    z = torch.randn(7, 10, dtype=torch.float64)
    model.set_normalisation(3 * z + 1, 2 * torch.randn(7, 5, dtype=torch.float64))
    h = 1e-6
    eye = torch.eye(10, dtype=torch.float64)
    with torch.no_grad():
        fd = torch.stack([(model(z + h * eye[c]) - model(z - h * eye[c])) / (2 * h) for c in TARGET_COLUMNS], dim=2)
    assert float((model.target_jacobian(z) - fd).norm() / fd.norm()) < 1e-8


def test_sobolev_training_fits_the_derivative_targets():
    """A smooth map ``lam = sin(A y)`` of the target ``y`` from 40 samples: trained with its exact Jacobian as
    derivative targets (weight 1), the MLP's Jacobian on 200 new points is closer to the true one than the plain
    fit's (here 0.14 against 0.39 relative), and so are its values (0.064 against 0.19)."""
    from torchplan.studies.warmstart_mlp import features, train

    g = torch.Generator().manual_seed(0)
    A = torch.randn(5, 3, generator=g, dtype=torch.float64)

    def data(n):
        y = torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1
        z = features(torch.zeros(n, 6, dtype=torch.float64), y, torch.full((n,), 1500.0, dtype=torch.float64))
        u = y @ A.T
        return z, torch.sin(u), torch.cos(u)[:, :, None] * A[None]

    z, lam, J = data(40)
    zt, lam_t, J_t = data(200)
    plain = train(z, lam, hidden=16, epochs=800, val_fraction=0.0).model
    sob = train(z, lam, hidden=16, epochs=800, val_fraction=0.0, jacobian=J, sobolev=1.0).model
    rel = lambda a, b: float((a - b).norm() / b.norm())  # noqa: E731
    e_plain, e_sob = rel(plain.target_jacobian(zt), J_t), rel(sob.target_jacobian(zt), J_t)
    assert e_sob < 0.5 * e_plain, (e_sob, e_plain)
    with torch.no_grad():
        assert rel(sob(zt), lam_t) < rel(plain(zt), lam_t)
    with pytest.raises(ValueError, match=r"jacobian: expected \(40, 5, 3\)"):
        train(z, lam, epochs=1, jacobian=J[:, :, :2])

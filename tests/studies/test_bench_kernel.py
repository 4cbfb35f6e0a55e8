"""torchplan.studies.bench_kernel: a tree's git state, the row of two trees by hand, the alternation of the
subprocesses (a stand-in for them), the kernel call against torchdiffeq, and the methods' accuracy."""
import json
import subprocess
from pathlib import Path

import pytest
import torch

from torchplan.integrate import Integrator, rollout
from torchplan.ship.problem import paper_problem
from torchplan.studies import bench_kernel
from torchplan.studies.bench_kernel import compare_methods, compare_trees, git_info, kernel_call, tree_row
from torchplan.studies.bench_timing import sample_problems


def test_git_info_of_a_tree_with_a_modified_kernel_source(tmp_path):
    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    (tmp_path / "torchplan" / "integrate" / "kernel").mkdir(parents=True)
    (tmp_path / "torchplan" / "integrate" / "kernel" / "codegen.py").write_text("a = 1\n")
    (tmp_path / "README.md").write_text("x\n")
    git("init", "-q", "-b", "main")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    info = git_info(str(tmp_path))
    assert len(info["commit"]) == 40 and info["branch"] == "main" and len(info["kernel_sources_tree"]) == 40
    assert info["modified_files"] == [] and not info["kernel_sources_modified"]
    (tmp_path / "README.md").write_text("y\n")
    assert git_info(str(tmp_path))["modified_files"] == ["README.md"]
    assert not git_info(str(tmp_path))["kernel_sources_modified"]
    (tmp_path / "torchplan" / "integrate" / "kernel" / "codegen.py").write_text("a = 2\n")
    info = git_info(str(tmp_path))
    assert info["kernel_sources_modified"] and "torchplan/integrate/kernel/codegen.py" in info["modified_files"]
    assert git_info(str(tmp_path / "nowhere"))["commit"] is None


def _ends(x):
    return dict(x_T=torch.tensor([[1.0, 2.0]]), xi_T=torch.tensor([[[x, 4.0]]]))


def _info(lib):
    return dict(library=f"/cache/{lib}.so", torch_threads=1, kernel_threads=1, ref_rel=dict(x_T=1e-16, xi_T=2e-16))


def test_tree_row_by_hand():
    runs = dict(before=[0.004, 0.002, 0.003], after=[0.0015, 0.001, 0.005])
    row = tree_row(8, runs, dict(before=_info("a"), after=_info("b")), dict(before=_ends(4.0), after=_ends(5.0)),
                   reps=3, rounds=1, load_average=(1.0, 1.0, 1.0))
    assert row["before"]["min_cpu_ms"] == pytest.approx(2.0) and row["before"]["median_cpu_ms"] == pytest.approx(3.0)
    assert row["after"]["min_cpu_ms"] == pytest.approx(1.0) and row["after"]["median_cpu_ms"] == pytest.approx(1.5)
    assert row["before"]["sample_iterations_per_s"] == pytest.approx(4000.0)  # 8 samples / 2 ms
    assert row["speedup_min"] == pytest.approx(2.0) and row["after"]["calls"] == 3
    assert row["before"]["library"] == "a.so" and row["after"]["max_rel_vs_torchdiffeq"]["xi_T"] == 2e-16
    assert not row["bit_identical"]  # xi_T 4 -> 5: |5 - 4| / max |xi_T| = 1 / 4
    assert row["max_rel_after_vs_before"] == dict(x_T=0.0, xi_T=0.25)
    same = tree_row(8, runs, dict(before=_info("a"), after=_info("a")), dict(before=_ends(4.0), after=_ends(4.0)),
                    reps=3, rounds=1, load_average=(1.0, 1.0, 1.0))
    assert same["bit_identical"]


def test_compare_trees_alternates_the_trees_and_collects_their_calls(monkeypatch, tmp_path):
    """A stand-in for the subprocesses: each call is recorded and answers with the times of its tree."""
    calls = []
    times = dict(before=[0.004, 0.003], after=[0.002, 0.001])
    trees = dict(before=str(tmp_path / "old"), after=str(tmp_path / "new"))

    def run(cmd, *, env, **kw):
        tree = "before" if env["PYTHONPATH"] == trees["before"] else "after"
        args = json.loads(cmd[-1])
        calls.append((tree, args["batch"], args["ref_samples"]))
        assert cmd[1] == "-P" and cmd[2] == bench_kernel.__file__ and env["TORCHPLAN_KERNEL_THREADS"] == "1"
        torch.save(_ends(4.0), args["save"])
        out = dict(times=times[tree][:args["reps"]], torchplan=trees[tree] + "/torchplan", **_info(tree))
        out["ref_rel"] = dict(x_T=0.0, xi_T=0.0) if args["ref_samples"] else None
        return subprocess.CompletedProcess(cmd, 0, json.dumps(out) + "\n", "")

    monkeypatch.setattr(bench_kernel.subprocess, "run", run)
    rows = compare_trees(trees, batches=(4, 1), reps=(2, 1), rounds=3, ref_samples=5, log=lambda s: None)
    assert [c[0] for c in calls] == ["before", "after", "after", "before", "before", "after"] * 2
    assert [c[2] for c in calls[:6]] == [5, 5, 5, 5, 0, 0]  # torchdiffeq in the first two rounds only
    assert [r["batch"] for r in rows] == [4, 1] and [c[1] for c in calls] == [4] * 6 + [1] * 6
    assert rows[0]["before"]["calls"] == 6 and rows[0]["before"]["min_cpu_ms"] == pytest.approx(3.0)
    assert rows[0]["speedup_min"] == pytest.approx(3.0) and rows[1]["speedup_min"] == pytest.approx(2.0)
    assert rows[0]["bit_identical"] and rows[0]["reps_per_round"] == 2
    with pytest.raises(ValueError, match="one count per batch size"):
        compare_trees(trees, batches=(4, 1), reps=(2,))
    trees["after"] = str(tmp_path / "elsewhere")  # the child imported another torchplan
    times["elsewhere"] = times["after"]
    monkeypatch.setattr(bench_kernel.subprocess, "run", lambda cmd, *, env, **kw: subprocess.CompletedProcess(
        cmd, 0, json.dumps(dict(times=[1.0], torchplan="/other/torchplan", ref_rel=None)), ""))
    with pytest.raises(RuntimeError, match="not the tree"):
        compare_trees(trees, batches=(1,), reps=(1,), rounds=1, log=lambda s: None)


def test_kernel_call_times_the_paper_grid_of_the_sample_problems(tmp_path):
    """The end points it saves are RK4 at 2 s of the bench's sample problems (the paper's ``x0`` and ``lam0``;
    only their targets differ): within 2e-6 m (RK4's error here, ~5e-7 m; at 4 s ~8e-6 m) of DOP853 at a 1 s
    step, an independent tableau.  (The torchdiffeq check, ``ref_samples``, costs a second of eager torch
    per sample and is left to the script.)"""
    save = tmp_path / "ends.pt"
    out = kernel_call(batch=2, reps=3, ref_samples=0, save=str(save))
    assert len(out["times"]) == 3 and min(out["times"]) > 0 and out["ref_rel"] is None
    assert out["torchplan"] == str(Path(bench_kernel.__file__).parents[1]) and out["kernel_threads"] >= 1
    ends = torch.load(save)
    pp = paper_problem("son-nomoto")
    n, d = pp.system.n, pp.basis.d
    assert ends["x_T"].shape == (2, n) and ends["xi_T"].shape == (2, n, d)
    sp = sample_problems(8, seed=0)
    fine = rollout(pp.system, pp.basis, sp.x0[:2], sp.lam0[:2], pp.T,
                   integrator=Integrator(method="dop853", step_size=1.0, backend="kernel"))
    assert (ends["x_T"][:, :2] - fine.x_T[:, :2]).norm(dim=1).max() < 2e-6


def test_compare_methods_accuracy_of_rk4_and_dop853():
    """The paper case: RK4 at 2 s is ~5e-7 m from DOP853 at 1 s at T, DOP853 at 15 s ~4e-10 m (both
    references agree to ~1e-7 m, the accuracy of dopri8 at 1e-13 on this problem)."""
    rec = compare_methods(batches=(1,), reps=(2,), rounds=1, methods=(("rk4", 2.0), ("dop853", 15.0)),
                          log=lambda s: None)
    assert rec["settings"] == ["rk4@2s", "dop853@15s"]
    acc = rec["accuracy"]
    assert (acc["rk4@2s"]["steps"], acc["dop853@15s"]["steps"]) == (750, 100)
    assert 1e-7 < acc["rk4@2s"]["vs_dop853_1s"]["position_m"] < 2e-6
    assert acc["dop853@15s"]["vs_dop853_1s"]["position_m"] < 5e-9
    assert acc["dop853@15s"]["vs_dopri8_1e13"]["position_m"] < 5e-7
    row = rec["rows"][0]
    assert row["rk4@2s"]["calls"] == row["dop853@15s"]["calls"] == 2
    assert row["ratio dop853@15s / rk4@2s"] == pytest.approx(row["dop853@15s"]["min_ms"] / row["rk4@2s"]["min_ms"])

"""Smoke test of torchplan/bench.py: the quick CLI run writes a complete JSON (no speed assertion)."""
import json

import numpy as np
import pytest
import torch
from torchplan.cli import main
from torchplan.ship.problem import PAPER
from torchplan.studies.bench import sample_problems
from torchplan.studies.bench_timing import (BENCH_STEP, _timed_iterations, _timed_plan, kernel_workers, machine_info,
                                            physical_cores, threads_used)


def test_sample_problems_deterministic_annulus():
    a, b = sample_problems(64, seed=4), sample_problems(64, seed=4)
    assert torch.equal(a.target, b.target)
    d = (a.target[:, :2] - torch.tensor(PAPER["target"][:2], dtype=torch.float64)).norm(dim=1)
    assert d.min() >= 100.0 and d.max() <= 600.0
    assert (a.target[:, 2] - PAPER["target"][2]).abs().max() <= 0.3
    assert not torch.equal(a.target, sample_problems(64, seed=5).target)


def test_bench_bad_device_is_one_line_error(capsys):
    assert main(["bench", "--device", "tpu"]) == 2
    err = capsys.readouterr().err
    assert "--device" in err and err.count("\n") == 1


def test_bench_quick_cli_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--dt", "10", "--json", str(out)]) == 0  # 150 RK4 steps: the smoke run, not the figures
    data = json.loads(out.read_text())
    assert data["machine"]["torch"] == torch.__version__ and data["config"]["quick"]
    rows = {(r["setting"], r["B"]) for r in data["w2"]}
    assert {("kernel/variational", 1), ("kernel/variational", 16), ("fused/variational", 1), ("fused/variational", 16),
            ("torchdiffeq/autograd", 1)} <= rows
    first = data["compile"]["kernel/variational"]  # fresh processes: empty disk cache, then cached
    assert first["cold"]["compiles"] == 1 and first["cached"]["compiles"] == 0
    assert first["cold"]["backend"] == first["cached"]["backend"] == "kernel" and first["cached"]["wall"] > 0
    assert data["config"]["fastest"] == "kernel/variational" and data["config"]["step"] == "fixed"
    assert [r["section"] for r in data["load"]][0] == "start" and data["load"][-1]["section"] == "end"
    for r in data["w2"] + data["w1"]:  # every timed row says what integrated it
        name = r["setting"].split("/")[0]
        assert r["backend"] == {"fused+compile": "compiled"}.get(name, name), r
        assert r["compiled"] == (name in ("kernel", "fused+compile")) and r["fallback"] is None, r
    m = data["machine"]  # the CPUs and threads of the run
    assert m["cores"] >= 1 and m["torch_threads"] == 1 and m["torch_default_threads"] >= 1
    for r in data["w2"] + data["w1"]:  # the kernel's workers where the C++ kernel ran, torch's threads everywhere
        assert r["kernel_threads"] == (1 if r["backend"] == "kernel" else None) and r["torch_threads"] == 1, r
    for r in data["w2"]:
        assert r["sample_iterations"] == r["B"] and np.isfinite(r["rate_wall"]) and r["rate_wall"] > 0
    assert {r["mode"] for r in data["w1"]} == {"single", "priority"}
    if data["baseline"] is not None:  # casadi installed
        assert data["baseline"]["w2"]["rate_wall"] > 0
        assert all("ratio_wall" in r for r in data["w2"])
    assert data["memory"] and data["memory"][0]["bytes_per_sample"] is not None


def test_machine_info_records_cores_and_threads(monkeypatch):
    """Logical, physical and allowed CPUs, torch's threads and the thread variables of the run."""
    import os

    monkeypatch.setenv("TORCHPLAN_KERNEL_THREADS", "3")
    m = machine_info("cpu", torch_default_threads=7)
    assert m["cores"] == os.cpu_count() and m["affinity_cpus"] == len(os.sched_getaffinity(0))
    assert m["physical_cores"] == physical_cores() and 1 <= m["physical_cores"] <= m["cores"]
    assert m["torch_threads"] == torch.get_num_threads() and m["torch_default_threads"] == 7
    assert m["env_threads"]["TORCHPLAN_KERNEL_THREADS"] == "3"


def test_rows_record_the_kernel_workers_of_their_setting(monkeypatch):
    """``kernel_threads``: what the kernel reads inside the setting (1, or 2 for .../2threads), whatever the
    caller's environment; ``None`` for other backends and on CUDA."""
    monkeypatch.setenv("TORCHPLAN_KERNEL_THREADS", "5")

    class R:
        backend = "kernel"

    assert kernel_workers("kernel/variational") == 1 and kernel_workers("kernel/variational/2threads") == 2
    assert threads_used("kernel/variational/2threads", R, "cpu") == dict(kernel_threads=2,
                                                                        torch_threads=torch.get_num_threads())
    assert threads_used("kernel/variational", R, "cuda")["kernel_threads"] is None
    R.backend = "fused"
    assert threads_used("fused/variational", R, "cpu")["kernel_threads"] is None
    import os

    assert os.environ["TORCHPLAN_KERNEL_THREADS"] == "5"  # restored after each lookup


def test_timed_solves_run_the_baselines_rule():
    """W1/W2 time the paper's fixed rule (the CasADi baseline's algorithm), not the planner's default rule:
    one evaluation per update, so ``k`` updates are ``k + 1`` evaluations."""
    assert BENCH_STEP == "fixed"
    prob = sample_problems(2, seed=1)
    res, wall, cpu = _timed_plan(prob, "priority", name="kernel/variational", dt=30.0, device="cpu", max_iter=2)
    assert res.info["settings"].step == "fixed" and res.iterations.tolist() == [2, 2]
    assert res.evaluations.tolist() == [3, 3] and wall > 0 and cpu > 0
    res, *_ = _timed_iterations(prob, "priority", name="kernel/variational", dt=30.0, device="cpu", iters=2,
                                tol=1e-300)
    assert res.info["settings"].step == "fixed" and res.evaluations.tolist() == [3, 3]


@pytest.mark.parametrize("dry_run", ["0", "1"])
def test_bench_gpu_script_commands_parse(dry_run, tmp_path):
    """experiments/bench_gpu.sh: both of its commands, as the shell expands them (GPU run and CPU dry run), are
    accepted by their parsers and name existing settings; the commands themselves are recorded by a ``timeout``
    stand-in, not run.  (Running them: ``DRY_RUN=1 OUT=/tmp/gpu bash experiments/bench_gpu.sh``.)"""
    import importlib.util
    import os
    import shlex
    import subprocess
    from pathlib import Path

    from torchplan.cli import build_parser
    from torchplan.studies.bench import SETTINGS

    root = Path(__file__).resolve().parents[2]
    shim = tmp_path / "bin"
    shim.mkdir()
    log = tmp_path / "calls"
    (shim / "timeout").write_text(f'#!/bin/sh\nprintf "%s\\n" "$*" >> {shlex.quote(str(log))}\n')
    (shim / "timeout").chmod(0o755)
    for tool in ("nvidia-smi", "pip"):  # no GPU to query, nothing to install
        (shim / tool).write_text("#!/bin/sh\nexit 1\n")
        (shim / tool).chmod(0o755)
    env = dict(os.environ, PATH=f"{shim}{os.pathsep}{os.environ['PATH']}", OUT=str(tmp_path / "out"), DRY_RUN=dry_run)
    p = subprocess.run(["bash", str(root / "experiments" / "bench_gpu.sh")], env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    calls = [shlex.split(line) for line in log.read_text().splitlines()]
    assert [c[2] for c in calls] == ["experiments/bench_gpu_kernel.py"] * 2 + ["-m"], calls
    device = "cpu" if dry_run == "1" else "cuda"
    spec = importlib.util.spec_from_file_location("bench_gpu_kernel", root / "experiments" / "bench_gpu_kernel.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    k = mod.build_parser().parse_args(calls[0][3:])
    assert k.device == device and k.json == str(tmp_path / "out" / "bench_gpu_kernel.json") and k.method == "rk4"
    assert k.batch == (256 if dry_run == "1" else 65536)
    k = mod.build_parser().parse_args(calls[1][3:])  # the planner's automatic method
    assert (k.method, k.dt, k.device) == ("dop853", 15.0, device)
    assert k.json == str(tmp_path / "out" / "bench_gpu_kernel_dop853.json")
    assert calls[2][1:4] == ["python", "-m", "torchplan"]
    b = build_parser().parse_args(calls[2][4:])
    assert b.device == device and b.json == str(tmp_path / "out" / "bench_gpu.json") and set(b.settings) <= set(SETTINGS)
    assert b.sizes == ([1, 4] if dry_run == "1" else [1, 256, 4096, 65536])

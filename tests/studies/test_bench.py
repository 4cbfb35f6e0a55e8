"""Smoke test of torchplan/bench.py: the quick CLI run writes a complete JSON (no speed assertion)."""
import json

import numpy as np
import torch
from torchplan.cli import main
from torchplan.ship.problem import PAPER
from torchplan.studies.bench import sample_problems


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
    assert main(["bench", "--quick", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["machine"]["torch"] == torch.__version__ and data["config"]["quick"]
    rows = {(r["setting"], r["B"]) for r in data["w2"]}
    assert {("kernel/variational", 1), ("kernel/variational", 16), ("fused/variational", 1), ("fused/variational", 16),
            ("torchdiffeq/autograd", 1)} <= rows
    first = data["compile"]["kernel/variational"]  # fresh processes: empty disk cache, then cached
    assert first["cold"]["compiles"] == 1 and first["cached"]["compiles"] == 0
    assert first["cold"]["backend"] == first["cached"]["backend"] == "kernel" and first["cached"]["wall"] > 0
    assert data["config"]["fastest"] == "kernel/variational"
    assert [r["section"] for r in data["load"]][0] == "start" and data["load"][-1]["section"] == "end"
    for r in data["w2"] + data["w1"]:  # every timed row says what integrated it
        name = r["setting"].split("/")[0]
        assert r["backend"] == {"fused+compile": "compiled"}.get(name, name), r
        assert r["compiled"] == (name in ("kernel", "fused+compile")) and r["fallback"] is None, r
    for r in data["w2"]:
        assert r["sample_iterations"] == r["B"] and np.isfinite(r["rate_wall"]) and r["rate_wall"] > 0
    assert {r["mode"] for r in data["w1"]} == {"single", "priority"}
    if data["baseline"] is not None:  # casadi installed
        assert data["baseline"]["w2"]["rate_wall"] > 0
        assert all("ratio_wall" in r for r in data["w2"])
    assert data["memory"] and data["memory"][0]["bytes_per_sample"] is not None

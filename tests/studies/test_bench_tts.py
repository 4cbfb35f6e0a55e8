"""``torchplan bench --tts`` (torchplan/studies/bench_tts.py, torchplan/ship/ipopt.py): tiny runs with real numbers."""
import json
import sys

import numpy as np
import pytest
import torch

from torchplan.cli import main
from torchplan.studies.bench_tts import IPOPT_MISSING, run_tts, tts_problems, tts_table
from torchplan.studies.sampling import SamplerConfig, sample_problems
from torchplan.studies.summary import wilson_interval


def quiet(_):
    pass


def test_help_shows_the_tts_options(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bench", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--tts", "--tts-batch", "--tts-ipopt", "--tts-rules", "--tts-no-jit"):
        assert flag in text, flag


def test_problems_are_the_monte_carlo_distribution():
    p = tts_problems(3, first=5)
    ps = sample_problems(SamplerConfig(), 2026, np.arange(5, 8))
    assert torch.equal(p.target, torch.tensor(ps.target)) and torch.equal(p.lam0, torch.tensor(ps.lam0))
    assert p.variant == "son-nomoto" and p.settings.integrator.step_size == 5.0
    assert p.settings.discretisation_tol == float("inf")
    with pytest.raises(ValueError, match="batch"):
        tts_problems(0)
    with pytest.raises(ValueError, match="first"):
        tts_problems(2, first=-1)


def test_torchplan_rows_without_casadi(monkeypatch):
    """casadi missing: the torchplan rows are there, the IPOPT part says why it is not; the counts add up."""
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi -> ImportError
    out = run_tts(batch=4, ipopt=2, rules=("adaptive", "priority"), log=quiet)
    assert out["ipopt"] is None and out["ipopt_missing"] == IPOPT_MISSING
    assert out["machine"]["torch_threads"] == 1 and out["machine"]["cores"] >= 1 and out["machine"]["casadi"] is None
    assert [r["solver"] for r in out["rows"]] == ["torchplan adaptive", "torchplan priority"]
    for rule in ("adaptive", "priority"):
        t = out["torchplan"][rule]
        conv = np.array(t["converged"])
        assert conv.shape == (4,) and t["solved"] == conv.sum() <= t["statuses"].get("converged", 0)
        assert np.all(np.array(t["error_norm"])[conv] <= 1e-6)
        assert t["problems_per_cpu_s"] == pytest.approx(4 / t["cpu"]) and t["cpu"] > 0
        assert t["solved_per_cpu_s"] == pytest.approx(t["solved"] / t["cpu"])
        assert tuple(t["wilson95"]) == wilson_interval(t["solved"], 4)
        assert t["backend"] == "kernel"  # the generated kernel ran, one worker
        E = np.array(t["energy"])
        assert np.all(E[conv] > 0) and np.isfinite(E[conv]).all()
    table = tts_table(out)
    assert table.count("| torchplan ") == 2 and table.splitlines()[-1] == IPOPT_MISSING


def test_cli_without_casadi_prints_the_torchplan_rows_and_writes_json(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "casadi", None)
    path = tmp_path / "tts.json"
    assert main(["bench", "--tts", "--tts-batch", "2", "--tts-ipopt", "1", "--tts-rules", "adaptive",
                 "--json", str(path), "-q", "--notes", "test"]) == 0
    cap = capsys.readouterr()
    assert "| torchplan adaptive | 2 |" in cap.out and "casadi is not installed" in cap.err
    data = json.loads(path.read_text())
    assert {"cores", "torch_threads", "torch", "casadi"} <= set(data["machine"])
    assert data["notes"] == "test" and data["config"]["batch"] == 2 and data["config"]["rules"] == ["adaptive"]
    assert [x["section"] for x in data["load"]][0] == "start" and data["load"][-1]["section"] == "end"


def test_ipopt_is_at_most_the_plan_at_the_same_thrust():
    """Problem 7 of the distribution: the fixed rule converges; IPOPT (multiple shooting, VM), started
    from lam0 with the plan's thrust, reaches the end point with no more energy than the plan."""
    pytest.importorskip("casadi")
    out = run_tts(batch=2, first=7, ipopt=1, rules=("fixed",), jit=False, log=quiet)
    assert out["machine"]["casadi"] is not None
    t, ip = out["torchplan"]["fixed"], out["ipopt"]
    assert t["converged"][0], "the fixed rule's plan of problem 7 should converge"
    held = ip["held"][0]
    assert held["solved"] and held["endpoint_error"] <= 1e-6 and held["constraint_violation"] <= 1e-8
    assert held["lam"][0] == tts_problems(1, first=7).lam0[0, 0].item()  # the thrust held at lam0's
    at = ip["at_plan_thrust"]["fixed"][0]
    assert at["solved"] and at["lam"][0] == t["lam"][0][0]  # the plan's own thrust
    assert at["energy"] <= t["energy"][0] * (1 + 1e-6)
    assert ip["solved"] == sum(r["solved"] for r in ip["held"]) and ip["n"] == 1
    assert ip["problems_per_cpu_s"] == pytest.approx(1 / ip["cpu"])
    row = out["rows"][0]
    assert row["energy_n"] == 1 and row["energy_ratio_median"] == pytest.approx(t["energy"][0] / at["energy"])
    assert row["rate_ratio_cpu"] == pytest.approx(t["problems_per_cpu_s"] / ip["problems_per_cpu_s"])
    assert out["rows"][-1]["solver"].startswith("IPOPT")

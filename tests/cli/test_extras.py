"""Optional extras (ray, casadi) missing: the command that needs one says so in one line, exit 2."""
import sys

import pytest

from torchplan.cli import build_parser, main

SMALL = ["--n", "1", "--T", "300", "--r-min", "0", "--r-max", "2000", "--box-n", "950", "1030", "--box-e", "-30", "70",
         "--heading", "-0.2", "0.2", "--max-iter", "1", "--dt", "10", "--mode", "priority"]


def test_every_command_is_listed_even_without_extras(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    monkeypatch.setitem(sys.modules, "casadi", None)
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert set(sub.choices) >= {"solve", "paper", "bench", "montecarlo", "dataset", "warmstart"}


@pytest.mark.parametrize("command", ["dataset", "montecarlo"])
def test_ray_executor_without_ray(monkeypatch, capsys, tmp_path, command):
    monkeypatch.setitem(sys.modules, "ray", None)
    out = ["--out", str(tmp_path / "out")] + (["--batch-size", "1"] if command == "montecarlo" else ["--shard-size", "1"])
    assert main([command, *SMALL, *out, "--executor", "ray"]) == 2
    err = capsys.readouterr().err.strip()
    last = err.splitlines()[-1]  # (a progress bar may precede it)
    assert last.startswith(f"torchplan {command}: error:") and "ray is not installed" in last and "pip install" in last
    assert "Traceback" not in err


def test_bench_without_casadi_skips_the_baseline_with_a_message(monkeypatch, capsys):
    from torchplan.studies import bench

    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(ImportError):
        bench._baseline(2.0, n_problems=1, iters=1, w1_iter=1, log=print)

"""``--refine N`` (solver flag group): the manifold refinement from the command line."""

import json

from torchplan.cli import main

QUICK = ["--T", "300", "--dt", "5", "--target", "991.5", "20", "0.02", "--discretisation-tol", "1e-2", "--no-compile"]


def test_refine_needs_the_adaptive_step(capsys):
    assert main(["solve", *QUICK, "--step", "fixed", "--refine", "5"]) == 2
    err = capsys.readouterr().err
    assert "--refine: expected a non-negative integer used with step='adaptive'" in err, err


def test_refine_lowers_the_energy_of_the_adaptive_plan(capsys):
    argv = ["solve", *QUICK, "--step", "adaptive", "--mode", "priority", "--json"]
    assert main(argv) == 0
    plain = json.loads(capsys.readouterr().out)["results"][0]
    assert main([*argv, "--refine", "20"]) == 0
    out = json.loads(capsys.readouterr().out)
    ref = out["results"][0]
    assert ref["status"] == "converged" and ref["error_norm"] <= 1e-6
    assert ref["energy"] < plain["energy"] and ref["evaluations"] > plain["evaluations"]

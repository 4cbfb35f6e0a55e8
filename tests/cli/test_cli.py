"""CLI `torchplan solve`: JSON contract, --problems batches, and one-line errors with exit code 2."""
import json
import subprocess
import sys

import pytest
from torchplan.cli import main

# a short ship problem: T = 300 s, RK4 at 5 s, a target reachable with moderate rudder
QUICK = ["--T", "300", "--dt", "5", "--target", "991.5", "20", "0.02", "--discretisation-tol", "1e-2"]


def run_json(capsys, *args, code=0):
    assert main(["solve", *QUICK, *args, "--json"]) == code
    return json.loads(capsys.readouterr().out)


def test_solve_json_contract(capsys):
    out = run_json(capsys, "--max-iter", "60", "--mode", "single", "--gains", "0.5", "0.1")
    (r,) = out["results"]
    assert r["status"] == "converged" and r["error_norm"] <= 1e-6 and 0 < r["iterations"] <= 60
    assert len(r["lam"]) == 5
    assert r["thrust"] == pytest.approx(r["lam"][0], rel=1e-12)
    for key in ("energy", "max_abs_rudder", "fraction_outside_bound", "y_T"):
        assert key in r
    assert out["config"]["mode"] == "single" and out["config"]["dt"] == 5.0


def test_solve_json_rows_carry_the_checks_and_the_priority_rule_measures(capsys):
    """A row says how far the continuous end point moves at half the step (the check's estimate, below the
    --discretisation-tol the run passed), and with --step priority the stationarity of the energy on the
    solution set and how far the held thrust moved."""
    out = run_json(capsys, "--mode", "priority", "--step", "priority")
    (r,) = out["results"]
    assert r["status"] == "converged"
    assert 0 < r["discretisation_error"] <= 1e-2
    assert r["stationarity"] <= 1e-6 and r["freed"] in (True, False) and len(r["held_drift"]) == 1
    plain = run_json(capsys, "--mode", "single", "--discretisation-tol", "inf")["results"][0]
    assert plain["discretisation_error"] is None and "stationarity" not in plain  # no check, no secondary measure


def test_problems_file_is_one_batch_in_input_order(tmp_path, capsys):
    lines = [
        {"target": [991.5, 20, 0.02]},
        {"target": [780, 10, 0.01], "T": 250},
        {"lam0": [300000, 0.005, 0.05, 0, 0]},
        {"x0": [0, 0, 0, 2.5, 0, 0], "lam0": [300000, 0, 0.05, 0, 0]},  # target out of reach: diverges
    ]
    f = tmp_path / "p.jsonl"
    f.write_text("\n".join(json.dumps(x) for x in lines) + "\n\n")
    # the fixed rule's statuses after 4 updates (the default adaptive rule converges on some of these)
    batch = run_json(capsys, "--step", "fixed", "--max-iter", "4", "--problems", str(f), code=3)["results"]
    assert [r["T"] for r in batch] == [300.0, 250.0, 300.0, 300.0]
    assert [r["status"] for r in batch] == ["max_iter", "max_iter", "max_iter", "diverged"]
    singles = []
    for x in lines:
        args = ["--step", "fixed", "--max-iter", "4"]
        for k, v in x.items():
            args += [f"--{k}", *map(str, v if isinstance(v, list) else [v])]
        singles.append(run_json(capsys, *args, code=3)["results"][0])
    for b, s in zip(batch, singles):
        assert b["iterations"] == s["iterations"] and b["status"] == s["status"]
        assert b["lam"] == pytest.approx(s["lam"], rel=1e-9, abs=1e-12, nan_ok=True)


def test_table_output(capsys):
    assert main(["solve", *QUICK, "--max-iter", "2"]) == 3  # unconverged: exit 3, table still printed
    out = capsys.readouterr().out
    assert "max_iter" in out and "thrust" in out and out.count("\n") >= 4


@pytest.mark.parametrize("args,needle", [
    (["--T", "-1"], "T: must be positive"),
    (["--T", "abc"], "invalid float value"),
    (["--x0", "0", "0", "0", "0", "0", "0"], "zero speed"),
    (["--dt", "0"], "dt"),
    (["--gains", "-1", "0.1"], "gains: must be non-negative"),
    (["--tol", "0"], "tol"),
    (["--max-iter", "-3"], "--max-iter"),
    (["--mode", "fast"], "invalid choice"),
    (["--variant", "x"], "invalid choice"),
    (["--lam0", "1", "2"], "expected 5 argument"),
    (["--device", "nosuchdevice"], "--device"),
    (["--problems", "/nonexistent/file.jsonl"], "--problems: cannot read"),
])
def test_bad_arguments_exit_2_with_one_line(capsys, args, needle):
    code = _exit_code(args) if _argparse_error(args) else main(["solve", *args])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and needle in err and "Traceback" not in err


def _argparse_error(args):
    return any(a in args for a in ("abc", "fast", "x")) or args[:1] == ["--lam0"]


def _exit_code(args):
    with pytest.raises(SystemExit) as exc:
        main(["solve", *args])
    return exc.value.code


def test_malformed_problem_lines_are_reported_with_line_numbers(tmp_path, capsys):
    f = tmp_path / "bad.jsonl"
    f.write_text('{"target": [1, 2, 3]}\n{"target": [1, 2]}\nnot json\n{"T": -4}\n{"speed": 3}\n')
    assert main(["solve", "--problems", str(f), "--json"]) == 2
    cap = capsys.readouterr()
    assert cap.out == ""  # nothing solved
    err = cap.err.strip()
    assert "\n" not in err
    for needle in ("line 2: target must be a list of 3", "line 3:", "line 4: T must be a positive", "(+1 more)"):
        assert needle in err


def test_console_entry_point_subprocess():
    p = subprocess.run([sys.executable, "-m", "torchplan", "solve", "--T", "0"], capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.strip() == "torchplan solve: error: --T: must be positive and finite, got 0.0"

"""Every malformed argument of every command: exit code 2, one line on stderr, no traceback."""
import pytest
from torchplan.cli import main

CASES = {
    "solve": [["--T", "-1"], ["--T", "x"], ["--dt", "0"], ["--gains", "-1", "1"], ["--x0", "0", "0", "0", "0", "0", "0"],
              ["--lam0", "1"], ["--tol", "0"], ["--max-iter", "-1"], ["--mode", "x"], ["--device", "nope"],
              ["--problems", "/nonexistent"], ["--target", "nan", "0", "0"], ["--omega", "-1"], ["--variant", "x"],
              ["--jacobian", "fd"]],
    "paper": [["--max-iter", "-1"], ["--dt", "0"], ["--omega", "-1"], ["--variant", "x"], ["--extra-iterations", "-2"],
              ["--tol", "-1"], ["--dt", "nan"]],
    "bench": [["--device", "nope"], ["--sizes", "0"], ["--sizes", "-4"], ["--iters", "0"], ["--dt", "0"],
              ["--settings", "nosuch"], ["--json", "/nonexistent/dir/x.json", "--quick"]],
    "montecarlo": [[], ["--n", "0", "--out", "{tmp}/o"], ["--n", "-5", "--out", "{tmp}/o"],
                   ["--n", "3", "--out", "{tmp}/o", "--batch-size", "0"], ["--n", "3", "--out", "{tmp}/o", "--r-min", "5", "--r-max", "1"],
                   ["--n", "3", "--out", "{tmp}/o", "--T", "-1"], ["--n", "3", "--out", "{tmp}/o", "--dt", "0"],
                   ["--n", "3", "--out", "{tmp}/o", "--mode", "x"], ["--n", "3", "--out", "{tmp}/o", "--device", "nope"],
                   ["--n", "3", "--out", "{tmp}/o", "--max-iter", "-1"], ["--n", "3", "--out", "{tmp}/o", "--heading", "1", "-1"],
                   ["--n", "3", "--out", "{tmp}/o", "--executor", "dask"], ["--n", "3", "--out", "{tmp}/o", "--tol", "-1"]],
    "dataset": [[], ["--n", "0", "--out", "{tmp}/d"], ["--n", "3", "--out", "{tmp}/d", "--shard-size", "0"],
                ["--verify", "/nonexistent"], ["--n", "3", "--out", "{tmp}/d", "--T", "0"], ["--n", "3", "--out", "{tmp}/d", "--tol", "-1"],
                ["--n", "3", "--out", "{tmp}/d", "--lam0-spread", "1", "2"]],
    "warmstart": [[], ["train"], ["train", "--data", "/nonexistent", "--out", "{tmp}/m.pt"], ["eval", "--model", "/nonexistent.pt"],
                  ["eval", "--model", "{tmp}/m.pt", "--n", "0"]],
}
MATRIX = [(cmd, args) for cmd, cases in CASES.items() for args in cases]


@pytest.mark.parametrize("cmd,args", MATRIX, ids=[f"{c}:{' '.join(a) or '(none)'}" for c, a in MATRIX])
def test_malformed_arguments(cmd, args, tmp_path, capsys):
    argv = [cmd, *[a.replace("{tmp}", str(tmp_path)) for a in args]]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse errors
        code = exc.code
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert code == 2, cap.err
    assert len(lines) == 1 and "Traceback" not in cap.err, cap.err
    assert lines[0].startswith("torchplan"), lines[0]
    assert not (tmp_path / "o").exists() and not (tmp_path / "d").exists()  # nothing written for bad input


def test_matrix_size():
    assert len(MATRIX) >= 50

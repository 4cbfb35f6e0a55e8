"""Every malformed argument of every command: exit code 2, one line on stderr from the subcommand's prog, no traceback.

Placeholders: ``{tmp}`` a fresh folder, ``{file}`` an existing regular file,
``{ro}`` a path no one can create (``/proc`` takes no new files, root included).
"""
import pytest
import torch
from torchplan.cli import main

RO = "/proc/torchplan-cli-test"
CUDA = [] if torch.cuda.is_available() else [["--device", "cuda"]]  # a CPU build of torch: one line, exit 2

CASES = {
    "solve": [["--T", "-1"], ["--T", "x"], ["--dt", "0"], ["--gains", "-1", "1"], ["--x0", "0", "0", "0", "0", "0", "0"],
              ["--lam0", "1"], ["--tol", "0"], ["--max-iter", "-1"], ["--mode", "x"], ["--device", "nope"],
              ["--problems", "/nonexistent"], ["--target", "nan", "0", "0"], ["--omega", "-1"], ["--variant", "x"],
              ["--jacobian", "fd"], ["--max-itr", "3"], *CUDA],
    "paper": [["--max-iter", "-1"], ["--dt", "0"], ["--omega", "-1"], ["--variant", "x"], ["--extra-iterations", "-2"],
              ["--tol", "-1"], ["--dt", "nan"], ["--out", "{file}"], ["--out", RO], ["--no-progess"],
              *[[*c, "--out", "{tmp}/o"] for c in CUDA]],
    "bench": [["--device", "nope"], ["--sizes", "0"], ["--sizes", "-4"], ["--iters", "0"], ["--dt", "0"],
              ["--settings", "nosuch"], ["--json", "/nonexistent/dir/x.json", "--quick"], ["--converge-max-b", "0"],
              ["--quik"], ["--tts", "--tts-batch", "0"], ["--tts", "--tts-ipopt", "-1"],
              ["--tts", "--tts-batch", "4", "--tts-ipopt", "5"], ["--tts", "--tts-dt", "0"], ["--tts", "--tts-rules", "nosuch"],
              ["--tts", "--tts-seed", "-1"], ["--tts", "--json", "/nonexistent/dir/x.json"], *CUDA],
    "montecarlo": [[], ["--n", "0", "--out", "{tmp}/o"], ["--n", "-5", "--out", "{tmp}/o"],
                   ["--n", "3", "--out", "{tmp}/o", "--batch-size", "0"], ["--n", "3", "--out", "{tmp}/o", "--r-min", "5", "--r-max", "1"],
                   ["--n", "3", "--out", "{tmp}/o", "--T", "-1"], ["--n", "3", "--out", "{tmp}/o", "--dt", "0"],
                   ["--n", "3", "--out", "{tmp}/o", "--mode", "x"], ["--n", "3", "--out", "{tmp}/o", "--device", "nope"],
                   ["--n", "3", "--out", "{tmp}/o", "--max-iter", "-1"], ["--n", "3", "--out", "{tmp}/o", "--heading", "1", "-1"],
                   ["--n", "3", "--out", "{tmp}/o", "--executor", "dask"], ["--n", "3", "--out", "{tmp}/o", "--tol", "-1"],
                   ["--n", "3", "--out", "{tmp}/o", "--T", "100", "50", "10"], ["--n", "3", "--out", RO],
                   ["--n", "3", "--out", "{file}"], ["--n", "3", "--out", "{tmp}/o", "--threads", "0"],
                   ["--n", "3", "--out", "{tmp}/o", "--batch", "4", "--sed", "1"],
                   *[["--n", "3", "--out", "{tmp}/o", *c] for c in CUDA]],
    "dataset": [[], ["--n", "0", "--out", "{tmp}/d"], ["--n", "3", "--out", "{tmp}/d", "--shard-size", "0"],
                ["--verify", "/nonexistent"], ["--n", "3", "--out", "{tmp}/d", "--T", "0"], ["--n", "3", "--out", "{tmp}/d", "--tol", "-1"],
                ["--n", "3", "--out", "{tmp}/d", "--lam0-spread", "1", "2"], ["--n", "3", "--out", "{file}"],
                ["--n", "3", "--out", RO], ["--n", "3", "--out", "{tmp}/d", "--T", "100", "50", "10"],
                ["--n", "3", "--out", "{tmp}/d", "--shard-szie", "2"],
                *[["--n", "3", "--out", "{tmp}/d", *c] for c in CUDA]],
    "warmstart": [[], ["train"], ["train", "--data", "/nonexistent", "--out", "{tmp}/m.pt"], ["eval", "--model", "/nonexistent.pt"],
                  ["eval", "--model", "{tmp}/m.pt", "--n", "0"], ["train", "--data", "{file}", "--out", RO + "/m.pt"],
                  ["eval", "--model", "{tmp}/m.pt", "--json", RO + "/e.json"], ["eval", "--modle", "m.pt"],
                  *[["eval", "--model", "{tmp}/m.pt", *c] for c in CUDA]],
}
MATRIX = [(cmd, args) for cmd, cases in CASES.items() for args in cases]


@pytest.mark.parametrize("cmd,args", MATRIX, ids=[f"{c}:{' '.join(a) or '(none)'}" for c, a in MATRIX])
def test_malformed_arguments(cmd, args, tmp_path, capsys):
    (tmp_path / "file").write_text("not a folder\n")
    subs = {"{tmp}": str(tmp_path), "{file}": str(tmp_path / "file")}
    argv = [cmd]
    for a in args:
        for k, v in subs.items():
            a = a.replace(k, v)
        argv.append(a)
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse errors
        code = exc.code
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert code == 2, cap.err
    assert len(lines) == 1 and "Traceback" not in cap.err, cap.err
    assert lines[0].startswith(f"torchplan {cmd}") and ": error: " in lines[0], lines[0]  # the subcommand's prog
    assert not (tmp_path / "o").exists() and not (tmp_path / "d").exists()  # nothing written for bad input
    assert (tmp_path / "file").read_text() == "not a folder\n"


def test_matrix_size():
    assert len(MATRIX) >= 70

"""What a newcomer expects of the command line (docs/cli.md): --version, defaults in --help, errors by the
subcommand's prog with a "did you mean", no torch import for --help and argument errors, one progress and
logging convention, exit status 3 for an unconverged solve, and warnings when nothing converged."""
import argparse
import io
import json
import math
import subprocess
import sys

import pytest
import torchplan
from torchplan.cli import build_parser, main

# a short ship problem (T = 300 s, RK4 at 5 s), eager so that a run takes a second
QUICK = ["--T", "300", "--dt", "5", "--target", "991.5", "20", "0.02", "--no-compile"]
# montecarlo / dataset: targets close to the paper's short case
PROBLEMS = ["--T", "300", "--r-min", "0", "--r-max", "2000", "--box-n", "950", "1030", "--box-e", "-30", "70",
            "--heading", "-0.2", "0.2", "--dt", "5", "--tol", "2"]
# every leaf command, as argv prefixes
LEAVES = [["solve"], ["paper"], ["bench"], ["montecarlo"], ["dataset"], ["warmstart", "train"], ["warmstart", "eval"], ["plot"]]
REQUIRED = {"montecarlo": ["--n", "1", "--out", "x"], "warmstart train": ["--data", "x", "--out", "x"],
            "warmstart eval": ["--model", "x"], "plot": ["x.json"]}


def exit_code(argv):
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def leaf_parser(prefix):
    p = build_parser()
    for word in prefix:
        (sub,) = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        p = sub.choices[word]
    return p


# ----------------------------------------------------------------------------- --version, --help, errors
def test_version(capsys):
    assert exit_code(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"torchplan {torchplan.__version__}"


@pytest.mark.parametrize("prefix", LEAVES, ids=" ".join)
def test_every_default_is_shown_in_help(prefix, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")  # one line per option
    assert exit_code([*prefix, "--help"]) == 0
    blocks = []  # one per option: its line(s) in the help
    for ln in capsys.readouterr().out.splitlines():
        if ln.startswith("  -"):
            blocks.append(ln.strip())
        elif blocks and ln.startswith("    "):
            blocks[-1] += " " + ln.strip()
    shown = 0
    for action in leaf_parser(prefix)._actions:
        if (not action.option_strings or action.default in (None, argparse.SUPPRESS)
                or isinstance(action, (argparse._StoreTrueAction, argparse._HelpAction))):
            continue
        (block,) = [b for b in blocks if b.split()[0].rstrip(",") == action.option_strings[0]]
        assert "(default: " in block, block
        shown += 1
    assert shown >= (2 if prefix == ["plot"] else 3)


def test_help_formats_defaults_readably(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "1000")
    exit_code(["solve", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for needle in ("iteration budget (default: 1000)", "(default: 0 0 0 2 0 0)", "(default: 2000 3500 -2.0944)",
                   "(default: --compile)", "(default: 2*pi/T)", "Exit status: 0 when every problem converged, 3"):
        assert needle in text, needle
    exit_code(["dataset", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "sampler seed (default: 0)" in text and "(default: --compile)" in text and "(default: 1000)" in text  # max-iter: one default everywhere


@pytest.mark.parametrize("argv,expected", [
    (["solve", "--max-itr", "3"], "torchplan solve: error: unrecognized arguments: --max-itr 3; did you mean --max-iter?"),
    (["solve", "--tol=1e-3", "--jacobain", "autograd"],
     "torchplan solve: error: unrecognized arguments: --jacobain autograd; did you mean --jacobian?"),
    (["warmstart", "eval", "--model", "m.pt", "--n", "2", "--sed", "1"],
     "torchplan warmstart eval: error: unrecognized arguments: --sed 1; did you mean --seed?"),
    (["warmstart", "eval", "--modle", "m.pt"],  # the required --model is "missing" because it is mistyped
     "torchplan warmstart eval: error: the following arguments are required: --model; "
     "unrecognized --modle: did you mean --model?"),
    (["dataset", "--n", "2", "--zzzz"], "torchplan dataset: error: unrecognized arguments: --zzzz"),  # nothing close
    (["solve", "--mode", "prority"], "torchplan solve: error: argument --mode: invalid choice: 'prority' "
                                     "(choose from 'single', 'priority'); did you mean priority?"),
    (["solv"], "torchplan: error: argument COMMAND: invalid choice: 'solv' (choose from 'solve', 'paper', 'bench', "
               "'montecarlo', 'dataset', 'warmstart', 'plot'); did you mean solve?"),
])
def test_errors_come_from_the_subcommand_with_a_suggestion(argv, expected, capsys):
    assert exit_code(argv) == 2
    assert capsys.readouterr().err.strip() == expected


def test_help_and_argument_errors_import_no_torch():
    """--help, --version and argument errors answer without importing torch (the 2-7 s of start-up)."""
    code = (
        "import sys\n"
        "from torchplan.cli import main\n"
        "for argv in (['--version'], ['solve', '--help'], ['montecarlo', '--help'], ['warmstart', 'eval', '--help'],\n"
        "             ['solve', '--max-itr', '3'], ['bench', '--sizes', '0'], ['montecarlo', '--n', '0', '--out', 'x'],\n"
        "             ['dataset', '--n', '3', '--out', 'x', '--T', '100', '50', '10']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print('torch' in sys.modules, 'numpy' in sys.modules)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split()[-2:] == ["False", "False"], p.stdout + p.stderr


def test_package_import_is_lazy_and_keeps_every_public_name():
    p = subprocess.run([sys.executable, "-c", "import sys, torchplan; print('torch' in sys.modules)"],
                       capture_output=True, text=True)
    assert p.stdout.strip() == "False", p.stdout + p.stderr
    import torchplan.integrate
    import torchplan.planner
    import torchplan.ship.problem

    assert set(torchplan.__all__) <= set(dir(torchplan))
    for name in torchplan.__all__:
        assert getattr(torchplan, name) is not None
    assert torchplan.plan is torchplan.planner.plan and torchplan.PAPER is torchplan.ship.problem.PAPER
    assert torchplan.rollout is torchplan.integrate.rollout
    with pytest.raises(AttributeError, match="no attribute 'nosuchname'"):
        torchplan.nosuchname  # noqa: B018


def test_cli_defaults_are_the_library_defaults():
    """The torch-free copies behind --help equal PAPER and SamplerConfig."""
    from torchplan.cli import defaults
    from torchplan.ship.problem import PAPER
    from torchplan.studies.sampling import SamplerConfig

    for key, value in defaults.PAPER.items():
        assert (tuple(value) if isinstance(value, tuple) else value) == PAPER[key], key
    s = SamplerConfig()
    for key, value in defaults.SAMPLER.items():
        assert value == getattr(s, key), key
    assert defaults.SAMPLER["T_range"][0] == PAPER["T"]
    from torchplan.integrate import backend_names

    assert set(defaults.BACKENDS) == {"auto", *backend_names()}


# ----------------------------------------------------------------------------- progress and logging
@pytest.mark.parametrize("prefix", LEAVES, ids=" ".join)
def test_every_command_takes_progress_quiet_verbose(prefix):
    p, req = leaf_parser(prefix), REQUIRED.get(" ".join(prefix), [])
    assert p.parse_args([*req, "--no-progress"]).progress is False
    assert p.parse_args([*req, "--progress"]).progress is True
    a = p.parse_args([*req, "-q", "-v"])
    assert a.progress is None and a.quiet and a.verbose


class _Stream(io.StringIO):
    def __init__(self, tty):
        super().__init__()
        self._tty = tty

    def isatty(self):
        return self._tty


@pytest.mark.parametrize("progress,quiet,tty,expected", [
    (None, False, True, True), (None, False, False, False), (None, True, True, False),
    (True, True, False, True), (False, False, True, False),
])
def test_progress_default_follows_the_terminal(progress, quiet, tty, expected):
    from torchplan.cli.common import progress_enabled

    args = argparse.Namespace(progress=progress, quiet=quiet)
    assert progress_enabled(args, _Stream(tty)) is expected


def _stop_solve(monkeypatch, seen):
    """Replace solve_batch by one that records its arguments, runs the callback once, runs the kernel build's
    compile hooks as a build would right before the compiler (``kernel.build.on_compile``) and stops."""
    import torchplan.ship.batch as batch
    from torchplan.integrate.kernel import build

    def fake(problems, config, **kw):
        seen.update(kw, config=config)
        if kw.get("callback") is not None:
            kw["callback"](None)
        for hook in list(build._ON_COMPILE):
            hook("// the source")
        raise ValueError("stop: not solving in this test")

    monkeypatch.setattr(batch, "solve_batch", fake)


@pytest.mark.parametrize("flags,progress,compiling", [
    ([], False, True), (["--progress"], True, True), (["--no-compile"], False, False),
    (["-q", "--progress"], True, False),
])
def test_solve_passes_progress_and_says_compiling(flags, progress, compiling, monkeypatch, capsys):
    seen = {}
    _stop_solve(monkeypatch, seen)
    assert main(["solve", *flags]) == 2
    err = capsys.readouterr().err
    assert seen["progress"] is progress
    assert ("torchplan solve: building the generated C++ kernel" in err) is compiling, err
    assert err.strip().endswith("torchplan solve: error: stop: not solving in this test")


def test_quiet_keeps_warnings_and_verbose_adds_debug(capsys):
    assert main(["solve", *QUICK, "--max-iter", "1", "-q"]) == 3
    err = capsys.readouterr().err
    assert err.strip() == "torchplan solve: 1 of 1 problem(s) did not converge (#0); exit status 3"
    assert main(["solve", *QUICK, "--max-iter", "1", "-v"]) == 3
    err = capsys.readouterr().err
    assert "SolveConfig(" in err and "planner batch" in err
    assert main(["solve", *QUICK, "--max-iter", "1"]) == 3
    assert "SolveConfig(" not in capsys.readouterr().err


# ----------------------------------------------------------------------------- solve: exit status, JSON echo
def test_unconverged_solve_exits_3_and_still_prints_json(capsys):
    assert main(["solve", *QUICK, "--max-iter", "1", "--json"]) == 3
    cap = capsys.readouterr()
    (r,) = json.loads(cap.out)["results"]
    assert r["status"] == "max_iter" and r["iterations"] == 1
    assert "did not converge" in cap.err


def test_json_echoes_x0_target_and_the_omega_used(tmp_path, capsys):
    f = tmp_path / "p.jsonl"
    f.write_text(json.dumps({"target": [780, 10, 0.01], "T": 250, "x0": [1, 2, 0, 2, 0, 0]}) + "\n"
                 + json.dumps({}) + "\n")
    assert main(["solve", *QUICK, "--max-iter", "0", "--problems", str(f), "--json"]) == 3
    out = json.loads(capsys.readouterr().out)
    a, b = out["results"]
    assert a["x0"] == [1, 2, 0, 2, 0, 0] and a["target"] == [780, 10, 0.01] and a["T"] == 250
    assert b["x0"] == [0, 0, 0, 2, 0, 0] and b["target"] == [991.5, 20, 0.02] and b["T"] == 300
    assert a["omega"] == pytest.approx(2 * math.pi / 250, rel=1e-15)
    assert b["omega"] == pytest.approx(2 * math.pi / 300, rel=1e-15)
    assert out["config"]["omega"] == [a["omega"], b["omega"]]  # one value per horizon, in input order
    assert main(["solve", *QUICK, "--max-iter", "0", "--omega", "0.03", "--json"]) == 3
    out = json.loads(capsys.readouterr().out)
    assert out["results"][0]["omega"] == 0.03 and out["config"]["omega"] == 0.03
    assert main(["solve", *QUICK, "--max-iter", "0", "--json"]) == 3
    out = json.loads(capsys.readouterr().out)
    assert out["config"]["omega"] == pytest.approx(2 * math.pi / 300, rel=1e-15)


# ----------------------------------------------------------------------------- output paths (issue: tracebacks)
def _never(*args, **kwargs):
    raise AssertionError("the command ran although its output path is unusable")


@pytest.mark.parametrize("argv,module,name,needle", [
    (["bench", "--quick", "--json", "/proc/torchplan-cli-test.json"], "torchplan.studies.bench", "run_bench",
     "torchplan bench: error: --json: cannot write into '/proc'"),
    (["paper", "--out", "/proc/torchplan-cli-test"], "torchplan.ship.paper", "run_paper",
     "torchplan paper: error: --out: cannot write into '/proc/torchplan-cli-test'"),
    (["paper", "--out", "{file}"], "torchplan.ship.paper", "run_paper", "exists and is not a folder"),
    (["montecarlo", "--n", "2", "--out", "/proc/torchplan-cli-test"], "torchplan.studies.dataset", "build",
     "torchplan montecarlo: error: --out: cannot write into '/proc/torchplan-cli-test'"),
    (["dataset", "--n", "2", "--out", "{file}"], "torchplan.studies.dataset", "build",
     "torchplan dataset: error: --out: '{file}' exists and is not a folder; give a folder (new or existing)"),
])
def test_unusable_output_paths_are_one_line_before_any_work(argv, module, name, needle, tmp_path, monkeypatch, capsys):
    import importlib

    monkeypatch.setattr(importlib.import_module(module), name, _never)
    f = tmp_path / "file"
    f.write_text("keep me\n")
    argv = [a.replace("{file}", str(f)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle.replace("{file}", str(f)) in err, err
    assert "rerun resumes" not in err and "a rerun" not in err
    assert f.read_text() == "keep me\n"


def test_horizon_grid_errors_name_the_flag(tmp_path, capsys):
    assert main(["montecarlo", "--n", "3", "--out", str(tmp_path / "o"), "--T", "100", "50", "10"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("torchplan montecarlo: error: --T: expected LO HI STEP with LO <= HI, got 100 50 10")
    assert "T_range" not in err


# ----------------------------------------------------------------------------- dataset / montecarlo reports
def test_dataset_warns_when_nothing_converged_and_a_rerun_says_it_skipped(tmp_path, capsys):
    argv = ["dataset", "--n", "3", "--shard-size", "2", "--mode", "single", "--max-iter", "0", *PROBLEMS,
            "--out", str(tmp_path / "d")]
    assert main(argv) == 0
    cap = capsys.readouterr()
    for k, rows in ((0, 2), (1, 1)):
        assert f"torchplan dataset: shard {k}: none of its {rows} solves converged" in cap.err
    assert "no solve converged in any of the 2 shards written" in cap.err
    assert "solved 2 shard(s), 3 problems in" in cap.out and "problems/s" in cap.out
    assert main(argv) == 0  # the same command again: every shard is complete
    cap = capsys.readouterr()
    assert "nothing to do, all 2 shards (3 rows) were already complete" in cap.out
    assert "problems/s" not in cap.out and "converged" not in cap.err


def test_montecarlo_warns_per_mode_and_the_bar_counts_problems(tmp_path, capsys):
    argv = ["montecarlo", "--n", "2", "--batch-size", "2", "--max-iter", "0", *PROBLEMS, "--no-plots",
            "--out", str(tmp_path / "mc")]
    assert main([*argv, "--progress"]) == 0
    err = capsys.readouterr().err
    for mode in ("single", "priority"):
        assert f"torchplan montecarlo: mode {mode}: none of the 2 problems converged" in err
    bar = [ln for ln in err.replace("\r", "\n").splitlines() if "local shards" in ln]
    assert bar and "2/2" in bar[-1] and "problem" in bar[-1], bar
    assert "converged=0% of solves" in bar[-1] and "samples" not in err, bar
    assert main(argv) == 0  # rerun: nothing solved, no bar (stderr is no terminal)
    err = capsys.readouterr().err
    assert "nothing to solve: all 1 batches" in err and "local shards" not in err

"""``torchplan solve`` from the shell imports torch and torchplan, and none of the heavy optional modules.

One solve is import time plus the solve (``docs/benchmarks.md``, "Start-up: one solve from the shell"):
the printed plan is built from ``BatchSolution.columns``, so pyarrow (which pulls in pandas) stays out,
and so do matplotlib (``--plot`` only) and sympy (a warm kernel cache holds the generated source).
The process's own command line ends with :func:`gc.freeze` (the exit does not traverse torch's objects).
"""
import gc
import json
import subprocess
import sys

#: modules a plain ``torchplan solve`` must not import (pyarrow with pandas alone: ~0.35 s of start-up)
HEAVY = ("pyarrow", "pandas", "matplotlib", "sympy", "scipy", "casadi", "torchdiffeq")

#: runs ``python -m torchplan ARGS`` in this process and, at exit, prints the heavy modules it imported
HOOK = ("import atexit, gc, json, runpy, sys\n"
        "heavy = {heavy!r}\n"
        "atexit.register(lambda: print('HEAVY=' + json.dumps(sorted(m for m in heavy if m in sys.modules)), file=sys.stderr))\n"
        "atexit.register(lambda: print('FROZEN=' + str(gc.get_freeze_count()), file=sys.stderr))\n"
        "sys.argv = ['torchplan', *{argv!r}]\n"
        "runpy.run_module('torchplan', run_name='__main__', alter_sys=True)\n")


def solve_in_subprocess(*argv: str):
    """``(exit status, stdout, heavy modules imported, objects frozen at exit)`` of ``python -m torchplan ARGV``
    in a fresh process."""
    p = subprocess.run([sys.executable, "-c", HOOK.format(heavy=HEAVY, argv=list(argv))], capture_output=True,
                       text=True, timeout=600)
    heavy = [ln for ln in p.stderr.splitlines() if ln.startswith("HEAVY=")]
    frozen = [ln for ln in p.stderr.splitlines() if ln.startswith("FROZEN=")]
    assert heavy and frozen, p.stderr
    return p.returncode, p.stdout, json.loads(heavy[-1][len("HEAVY="):]), int(frozen[-1][len("FROZEN="):])


def test_one_solve_from_the_shell_imports_no_heavy_module():
    argv = ("solve", "--variant", "son-nomoto", "-q")
    solve_in_subprocess(*argv)  # warm-up: builds the kernel and stores its source if the cache is cold
    code, out, heavy, frozen = solve_in_subprocess(*argv)
    assert code == 0 and " converged " in out, out
    assert heavy == [], f"torchplan solve imported {heavy}"
    assert frozen > 10_000  # torch's objects, left out of the collections at exit
    code, out, heavy, _ = solve_in_subprocess(*argv, "--json")
    assert code == 0 and json.loads(out)["results"][0]["status"] == "converged"
    assert heavy == [], f"torchplan solve --json imported {heavy}"
    code, _, _, _ = solve_in_subprocess("solve", "--variant", "son-nomoto", "--max-iter", "1", "-q")
    assert code == 3  # the exit status still comes through


def test_main_with_explicit_arguments_leaves_the_collector_alone(capsys):
    from torchplan.cli import main

    before = gc.get_freeze_count()
    assert main(["solve", "--T", "300", "--dt", "5", "--target", "991.5", "20", "0.02", "--max-iter", "1", "-q"]) == 3
    assert gc.get_freeze_count() == before

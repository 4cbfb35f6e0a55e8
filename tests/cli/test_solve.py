"""``torchplan solve`` from the shell imports torch and torchplan, and none of the heavy optional modules.

One solve is import time plus the solve (``docs/benchmarks.md``, "Start-up: one solve from the shell"):
the printed plan is built from ``BatchSolution.columns``, so pyarrow (which pulls in pandas) stays out,
and so do matplotlib (``--plot`` only) and sympy (a warm kernel cache holds the generated source).
"""
import json
import subprocess
import sys

#: modules a plain ``torchplan solve`` must not import (each costs 0.1-0.5 s of start-up)
HEAVY = ("pyarrow", "pandas", "matplotlib", "sympy", "scipy", "casadi", "torchdiffeq")

#: runs ``python -m torchplan ARGS`` in this process and, at exit, prints the heavy modules it imported
HOOK = ("import atexit, json, runpy, sys\n"
        "heavy = {heavy!r}\n"
        "atexit.register(lambda: print('HEAVY=' + json.dumps(sorted(m for m in heavy if m in sys.modules)), file=sys.stderr))\n"
        "sys.argv = ['torchplan', *{argv!r}]\n"
        "runpy.run_module('torchplan', run_name='__main__', alter_sys=True)\n")


def solve_in_subprocess(*argv: str):
    """``(exit status, stdout, heavy modules imported)`` of ``python -m torchplan ARGV`` in a fresh process."""
    p = subprocess.run([sys.executable, "-c", HOOK.format(heavy=HEAVY, argv=list(argv))], capture_output=True,
                       text=True, timeout=600)
    line = [ln for ln in p.stderr.splitlines() if ln.startswith("HEAVY=")]
    assert line, p.stderr
    return p.returncode, p.stdout, json.loads(line[-1][len("HEAVY="):])


def test_one_solve_from_the_shell_imports_no_heavy_module():
    argv = ("solve", "--variant", "son-nomoto", "-q")
    solve_in_subprocess(*argv)  # warm-up: builds the kernel and stores its source if the cache is cold
    code, out, heavy = solve_in_subprocess(*argv)
    assert code == 0 and " converged " in out, out
    assert heavy == [], f"torchplan solve imported {heavy}"
    code, out, heavy = solve_in_subprocess(*argv, "--json")
    assert code == 0 and json.loads(out)["results"][0]["status"] == "converged"
    assert heavy == [], f"torchplan solve --json imported {heavy}"

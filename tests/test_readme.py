"""The README's Python example runs as written and prints a converged plan."""
import pathlib
import re
import subprocess
import sys

import pytest

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def python_blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(encoding="utf-8"), flags=re.S)


def test_readme_has_two_command_quick_start():
    text = README.read_text(encoding="utf-8")
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    cmds = re.findall(r"```bash\n(.*?)```", quick, flags=re.S)
    assert len(cmds) == 2 and all(c.strip().count("\n") == 0 for c in cmds)
    ci = (README.parent / ".ci" / "run").read_text(encoding="utf-8")
    assert cmds[1].strip() in ci  # CI runs exactly the README's test command


def test_readme_example_is_short():
    (code,) = python_blocks()[:1]
    assert len([ln for ln in code.splitlines() if ln.strip()]) <= 16


@pytest.mark.slow
def test_readme_example_runs_and_converges(tmp_path):
    code = python_blocks()[0]
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=1800)
    assert p.returncode == 0, p.stderr
    assert "converged 2" in p.stdout
    lines = [ln for ln in p.stdout.splitlines() if ln.split()[:1] in (["single"], ["priority"])]
    assert len(lines) == 2
    for ln in lines:
        err = float(re.search(r"\|\|e1\|\| = ([0-9.e+-]+)", ln).group(1))
        assert err <= 1e-6

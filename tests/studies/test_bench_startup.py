"""torchplan.studies.bench_startup: the start-up study on stand-in commands whose times are known (a process
that sleeps 0.2 s against one that does nothing), the environment of the children and a failing child."""
import os
import statistics

import pytest

from torchplan.studies.bench_startup import COMMANDS, TARGET_S, child_env, git_state, measure_startup, run_once

# sleeps 0.2 s and logs its OMP_NUM_THREADS in the working directory (the tree it runs on)
SLEEP = ("import os, time; time.sleep(0.2); "
         "open('omp.log', 'a').write(os.environ.get('OMP_NUM_THREADS', '-') + chr(10))")
STAND_INS = {"import_torch": ["-c", "pass"], "import_torch_freeze": ["-c", "import gc; gc.freeze()"],
             "import_torchplan": ["-c", "pass"], "solve": ["-c", SLEEP],
             "solve_json": ["-c", "print('{\"config\": {\"wall_time\": 0.125}}')"]}


def test_the_commands_of_the_study():
    assert set(COMMANDS) == set(STAND_INS) and COMMANDS["solve"][:3] == ["-m", "torchplan", "solve"]
    assert COMMANDS["solve_json"] == [*COMMANDS["solve"], "--json"] and TARGET_S == 0.3


def test_child_env_puts_the_tree_first_and_drops_the_bytecode_switch(monkeypatch):
    monkeypatch.setenv("PYTHONPATH", "/elsewhere")
    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    env = child_env("/tree")
    assert env["PYTHONPATH"] == "/tree" + os.pathsep + "/elsewhere" and "PYTHONDONTWRITEBYTECODE" not in env
    assert child_env("/tree", keep=True)["PYTHONDONTWRITEBYTECODE"] == "1"
    monkeypatch.delenv("PYTHONPATH")
    assert child_env("/tree")["PYTHONPATH"] == "/tree"


def test_a_failing_child_raises_with_its_exit_status(tmp_path):
    with pytest.raises(RuntimeError, match="exit status 3"):
        run_once(["-c", "import sys; sys.exit(3)"], str(tmp_path), dict(os.environ))
    wall, cpu, inner = run_once(STAND_INS["solve_json"], str(tmp_path), dict(os.environ), inner=True)
    assert inner == 0.125 and wall > 0 and cpu >= 0


def test_measure_startup_on_stand_ins(tmp_path, monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    lines = []
    (tmp_path / "base").mkdir()
    d = measure_startup(str(tmp_path), repeat=1, baseline=str(tmp_path / "base"), one_thread=True,
                        commands=STAND_INS, log=lines.append)
    w = d["wall"]
    assert set(w) == set(STAND_INS) | {"solve_baseline", "solve_1thread"} and len(lines) == 1
    assert all(len(v["samples"]) == 1 for v in w.values()) and d["repeat"] == 1
    assert w["solve"]["min"] >= 0.2 and w["solve_baseline"]["min"] >= 0.2 and w["solve_1thread"]["min"] >= 0.2
    # warm-up + one round each: solve and solve_1thread (OMP_NUM_THREADS=1) on the tree, solve_baseline on the other
    assert sorted((tmp_path / "omp.log").read_text().split()) == ["-", "-", "1", "1"]
    assert (tmp_path / "base" / "omp.log").read_text().split() == ["-", "-"]
    assert d["solve_minus_import_torch"] == w["solve"]["median"] - w["import_torch"]["median"]
    assert 0.2 - w["import_torch"]["max"] <= d["solve_minus_import_torch"] <= w["solve"]["max"] - w["import_torch"]["min"]
    assert d["paired_diff"]["samples"] == [s - t for s, t in zip(w["solve"]["samples"], w["import_torch"]["samples"])]
    assert d["paired_vs_import_torch"]["import_torch"]["samples"] == [0.0]
    assert d["solve_minus_import_torch_freeze"] == w["solve"]["median"] - w["import_torch_freeze"]["median"]
    assert d["first_solve_wall"] == dict(median=0.125, min=0.125, max=0.125, samples=[0.125])
    cpu = d["cpu"]
    assert d["cpu_solve_minus_import_torch"] == pytest.approx(statistics.median(cpu["solve"]["samples"])
                                                              - statistics.median(cpu["import_torch"]["samples"]))
    assert d["target_met"] == (d["solve_minus_import_torch"] <= TARGET_S)
    assert d["commit"] is None and d["baseline"] == dict(root=str(tmp_path / "base"), commit=None, dirty=None)
    assert len(d["load_average"]) == 2 and d["commands"]["solve_json"].startswith("python -c print(")
    with pytest.raises(ValueError, match="repeat"):
        measure_startup(str(tmp_path), repeat=0)


def test_git_state_outside_a_repository(tmp_path):
    assert git_state(str(tmp_path)) == dict(commit=None, dirty=None)

"""One source of defaults: the API, ``SolveConfig`` and the command line report the same solver defaults."""
import argparse
import dataclasses

import pytest
import torchplan as tp
from torchplan.defaults import PLANNER, RECOMMENDED_STEP, STEP_RULES


def _cli_defaults(command):
    from torchplan.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return {a.dest: a.default for a in sub._actions}, {a.dest: a.choices for a in sub._actions}


@pytest.mark.parametrize("command", ["solve", "montecarlo", "dataset"])
def test_api_solve_config_and_cli_agree(command):
    from torchplan.ship.batch import SolveConfig

    api = tp.PlannerSettings()
    config = SolveConfig()
    cli, choices = _cli_defaults(command)
    for name in ("step", "max_iter", "tol", "jacobian", "refine", "extra_iterations"):
        assert getattr(api, name) == PLANNER[name], name
        assert getattr(config, name) == PLANNER[name], name
        assert getattr(config.settings(), name) == PLANNER[name], name
        if name in cli:
            assert cli[name] == PLANNER[name], (command, name, cli[name])
    assert api.step == RECOMMENDED_STEP
    assert tuple(choices["step"]) == ("auto", *STEP_RULES)


def test_the_paper_command_keeps_the_paper_rule():
    """``torchplan paper`` has no ``--step``: it runs the paper's fixed rule whatever the library default
    (``tests/ship/test_paper_case.py`` pins its 269/269 and 268/298 iterations)."""
    cli, _ = _cli_defaults("paper")
    assert "step" not in cli and "refine" not in cli


def test_every_planner_setting_has_its_default_from_the_table():
    fields = {f.name: f.default for f in dataclasses.fields(tp.PlannerSettings)}
    for name, value in PLANNER.items():
        assert fields[name] == value, name

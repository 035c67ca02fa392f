"""Validation happens once, at the scenario layer: below it (law/, loop/, plants/, arm/) errors
name their arguments (BadArgument, TypeError), never a config key; the scenario re-raises them
under the user's key (docs/contributing.md "Errors")."""

import ast
import re
from pathlib import Path

import pytest

import npgmv_robotics
from npgmv_robotics.errors import BadArgument, ConfigError
from npgmv_robotics.scenario.schema import SCHEMA, load_config
from npgmv_robotics.scenario.setup import Setup

PACKAGE = Path(npgmv_robotics.__file__).parent
BELOW_SCENARIO = ("law", "loop", "plants", "arm")
# a dotted config key as a string literal: "controller.horizon", "plant.delay", ...
CONFIG_KEY = re.compile(
    r"^("
    + "|".join(s for s in SCHEMA if s)
    + r")\.("
    + "|".join(sorted({k for keys in SCHEMA.values() for k in keys}, key=len, reverse=True))
    + r")$"
)


def modules_below_the_scenario():
    for folder in BELOW_SCENARIO:
        yield from sorted((PACKAGE / folder).glob("*.py"))


@pytest.mark.parametrize("path", list(modules_below_the_scenario()), ids=lambda p: p.stem)
def test_no_config_error_and_no_config_key_below_the_scenario_layer(path):
    tree = ast.parse(path.read_text())
    names = {
        alias.name
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    assert "ConfigError" not in names, f"{path.name} imports ConfigError"
    raised_with_key = [
        node.args[0].value
        for node in ast.walk(tree)
        if isinstance(node, ast.Call)
        and getattr(node.func, "id", None) == "BadArgument"
        and node.args
        and isinstance(node.args[0], ast.Constant)
        and isinstance(node.args[0].value, str)
        and CONFIG_KEY.match(node.args[0].value)
    ]
    assert not raised_with_key, f"{path.name} names config keys {raised_with_key}"


def test_the_key_pattern_matches_keys_and_not_arguments():
    assert CONFIG_KEY.match("controller.horizon") and CONFIG_KEY.match("plant.delay")
    assert not CONFIG_KEY.match("horizon") and not CONFIG_KEY.match("result.q_ref")


@pytest.mark.parametrize(
    "overrides, key",
    [
        (
            ["controller.lam=0", "controller.horizon=0", "weighting.D=[[0.0, 0.0], [0.0, 0.0]]"],
            "weighting",
        ),
        (['robot.locked_joints=["nope"]'], "robot.locked_joints"),
        (["trajectory.targets=[{t_s = 0.5, q = [100.0, 0.2]}]"], "trajectory.targets[0].q"),
        (["plant.viscous_friction=[1.0, 2.0, 3.0]"], "plant.viscous_friction"),
    ],
)
def test_errors_from_below_reach_the_user_under_their_key(overrides, key):
    with pytest.raises(ConfigError) as info:
        Setup.from_config(load_config("paper-two-link", overrides)).run()
    assert info.value.field == key, str(info.value)
    assert "\n" not in str(info.value)


def test_a_bad_argument_is_a_value_error_naming_the_argument():
    from npgmv_robotics.law.linear import double_integrator

    with pytest.raises(BadArgument) as info:
        double_integrator(2, -1.0)
    assert isinstance(info.value, ValueError)
    assert str(info.value).startswith(f"{info.value.argument}: ")
    assert not CONFIG_KEY.match(info.value.argument)

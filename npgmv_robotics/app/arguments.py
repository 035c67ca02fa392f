"""Command-line arguments shared by the subcommands that take a scenario."""

from __future__ import annotations

import argparse


def scenario_arguments(
    p: argparse.ArgumentParser,
    set_help: str = "override a config key by "
    "its dotted path, e.g. controller.horizon=10 (repeatable)",
) -> None:
    """CONFIG (a TOML file or a shipped scenario's name) and the repeatable --set KEY=VALUE."""
    from npgmv_robotics.scenario.schema import scenario_names

    p.add_argument(
        "config",
        help="a scenario TOML file, a shipped scenario name "
        f"({', '.join(scenario_names())}), an arm's name or a URDF path",
    )
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=set_help
    )

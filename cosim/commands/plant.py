"""``cosim plant``: the plant node alone (on this host or another)."""
from __future__ import annotations

import argparse

from cosim.commands._arguments import add_node_arguments, config_from_args
from cosim.service.nodes import common, plant


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim plant``."""
    add_node_arguments(parser)


def main(args: argparse.Namespace) -> int:
    """``cosim plant``: run the plant node; exit status 0 if the run completed."""
    plant.enter_process()
    return common.report(plant.run(config_from_args(args)))

"""``cosim controller``: the controller node alone (on this host or another)."""
from __future__ import annotations

import argparse

from cosim.commands._nodes import add_node_arguments, config_from_args, reports_from_args
from cosim.service.nodes.entry import node_process


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``cosim controller``."""
    add_node_arguments(parser)


def main(args: argparse.Namespace) -> int:
    """``cosim controller``: run the controller node; exit status 0 if the run completed."""
    return node_process("controller", config_from_args(args), reports_from_args(args))

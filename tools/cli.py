"""The ``formation`` command: one subcommand per job (tools/commands/).

Every user mistake (a bad scenario, a bad option value) ends in one line on stderr,
``formation: error: ...``, and exit status 2; never a traceback.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from agent.options import Parser, run_command
from tools.commands import COMMANDS


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="formation", description=(
        "formation-lab: formation control by nested saturations with collision avoidance by "
        "repulsive vector fields, as a reference simulator and as distributed processes."))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for name, module in COMMANDS.items():
        p = sub.add_parser(name, help=module.HELP)
        module.add_arguments(p)
        p.set_defaults(action=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_command(lambda: args.action(args), "formation")


def entry() -> None:
    """The ``formation`` console script: ``main``, ended as every entry point ends
    (agent/lifeline.py: the interpreter's teardown skipped)."""
    from agent.lifeline import enter_command

    enter_command(main, "formation")


if __name__ == "__main__":
    entry()

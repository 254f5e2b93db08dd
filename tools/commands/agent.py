"""``formation agent``: one agent process (the same as ``python -m agent``)."""

from agent.main import HELP, add_arguments, run

__all__ = ["HELP", "add_arguments", "run"]

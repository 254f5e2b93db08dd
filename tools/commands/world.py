"""``formation world``: the world process (the same as ``python -m world``)."""

from world.main import HELP, add_arguments, run

__all__ = ["HELP", "add_arguments", "run"]

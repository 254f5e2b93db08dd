"""``python -m tools COMMAND``: the ``formation`` command (the launcher starts its recorder
so)."""

from agent.lifeline import bind_to_parent, enter

bind_to_parent()  # before the heavy imports: a launcher that dies meanwhile takes us along
enter("tools.cli")

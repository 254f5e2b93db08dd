"""``python -m world CONFIG [--run RUN] ...``: the world process."""

from agent.lifeline import bind_to_parent, enter

bind_to_parent()  # before the heavy imports: a launcher that dies meanwhile takes us along
enter("world.main")

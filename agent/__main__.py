"""``python -m agent --run RUN --id I [--connect ENDPOINT]``: one agent process."""

from agent.lifeline import bind_to_parent, enter

bind_to_parent()  # before the heavy imports: a launcher that dies meanwhile takes us along
enter("agent.main")

"""``python -m tools COMMAND``: the ``formation`` command (the launcher starts its recorder
so)."""

from agent.lifeline import bind_to_parent, enter_command, unwind_on_signals

unwind_on_signals()  # first: a signal during the imports below ends us with one line
bind_to_parent()  # before the heavy imports: a launcher that dies meanwhile takes us along


def _main() -> int:
    from tools.cli import main

    return main()


enter_command(_main, "formation")

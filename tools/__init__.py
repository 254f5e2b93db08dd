"""Command-line tools of formation-lab (the ``formation`` command)."""

"""Launching a run as real processes: the supervisor behind ``formation launch``
(supervisor.py), how many agents this machine holds (capacity.py), the busy processes of
``--load`` (load.py) and the credentials of a closed run (security.py)."""

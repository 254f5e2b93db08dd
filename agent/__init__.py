"""The agent side of formation-lab: the paper's control law and the agent process.

The control law (``saturation``, ``formation``, ``avoidance``, ``control``) is made of pure
functions over one agent's local view; ``bounds`` holds the epsilon bounds of Theorems 2-3.
"""

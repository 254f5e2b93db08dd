"""Shared test helpers: paths, and running the installed ``formation`` command."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
TWO = CONFIGS / "paper_two_agents.toml"
TEN = CONFIGS / "paper_ten_agents.toml"


def run_formation(*args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    """Run ``python -m tools`` (the ``formation`` command) in a child process."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "tools", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=env, cwd=kw.pop("cwd", ROOT), **kw)


@pytest.fixture
def formation():
    return run_formation

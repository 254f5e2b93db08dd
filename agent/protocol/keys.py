"""The key expressions of a run: everything of run <run> is under ``formation/<run>/``."""

from __future__ import annotations

import re

from agent.protocol.base import ROOT, ProtocolError

_RUN_RE = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_run(run: str) -> str:
    if not _RUN_RE.match(run):
        raise ProtocolError(f"run id {run!r}: use letters, digits, '_' and '-' only")
    return run


class Keys:
    """The key expressions of one run."""

    def __init__(self, run: str) -> None:
        self.run = check_run(run)
        self.prefix = f"{ROOT}/{run}"

    # liveliness tokens
    @property
    def world_alive(self) -> str:
        return f"{self.prefix}/alive/world"

    def agent_alive(self, agent: int | str) -> str:
        """Declared once the agent's subscriptions are in place (presence)."""
        return f"{self.prefix}/alive/agent/{agent}"

    def agent_ready(self, agent: int | str) -> str:
        """Declared once the agent has heard every peer it listens to (its links work)."""
        return f"{self.prefix}/ready/agent/{agent}"

    @property
    def recorder_ready(self) -> str:
        """Declared by a recorder once it records everything; a world started with
        --expect-recorder waits for it."""
        return f"{self.prefix}/ready/recorder"

    # queryable
    @property
    def params(self) -> str:
        return f"{self.prefix}/params"

    # data
    def sense(self, agent: int | str) -> str:
        return f"{self.prefix}/sense/{agent}"

    def hello(self, agent: int | str) -> str:
        return f"{self.prefix}/hello/{agent}"

    def beacon(self, agent: int | str) -> str:
        return f"{self.prefix}/beacon/{agent}"

    def cmd(self, agent: int | str) -> str:
        return f"{self.prefix}/cmd/{agent}"

    def report(self, agent: int | str) -> str:
        return f"{self.prefix}/report/{agent}"

    @property
    def state(self) -> str:
        return f"{self.prefix}/state"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"


def agent_of(key: str) -> int:
    """The agent id that ends a per-agent key (``.../beacon/3`` -> 3)."""
    tail = key.rsplit("/", 1)[-1]
    if not tail.isdigit():
        raise ProtocolError(f"key {key!r} does not end in an agent id")
    return int(tail)

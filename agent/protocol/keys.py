"""The key expressions of a run: everything of run <run> is under ``formation/<run>/``."""

from __future__ import annotations

import hashlib
import re

from agent.protocol.base import ROOT, ProtocolError

_RUN_RE = re.compile(r"^[A-Za-z0-9_\-]+$")
_NOT_RUN = re.compile(r"[^A-Za-z0-9_\-]+")
RUN_ID_MAX = 64  # characters: a key expression stays short, a file name too


def check_run(run: str) -> str:
    if not _RUN_RE.match(run) or len(run) > RUN_ID_MAX:
        shown = run if len(run) <= 80 else run[:77] + "..."
        raise ProtocolError(f"run id {shown!r}: use letters, digits, '_' and '-' only, at "
                            f"most {RUN_ID_MAX} of them")
    return run


def run_id_for(name: str) -> str:
    """A valid run id for any scenario name: the name itself when it is one, else its letters,
    digits, '_' and '-' (at most 40) and a short hash of the whole name, so different names
    give different ids."""
    if _RUN_RE.match(name) and len(name) <= 40:
        return name
    slug = _NOT_RUN.sub("-", name).strip("-")[:40].strip("-") or "run"
    return f"{slug}-{hashlib.sha256(name.encode('utf-8', 'surrogatepass')).hexdigest()[:8]}"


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

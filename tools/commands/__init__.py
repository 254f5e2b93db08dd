"""One module per ``formation`` subcommand: its arguments (``add_arguments``) and its action
(``run``) side by side, with ``HELP`` for the command list."""

from __future__ import annotations

from types import ModuleType

from tools.commands import (
    agent,
    bound,
    conformance,
    credentials,
    latency,
    launch,
    layout,
    record,
    recover,
    replay,
    report,
    ring,
    simulate,
    sweep,
    view,
    world,
)

COMMANDS: dict[str, ModuleType] = {
    "simulate": simulate, "launch": launch, "world": world, "record": record,
    "report": report, "agent": agent, "sweep": sweep, "replay": replay, "view": view,
    "recover": recover, "layout": layout, "credentials": credentials, "bound": bound,
    "ring": ring, "latency": latency, "conformance": conformance,
}

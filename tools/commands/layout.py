"""``formation layout``: the Foxglove layout of a run (from its log) or of a scenario."""

from __future__ import annotations

import argparse
import sys

from agent.options import UsageError

HELP = "write the Foxglove layout of a run (from its log) or of a scenario"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="an MCAP log, or a scenario file (TOML)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a scenario key (scenario only)")
    p.add_argument("--out", metavar="PATH.json", help="where to write it (default: stdout)")


def run(args: argparse.Namespace) -> int:
    from tools.log import layout

    try:
        text = layout.command(args.source, args.overrides, args.out)
    except layout.LayoutError as exc:
        raise UsageError(str(exc)) from exc
    print(text, end="")
    return 0


def beside(log) -> dict[str, str]:
    """The Foxglove layout of a recorded run, written beside its log (tools/log/layout.py); a
    warning, not an error, when it cannot be."""
    from tools.log import layout

    try:
        return {"layout": str(layout.write_beside(log))}
    except layout.LayoutError as exc:
        print(f"formation: warning: no layout written: {exc}", file=sys.stderr)
        return {}

"""``formation recover``: a log that is not whole, rewritten as a complete, indexed MCAP."""

from __future__ import annotations

import argparse

from agent.options import UsageError, add_json_flag

HELP = ("rewrite a log that is not whole (recorder killed, file cut or damaged) as a complete, "
        "indexed MCAP of all it holds")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="the MCAP log to read")
    p.add_argument("--out", required=True, metavar="FIXED.mcap", help="the log to write")
    p.add_argument("--overwrite", action="store_true", help="replace a file already at --out")
    add_json_flag(p)


def run(args: argparse.Namespace) -> int:
    from tools.log import recover as logrecover

    try:
        print(logrecover.recover_command(args.log, args.out, overwrite=args.overwrite,
                                         as_json=args.json))
    except logrecover.LogError as exc:
        raise UsageError(str(exc)) from exc
    return 0

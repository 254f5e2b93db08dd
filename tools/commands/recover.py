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
    import json

    from tools.commands.layout import beside
    from tools.log import reader as logread
    from tools.log import recover as logrecover

    try:
        try:  # the run's window, to count only the world states that are messages of the run
            log = logread.open_log(args.log)
            window, rec = log.window, log.recovery
            run_of = (log.scenario.steps, log.scenario.dt, logread.time_origin_ns(log.meta))
        except logread.LogError:  # no usable metadata: what can be read is rewritten all the same
            window, rec, run_of = None, None, None
        text = logrecover.recover_command(args.log, args.out, overwrite=args.overwrite,
                                          as_json=args.json, window=window, rec=rec, run=run_of)
    except logrecover.LogError as exc:
        raise UsageError(str(exc)) from exc
    # the recovered run's layout beside it (its 3D panel's title says when the log is partial)
    where = beside(args.out) if run_of is not None else {}
    if args.json:
        text = json.dumps({**json.loads(text), **where})
    elif where:
        text += f"\nrecover: its Foxglove layout written to {where['layout']}"
    print(text)
    return 0

"""``formation latency fit LOG``: the latency model fitted to a realtime run (tools/log/fit.py)."""

from __future__ import annotations

import argparse
import json
import sys

from agent.options import Parser, UsageError, add_json_flag, check_output, number_type

HELP = "fit the latency model (stalls, bursts) to a realtime run's log"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="latency_command", required=True, parser_class=Parser)
    f = sub.add_parser("fit", help="estimate the model's stalls and bursts from a realtime "
                       "run's measured message fates, compare draws of it with the run, and "
                       "write the recorded scenario with the fitted [latency] table")
    f.add_argument("log", help="the MCAP log of a realtime formation launch")
    f.add_argument("--out", metavar="FILE.toml",
                   help="write the run's scenario with the fitted [latency] table here (then "
                   "formation simulate/launch/sweep FILE.toml replays that model)")
    f.add_argument("--states", type=number_type(int, lambda x: 1 <= x <= 8, "1 to 8"),
                   default=3, metavar="K",
                   help="states of the actuate channel's chain (1: no bursts; default 3)")
    f.add_argument("--draws", type=number_type(int, lambda x: 1 <= x <= 100, "1 to 100"),
                   default=5, metavar="N",
                   help="draws of the fitted model to compare with the run (default 5)")
    f.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    add_json_flag(f)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import tomli_w

    from tools.log import fit as logfit
    from tools.log import reader as logread

    if args.out:
        check_output("--out", args.out)
        if Path(args.out).exists() and not args.overwrite:
            raise UsageError(f"--out {args.out}: the file exists; add --overwrite to replace it")
    try:
        log = logread.open_log(args.log)
        result = logfit.fit_log(log, states=args.states, draws=args.draws)
    except (logread.LogError, logfit.NotRealtime) as exc:
        raise UsageError(str(exc)) from exc
    for w in logread.warnings(log):
        print(f"formation: warning: {w}", file=sys.stderr)
    data = logfit.scenario_data(log, result.fit.model)
    if args.out:
        try:
            Path(args.out).write_text(tomli_w.dumps(data))
        except OSError as exc:
            raise UsageError(f"--out {args.out}: cannot write: {exc.strerror}") from exc
    if args.json:
        print(json.dumps({"log": str(log.path), "notes": result.fit.notes,
                          "check": result.check, "latency": data["latency"],
                          "out": args.out}))
    else:
        print("\n".join(logfit.text(result)))
        if args.out:
            print(f"wrote {args.out}: the recorded scenario with the fitted [latency] table; "
                  f"draw from it with formation simulate {args.out} --set latency.seed=N")
    return 0

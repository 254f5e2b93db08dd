"""``formation launch``: a scenario as a world process and one process per agent."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from agent.options import (
    EXIT_FAILED,
    UsageError,
    add_json_flag,
    at_least_one,
    check_listen,
    check_output,
    endpoint,
    non_negative_float,
)
from world.options import add_scenario_args, load_scenario, warn

HELP = "run a scenario as a world process and one process per agent over Zenoh"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_args(p)
    add_json_flag(p)
    p.add_argument("--listen", metavar="ENDPOINT", type=endpoint,
                   help="where the world listens, e.g. tcp/127.0.0.1:7447 for formation view "
                   "to connect to (default: a free port on 127.0.0.1)")
    rec = p.add_mutually_exclusive_group()
    rec.add_argument("--record", metavar="PATH.mcap",
                     help="where to write the MCAP log (default runs/<scenario>-<time>.mcap)")
    rec.add_argument("--no-record", action="store_true", help="do not record the run")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing log at the --record path")
    p.add_argument("--agents-per-process", type=at_least_one, default=1, metavar="K",
                   help="run the agents K to a process, one Zenoh session each (default 1: "
                   "one process per agent); each agent keeps its own keys on the wire")
    p.add_argument("--load", type=non_negative_float, default=0.0, metavar="CPUS",
                   help="keep this many CPUs busy (e.g. 1.5) while the run goes, with busy "
                   "processes stopped with the run (tools/launch/load.py): load as a variable")
    closed = p.add_mutually_exclusive_group()
    closed.add_argument("--insecure", action="store_true",
                        help="an open run: no credentials, no access control (for programs "
                        "of your own that implement docs/protocol.md without them)")
    closed.add_argument("--credentials", metavar="DIR",
                        help="use these credentials (formation credentials) instead of new "
                        "ones, e.g. to watch the run with formation view --credentials DIR")


def run(args: argparse.Namespace) -> int:
    from tools.launch.security import SecurityError
    from tools.launch.supervisor import EXIT_LOG_FAILED, LaunchFailed, launch
    from tools.log.recorder import default_log_path
    from world.summary import format_summary

    # a bad scenario, or one too big for this machine, is reported before any process starts
    sc = load_scenario(args, check=lambda sc: _fits(args, sc))
    warn(sc)
    if args.mode == "realtime":
        from tools.launch.capacity import cores, realtime_advice

        if (advice := realtime_advice(sc.n, args.agents_per_process, sc.dt, cores())):
            print(f"formation: warning: {advice}", file=sys.stderr)
    from tools.launch.load import check

    if (why_not := check(args.load)) is not None:
        raise UsageError(f"--load {args.load:g}: {why_not}")
    record = None
    if not args.no_record:
        record = Path(args.record) if args.record else default_log_path(sc.name)
        if record.exists() and not args.overwrite:
            raise UsageError(f"--record {record}: a log is already there; choose another path "
                             "or add --overwrite")
    # whatever ends the run, what the world holds of its trajectory goes beside the log
    save = args.save or (str(record.with_suffix(".npz")) if record else None)
    for option, path in (("--record", record), ("--save", save)):
        if path is not None:
            check_output(option, path)
    if args.listen:
        check_listen("--listen", args.listen)
    before = {p: _stamp(p) for p in (record, save)}  # what a path held before this run
    try:
        summary = launch(args.config, sc=sc, overrides=args.overrides, method=args.method,
                         mode=args.mode, save=save, start_timeout=args.start_timeout,
                         record=str(record) if record else None, overwrite=args.overwrite,
                         listen=args.listen, insecure=args.insecure,
                         credentials=args.credentials, load=args.load,
                         agents_per_process=args.agents_per_process)
    except SecurityError as exc:
        raise UsageError(f"--credentials {args.credentials}: {exc}") from exc
    except LaunchFailed as exc:
        print(f"formation: error: the run failed: {exc}", file=sys.stderr)
        _kept(record, save, before)
        return EXIT_FAILED
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM; every process of the run has ended
        print("formation: interrupted", file=sys.stderr)
        _kept(record, save, before)
        return 130
    if save:
        summary["trajectory"] = save
    if args.overrides:  # what the run was, beside the file it names
        summary["overrides"] = list(args.overrides)
    if record is not None and summary.get("log") and "error" not in summary["log"]:
        from tools.commands.layout import beside

        summary["log"].update(beside(record))
    print(json.dumps(summary) if args.json else format_summary(summary))
    return EXIT_LOG_FAILED if "error" in summary.get("log", {}) else 0


def _fits(args: argparse.Namespace, sc) -> None:
    """What this machine and the hosting allow, checked before the paper's assumptions."""
    from tools.launch.capacity import max_agents

    cap, why = max_agents()
    if sc.n > cap:
        raise UsageError(f"{args.config}: {sc.n} agents are more than this machine holds "
                         f"in one launch: at most {cap} ({why})")
    if args.agents_per_process > sc.n:
        raise UsageError(f"--agents-per-process {args.agents_per_process}: more than the "
                         f"scenario's {sc.n} agents ({args.config})")


def _stamp(path) -> int | None:
    try:
        return Path(path).stat().st_mtime_ns if path is not None else None
    except OSError:
        return None


def _kept(record: Path | None, save: str | None, before: dict) -> None:
    """Say where what a run that did not finish left is: its log (complete up to where it
    stopped: formation report reads it) and what the world held of the trajectory; only
    files this run wrote (not a log it was to overwrite, nor an old .npz)."""
    def written(path) -> bool:
        return path is not None and _stamp(path) not in (None, before.get(path))

    if written(record):
        print(f"formation: the log of the run so far is in {record}", file=sys.stderr)
    if written(save):
        print(f"formation: what the world holds of the trajectory is in {save}",
              file=sys.stderr)

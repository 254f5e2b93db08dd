"""``formation record``: a run's messages into an MCAP file (launch starts one for you)."""

from __future__ import annotations

import argparse
import sys

from agent import options

HELP = "record a run to an MCAP file (formation launch starts one for you)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", required=True, help="the run id to record")
    p.add_argument("--out", required=True, metavar="PATH.mcap", help="the log to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing log")
    p.add_argument("--scenario-file", metavar="FILE", help="scenario file to attach to the log")
    options.add_client_args(p, wait=30.0, waits_for="the world to answer")


def run(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from agent.lifeline import bind_to_parent
    from agent.zenoh_bus import ZenohBus
    from tools.log.record_node import RecorderError, main_line, run_recorder
    from tools.log.recorder import LogExists

    bind_to_parent()
    options.use_credentials(args, "recorder")
    options.check_output("--out", args.out)  # before the wait for a world, not after it
    conf = options.client_setup(args)
    bus = None
    try:
        bus = ZenohBus.open(conf, args.wait)
        stats = run_recorder(args.run, bus, args.out, scenario_file=args.scenario_file,
                             overwrite=args.overwrite, wait=args.wait)
    except LogExists as exc:
        raise options.UsageError(f"--out {exc}; add --overwrite to replace it") from exc
    except (RecorderError, BusError) as exc:
        print(f"recorder: error: {exc}", file=sys.stderr, flush=True)
        return options.EXIT_FAILED
    finally:
        if bus is not None:
            bus.close()
    main_line(stats)
    return 0

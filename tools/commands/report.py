"""``formation report``: a run's metrics and figures from its MCAP log alone."""

from __future__ import annotations

import argparse
import json
import sys

from agent.options import UsageError, add_json_flag, check_output

HELP = "metrics and figures of a run from its MCAP log alone"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", help="an MCAP log written by formation launch or simulate --record")
    p.add_argument("--out", metavar="DIR", help="write the paper-style figures here")
    add_json_flag(p)


def run(args: argparse.Namespace) -> int:
    from tools.commands.simulate import write_plots
    from tools.log import reader as logread
    from tools.log.bursts import burst_structure, public
    from world import metrics
    from world.summary import format_summary, real_time_factor

    if args.out:  # before the whole log is read, not after
        check_output("--out", args.out, directory=True)
    try:
        log = logread.open_log(args.log)
        traj = logread.trajectory(log)
    except logread.LogError as exc:
        raise UsageError(str(exc)) from exc
    summary = metrics.summarize(traj, log.scenario)
    summary.update(logread.run_facts(log))  # mode, wall time, deadlines: as the run said them
    if "wall_time" in summary:
        summary["real_time_factor"] = real_time_factor(summary)
    summary["log"] = {"path": str(log.path), "mode": log.meta.get("mode"),
                      "run": log.meta.get("run"), "software_version":
                      log.meta.get("software_version"), **logread.summary_fields(log)}
    measured = logread.measured_delays(log)
    for w in logread.warnings(log):  # after every read: what was skipped is counted then
        print(f"formation: warning: {w}", file=sys.stderr)
    if measured is not None:
        summary["delays"] = measured
    structure = burst_structure(log)
    if structure is not None:
        summary["bursts"] = public(structure)
    if args.out:
        summary["plots"] = write_plots(traj, log.scenario, args.out, "--out")
        if measured is not None:
            from tools.plots.delays import write_delay_histograms

            hist = write_delay_histograms(measured["links"], args.out, log.scenario.name)
            if hist is not None:
                summary["plots"].append(str(hist))
        if structure is not None:
            from tools.plots.bursts import write_burst_figure

            summary["plots"].append(str(write_burst_figure(structure, args.out,
                                                           log.scenario.name)))
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary))
        if structure is not None:
            from tools.log.bursts import text

            print("\n".join(text(structure)))
    return 1 if summary.get("error") else 0

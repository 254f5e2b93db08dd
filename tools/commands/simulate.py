"""``formation simulate``: a scenario on the reference simulator."""

from __future__ import annotations

import argparse
import json
import sys

from agent.options import EXIT_FAILED, UsageError, add_json_flag, check_output
from world.options import add_scenario_args, load_scenario, warn

HELP = "run a scenario on the reference simulator"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_args(p, run_options=False)
    p.add_argument("--plots", metavar="DIR", help="write the paper-style figures (PNG) here")
    add_json_flag(p)
    p.add_argument("--save", metavar="PATH.npz",
                   help="write the whole trajectory (bit-exact arrays) to this file")
    p.add_argument("--record", metavar="PATH.mcap",
                   help="write an MCAP log with the channels of a distributed run")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing log at the --record path")
    p.add_argument("--latency-from", metavar="LOG.mcap",
                   help="instead of the scenario's latency model, the message fates a recorded "
                   "distributed run (a realtime one, say) really had (world/fates.py)")
    p.add_argument("--latency-mode", choices=("exact", "sampled", "independent"),
                   default="exact",
                   help="with --latency-from: exact (that run's own fates: its trajectory), "
                   "sampled (a draw of the latency model fitted to them, stalls and bursts "
                   "included: formation latency fit) or independent (each message drawn "
                   "alone from its link's measured lags), with --latency-seed")
    p.add_argument("--latency-seed", type=int, default=0, metavar="N",
                   help="with --latency-mode sampled or independent: the seed of the draws "
                   "(default 0)")


def run(args: argparse.Namespace) -> int:
    from agent.protocol import run_id_for
    from tools.progress import bar, counter
    from world import metrics, simulator
    from world.step import StateNotFinite
    from world.summary import format_summary

    sc = load_scenario(args)
    for option, path, is_dir in (("--save", args.save, False), ("--plots", args.plots, True)):
        if path:
            check_output(option, path, directory=is_dir)
    warn(sc)
    if args.latency_from:
        sc = with_measured_latency(sc, args)
    run = run_id_for(sc.name)
    writer = log_writer(args.record, sc, run=run, mode="simulate",
                        scenario_file=args.config, overwrite=args.overwrite) \
        if args.record else None
    try:
        with bar(sc.steps, "simulating", "step") as b:
            traj = simulator.simulate(sc, progress=counter(b),
                                      tap=writer.wire if writer else None, run=run)
    except StateNotFinite as exc:  # valid keys whose dynamics overflow: a run that failed
        print(f"formation: error: the run failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        if writer is not None:
            log_stats = writer.close()
    summary = metrics.summarize(traj, sc)
    if args.overrides:  # what the run was, beside the file it names
        summary["overrides"] = list(args.overrides)
    if writer is not None:
        from tools.commands.layout import beside

        summary["log"] = {**log_stats, **beside(args.record)}
    if args.save:
        traj.save(args.save)
        summary["trajectory"] = args.save  # the summary's `trajectory` line, as launch's
    if args.plots:
        summary["plots"] = write_plots(traj, sc, args.plots, "--plots")
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 1 if summary.get("error") else 0


def with_measured_latency(sc, args: argparse.Namespace):
    """The scenario with the message fates of the log ``--latency-from`` for latency."""
    import dataclasses

    from tools.log import reader as logread
    from world import fates

    try:
        log = logread.open_log(args.latency_from)
    except logread.LogError as exc:
        raise UsageError(f"--latency-from {exc}") from exc
    ls = log.scenario
    mode = log.meta.get("mode", "?")
    if mode != "realtime":
        # Only a realtime run's commands name the beacons they used (``heard``): read from any
        # other log, every beacon would count as lost and the "replay" be another run.
        raise UsageError(f"--latency-from {args.latency_from}: a {mode} run, whose messages do "
                         "not say which beacons each command used (a realtime run's do); its "
                         "delays are its scenario's latency model: rerun that scenario and seed "
                         "with formation simulate")
    if (ls.ids, ls.steps, ls.dt) != (sc.ids, sc.steps, sc.dt):
        raise UsageError(f"--latency-from {args.latency_from}: its run has agents "
                         f"{list(ls.ids)}, {ls.steps} steps of {ls.dt:g} s; the scenario has "
                         f"{list(sc.ids)}, {sc.steps} of {sc.dt:g} s (give the same scenario "
                         "and duration)")
    table = fates.fates_from_log(log)
    if not table.table:
        raise UsageError(f"--latency-from {args.latency_from}: the log holds no command or "
                         "state to read the fates from")
    if args.latency_mode == "independent":
        table = fates.sampled(table, sc.ids, args.latency_seed)
    elif args.latency_mode == "sampled":
        from world.latency_fit import fit

        model = fit(table, sc.ids, sc.steps, sc.dt, sc.beacon_links()).model
        return dataclasses.replace(sc, latency=dataclasses.replace(
            model, seed=args.latency_seed))
    return dataclasses.replace(sc, latency=table)


def log_writer(path, sc, **kw):
    """An MCAP log writer at ``path``, or a UsageError saying why not."""
    from tools.log.recorder import LogExists, LogWriter

    try:
        return LogWriter(path, sc, **kw)
    except LogExists as exc:
        raise UsageError(f"--record {exc}; add --overwrite to replace it") from exc
    except OSError as exc:
        raise UsageError(f"--record {path}: cannot write: {exc.strerror}") from exc


def write_plots(traj, sc, out: str, option: str) -> list[str]:
    """The paper-style figures into ``out``; their paths."""
    from tools.plots import paper as plots

    try:
        return [str(p) for p in plots.write_figures(traj, sc, out)]
    except OSError as exc:
        raise UsageError(f"{option} {out}: cannot write figures: {exc}") from exc

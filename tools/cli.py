"""The ``formation`` command: one subcommand per job.

Every user mistake (a bad scenario, a bad option value) ends in one line on stderr,
``formation: error: ...``, and exit status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from agent import bounds
from agent.params import METHODS

EXIT_USAGE = 2
EXIT_FAILED = 1
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


class UsageError(Exception):
    """A mistake of the user's; str() is the one line to print."""


class _Parser(argparse.ArgumentParser):
    """argparse, with its errors as one line and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _number_type(parse, ok, what: str):
    """An argparse type: ``parse`` the text (int or float), which must satisfy ``ok``."""

    def check(text: str):
        try:
            x = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not (math.isfinite(x) and ok(x)):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return x

    return check


_positive_float = _number_type(float, lambda x: x > 0, "a number > 0")
_non_negative_float = _number_type(float, lambda x: x >= 0, "a number >= 0")
_agent_id = _number_type(int, lambda x: x >= 0, "an agent id (integer >= 0)")
_rho = _number_type(int, lambda x: x >= 1, "an integer >= 1")
_tcp_port = _number_type(int, lambda x: 0 <= x <= 65535, "a TCP port (0-65535)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="formation", description=(
        "formation-lab: formation control by nested saturations with collision avoidance by "
        "repulsive vector fields, as a reference simulator and as distributed processes."))
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="run a scenario on the reference simulator")
    sim.add_argument("config", help="scenario file (TOML), e.g. configs/paper_two_agents.toml")
    sim.add_argument("--method", choices=METHODS, help="override the scenario's method")
    sim.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE", help="override a scenario key, e.g. "
                     "controller.epsilon=10 (repeatable)")
    sim.add_argument("--plots", metavar="DIR", help="write the paper-style figures (PNG) here")
    sim.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    sim.add_argument("--save", metavar="PATH.npz",
                     help="write the whole trajectory (bit-exact arrays) to this file")
    sim.add_argument("--record", metavar="PATH.mcap",
                     help="write an MCAP log with the channels of a distributed run")
    sim.add_argument("--overwrite", action="store_true",
                     help="replace an existing log at the --record path")

    def add_scenario_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("config", help="scenario file (TOML)")
        p.add_argument("--method", choices=METHODS, help="override the scenario's method")
        p.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="KEY=VALUE", help="override a scenario key (repeatable)")
        p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                       help="lockstep (deterministic, default) or realtime (one step per dt "
                       "of wall-clock time)")
        p.add_argument("--save", metavar="PATH.npz",
                       help="write the whole trajectory (bit-exact arrays) to this file")
        p.add_argument("--start-timeout", type=_positive_float, default=60.0, metavar="S",
                       help="how long to wait for every agent to be ready (default 60 s)")

    def add_zenoh_args(p: argparse.ArgumentParser, *, listen_default: bool) -> None:
        p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="Zenoh endpoint to connect to, e.g. tcp/192.0.2.1:7447" + (
                           "" if listen_default else f" (default {DEFAULT_ENDPOINT})"))
        if listen_default:
            p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                           help=f"Zenoh endpoint to listen on (default {DEFAULT_ENDPOINT})")
        p.add_argument("--zenoh-config", metavar="FILE",
                       help="Zenoh configuration file (JSON5); endpoints given as options "
                       "override its own")

    lau = sub.add_parser("launch", help="run a scenario as a world process and one process "
                         "per agent over Zenoh")
    add_scenario_args(lau)
    lau.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    lau.add_argument("--listen", metavar="ENDPOINT",
                     help="where the world listens, e.g. tcp/127.0.0.1:7447 for formation view "
                     "to connect to (default: a free port on 127.0.0.1)")
    rec = lau.add_mutually_exclusive_group()
    rec.add_argument("--record", metavar="PATH.mcap",
                     help="where to write the MCAP log (default runs/<scenario>-<time>.mcap)")
    rec.add_argument("--no-record", action="store_true", help="do not record the run")
    lau.add_argument("--overwrite", action="store_true",
                     help="replace an existing log at the --record path")

    wor = sub.add_parser("world", help="run the world process of a distributed run")
    add_scenario_args(wor)
    wor.add_argument("--run", default=None, help="run id (default: the scenario's name); "
                     "agents join with the same --run")
    add_zenoh_args(wor, listen_default=True)
    wor.add_argument("--events", action="store_true",
                     help="print progress and the summary as JSON lines (for the launcher)")
    wor.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    wor.add_argument("--expect-recorder", action="store_true",
                     help="also wait for a recorder (formation record) before starting")

    rcd = sub.add_parser("record", help="record a run to an MCAP file (formation launch "
                         "starts one for you)")
    rcd.add_argument("--run", required=True, help="the run id to record")
    rcd.add_argument("--out", required=True, metavar="PATH.mcap", help="the log to write")
    rcd.add_argument("--overwrite", action="store_true", help="replace an existing log")
    rcd.add_argument("--scenario-file", metavar="FILE",
                     help="scenario file to attach to the log")
    add_zenoh_args(rcd, listen_default=False)
    rcd.add_argument("--wait", type=_positive_float, default=30.0, metavar="S",
                     help="how long to wait for the world to answer (default 30 s)")

    rep = sub.add_parser("report", help="metrics and figures of a run from its MCAP log alone")
    rep.add_argument("log", help="an MCAP log written by formation launch or simulate --record")
    rep.add_argument("--out", metavar="DIR", help="write the paper-style figures here")
    rep.add_argument("--json", action="store_true", help="print the summary as one JSON object")

    age = sub.add_parser("agent", help="run one agent process of a distributed run")
    age.add_argument("--run", required=True, help="the run id the world was started with")
    age.add_argument("--id", type=_agent_id, required=True, help="this agent's id")
    add_zenoh_args(age, listen_default=False)
    age.add_argument("--wait", type=_positive_float, default=30.0, metavar="S",
                     help="how long to wait for the world to answer (default 30 s)")

    swp = sub.add_parser("sweep", help="run a grid of scenarios (over keys, methods and "
                         "seeds) into one CSV, with plots")
    swp.add_argument("config", help="scenario file (TOML)")
    swp.add_argument("--vary", action="append", default=[], metavar="KEY=START:STOP:STEP",
                     help="a scenario key and its values, START to STOP inclusive, e.g. "
                     "latency.peer.delay=0:0.3:0.02 (repeatable: every combination is run)")
    swp.add_argument("--methods", default="rvf,rpa", help="comma-separated methods "
                     "(default rvf,rpa)")
    swp.add_argument("--seeds", type=_rho, default=1, metavar="N",
                     help="latency seeds 0..N-1 for each point (default 1)")
    swp.add_argument("--jobs", type=_rho, default=1, metavar="J", help="runs in parallel")
    swp.add_argument("--distributed", action="store_true",
                     help="run every point as a real lockstep launch instead of simulating it")
    swp.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE", help="override a scenario key for every point")
    swp.add_argument("--out", required=True, metavar="DIR", help="where results.csv and the "
                     "plots go")

    rpl = sub.add_parser("replay", help="publish a run's logged messages on Zenoh again, at "
                         "their recorded pace")
    rpl.add_argument("log", help="an MCAP log written by formation launch or simulate --record")
    rpl.add_argument("--speed", type=_positive_float, default=1.0, metavar="X",
                     help="seconds of sim time per second of wall-clock time (default 1)")
    rpl.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    rpl_where = rpl.add_mutually_exclusive_group()
    rpl_where.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                           help="listen as a Zenoh peer, as a world does, for consumers to "
                           f"connect to (default {DEFAULT_ENDPOINT})")
    rpl_where.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                           help="join a Zenoh router or peer as a client instead")
    rpl.add_argument("--zenoh-config", metavar="FILE",
                     help="Zenoh configuration file (JSON5); endpoints given as options "
                     "override its own")
    rpl.add_argument("--wait-subscriber", action="store_true",
                     help="start publishing once a subscriber matches (gives up after 30 s)")

    viw = sub.add_parser("view", help="show a live run (or a replay) in Foxglove: a Foxglove "
                         "WebSocket server on 127.0.0.1")
    viw.add_argument("--port", type=_tcp_port, default=8765,
                     help="WebSocket port on 127.0.0.1 (default 8765; 0 picks a free one)")
    viw.add_argument("--run", default=None,
                     help="the run to show (default: the first one heard, then the next)")
    add_zenoh_args(viw, listen_default=False)
    viw.add_argument("--wait", type=_positive_float, default=10.0, metavar="S",
                     help="how long to wait for a run's scenario (params) answer (default 10 s)")

    lay = sub.add_parser("layout", help="write the Foxglove layout of a run (from its log) or "
                         "of a scenario")
    lay.add_argument("source", help="an MCAP log, or a scenario file (TOML)")
    lay.add_argument("--set", dest="overrides", action="append", default=[],
                     metavar="KEY=VALUE", help="override a scenario key (scenario only)")
    lay.add_argument("--out", metavar="PATH.json", help="where to write it (default: stdout)")

    bnd = sub.add_parser("bound", help="the epsilon bounds of Theorems 2 and 3")
    bnd.add_argument("--D", type=_positive_float, required=True, help="sensing distance")
    bnd.add_argument("--d", type=_positive_float, required=True, help="safety distance")
    bnd.add_argument("--M1", type=_positive_float, required=True)
    bnd.add_argument("--M2", type=_positive_float, required=True)
    bnd.add_argument("--alpha", type=_non_negative_float, default=0.0,
                     help="M1bar = M1 + alpha (default 0)")
    bnd.add_argument("--rho", type=_rho, help="agents at risk of collision with one agent; "
                     "all rho from 1 to n-1 when omitted")
    bnd.add_argument("--n", type=_rho, default=10,
                     help="number of agents for the table of rho (default 10)")
    bnd.add_argument("--json", action="store_true")
    return parser


# --------------------------------------------------------------------------------------------


def cmd_simulate(args: argparse.Namespace) -> int:
    from world import metrics, simulator

    sc = _load(args)
    _warn(sc)
    writer = _log_writer(args.record, sc, run=sc.name, mode="simulate",
                         scenario_file=args.config, overwrite=args.overwrite) \
        if args.record else None
    try:
        traj = simulator.simulate(sc, progress=_progress_bar("simulating"),
                                  tap=writer.wire if writer else None, run=sc.name)
    finally:
        if writer is not None:
            log_stats = writer.close()
    summary = metrics.summarize(traj, sc)
    if writer is not None:
        summary["log"] = {**log_stats, **_layout_beside(args.record)}
    if args.save:
        traj.save(args.save)
    if args.plots:
        from tools import plots

        try:
            written = plots.write_figures(traj, sc, args.plots)
        except OSError as exc:
            raise UsageError(f"--plots {args.plots}: cannot write figures: {exc}") from None
        summary["plots"] = [str(p) for p in written]
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0


def format_summary(s: dict[str, Any]) -> str:
    """The readable summary of a run."""
    lines = [f"{s['scenario']}: method {s['method']}, {s['agents']} agents, {s['steps']} steps "
             f"of {s['dt']:g} s ({s['duration']:g} s), epsilon {s['epsilon']:.4g}"]
    if s["min_distance"] is not None:
        a, b = s["min_distance_pair"]
        lines.append(f"  min distance      {s['min_distance']:.4f} m, agents {a}-{b} at "
                     f"t = {s['min_distance_time']:.2f} s")
    if s["collisions"]:
        lines.append(f"  collisions        {len(s['collisions'])} pair(s) came within d: "
                     + ", ".join(f"{c['pair'][0]}-{c['pair'][1]} at {c['first_time']:.2f} s "
                                 f"(min {c['min_distance']:.3f} m)" for c in s["collisions"]))
    else:
        lines.append("  collisions        none (every pair stayed farther than d)")
    if s["converged"]:
        conv = f"converged (< {s['convergence_tol']:g} m) at t = {s['convergence_time']:.2f} s"
    else:
        conv = f"not converged (tolerance {s['convergence_tol']:g} m)"
    lines.append(f"  formation error   {s['final_formation_error']:.3g} m at the end; {conv}")
    lines.append(f"  shape error       {s['shape_error']:.3g} m from the formation the c_ji "
                 "describe")
    ux, uy = s["max_abs_u_xy"]
    lines.append(f"  max |u|           {s['max_abs_u']:.4f} (x {ux:.4f}, y {uy:.4f}); "
                 f"max ||u|| {s['max_norm_u']:.4f}; a_max bound active "
                 f"{s['amax_active_time']:.2f} s")
    lines.append(f"  max speed         {s['max_speed']:.4f} m/s")
    lines.append(f"  on/off switches   {s['rvf_switches']} (delta_ij, each agent's view); "
                 f"{s['rvf_jumps']} jumps of the switch; input total variation "
                 f"{s['u_total_variation']:.1f} m/s^2")
    if s.get("messages_lost") and any(s["messages_lost"].values()):
        lines.append("  messages lost     " + ", ".join(
            f"{k} {v}" for k, v in s["messages_lost"].items()) + " (emulated loss)")
    if "mode" in s:
        lines.append(f"  run               {s['run']}, {s['mode']}, {s['wall_time']:.1f} s of "
                     f"wall-clock time ({s['duration'] / max(s['wall_time'], 1e-9):.2f}x real "
                     "time)")
    rt = s.get("realtime")
    if rt:
        lines.append(f"  deadlines         {rt['missed_deadline']} agent-steps missed their "
                     f"deadline, {rt['late_commands']} late commands, {rt['overruns']} "
                     "overruns of the world's own clock")
        for a, k in rt["dead_agents"].items():
            lines.append(f"  dead agent        agent {a} left at step {k}; integrated with zero "
                         "input from then on")
    if s.get("malformed_messages"):
        lines.append(f"  malformed         {s['malformed_messages']} messages ignored")
    if s.get("log") and s["log"].get("path"):
        extra = (f" ({s['log']['messages']} messages, {s['log']['bytes']} bytes)"
                 if "messages" in s["log"] else "")
        lines.append(f"  log               {s['log']['path']}{extra}")
        if s["log"].get("layout"):
            lines.append(f"  layout            {s['log']['layout']} (Foxglove: Import from file)")
    if s.get("plots"):
        lines.append(f"  figures           {len(s['plots'])} written to "
                     f"{_common_dir(s['plots'])}")
    for w in s["warnings"]:
        lines.append(f"  warning: {w}")
    if "audit" in s:
        lines.append(f"  guarantee audit   {s['audit']['verdict']}")
        for b in s["audit"]["broken"]:
            lines.append(f"    - {b['assumption']}: {b['detail']}")
    return "\n".join(lines)


def _common_dir(paths: Sequence[str]) -> str:
    import os.path

    return os.path.dirname(paths[0]) if paths else ""


def _progress_bar(label: str):
    """A progress callback that draws on stderr when it is a terminal, and otherwise nothing."""
    if not sys.stderr.isatty():
        return None
    state = {"last": -1}

    def show(done: int, total: int) -> None:
        pct = 100 * done // max(total, 1)
        if pct != state["last"]:
            state["last"] = pct
            end = "\n" if done >= total else ""
            print(f"\r{label}: {pct:3d}% ({done}/{total} steps)", end=end, file=sys.stderr,
                  flush=True)

    return show


def cmd_bound(args: argparse.Namespace) -> int:
    if args.d >= args.D:
        raise UsageError(f"--d {args.d:g}: the safety distance must be below D = {args.D:g}")
    t2 = bounds.theorem2(args.D, args.d, args.M1, args.M2, args.alpha)
    rhos = [args.rho] if args.rho else list(range(1, args.n))
    rows = [(r, bounds.theorem3(args.D, args.d, args.M1, args.M2, r, args.alpha)) for r in rhos]
    if args.json:
        print(json.dumps({"theorem2": t2, "theorem3": {str(r): b for r, b in rows},
                          "M1bar": args.M1 + args.alpha}))
        return 0
    print(f"D = {args.D:g}, d = {args.d:g}, M1 = {args.M1:g}, M2 = {args.M2:g}, "
          f"alpha = {args.alpha:g} (M1bar = {args.M1 + args.alpha:g})")
    print(f"Theorem 2 (two agents):  epsilon > {t2:.4f}")
    print("Theorem 3 (rho agents within D of one agent):")
    for r, b in rows:
        print(f"  rho = {r:2d}:  epsilon > {b:.4f}")
    return 0


def _load(args: argparse.Namespace):
    from world import scenario

    try:
        sc = scenario.load(args.config, args.overrides, method=args.method)
    except scenario.ScenarioError as exc:
        raise UsageError(str(exc)) from None
    return sc


def _warn(sc) -> None:
    for w in sc.warnings:
        print(f"formation: warning: {sc.path}: {w}", file=sys.stderr)


def _terminate_on_sigterm() -> None:
    """SIGTERM unwinds like Ctrl-C, so every ``finally`` closes its Zenoh session."""
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def _zenoh_config(args: argparse.Namespace, mode: str, *, listen: Sequence[str] = ()):
    from agent.bus import BusError, make_config

    try:
        return make_config(mode, listen=listen, connect=args.connect,
                           config_file=args.zenoh_config)
    except BusError as exc:
        raise UsageError(str(exc)) from None


def _log_writer(path, sc, **kw):
    from tools.recorder import LogExists, LogWriter

    try:
        return LogWriter(path, sc, **kw)
    except LogExists as exc:
        raise UsageError(f"--record {exc}; add --overwrite to replace it") from None
    except OSError as exc:
        raise UsageError(f"--record {path}: cannot write: {exc.strerror}") from None


def _layout_beside(log) -> dict[str, str]:
    """The Foxglove layout of a recorded run, written beside its log (tools/layout.py)."""
    from tools import layout

    try:
        return {"layout": str(layout.write_beside(log))}
    except layout.LayoutError as exc:
        print(f"formation: warning: no layout written: {exc}", file=sys.stderr)
        return {}


def _check_run(run: str | None) -> None:
    from agent.protocol import ProtocolError, check_run

    if run is not None:
        try:
            check_run(run)
        except ProtocolError as exc:
            raise UsageError(f"--run: {exc}") from None


def _client_setup(args: argparse.Namespace):
    """The Zenoh configuration of a process that connects (agent, recorder, viewer): to the
    default endpoint unless told otherwise. SIGTERM then unwinds like Ctrl-C."""
    if not args.connect and not args.zenoh_config:
        args.connect = [DEFAULT_ENDPOINT]
    conf = _zenoh_config(args, "client")
    _terminate_on_sigterm()
    return conf


def _listener_setup(args: argparse.Namespace):
    """The configuration of a process others connect to (world, replay) and where it
    listens."""
    listen = args.listen or ([] if args.zenoh_config else [DEFAULT_ENDPOINT])
    conf = _zenoh_config(args, "peer", listen=listen)
    _terminate_on_sigterm()
    where = ", ".join(listen) or f"the endpoints of {args.zenoh_config}"
    return conf, where


def cmd_launch(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tools.launch import LaunchFailed, launch
    from tools.recorder import default_log_path

    sc = _load(args)  # a bad scenario is reported before any process starts
    _warn(sc)
    record = None
    if not args.no_record:
        record = Path(args.record) if args.record else default_log_path(sc.name)
        if record.exists() and not args.overwrite:
            raise UsageError(f"--record {record}: a log is already there; choose another path "
                             "or add --overwrite")
    try:
        summary = launch(args.config, ids=sc.ids, name=sc.name, overrides=args.overrides,
                         method=args.method, mode=args.mode, save=args.save,
                         start_timeout=args.start_timeout,
                         record=str(record) if record else None, overwrite=args.overwrite,
                         listen=args.listen)
    except LaunchFailed as exc:
        print(f"formation: error: the run failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if record is not None and summary.get("log"):
        summary["log"].update(_layout_beside(record))
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0


def cmd_world(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from world.node import run_world

    sc = _load(args)
    _warn(sc)
    run = args.run or sc.name
    _check_run(run)
    conf, where = _listener_setup(args)
    if not args.events:
        print(f"world: run '{run}', {sc.n} agents, mode {args.mode}, listening on "
              f"{where}; start each agent with: formation agent --run {run} --id ID "
              "--connect ENDPOINT",
              file=sys.stderr)
    try:
        rc, summary = run_world(sc, run, conf, mode=args.mode, events=args.events,
                                start_timeout=args.start_timeout, save=args.save,
                                expect_recorder=args.expect_recorder)
    except BusError as exc:
        print(f"world: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if summary is not None and not args.events:
        print(json.dumps(summary) if args.json else format_summary(summary))
    return rc


def cmd_agent(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from agent.node import AgentError, run_agent

    _check_run(args.run)
    conf = _client_setup(args)
    try:
        return run_agent(args.run, args.id, conf, wait=args.wait)
    except (AgentError, BusError) as exc:
        print(f"agent {args.id}: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_FAILED


def cmd_record(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from tools.record_node import RecorderError, main_line, run_recorder
    from tools.recorder import LogExists

    _check_run(args.run)
    conf = _client_setup(args)
    try:
        stats = run_recorder(args.run, conf, args.out, scenario_file=args.scenario_file,
                             overwrite=args.overwrite, wait=args.wait)
    except LogExists as exc:
        raise UsageError(f"--out {exc}; add --overwrite to replace it") from None
    except (RecorderError, BusError) as exc:
        print(f"recorder: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_FAILED
    main_line(stats)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tools import sweep as sw
    from tools.sweep_plots import write_sweep_figures
    from world import scenario

    if not args.vary:
        raise UsageError("sweep: give at least one --vary KEY=START:STOP:STEP")
    try:
        varies = [sw.parse_vary(v) for v in args.vary]
    except sw.SweepError as exc:
        raise UsageError(str(exc)) from None
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        if m not in METHODS:
            raise UsageError(f"--methods {args.methods}: unknown method {m!r}; choose from "
                             + ", ".join(METHODS))
    # every key must be one a scenario has: check on the first and last values
    for v in varies:
        for x in (v.values[0], v.values[-1]):
            try:
                sc = scenario.load(args.config, [*args.overrides, f"{v.key}={x!r}"])
            except scenario.ScenarioError as exc:
                raise UsageError(f"--vary {v.key}: {exc}") from None
    _warn(sc)
    total = len(sw.grid(varies, methods, args.seeds))
    print(f"sweep: {total} runs ({' x '.join(str(len(v.values)) for v in varies)} values x "
          f"{len(methods)} methods x {args.seeds} seeds) on "
          f"{'real lockstep launches' if args.distributed else 'the reference simulator'}, "
          f"{args.jobs} at a time, into {args.out}", file=sys.stderr)
    try:
        result = sw.sweep(args.config, varies, methods=methods, seeds=args.seeds,
                          jobs=args.jobs, distributed=args.distributed, out=Path(args.out),
                          base_overrides=args.overrides, progress=_sweep_progress())
    except sw.SweepError as exc:
        raise UsageError(str(exc)) from None
    figures = write_sweep_figures(Path(result["results"]), Path(args.out),
                                  [v.key for v in varies], sc.control.d)
    print(f"sweep: {result['ran']} runs done, {result['skipped']} already in "
          f"{result['results']}, {len(result['failed'])} failed; {len(figures)} figures in "
          f"{args.out}", file=sys.stderr)
    for f in result["failed"]:
        print(f"sweep: failed: {f}", file=sys.stderr)
    return 1 if result["failed"] else 0


def _sweep_progress():
    tty = sys.stderr.isatty()
    state = {"last": 0.0}

    def show(done: int, total: int, elapsed: float) -> None:
        eta = elapsed / done * (total - done) if done else 0.0
        width = 30
        bar = "#" * (width * done // max(total, 1))
        text = (f"[{bar:<{width}}] {done}/{total} runs, {elapsed:.0f} s elapsed, about "
                f"{eta:.0f} s left")
        if tty:
            print("\r" + text, end="\n" if done == total else "", file=sys.stderr, flush=True)
        elif done == total or elapsed - state["last"] >= 10.0:
            state["last"] = elapsed
            print(text, file=sys.stderr, flush=True)

    return show


def cmd_report(args: argparse.Namespace) -> int:
    from tools import logread
    from world import metrics

    try:
        log = logread.open_log(args.log)
        traj = logread.trajectory(log)
    except logread.LogError as exc:
        raise UsageError(str(exc)) from None
    summary = metrics.summarize(traj, log.scenario)
    summary["log"] = {"path": str(log.path), "mode": log.meta.get("mode"),
                      "run": log.meta.get("run"), "software_version":
                      log.meta.get("software_version")}
    if args.out:
        from tools import plots

        try:
            summary["plots"] = [str(p) for p in plots.write_figures(traj, log.scenario,
                                                                    args.out)]
        except OSError as exc:
            raise UsageError(f"--out {args.out}: cannot write figures: {exc}") from None
    print(json.dumps(summary) if args.json else format_summary(summary))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from tools import logread
    from tools.replay import ReplayError, run_replay

    if args.connect:
        conf = _client_setup(args)
        where = "connected to " + ", ".join(args.connect)
    else:
        conf, where = _listener_setup(args)
        where = "listening on " + where
    try:
        stats = run_replay(args.log, conf, speed=args.speed, loop=args.loop,
                           wait_subscriber=args.wait_subscriber, where=where)
    except logread.LogError as exc:
        raise UsageError(str(exc)) from None
    except (ReplayError, BusError) as exc:
        print(f"replay: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_FAILED
    print(f"replay: published {stats['messages']} messages on {stats['keys']} keys of run "
          f"'{stats['run']}'", file=sys.stderr)
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from agent.bus import BusError
    from tools.view import ViewError, run_view

    _check_run(args.run)
    conf = _client_setup(args)
    try:
        run_view(conf, port=args.port, run=args.run, wait=args.wait,
                 where=", ".join(args.connect) or str(args.zenoh_config))
    except ViewError as exc:
        raise UsageError(str(exc)) from None
    except BusError as exc:
        print(f"view: error: {exc}", file=sys.stderr, flush=True)
        return EXIT_FAILED
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the way a viewer ends
        print("view: stopped", file=sys.stderr)
    return 0


def cmd_layout(args: argparse.Namespace) -> int:
    from tools import layout

    try:
        text = layout.command(args.source, args.overrides, args.out)
    except layout.LayoutError as exc:
        raise UsageError(str(exc)) from None
    print(text, end="")
    return 0


COMMANDS = {"simulate": cmd_simulate, "bound": cmd_bound, "launch": cmd_launch,
            "world": cmd_world, "agent": cmd_agent, "record": cmd_record, "report": cmd_report,
            "sweep": cmd_sweep, "replay": cmd_replay, "view": cmd_view, "layout": cmd_layout}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except UsageError as exc:
        print(f"formation: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("formation: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""``formation sweep``: a grid of runs over scenario keys, methods and seeds, into one CSV."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agent.options import UsageError, at_least_one, check_output
from agent.params import METHODS
from world.options import warn

HELP = "run a grid of scenarios (over keys, methods and seeds) into one CSV, with plots"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="scenario file (TOML)")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=START:STOP:STEP",
                   help="a scenario key and its values, START to STOP inclusive, e.g. "
                   "latency.peer.delay=0:0.3:0.02 (repeatable: every combination is run)")
    p.add_argument("--methods", default="rvf,rpa", help="comma-separated methods "
                   "(default rvf,rpa)")
    p.add_argument("--seeds", type=at_least_one, default=1, metavar="N",
                   help="latency seeds 0..N-1 for each point (default 1)")
    p.add_argument("--jobs", type=at_least_one, default=1, metavar="J",
                   help="local worker processes, each running one chunk of runs at a time "
                   "(with --distributed: launches at a time)")
    p.add_argument("--engine", choices=("auto", "batch", "reference"), default="auto",
                   help="auto (default): the batched engine (world/batch/, many runs of one "
                   "shape stepped as arrays) when it can run the grid, else the reference "
                   "simulator, with a line saying why; batch: the batched engine or exit 2")
    p.add_argument("--max-batch", type=at_least_one, default=None, metavar="B",
                   help="the most runs one chunk of the batched engine steps at once "
                   "(default 250; memory grows with it)")
    p.add_argument("--cluster", metavar="ADDRESS", default=None,
                   help="send the chunks to the Dask scheduler at ADDRESS, e.g. "
                   "tcp://127.0.0.1:8786, instead of --jobs local processes (needs the "
                   "cluster extra: pip install -e '.[cluster]')")
    p.add_argument("--distributed", action="store_true",
                   help="run every point as a real launch instead of simulating it")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="with --distributed: the launches' mode (realtime: run them one at a "
                   "time, --jobs 1, or they load each other)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a scenario key for every point")
    p.add_argument("--out", required=True, metavar="DIR", help="where results.csv and the "
                   "plots go")


def run(args: argparse.Namespace) -> int:
    from tools.sweep.grid import SweepError

    varies, methods = _check_grid(args)
    check_output("--out", args.out, directory=True)  # before any run: not a traceback after
    if args.cluster is not None and args.distributed:
        raise UsageError("--cluster runs simulated chunks; --distributed runs real launches "
                         "here: drop one of them")
    sc = _check_keys(args, varies)
    warn(sc)
    try:
        client = _connect(args.cluster) if args.cluster is not None else None
        try:
            return _sweep(args, varies, methods, sc, client)
        finally:
            if client is not None:
                client.close()
    except SweepError as exc:
        raise UsageError(str(exc)) from exc


def _connect(address: str):
    from tools.sweep.cluster import connect

    return connect(address)


def _sweep(args: argparse.Namespace, varies, methods, sc, client) -> int:
    from tools.progress import bar
    from tools.sweep import grid, plan
    from tools.sweep.plots import write_sweep_figures
    from tools.sweep.run import in_grid_order, sweep

    pl = plan.plan(args.config, varies, methods=methods, seeds=args.seeds, out=Path(args.out),
                 base_overrides=args.overrides, distributed=args.distributed, mode=args.mode)
    engine, note = plan.choose_engine(args.engine, pl, args.distributed)
    if note is not None and args.engine == "auto" and pl.points:
        print(note, file=sys.stderr)
    total = len(grid.grid(varies, methods, args.seeds))
    on = {"launch": f"real {args.mode} launches", "batch": "the batched engine",
          "reference": "the reference simulator"}[engine]
    where = f"the Dask cluster at {args.cluster}" if client is not None else \
        f"{args.jobs} worker process{'es' if args.jobs > 1 else ''}"
    print(f"sweep: {total} runs ({' x '.join(str(len(v.values)) for v in varies)} values x "
          f"{len(methods)} methods x {args.seeds} seeds) on {on}, on {where}, into "
          f"{args.out}", file=sys.stderr)
    with bar(len(pl.points), "sweep", "run") as b:  # the runs left, known from the start
        def progress(done: int, todo: int, elapsed: float) -> None:
            b.total = todo
            b.update(done - b.n)

        result = sweep(pl, engine=engine, jobs=args.jobs, progress=progress,
                       mode=args.mode, cluster=client, max_batch=args.max_batch)
    in_grid_order(pl, [p.key() for p in grid.grid(varies, methods, args.seeds)])
    figures = write_sweep_figures(Path(result["results"]), Path(args.out),
                                  [v.key for v in varies], sc.control.d, _eps_marks(sc))
    print(f"sweep: {result['ran']} runs done, {result['skipped']} already in "
          f"{result['results']}, {result['failed_runs']} failed; {len(figures)} figures in "
          f"{args.out}", file=sys.stderr)
    for f in result["failed"]:
        print(f"sweep: failed: {f}", file=sys.stderr)
    return 1 if result["failed"] else 0


def _eps_marks(sc) -> list[tuple[float, str]]:
    """Theorem 3's epsilon bound for rho = 1 to 4 agents in the sensing area, for an epsilon
    axis of the heat maps (rho = 1 is Theorem 2's bound)."""
    from agent import bounds

    p = sc.control
    return [(bounds.theorem3(p.D, p.d, p.M1, p.M2, rho, p.alpha),
             f"Theorem 3, rho = {rho}" + (" (Theorem 2)" if rho == 1 else ""))
            for rho in range(1, 5)]


def _check_grid(args: argparse.Namespace):
    from tools.sweep import grid

    if not args.vary:
        raise UsageError("sweep: give at least one --vary KEY=START:STOP:STEP")
    try:
        varies = [grid.parse_vary(v) for v in args.vary]
    except grid.SweepError as exc:
        raise UsageError(str(exc)) from exc
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        if m not in METHODS:
            raise UsageError(f"--methods {args.methods}: unknown method {m!r}; choose from "
                             + ", ".join(METHODS))
    n = grid.grid_size(varies, methods, args.seeds)
    if n > grid.MAX_POINTS:  # before the scenario is read or a point built
        raise UsageError(f"sweep: the grid has {n:.3g} points (runs); at most "
                         f"{grid.MAX_POINTS}: fewer --vary values, methods or --seeds")
    return varies, methods


def _check_keys(args: argparse.Namespace, varies):
    """Every varied key must be one a scenario has: checked on its first and last values."""
    from tools.launch.load import check
    from tools.sweep.grid import LAUNCH_KEYS, LAUNCH_PREFIX
    from world import scenario

    sc = None
    for v in varies:
        if v.key.startswith(LAUNCH_PREFIX):
            if v.key not in LAUNCH_KEYS:
                raise UsageError(f"--vary {v.key}: the launch options a sweep can vary are "
                                 + ", ".join(LAUNCH_KEYS))
            if not args.distributed:
                raise UsageError(f"--vary {v.key}: a launch option: add --distributed")
            for x in (v.values[0], v.values[-1]):
                if (why := check(x)) is not None:
                    raise UsageError(f"--vary {v.key}: {why}")
            continue
        for x in (v.values[0], v.values[-1]):
            try:
                sc = scenario.load(args.config, [*args.overrides, f"{v.key}={x!r}"])
            except scenario.ScenarioError as exc:
                raise UsageError(f"--vary {v.key}: {exc}") from exc
    if sc is None:  # only launch options vary
        try:
            sc = scenario.load(args.config, args.overrides)
        except scenario.ScenarioError as exc:
            raise UsageError(str(exc)) from exc
    return sc

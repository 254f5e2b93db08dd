"""``formation conformance -- CMD ARGS...``: an agent program against the conformance scenes
(docs/spec/README.md)."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from agent.options import UsageError

HELP = ("run an agent program (one process per agent id: {id} {run} {connect} {credentials} "
        "are substituted) through the conformance scenes; exit 0 only when every scene is "
        "bit-identical to the reference")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", action="append", default=[], metavar="NAME",
                   help="run only this scene (repeatable; default: every scene)")
    p.add_argument("--list", action="store_true", help="list the scenes and exit")
    p.add_argument("--keep", metavar="DIR",
                   help="keep each scene's files (scenario, trajectory, log, stderr) in DIR")
    p.add_argument("command", nargs=argparse.REMAINDER,
                   help="-- then the agent's command line, e.g. -- formation agent --run {run} "
                   "--id {id} --connect {connect} --credentials {credentials}")


def run(args: argparse.Namespace) -> int:
    from tools.conformance.kit import PLACEHOLDERS, all_scenes, run_kit

    scenes = all_scenes()
    if args.list:
        for s in scenes:
            print(f"{s.name:<20} {s.mode:<9}{' closed' if s.closed else '':<8} {s.what}")
        return 0
    known = {s.name for s in scenes}
    unknown = [n for n in args.scene if n not in known]
    if unknown:
        raise UsageError(f"--scene {unknown[0]}: no such scene; the scenes are "
                         f"{', '.join(sorted(known))}")
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        raise UsageError("no agent command: give it after --, e.g. formation conformance -- "
                         "formation agent --run {run} --id {id} --connect {connect} "
                         "--credentials {credentials}")
    if not any(p in arg for arg in command for p in ("{id}",)):
        raise UsageError(f"the agent command has no {{id}}: every process would be the same "
                         f"agent (placeholders: {' '.join(PLACEHOLDERS)})")
    if shutil.which(command[0]) is None and not Path(command[0]).is_file():
        raise UsageError(f"{command[0]}: no such program")
    keep = None
    if args.keep:
        keep = Path(args.keep)
        try:
            keep.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"--keep {args.keep}: cannot make it: {exc.strerror}") from None
    return run_kit(command, args.scene, keep)

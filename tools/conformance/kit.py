"""``formation conformance``: a world for each scene, the agent program under test as one
process per agent id, and the run's trajectory against the reference simulator's.

The kit owns every process it starts (each in a session of its own, stopped by pid with
SIGTERM and then SIGKILL) and the temporary directory of each scene (scenario file,
credentials, the world's saved trajectory, the recorder's log). A lockstep scene's reference
is ``formation simulate`` of the same scenario; a realtime scene's is the same scenario
replayed through the run's own message fates, read from its log (``world/fates.py``): a
realtime agent is conforming when what it sent is what the law gives for what it says it used.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import tomli_w

from agent.protocol import run_id_for
from agent.zenoh_bus import free_port, loopback
from tools.conformance.compare import first_difference
from tools.conformance.scenes import Scene, scenes
from tools.launch.children import pump_lines, signal_child

PLACEHOLDERS = ("{id}", "{run}", "{connect}", "{credentials}")
SCENE_TIMEOUT = 60.0  # [s] of wall time for one scene, start-up included
STOP_GRACE = 3.0  # [s] between SIGTERM and SIGKILL
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@dataclass
class Outcome:
    scene: Scene
    ok: bool
    line: str  # "identical (N steps)" or where it differs, or why the run failed
    seconds: float
    joined: bool  # some agent of the command became ready


def paper_ten() -> dict:
    return tomllib.loads((CONFIGS / "paper_ten_agents.toml").read_text())


def all_scenes() -> list[Scene]:
    return scenes(paper_ten())


def substitute(template: Sequence[str], **values: str) -> list[str]:
    out = []
    for arg in template:
        for key, value in values.items():
            arg = arg.replace("{" + key + "}", value)
        out.append(arg)
    return out


class _Procs:
    """The processes of one scene, stopped by pid however the scene ends."""

    def __init__(self, tmp: Path) -> None:
        self.tmp, self.procs = tmp, []
        self.ready = 0  # the most agents the world reported ready

    def start(self, name: str, args: list[str], stdout=None) -> subprocess.Popen:
        err = open(self.tmp / f"{name}.stderr", "wb")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        try:
            proc = subprocess.Popen(args, stdout=stdout, stderr=err, stdin=subprocess.DEVNULL,
                                    start_new_session=True, env=env)
        finally:
            err.close()
        self.procs.append((name, proc))
        return proc

    def tail(self, name: str) -> str:
        try:
            lines = (self.tmp / f"{name}.stderr").read_text(errors="replace").strip()
        except OSError:
            return ""
        return lines.splitlines()[-1] if lines else ""

    def dead_agent(self) -> str | None:
        for name, proc in self.procs:
            if name.startswith("agent") and proc.poll() not in (None, 0):
                tail = self.tail(name)
                return f"{name} exited with status {proc.returncode}" + \
                    (f": {tail}" if tail else "")
        return None

    def stop(self) -> None:
        for _, proc in self.procs:
            if proc.poll() is None:
                signal_child(proc, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE
        for _, proc in self.procs:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                signal_child(proc, signal.SIGKILL)
                proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()




def run_scene(scene: Scene, command: Sequence[str], keep: Path | None = None) -> Outcome:
    start = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix=f"formation-conformance-{scene.name}-"))
    procs = _Procs(tmp)
    try:
        ok, line = _run(scene, command, tmp, procs)
    finally:
        procs.stop()
        if keep is not None:
            shutil.copytree(tmp, keep / scene.name, dirs_exist_ok=True)
        shutil.rmtree(tmp, ignore_errors=True)
    return Outcome(scene, ok, line, time.monotonic() - start, procs.ready > 0)


@dataclass
class _World:
    proc: subprocess.Popen
    sc: object  # the scene's Scenario
    config: Path
    run: str
    endpoint: str
    secret: str  # the credentials directory ("" for an open scene)

    @property
    def zenoh(self) -> list[str]:
        return ["--credentials", self.secret] if self.secret else []


def _start_world(scene: Scene, tmp: Path, procs: _Procs) -> _World:
    from world.scenario import load

    config = tmp / "scene.toml"
    config.write_text(tomli_w.dumps(scene.data))
    sc = load(config)
    run = f"{run_id_for(scene.name)}-{os.urandom(3).hex()}"
    endpoint = loopback(free_port())
    secret = ""
    if scene.closed:
        from tools.launch.security import for_scenario

        secret = str(tmp / "credentials")
        for_scenario(sc, run, secret, endpoint, listeners=("recorder",))
    w = _World(None, sc, config, run, endpoint, secret)  # type: ignore[arg-type]
    w.proc = procs.start("world", [
        sys.executable, "-m", "world", str(config), "--run", run, "--listen", endpoint,
        "--mode", scene.mode, "--events", "--save", str(tmp / "run.npz"), "--start-timeout",
        str(SCENE_TIMEOUT), *w.zenoh, *(["--expect-recorder"] if scene.mode == "realtime"
                                         else [])], stdout=subprocess.PIPE)
    return w


def _run(scene: Scene, command: Sequence[str], tmp: Path, procs: _Procs) -> tuple[bool, str]:
    w = _start_world(scene, tmp, procs)
    world, sc, record = w.proc, w.sc, scene.mode == "realtime"
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=pump_lines, args=(world.stdout, lines), daemon=True).start()

    def agents() -> None:
        for a in sc.ids:
            args = substitute(command, id=str(a), run=w.run, connect=w.endpoint,
                              credentials=w.secret)
            procs.start(f"agent-{a}", args)

    deadline = time.monotonic() + SCENE_TIMEOUT
    recorder = None
    while True:
        try:
            line = lines.get(timeout=0.1)
        except queue.Empty:
            line = ""
        if line is None:
            world.wait()
            break
        event = _event(line)
        if event == "agents":
            procs.ready = max(procs.ready, json.loads(line)["ready"])
        elif event == "listening":
            if record:
                recorder = procs.start("recorder", [
                    sys.executable, "-m", "tools", "record", "--run", w.run, "--connect",
                    w.endpoint, "--out", str(tmp / "run.mcap"), "--scenario-file",
                    str(w.config), *w.zenoh], stdout=subprocess.PIPE)
            else:
                agents()
        elif event == "recorder_ready":
            agents()
        dead = procs.dead_agent()
        if dead is not None and scene.mode == "lockstep":
            return False, dead
        if time.monotonic() > deadline:
            return False, f"the run did not end within {SCENE_TIMEOUT:g} s"
    if world.returncode != 0:
        return False, procs.dead_agent() or f"the world failed: {procs.tail('world')}"
    if recorder is not None:
        try:
            recorder.wait(timeout=30.0)
        except subprocess.TimeoutExpired:
            return False, "the recorder did not finish the log"
    return _compare(scene, sc, tmp)


def _event(line: str) -> str | None:
    try:
        return json.loads(line).get("event")
    except ValueError:
        return None


def _compare(scene: Scene, sc, tmp: Path) -> tuple[bool, str]:
    from world.simulator import simulate
    from world.trajectory import Trajectory

    got = Trajectory.load(str(tmp / "run.npz"))
    ref_spec = sc
    if scene.mode == "realtime":
        from tools.log.reader import open_log
        from world.fates import fates_from_log

        fates = fates_from_log(open_log(tmp / "run.mcap"))
        early = _used_early(sc, fates.table)
        if early is not None:
            return False, early
        ref_spec = replace(sc, latency=fates)
    want = simulate(ref_spec)
    diff = first_difference(want, got, scene.arrays)
    if diff is None:
        return True, f"identical ({sc.steps} steps)"
    return False, diff


def _used_early(sc, used: dict[tuple[str, int, int, int], int]) -> str | None:
    """Realtime: the first message an agent used before the latency model delivers it (or
    that the model loses): its fates are not the model's."""
    for (channel, src, dst, step), at in sorted(used.items(), key=lambda x: (x[1], x[0])):
        if channel == "actuate":
            continue  # the world's side
        due = sc.latency.delivery(channel, src, dst, step, sc.dt)
        if due is None or due > at:
            what = "lost" if due is None else f"delivered at step {due}"
            sender = "the world" if src < 0 else f"agent {src}"
            return (f"differs at step {at}, array {channel}, agent {dst}: the message "
                    f"{sender} sent at step {step}: expected {what} (the latency model), "
                    f"received: used at step {at}")
    return None


def run_kit(command: Sequence[str], names: Sequence[str] = (), keep: Path | None = None,
            show: Callable[[str], None] = print) -> int:
    """Every scene (or those named) with ``command``; 0 when every one is identical."""
    chosen = [s for s in all_scenes() if not names or s.name in names]
    width = max(len(s.name) for s in chosen)
    show(f"{'scene':<{width}}  {'mode':<16}  result")
    failed = 0
    for scene in chosen:
        out = run_scene(scene, command, keep)
        failed += not out.ok
        mode = scene.mode + (", closed" if scene.closed else "")
        show(f"{scene.name:<{width}}  {mode:<16}  {out.line}  [{out.seconds:.1f} s]")
        if not out.ok and not out.joined:
            show(f"no agent of the command became ready in scene {scene.name}: the other "
                 "scenes are skipped (is the command right? --keep DIR keeps their stderr)")
            return 1
    show(f"{len(chosen) - failed} of {len(chosen)} scenes identical")
    return 0 if failed == 0 else 1

"""``formation launch``: the world and one process per agent, supervised.

The launcher owns its children. Each is started in a session of its own (so a Ctrl-C on the
terminal reaches the launcher only), with the launcher's pid in its environment: a child asks
the kernel for SIGTERM if the launcher dies, even by SIGKILL (agent/lifeline.py). The launcher
stops its children by pid when the run ends, when the user interrupts it (Ctrl-C or SIGTERM),
or when one of them dies; a signal that lands while a child is being started waits until the
child is registered, so none is orphaned. Its temporary directory goes with it.

By default the run is closed (tools/launch/security.py): the launcher makes per-run credentials in
its private temporary directory, the world requires them and enforces an access-control
policy, and every child gets only its own. ``insecure`` opens the run as before.

It needs no Zenoh session itself: the world reports progress and its summary as JSON lines on
its stdout.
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
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from agent.errors import FormationError
from agent.lifeline import DIR_ENV as LAUNCH_DIR_ENV
from agent.lifeline import ENV as PARENT_ENV
from agent.lifeline import signals_deferred, unwind_on_signals
from agent.options import id_ranges
from agent.protocol import run_id_for
from agent.zenoh_bus import free_port, loopback
from tools.launch.children import pump_lines, signal_child
from tools.launch.hosts import partition, process_name

STOP_GRACE = 3.0  # [s] between SIGTERM and SIGKILL
EXIT_LOG_FAILED = 3  # the run completed, but its log did not


class LaunchFailed(FormationError, RuntimeError):
    """The run did not complete; str() says which process and why."""


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    stderr_path: Path
    agents: tuple[int, ...] = ()  # the agents it runs (a host runs several)

    def tail(self, lines: int = 8) -> str:
        try:
            text = self.stderr_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.strip().splitlines()[-lines:])

    def describe_exit(self) -> str:
        rc = self.proc.returncode
        if rc is not None and rc < 0:
            try:
                how = f"was killed by {signal.Signals(-rc).name}"
            except ValueError:
                how = f"was killed by signal {-rc}"
        else:
            how = f"exited with status {rc}"
        tail = self.tail()
        return f"{self.name} (pid {self.proc.pid}) {how}" + (
            f"; its stderr ends with:\n{_indent(tail)}" if tail else "")


def _indent(text: str) -> str:
    return "\n".join("    " + line for line in text.splitlines())


@dataclass
class Launch:
    config: str
    overrides: Sequence[str] = ()
    method: str | None = None
    mode: str = "lockstep"
    save: str | None = None
    progress: bool = True
    start_timeout: float = 60.0
    record: str | None = None
    overwrite: bool = False
    listen: str | None = None  # the world's endpoint; None: a free port on 127.0.0.1
    insecure: bool = False  # an open run, as before credentials
    credentials: str | None = None  # credentials made by formation credentials
    load: float = 0.0  # CPUs of busy work while the run goes (tools/launch/load.py)
    per_process: int = 1  # agents per process (tools/launch/hosts.py)
    run: str = ""
    children: list[Child] = field(default_factory=list)
    tmpdir: Path | None = None
    secret: str | None = None  # the directory of the run's credentials
    janitor: subprocess.Popen | None = None  # it removes tmpdir when we end (janitor.py)

    def _spawn(self, name: str, args: list[str], stdout=None,
               agents: tuple[int, ...] = ()) -> Child:
        assert self.tmpdir is not None
        err_path = self.tmpdir / f"{name.replace(' ', '-')}.stderr"
        env = {**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid()),
               LAUNCH_DIR_ENV: str(self.tmpdir)}
        with signals_deferred():  # a Ctrl-C now waits until the child is registered
            with open(err_path, "wb") as err:
                proc = subprocess.Popen([sys.executable, *args], stdout=stdout, stderr=err,
                                        stdin=subprocess.DEVNULL, start_new_session=True,
                                        env=env)
            child = Child(name, proc, err_path, agents)
            self.children.append(child)
        return child

    def prepare(self, sc) -> str:
        """The run's id, its temporary directory, its credentials; the world's endpoint."""
        self.tmpdir = self._make_tmpdir()
        if self.credentials:
            from tools.launch.security import check_hosts, run_info

            info = run_info(self.credentials)
            self.run, self.secret = info["run"], self.credentials
            check_hosts(self.credentials, partition(sc.ids, self.per_process))
            return self.listen or info["endpoint"]
        self.run = f"{run_id_for(sc.name)}-{os.urandom(4).hex()}"
        endpoint = self.listen or loopback(free_port())
        if not self.insecure:
            from tools.launch.security import for_scenario

            self.secret = str(self.tmpdir / "credentials")
            for_scenario(sc, self.run, self.secret, endpoint, listeners=("recorder",),
                         hosts=partition(sc.ids, self.per_process))
        return endpoint

    def _zenoh(self) -> list[str]:
        return ["--credentials", self.secret] if self.secret else []

    def start_world(self, endpoint: str) -> Child:
        world_args = ["-m", "world", self.config, "--run", self.run, "--listen", endpoint,
                      "--mode", self.mode, "--events",
                      "--start-timeout", str(self.start_timeout), *self._zenoh()]
        for o in self.overrides:
            world_args += ["--set", o]
        if self.method:
            world_args += ["--method", self.method]
        if self.save:
            world_args += ["--save", self.save]
        if self.record:
            world_args += ["--expect-recorder"]
        return self._spawn("world", world_args, stdout=subprocess.PIPE)

    def start_recorder(self, endpoint: str) -> Child | None:
        if not self.record:
            return None
        args = ["-m", "tools", "record", "--run", self.run, "--connect", endpoint, "--out",
                self.record, "--scenario-file", self.config, "--wait", str(self.start_timeout),
                *self._zenoh()]
        if self.overwrite:
            args.append("--overwrite")
        return self._spawn("recorder", args, stdout=subprocess.PIPE)

    def start_load(self) -> None:
        from tools.launch.load import shares

        for k, share in enumerate(shares(self.load)):
            self._spawn(f"load {k}", ["-m", "tools.launch.load", repr(share)])

    def stop_load(self) -> None:
        for c in self.children:
            if c.name.startswith("load ") and c.proc.poll() is None:
                signal_child(c.proc, signal.SIGKILL)  # it holds nothing: no need to ask nicely
                c.proc.wait()

    def start_agents(self, ids: Sequence[int], endpoint: str) -> None:
        for group in partition(ids, self.per_process):
            self._spawn(process_name(group),
                        ["-m", "agent", "--run", self.run, "--id", id_ranges(group),
                         "--connect", endpoint, "--wait", str(self.start_timeout),
                         *self._zenoh()], agents=tuple(group))

    def stop_all(self) -> None:
        """SIGTERM every child still running, by pid; SIGKILL those that do not exit.

        The recorder goes last, so that it can write down what the others sent until the end.
        """
        last = [c for c in self.children if c.name == "recorder"]
        first = [c for c in self.children if c.name != "recorder"]
        for group in (first, last):
            for c in group:
                if c.proc.poll() is None:
                    signal_child(c.proc, signal.SIGTERM)
            deadline = time.monotonic() + STOP_GRACE
            for c in group:
                try:
                    c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    signal_child(c.proc, signal.SIGKILL)
                    c.proc.wait()
        for c in self.children:
            if c.proc.stdout is not None:
                c.proc.stdout.close()

    def _make_tmpdir(self) -> Path:
        """The run's temporary directory (0700), made by a janitor process that removes it
        when this process ends, however it ends (tools/launch/janitor.py); made here only
        if the janitor could not start."""
        with signals_deferred():  # a Ctrl-C now waits until the janitor is ours to close
            try:
                self.janitor = subprocess.Popen(
                    [sys.executable, "-m", "tools.launch.janitor"], stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True)
            except OSError:
                self.janitor = None
        line = self.janitor.stdout.readline().decode().strip() if self.janitor else ""
        if self.janitor is not None:
            self.janitor.stdout.close()
        if line and Path(line).is_dir():
            return Path(line)
        return Path(tempfile.mkdtemp(prefix="formation-launch-"))

    def close(self) -> None:
        with signals_deferred():  # a second Ctrl-C does not leave children behind
            self.stop_all()
            if self.tmpdir is not None:
                shutil.rmtree(self.tmpdir, ignore_errors=True)
            if self.janitor is not None:  # its stdin's end: it removes what is left, exits
                self.janitor.stdin.close()
                try:
                    self.janitor.wait(timeout=STOP_GRACE)
                except subprocess.TimeoutExpired:
                    signal_child(self.janitor, signal.SIGKILL)
                    self.janitor.wait()


def _dead_agents(children: Sequence[Child]) -> list[Child]:
    """The agents that ended with an error, the cause first: one killed by a signal before
    those that then exited because the world ended the run without it (they can be gone
    before the launcher looks)."""
    dead = [c for c in children if c.agents and c.proc.poll() not in (None, 0)]
    return sorted(dead, key=lambda c: c.proc.returncode >= 0)




def launch(config: str, *, sc, overrides: Sequence[str] = (), method: str | None = None,
           mode: str = "lockstep", save: str | None = None, show_progress: bool = True,
           start_timeout: float = 60.0, record: str | None = None, overwrite: bool = False,
           listen: str | None = None, insecure: bool = False,
           credentials: str | None = None, load: float = 0.0,
           agents_per_process: int = 1) -> dict:
    """Run scenario ``sc`` (loaded from ``config``) as a world and N agent processes (one
    more with the recorder), or N / K hosts of K agents with ``agents_per_process`` K;
    return the summary. LaunchFailed names what failed; on any end, ``save`` gets what the
    world holds of the trajectory."""
    job = Launch(config, overrides, method, mode, save, show_progress, start_timeout,
                 record, overwrite, listen, insecure, credentials, load, agents_per_process)
    unwind_on_signals()  # SIGTERM as Ctrl-C
    sup = _Supervisor(job, sc.ids, _Progress(enabled=show_progress))
    try:
        return sup.run(sc)
    finally:
        sup.progress.clear()
        job.close()


class _Supervisor:
    """Follows the world's JSON lines, starts the others when the world is ready for them,
    and watches every child."""

    def __init__(self, job: Launch, ids: Sequence[int], progress: _Progress) -> None:
        self.job, self.ids, self.progress = job, ids, progress
        self.recorder: Child | None = None
        self.recorder_failed: str | None = None
        self.summary: dict | None = None
        self.reported_dead: set[int] = set()
        self.loaded = False
        self.said_behind = False  # the warning that a realtime run is not keeping real time

    def run(self, sc) -> dict:
        self.endpoint = self.job.prepare(sc)
        world = self.job.start_world(self.endpoint)
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=pump_lines, args=(world.proc.stdout, lines), daemon=True).start()
        while True:
            try:
                line = lines.get(timeout=0.1)
            except queue.Empty:
                line = ""
            if line is None:  # the world closed its stdout: it is exiting
                world.proc.wait()
                break
            if line:
                self.on_line(line)
            self.check_children()
        self.progress.clear()
        return self.finish(world)

    def on_line(self, line: str) -> None:
        try:
            ev = json.loads(line)
        except ValueError:
            return
        kind = ev.get("event")
        if kind == "progress":
            self.progress.show(ev)
            if self.job.mode == "realtime" and not self.said_behind:
                self.check_real_time(ev)
        elif kind == "agents":
            self.progress.agents(ev["ready"], ev["of"])
            if ev["ready"] == ev["of"] and self.job.load and not self.loaded:
                self.loaded = True  # the run starts now: so does the load
                self.job.start_load()
        elif kind == "listening":
            # only now: they connect to the world; agents after the recorder is ready, so
            # that the log holds everything, their hellos included
            self.recorder = self.job.start_recorder(self.endpoint)
            if self.recorder is None:
                self.job.start_agents(self.ids, self.endpoint)
        elif kind == "recorder_ready" and self.recorder is not None:
            self.job.start_agents(self.ids, self.endpoint)
        elif kind == "done":
            self.summary = ev["summary"]
            self.job.stop_load()  # the run is over: so is the load
        elif kind == "error":
            self.progress.clear()

    def check_real_time(self, ev: dict) -> None:
        """Say once, on stderr whether or not it is a terminal, that the run cannot keep
        real time (after 2 s of it, or at its end; world/summary.py says when)."""
        from world.summary import behind_real_time

        if ev["t"] / max(ev["rtf"], 1e-9) < BEHIND_AFTER and ev["step"] < ev["steps"]:
            return
        line = behind_real_time(ev["rtf"], ev["t"], ev.get("overruns"), ev["step"])
        if line is not None:
            self.said_behind = True
            self.progress.clear()
            print(f"formation: warning: {line}", file=sys.stderr, flush=True)

    def check_children(self) -> None:
        """A dead agent ends a lockstep run; in realtime it is reported once and the run goes
        on. A recorder that dies is reported and the run goes on without its log."""
        rec = self.recorder
        if rec is not None and self.recorder_failed is None and rec.proc.poll() not in (None, 0):
            self.progress.clear()
            self.recorder_failed = rec.describe_exit()
            print(f"formation: warning: {self.recorder_failed}; the run goes on, its log holds "
                  "what the recorder wrote (formation report and recover read it)",
                  file=sys.stderr)
        for c in _dead_agents(self.job.children):
            if self.job.mode == "lockstep":
                self.progress.clear()
                raise LaunchFailed(c.describe_exit())
            if c.agents[0] not in self.reported_dead:
                self.reported_dead.add(c.agents[0])
                self.progress.clear()
                them = "it" if len(c.agents) == 1 else "each of its agents"
                print(f"formation: warning: {c.describe_exit()}; the world integrates {them} "
                      "with zero input from now on", file=sys.stderr)

    def finish(self, world: Child) -> dict:
        children = self.job.children
        if world.proc.returncode != 0 or self.summary is None:
            # an agent's death is the usual cause: name it rather than the world
            dead = _dead_agents(children)
            raise LaunchFailed((dead[0] if dead else world).describe_exit())
        # The agents exit on the world's "done"; give them a moment before stopping them.
        deadline = time.monotonic() + 5.0
        for c in children:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        summary = self.summary
        if self.recorder is not None:
            summary["log"] = self._log()
        summary["processes"] = {"world": world.proc.pid,
                                "agents": {str(a): c.proc.pid for c in children
                                           for a in c.agents}}
        summary["security"] = ("open (--insecure): anyone who reaches the endpoint can take "
                               "part" if self.job.insecure else
                               "closed: authenticated sessions, per-agent access control"
                             + ("; a host: its agents' keys" if self.job.per_process > 1 else ""))
        if self.job.load:
            summary["load"] = self.job.load
        return summary

    def _log(self) -> dict:
        if self.recorder_failed is None:
            try:
                return _recorder_result(self.recorder, self.job.record)
            except LaunchFailed as exc:
                self.recorder_failed = str(exc)
        return {"path": self.job.record, "error": self.recorder_failed}


BEHIND_AFTER = 2.0  # [s] of wall-clock time before a realtime run's pace is judged
RECORDER_STALL = 15.0  # [s] without its log growing, after which the recorder is given up


def _recorder_result(recorder: Child, log: str | None) -> dict:
    """The recorder's closing line (it prints one JSON object when its file is complete).
    It may still be writing what it fell behind by (a realtime run on a loaded machine): it
    is waited for as long as its log grows."""
    size, since = -1, time.monotonic()
    while True:
        try:
            out, _ = recorder.proc.communicate(timeout=1.0)
            break
        except subprocess.TimeoutExpired:
            now = _file_size(log)
            if now != size:
                size, since = now, time.monotonic()
            elif time.monotonic() - since > RECORDER_STALL:
                raise LaunchFailed(f"the recorder wrote nothing to its log for "
                                   f"{RECORDER_STALL:g} s and did not finish it") from None
    for line in reversed((out or b"").decode(errors="replace").splitlines()):
        try:
            ev = json.loads(line)
        except ValueError:
            continue
        if ev.get("event") == "recorded":
            ev.pop("event")
            return ev
    raise LaunchFailed(recorder.describe_exit())


def _file_size(path: str | None) -> int:
    try:
        return os.stat(path).st_size if path else -1
    except OSError:
        return -1


class _Progress:
    """The run's progress on stderr (a tqdm bar over sim steps, with the real-time factor and
    the closest approach so far), when stderr is a terminal."""

    def __init__(self, enabled: bool) -> None:
        from tools.progress import Lines

        self.enabled = enabled
        self.lines = Lines(every=5.0)  # [s] of sim time, when stderr is no terminal
        self.bar = None
        self.starting = None  # the bar of agents coming up, before the run

    def agents(self, ready: int, of: int) -> None:
        """x of N agents ready (they come up before the first step)."""
        if not self.enabled:
            return
        if self.starting is None:
            from tools.progress import bar

            self.starting = bar(of, "agents up", "agent")
        self.starting.update(ready - self.starting.n)

    def show(self, ev: dict) -> None:
        if not self.enabled:
            return
        if self.starting is not None:
            self.starting.close()
            self.starting = None
        if self.bar is None:
            from tools.progress import bar

            self.bar = bar(ev["steps"], "run", "step")
        dmin = ev.get("min_distance")
        post = {"rtf": f"{ev['rtf']:.2f}x",
                "min distance": "-" if dmin is None else f"{dmin:.3f} m"}
        if "missed_deadline" in ev:
            post["missed deadlines"] = ev["missed_deadline"]
        if ev.get("late_agents"):
            post["late agents"] = ev["late_agents"]
        self.bar.set_postfix(post, refresh=False)
        self.bar.update(ev["step"] - self.bar.n)
        if self.lines.due(ev["t"]):  # a pipe or a log: a plain line now and then
            self.lines.say(f"step {ev['step']} of {ev['steps']} (t = {ev['t']:g} s), "
                           + ", ".join(f"{k} {v}" for k, v in post.items()))

    def clear(self) -> None:
        for b in (self.starting, self.bar):
            if b is not None:
                b.close()
        self.starting = self.bar = None

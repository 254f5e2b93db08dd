"""The world process's loop: serves the run's spec, steps the world, keeps the record.

It is a thin loop around ``world.step.WorldStep`` that talks to a ``Bus``. It answers agents'
params queries, waits until every agent the scenario names has declared itself ready, and
then runs the clock:

- lockstep: step k+1 starts only when every agent's command of step k is in. Deterministic:
  the trajectory equals the reference simulator's bit for bit.
- realtime: a step every dt of wall-clock time, with the newest command that has arrived;
  commands that miss their step's deadline and steps the world itself started late are
  counted. An agent that leaves is integrated with zero input from then on.

The actuate channel's emulated latency is applied on reception, as in the simulator.
"""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from agent import protocol
from agent.bus import Bus, Event
from agent.delays import DelayBook, by_channel, now_ns
from agent.delivery import Contiguous
from agent.errors import FormationError
from agent.lifeline import signals_deferred
from agent.protocol import (
    CommandMsg,
    Keys,
    ProtocolError,
    Report,
    Sense,
    Status,
    Window,
    world_state,
)
from agent.protocol.reports import ERROR_TEXT
from agent.protocol.window import Rejections
from world import metrics
from world.delay_summary import channel_stats, summarize_delays
from world.scenario import Scenario
from world.step import AppliedTerms, StateNotFinite, WorldStep
from world.summary import real_time_factor
from world.trajectory import Trajectory


class RunFailed(FormationError, RuntimeError):
    """The run cannot complete (an agent left a lockstep run, nobody came, ...)."""


@dataclass(frozen=True)
class WorldTiming:
    start_timeout: float = 60.0  # [s] for every agent (and the recorder) to be ready
    step_timeout: float = 10.0  # [s] lockstep: for every command of a step
    progress_period: float = 0.5  # [s] of wall-clock time between progress reports
    leave_timeout: float = 5.0  # [s] after "done", for the agents to close their sessions


@dataclass
class RealtimeStats:
    missed_deadline: int = 0  # agent-steps whose command was not in by the step's end
    late_commands: int = 0  # commands that arrived after their step had been integrated
    overruns: int = 0  # steps the world began more than one dt late
    dead_agents: dict[int, int] = field(default_factory=dict)  # id -> step it left


class WorldNode:
    def __init__(self, bus: Bus, keys: Keys, sc: Scenario, mode: str,
                 report: Callable[[dict], None], expect_recorder: bool = False,
                 timing: WorldTiming = WorldTiming(), clock: str = "monotonic") -> None:
        self.bus, self.keys, self.sc, self.mode = bus, keys, sc, mode
        self.report, self.expect_recorder, self.timing = report, expect_recorder, timing
        self.ids = sc.ids
        self.index = {a: k for k, a in enumerate(self.ids)}
        self.ready: set[int] = set()
        self.recorder_ready = False
        self.alive: set[int] = set()
        self.gone: set[int] = set()  # agents whose liveliness token disappeared
        self.window = Window.of(sc, keys.run)  # what a message of this run may say
        self.rejected = Rejections()  # what did not, by key and reason
        self.current_step = 0
        self.traj = Trajectory.empty(self.ids, sc.steps, sc.dt)
        self.act = WorldStep(sc, self.traj)
        self.applied = AppliedTerms(self.traj)  # realtime: the record of what was applied
        self.arrived = [Contiguous() for _ in self.ids]
        self.latest: list[CommandMsg | None] = [None] * sc.n
        self.rt = RealtimeStats()
        self.commands_received = 0
        self.reports: dict[int, Report] = {}
        self.clock = clock
        self.delays = DelayBook(clock)  # the real delays of the commands (agent/delays.py)
        self.senses_sent = 0
        self.idle: list[int] = []  # realtime: indices of the agents that left

    def declare(self) -> None:
        k, bus = self.keys, self.bus
        bus.serve(k.params, protocol.encode_params(
            self.sc.run_spec(), self.sc.resolved,
            {"mode": self.mode, "host": socket.gethostname(),
             # the run's clock in logs and live views: wall-clock start, whole seconds,
             # + sim time
             "time_origin_ns": int(time.time()) * 1_000_000_000, "clock": self.clock}))
        self.cmd_ch = bus.channel(k.cmd("*"))
        bus.watch(k.agent_ready("*"), "ready")
        bus.watch(k.agent_alive("*"), "alive")
        bus.watch(k.recorder_ready, "recorder")
        bus.listen(k.report("*"), "report")
        self.sense_pub = {a: bus.publisher(k.sense(a), express=True) for a in self.ids}
        self.status_pub = bus.publisher(k.status)
        self.state_pub = bus.publisher(k.state)  # for listeners: no agent subscribes to it
        bus.token(k.world_alive)

    @property
    def malformed(self) -> int:
        return self.rejected.total

    def publish_status(self, state: str, step: int, info: dict[str, Any]) -> None:
        # a value not known (None) is left out: the logs' JSON Schemas have no null type
        info = {k: v for k, v in info.items() if v is not None}
        if len(info.get("error", "")) > ERROR_TEXT:  # what the receivers accept of it
            info["error"] = info["error"][:ERROR_TEXT - 3] + "..."
        self.status_pub.put(Status(state, step, info).encode())

    # --- what arrives ---------------------------------------------------------------------

    def poll(self, timeout: float) -> None:
        """Handle what arrives within ``timeout`` seconds (at least what is there now)."""
        got = (self.bus.recv(self.cmd_ch, timeout) if timeout > 0
               else self.bus.try_recv(self.cmd_ch))
        for event in self.bus.events():
            self.on_event(event)
        while got is not None:
            self.on_command(*got)
            got = self.bus.try_recv(self.cmd_ch)

    def on_event(self, event: Event) -> None:
        if event.tag == "recorder":
            if event.data and not self.recorder_ready:
                self.report({"event": "recorder_ready"})
            self.recorder_ready = bool(event.data)
            return
        if event.tag == "report":
            try:
                report = self.window.receive(event.key, event.data)
            except ProtocolError as exc:
                self._malformed(event.key, "report", exc)
                return
            assert isinstance(report, Report)
            a = report.agent
            if report.final or a not in self.reports or not self.reports[a].final:
                self.reports[a] = report
            return
        a = self._agent(event.key)
        if a is None:
            return
        if event.tag == "ready":
            before = len(self.ready)
            (self.ready.add if event.data else self.ready.discard)(a)
            if len(self.ready) != before:
                self.report({"event": "agents", "ready": len(self.ready), "of": self.sc.n})
        elif event.tag == "alive":
            if event.data:
                self.alive.add(a)
            else:
                self.alive.discard(a)
                self.gone.add(a)

    def on_command(self, key: str, data: bytes) -> None:
        if self.delays.closed:
            return  # the run is over (a realtime agent's last commands): nothing to apply
        try:
            msg = self.window.receive(key, data)
            if not isinstance(msg, CommandMsg):
                raise ProtocolError(f"a {msg.NAME} on the command channel", "key")
        except ProtocolError as exc:
            self._malformed(key, "command", exc)
            return
        self.commands_received += 1
        self.delays.arrived("actuate", msg.agent, msg.sent_ns, late=msg.step < self.current_step)
        i = self.index[msg.agent]
        if self.mode == "lockstep":  # what it waits for; realtime agents skip steps, and
            self.arrived[i].add(msg.step)  # the gaps would pile up in a long run
        if msg.step < self.current_step:
            self.rt.late_commands += 1
        if self.latest[i] is None or msg.step > self.latest[i].step:
            self.latest[i] = msg
        if self.mode == "realtime":  # recorded once applied (the log can say which it was)
            self.applied.keep(i, msg.step, (msg.gamma, msg.beta, msg.amax, msg.active))
        elif msg.step == self.current_step:
            self._record(i, self.current_step, msg)
        self.act.command(msg.agent, msg.step, msg.u)

    def _malformed(self, key: str, what: str, exc: ProtocolError) -> None:
        if self.rejected.add(key, exc.reason) <= 5:
            print(f"world: ignored a malformed {what} on {_shown(key)} ({exc.reason}: "
                  f"{_shown(str(exc), 200)})", file=sys.stderr)

    def _record(self, i: int, k: int, msg: CommandMsg) -> None:
        self.traj.record_command(k, i, msg.gamma, msg.beta, msg.amax, msg.active)

    def _agent(self, key: str) -> int | None:
        try:
            a = protocol.agent_of(key)
        except ProtocolError:
            return None
        return a if a in self.index else None

    # --- before and after the run -----------------------------------------------------------

    def wait_for_agents(self) -> None:
        timeout = self.timing.start_timeout
        deadline = time.monotonic() + timeout
        expected = set(self.ids)
        while not (expected <= self.ready and (self.recorder_ready or not self.expect_recorder)):
            left = deadline - time.monotonic()
            if left <= 0:
                missing = sorted(expected - self.ready)
                who = [f"agents {', '.join(map(str, missing))}"] if missing else []
                if self.expect_recorder and not self.recorder_ready:
                    who.append("the recorder")
                raise RunFailed(f"{' and '.join(who)} of run '{self.keys.run}' did not become "
                                f"ready within {timeout:g} s")
            self.poll(min(left, 0.1))
        self.gone.clear()

    def wait_for_agents_to_leave(self) -> None:
        """After "done": take the agents' reports and let them close their sessions before
        ours goes away."""
        deadline = time.monotonic() + self.timing.leave_timeout
        while (self.alive or self.recorder_ready or len(self.finals()) < self.sc.n) \
                and time.monotonic() < deadline:
            self.poll(0.05)

    def finals(self) -> dict[int, Report]:
        """The agents' last reports (sent when their part was over)."""
        return {a: r for a, r in self.reports.items() if r.final}

    def deliveries(self) -> dict[str, Any] | None:
        """Messages physically delivered to their receivers, counted where they were received
        (the agents' reports, the world's own count of commands); None without every report.
        In lockstep, per step: N senses + one beacon per edge heard + N commands."""
        finals = self.finals()
        if len(finals) < self.sc.n:
            return None
        senses = sum(r.senses for r in finals.values())
        beacons = sum(n for r in finals.values() for _, n in r.beacons)
        total = senses + beacons + self.commands_received
        return {"sense": senses, "beacon": beacons, "command": self.commands_received,
                "per_step": total / max(self.sc.steps, 1),
                "beacons_by_receiver": {str(a): {str(j): n for j, n in r.beacons}
                                        for a, r in sorted(finals.items())}}

    def delay_summary(self) -> dict[str, Any]:
        return summarize_delays(self.sc, self.delays, self.finals(), self.senses_sent)

    # --- the run --------------------------------------------------------------------------

    def run(self) -> Trajectory:
        """Serve, wait for the agents, run every step; the trajectory, or RunFailed."""
        self.declare()
        self.report({"event": "listening"})
        listening = time.monotonic()
        self.wait_for_agents()
        self.t_wall0 = time.monotonic()
        self.start_up = self.t_wall0 - listening  # until every agent (and recorder) was ready
        self.next_report = self.t_wall0
        self.dmin: float | None = None  # min distance so far, for progress reports
        self.reported = 0  # states up to this index are in dmin
        zl, vl = self.act.z.tolist(), self.act.v.tolist()
        self._send_senses(0, zl, vl)
        for k in range(self.sc.steps):
            zl, vl = self._step(k, zl, vl)
        steps = self.sc.steps
        zero = [[0.0, 0.0]] * self.sc.n
        self.state_pub.put(world_state(steps, steps * self.sc.dt, self.ids, zl, vl, zero,
                                       self._held()).encode())
        self._final_stats()
        return self.traj

    def _step(self, k: int, zl: list, vl: list) -> tuple[list, list]:
        """Wait for step k's commands by the mode's clock, integrate, publish; the new state
        as lists."""
        self.current_step = k
        dt = self.sc.dt
        if self.mode == "lockstep":
            self._wait_lockstep(k)
        else:
            if time.monotonic() > self.t_wall0 + (k + 1) * dt:
                self.rt.overruns += 1
            self._wait_until(self.t_wall0 + (k + 1) * dt)
            self.idle = self._realtime_bookkeeping(k)
        try:
            self.act.advance(k, self.idle)
        except StateNotFinite as exc:
            raise RunFailed(str(exc)) from exc
        if self.mode == "realtime":
            self.applied.record(k, self.act.held_stamp, self.idle)
        z_next, v_next = self.act.z.tolist(), self.act.v.tolist()
        if k + 1 < self.sc.steps:
            # First what the agents wait for; the bookkeeping below happens meanwhile.
            self._send_senses(k + 1, z_next, v_next)
        self.state_pub.put(world_state(k, k * dt, self.ids, zl, vl, self.traj.u[k].tolist(),
                                       self._held()).encode())
        self._progress(k)
        return z_next, v_next

    def _send_senses(self, k: int, zl: list, vl: list) -> None:
        t = k * self.sc.dt
        readings = self.act.readings(k, zl)
        for i, a in enumerate(self.ids):
            self.sense_pub[a].put(Sense(a, k, t, now_ns(self.clock), tuple(zl[i]),
                                        tuple(vl[i]), readings[i]).encode())
        self.senses_sent += len(self.ids)

    def _held(self) -> list[int]:
        """The stamp of the command each agent gets, -2 for those given zero input."""
        held = list(self.act.held_stamp)
        for i in self.idle:
            held[i] = -2
        return held

    def _wait_lockstep(self, k: int) -> None:
        timeout = self.timing.step_timeout
        deadline = time.monotonic() + timeout
        while True:
            if self.gone:
                a = min(self.gone)
                raise RunFailed(f"agent {a} left the run at step {k} (its liveliness token "
                                "disappeared); a lockstep run cannot go on without it")
            missing = [a for i, a in enumerate(self.ids) if self.arrived[i].upto < k]
            if not missing:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                raise RunFailed(f"no command for step {k} from agents "
                                f"{', '.join(map(str, missing))} within {timeout:g} s")
            self.poll(min(left, 0.5))

    def _wait_until(self, until: float) -> None:
        # At least what is there now: a world behind its clock must still take the
        # commands that came, or it steps on ever older ones and never catches up.
        self.poll(max(until - time.monotonic(), 0.0))
        while (left := until - time.monotonic()) > 0:
            self.poll(left)

    def _realtime_bookkeeping(self, k: int) -> list[int]:
        """Realtime, at the end of step k's wait: deadlines missed, the agents that left;
        returns the indices of those (zero input)."""
        for a in self.gone:
            self.rt.dead_agents.setdefault(a, k)
        for i, a in enumerate(self.ids):
            # agents skip stale steps in realtime: look at the newest, not at contiguity
            newest = self.latest[i]
            if (newest is None or newest.step < k) and a not in self.rt.dead_agents:
                self.rt.missed_deadline += 1
        return [self.index[a] for a in self.rt.dead_agents]

    def _progress(self, k: int) -> None:
        now = time.monotonic()
        steps = self.sc.steps
        if now < self.next_report and k + 1 != steps:
            return
        dist = metrics.pairwise_distances(self.traj.z[self.reported: k + 2])
        self.reported = k + 2
        if dist.size:
            low = float(dist.min())
            self.dmin = low if self.dmin is None else min(self.dmin, low)
        info: dict[str, Any] = {"step": k + 1, "steps": steps, "t": (k + 1) * self.sc.dt,
                                "rtf": (k + 1) * self.sc.dt / max(now - self.t_wall0, 1e-9)}
        if self.dmin is not None:
            info["min_distance"] = self.dmin
        if self.mode == "realtime":
            info["missed_deadline"] = self.rt.missed_deadline
            info["overruns"] = self.rt.overruns  # the world's own clock: is it keeping up?
            # late: no command for the last 10 steps (a paused or slow agent), gone or not
            info["late_agents"] = sum(1 for m in self.latest if m is None or m.step < k - 10)
            info["delays"] = [{"channel": ch, "from": -1, **channel_stats(v)}
                              for ch, v in by_channel(self.delays.to_json()).items()]
        self.report({"event": "progress", **info})
        self.publish_status("running", k + 1, info)
        self.next_report = now + self.timing.progress_period

    def save_partial(self, path: str) -> None:
        """What the world holds of a run that ended early: the states up to the step it was
        at, and the inputs before it."""
        k = self.current_step
        try:
            with signals_deferred():  # a second signal (the launcher's end) waits for it
                self.traj.truncated(k).save(path)
            print(f"world: the trajectory up to step {k} of {self.sc.steps} is in {path}",
                  file=sys.stderr, flush=True)
        except OSError as exc:
            print(f"world: cannot save the trajectory to {path}: {exc.strerror}",
                  file=sys.stderr, flush=True)

    def _final_stats(self) -> None:
        sc = self.sc
        self.traj.stats = {"lost": sc.lost_counts(),
                           "wall_time": time.monotonic() - self.t_wall0,
                           "start_up": self.start_up,
                           "malformed_messages": self.malformed}
        if self.malformed:
            self.traj.stats["malformed_by_key"] = self.rejected.per_key()
            self.traj.stats["malformed_by_reason"] = self.rejected.reasons()
        if self.mode == "realtime":
            rt = self.rt
            self.traj.stats["realtime"] = {
                "missed_deadline": rt.missed_deadline, "late_commands": rt.late_commands,
                "overruns": rt.overruns,
                "dead_agents": {str(a): s for a, s in rt.dead_agents.items()}}


def serve_run(node: WorldNode, report: Callable[[dict], None],
              save: str | None = None) -> tuple[int, dict | None]:
    """Run the world's node to the end; (exit status, summary). The caller owns the bus.
    Whatever ends the run, ``save`` gets what the world holds of the trajectory."""
    sc = node.sc
    try:
        traj = node.run()
    except (RunFailed, KeyboardInterrupt) as exc:
        if save:
            node.save_partial(save)
        if isinstance(exc, KeyboardInterrupt):
            raise
        node.publish_status("error", node.current_step, {"error": str(exc)})
        report({"event": "error", "error": str(exc)})
        print(f"world: error: {exc}", file=sys.stderr, flush=True)
        return 1, None
    summary = metrics.summarize(traj, sc)
    summary["mode"] = node.mode
    summary["run"] = node.keys.run
    for key in ("wall_time", "start_up", "malformed_messages", "malformed_by_key",
                "malformed_by_reason", "realtime"):
        if key in traj.stats:
            summary[key] = traj.stats[key]
    summary["real_time_factor"] = real_time_factor(summary)
    if save:
        traj.save(save)
    done: dict[str, Any] = {}
    if summary["min_distance"] is not None:
        done["min_distance"] = summary["min_distance"]
    # how the run went, for its log's report (formation report gives the summary's figures)
    done.update({k: summary[k] for k in ("wall_time", "start_up") if k in summary})
    done.update({k: v for k, v in summary.get("realtime", {}).items() if k != "dead_agents"})
    node.delays.close()  # commands that come after this never arrived, as far as it counts
    done["delays"] = node.delays.to_json()  # with the histograms, for formation report
    node.publish_status("done", sc.steps, done)
    node.wait_for_agents_to_leave()
    deliveries = node.deliveries()
    if deliveries is not None:
        summary["deliveries"] = deliveries
    summary["delays"] = node.delay_summary()
    at_agents = {str(a): r.malformed for a, r in sorted(node.finals().items()) if r.malformed}
    if at_agents:  # what the agents dropped (counted where received, as the world's own)
        summary["malformed_at_agents"] = at_agents
    report({"event": "done", "summary": summary})
    return 0, summary


def _shown(text: str, limit: int = 80) -> str:
    """What an outsider sent (a key, a reason), printable on one short line."""
    text = text.encode("unicode_escape").decode("ascii")
    return text if len(text) <= limit else text[:limit - 3] + "..."

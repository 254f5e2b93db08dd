"""The world process: serves the scenario, integrates the dynamics, keeps the record.

It is a thin loop around ``world.dynamics.step``. It answers agents' parameter queries,
waits until every agent the scenario names has declared itself ready, and then runs the
clock:

- lockstep: step k+1 starts only when every agent's command of step k is in. Deterministic:
  the trajectory equals the reference simulator's bit for bit.
- realtime: a step every dt of wall-clock time, with the newest command that has arrived;
  commands that miss their step's deadline and steps the world itself started late are
  counted. An agent that leaves is integrated with zero input from then on.

The actuate channel's emulated latency is applied here, on reception, as in the simulator.
"""

from __future__ import annotations

import json
import queue
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh
from zenoh import CongestionControl

from agent import protocol
from agent.bus import open_session, undeclare_all
from agent.node import Contiguous, Inbox
from agent.protocol import CommandMsg, Keys, ProtocolError, Sense, Status, world_state
from world import dynamics, metrics
from world.latency import WORLD, lost_counts
from world.scenario import Scenario
from world.trajectory import Trajectory

PROGRESS_PERIOD = 0.5  # [s] of wall-clock time between progress reports


class RunFailed(RuntimeError):
    """The run cannot complete (an agent left a lockstep run, nobody came, ...)."""


@dataclass
class RealtimeStats:
    missed_deadline: int = 0  # agent-steps whose command was not in by the step's end
    late_commands: int = 0  # commands that arrived after their step had been integrated
    overruns: int = 0  # steps the world began more than one dt late
    dead_agents: dict[int, int] = field(default_factory=dict)  # id -> step it left


class WorldNode:
    def __init__(self, session: zenoh.Session, keys: Keys, sc: Scenario, mode: str,
                 report: Callable[[dict], None], expect_recorder: bool = False) -> None:
        self.session, self.keys, self.sc, self.mode = session, keys, sc, mode
        self.report = report
        self.ids = sc.ids
        self.index = {a: k for k, a in enumerate(self.ids)}
        self.events: queue.Queue = queue.Queue()
        self.ready: set[int] = set()
        self.expect_recorder = expect_recorder
        self.recorder_ready = False
        self.alive: set[int] = set()
        self.malformed = 0
        self.declared: list = []
        self.gone: set[int] = set()  # agents whose liveliness token disappeared
        self.current_step = 0
        self.params_payload = protocol.encode_params(
            dict(sc.resolved), {"mode": mode, "host": socket.gethostname(),
                                # the run's clock in logs and live views: wall-clock start,
                                # whole seconds, + sim time
                                "time_origin_ns": int(time.time()) * 1_000_000_000})

    # --- Zenoh ----------------------------------------------------------------------------

    def _on_query(self, query: zenoh.Query) -> None:
        query.reply(self.keys.params, self.params_payload)

    def declare(self) -> None:
        k, s = self.keys, self.session
        d = self.declared
        d.append(s.declare_queryable(k.params, self._on_query))
        d.append(s.declare_subscriber(
            k.cmd("*"), lambda smp: self.events.put(("cmd", str(smp.key_expr),
                                                     smp.payload.to_bytes()))))
        d.append(s.liveliness().declare_subscriber(
            k.agent_ready("*"),
            lambda smp: self.events.put(("ready", str(smp.key_expr),
                                         smp.kind == zenoh.SampleKind.PUT)), history=True))
        d.append(s.liveliness().declare_subscriber(
            k.agent_alive("*"),
            lambda smp: self.events.put(("alive", str(smp.key_expr),
                                         smp.kind == zenoh.SampleKind.PUT)), history=True))
        # BLOCK, not zenoh's default DROP: a lockstep run waits for every message it sends.
        d.append(s.liveliness().declare_subscriber(
            k.recorder_ready,
            lambda smp: self.events.put(("recorder", str(smp.key_expr),
                                         smp.kind == zenoh.SampleKind.PUT)), history=True))
        self.sense_pub = {
            a: s.declare_publisher(k.sense(a), express=True,
                                   congestion_control=CongestionControl.BLOCK)
            for a in self.ids}
        self.status_pub = s.declare_publisher(k.status)
        # for listeners (recorder, viewers): nobody in the run itself subscribes to it
        self.state_pub = s.declare_publisher(k.state, congestion_control=CongestionControl.BLOCK)
        d += [*self.sense_pub.values(), self.status_pub, self.state_pub]
        d.append(s.liveliness().declare_token(k.world_alive))

    def undeclare(self) -> None:
        undeclare_all(self.declared)

    def publish_status(self, state: str, step: int, info: dict[str, Any]) -> None:
        # a value not known (None) is left out: the logs' JSON Schemas have no null type
        info = {k: v for k, v in info.items() if v is not None}
        self.status_pub.put(Status(state, step, info).encode())

    # --- events ---------------------------------------------------------------------------

    def _agent(self, key: str) -> int | None:
        try:
            a = protocol.agent_of(key)
        except ProtocolError:
            return None
        return a if a in self.index else None

    def poll(self, timeout: float, on_cmd: Callable[[CommandMsg], None]) -> None:
        """Handle events for up to ``timeout`` seconds (at least one if any is queued)."""
        try:
            tag, key, data = self.events.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return
        if tag == "recorder":
            if data and not self.recorder_ready:
                self.report({"event": "recorder_ready"})
            self.recorder_ready = data
            return
        a = self._agent(key)
        if tag == "cmd":
            try:
                msg = CommandMsg.decode(data)
                if a is None or msg.agent != a or msg.step < 0:
                    raise ProtocolError("command does not match its key")
            except ProtocolError:
                self.malformed += 1
                if self.malformed <= 5:
                    print(f"world: ignored a malformed command on {key}", file=sys.stderr)
                return
            on_cmd(msg)
        elif a is not None and tag == "ready":
            (self.ready.add if data else self.ready.discard)(a)
        elif a is not None and tag == "alive":
            if data:
                self.alive.add(a)
            else:
                self.alive.discard(a)
                self.on_agent_left(a)

    def on_agent_left(self, a: int) -> None:
        self.gone.add(a)

    # --- the run --------------------------------------------------------------------------

    def wait_for_agents_to_leave(self, timeout: float) -> None:
        """After "done": let the agents close their sessions before ours goes away."""
        deadline = time.monotonic() + timeout
        while (self.alive or self.recorder_ready) and time.monotonic() < deadline:
            self.poll(0.05, lambda msg: None)

    def wait_for_agents(self, timeout: float) -> None:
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
            self.poll(min(left, 0.1), lambda msg: None)
        self.gone.clear()

    def run(self, start_timeout: float = 60.0, step_timeout: float = 10.0) -> Trajectory:
        sc, n, dt, steps, lat = self.sc, self.sc.n, self.sc.dt, self.sc.steps, self.sc.latency
        self.declare()
        self.report({"event": "listening"})
        self.wait_for_agents(start_timeout)
        traj = Trajectory.empty(self.ids, steps, dt)
        z, v = sc.initial_state()
        traj.z[0], traj.v[0] = z, v
        held = np.zeros((n, 2))
        held_stamp = [-1] * n
        inbox = Inbox()
        arrived = [Contiguous() for _ in range(n)]
        latest_cmd: list[CommandMsg | None] = [None] * n
        rt = RealtimeStats()

        def on_cmd(msg: CommandMsg) -> None:
            i = self.index[msg.agent]
            arrived[i].add(msg.step)
            if msg.step < self.current_step:
                rt.late_commands += 1
            if latest_cmd[i] is None or msg.step > latest_cmd[i].step:
                latest_cmd[i] = msg
            if msg.step == self.current_step:
                self._record_terms(traj, i, self.current_step, msg)
            due = lat.delivery("actuate", msg.agent, WORLD, msg.step, dt)
            if due is not None:
                inbox.put(due, (i, msg.step, msg.u))

        t_wall0 = time.monotonic()
        next_report = t_wall0
        dmin: float | None = None  # min distance so far, for progress reports
        reported = 0  # states up to this index are in dmin

        def send_senses(k: int, zl: list, vl: list) -> None:
            for i, a in enumerate(self.ids):
                self.sense_pub[a].put(Sense(a, k, k * dt, tuple(zl[i]), tuple(vl[i])).encode())

        zl, vl = z.tolist(), v.tolist()
        send_senses(0, zl, vl)
        for k in range(steps):
            self.current_step = k
            t = k * dt
            if self.mode == "realtime":
                start = t_wall0 + k * dt
                if time.monotonic() > start + dt:
                    rt.overruns += 1
            if self.mode == "lockstep":
                self._wait_lockstep(k, arrived, on_cmd, step_timeout)
            else:
                self._wait_realtime(t_wall0 + (k + 1) * dt, on_cmd)
                for a in self.gone:
                    rt.dead_agents.setdefault(a, k)
                for i, a in enumerate(self.ids):
                    # agents skip stale steps in realtime, so look at the newest, not at
                    # contiguity
                    newest = latest_cmd[i].step if latest_cmd[i] is not None else -1
                    if newest < k and a not in rt.dead_agents:
                        rt.missed_deadline += 1
                    if latest_cmd[i] is not None and latest_cmd[i].step < k:
                        self._record_terms(traj, i, k, latest_cmd[i])
            for i, stamp, u in inbox.pop_due(k):
                if stamp > held_stamp[i]:
                    held_stamp[i] = stamp
                    held[i] = u
            for a in rt.dead_agents:
                held[self.index[a]] = 0.0  # realtime: a dead agent drifts with zero input
            traj.u[k] = held
            z, v = dynamics.step(z, v, held, dt)
            z_next, v_next = z.tolist(), v.tolist()
            if k + 1 < steps:
                # First what the agents wait for; the bookkeeping below happens meanwhile.
                send_senses(k + 1, z_next, v_next)
            self.state_pub.put(world_state(k, t, self.ids, zl, vl, held.tolist()).encode())
            zl, vl = z_next, v_next
            traj.z[k + 1], traj.v[k + 1] = z, v
            now = time.monotonic()
            if now >= next_report or k + 1 == steps:
                dist = metrics.pairwise_distances(traj.z[reported: k + 2])
                reported = k + 2
                if dist.size:
                    dmin = float(dist.min()) if dmin is None else min(dmin, float(dist.min()))
                info = {"step": k + 1, "steps": steps, "t": (k + 1) * dt,
                        "rtf": (k + 1) * dt / max(now - t_wall0, 1e-9),
                        "min_distance": dmin}
                if self.mode == "realtime":
                    info["missed_deadline"] = rt.missed_deadline
                self.report({"event": "progress", **info})
                self.publish_status("running", k + 1, info)
                next_report = now + PROGRESS_PERIOD
        zero = [[0.0, 0.0]] * n
        self.state_pub.put(world_state(steps, steps * dt, self.ids, zl, vl, zero).encode())
        traj.stats = {"lost": lost_counts(lat, self.ids, steps, dt),
                      "wall_time": time.monotonic() - t_wall0,
                      "malformed_messages": self.malformed}
        if self.mode == "realtime":
            traj.stats["realtime"] = {"missed_deadline": rt.missed_deadline,
                                      "late_commands": rt.late_commands,
                                      "overruns": rt.overruns,
                                      "dead_agents": {str(a): s for a, s in
                                                      rt.dead_agents.items()}}
        return traj

    def _record_terms(self, traj: Trajectory, i: int, k: int, msg: CommandMsg) -> None:
        """Keep what agent i's command for step k was made of (the newest one, in realtime)."""
        traj.gamma[k, i] = msg.gamma
        traj.beta[k, i] = msg.beta
        traj.amax[k, i] = msg.amax
        row = np.zeros(len(self.ids), dtype=bool)
        for j in msg.active:
            if j in self.index:
                row[self.index[j]] = True
        traj.active[k, i] = row

    def _wait_lockstep(self, k: int, arrived: list[Contiguous], on_cmd, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while True:
            if self.gone:
                a = min(self.gone)
                raise RunFailed(f"agent {a} left the run at step {k} (its liveliness token "
                                "disappeared); a lockstep run cannot go on without it")
            missing = [a for i, a in enumerate(self.ids) if arrived[i].upto < k]
            if not missing:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                raise RunFailed(f"no command for step {k} from agents "
                                f"{', '.join(map(str, missing))} within {timeout:g} s")
            self.poll(min(left, 0.5), on_cmd)

    def _wait_realtime(self, until: float, on_cmd) -> None:
        while True:
            left = until - time.monotonic()
            if left <= 0:
                return
            self.poll(left, on_cmd)


def run_world(sc: Scenario, run: str, conf: zenoh.Config, *, mode: str = "lockstep",
              events: bool = False, start_timeout: float = 60.0, save: str | None = None,
              expect_recorder: bool = False) -> tuple[int, dict | None]:
    """Run the world of ``sc`` as run ``run``. Returns (exit status, summary)."""
    keys = Keys(run)

    def report(ev: dict) -> None:
        if events:
            print(json.dumps(ev), flush=True)

    session = open_session(conf)
    node = WorldNode(session, keys, sc, mode, report, expect_recorder)
    try:
        try:
            traj = node.run(start_timeout=start_timeout)
        except RunFailed as exc:
            node.publish_status("error", node.current_step, {"error": str(exc)})
            report({"event": "error", "error": str(exc)})
            print(f"world: error: {exc}", file=sys.stderr, flush=True)
            return 1, None
        summary = metrics.summarize(traj, sc)
        summary["mode"] = mode
        summary["run"] = run
        for key in ("wall_time", "malformed_messages", "realtime"):
            if key in traj.stats:
                summary[key] = traj.stats[key]
        if save:
            traj.save(save)
        node.publish_status("done", sc.steps, {"min_distance": summary["min_distance"]})
        node.wait_for_agents_to_leave(timeout=5.0)
        report({"event": "done", "summary": summary})
        return 0, summary
    finally:
        node.undeclare()
        session.close()

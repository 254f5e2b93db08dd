"""A formation-lab agent written from docs/spec/ alone: eclipse-zenoh and Python's standard
library, nothing of the project.

    python examples/minimal_agent.py --run RUN --id ID --connect tcp/127.0.0.1:7447
    python examples/minimal_agent.py --run RUN --id ID --credentials DIR   # a closed run

It joins a run (lockstep or realtime), computes its commands with the law of
docs/spec/law.md and the message fates of docs/spec/fates.md, and reaches the project's own
agents bit for bit: `formation conformance -- python examples/minimal_agent.py --run {run}
--id {id} --connect {connect} --credentials {credentials}` checks that, scene by scene.
What it leaves out: validation beyond the header and the lengths (a malformed payload is
counted and dropped), measured delays (its REPORT sends none).
"""

from __future__ import annotations

import argparse
import functools
import heapq
import json
import math
import os
import queue
import struct
import sys
import time

import zenoh

VERSION = 3
SENSE, HELLO, BEACON, COMMAND, STATUS, REPORT = 1, 2, 3, 4, 5, 7
MASK = (1 << 64) - 1
WORLD = -1
CODES = {"sense": 1, "peer": 2, "actuate": 3}

# --- the hash (fates.md) ----------------------------------------------------------------------


def mix(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & MASK
    return x ^ (x >> 31)


@functools.lru_cache(maxsize=4096)
def _head(seed: int, code: int, a: int, b: int) -> int:
    h = mix(seed & MASK)
    for part in (code, a, b):
        h = mix(h ^ (part & MASK))
    return h


def uniforms(seed: int, code: int, a: int, b: int, k: int) -> tuple[float, float]:
    h1 = mix(_head(seed, code, a, b) ^ (k & MASK))
    h2 = mix(h1 ^ 0x5DEECE66D)
    return (h1 >> 11) * 2.0**-53, (h2 >> 11) * 2.0**-53


def steps(x: float, dt: float) -> int:
    return max(0, math.ceil(x / dt - 1e-9))


class Table:
    def __init__(self, values, weights) -> None:
        self.values, self.cum, total = list(values), [], 0.0
        for w in weights:
            total += w
            self.cum.append(total)
        self.total = total

    def draw(self, u: float) -> float:
        x = u * self.total
        for value, c in zip(self.values, self.cum, strict=True):
            if c > x:
                return value
        return self.values[-1]


class Link:
    def __init__(self, d: dict) -> None:
        self.delay, self.jitter, self.loss = d["delay"], d["jitter"], d["loss"]
        self.table = Table(d["delays"]["values"], d["delays"]["weights"]) \
            if "delays" in d else None

    def seconds(self, u1: float) -> float:
        return self.table.draw(u1) if self.table else self.delay + self.jitter * u1

    def shortest(self) -> float:
        return min(self.table.values) if self.table else self.delay


class Bursts:
    def __init__(self, d: dict) -> None:
        self.scope = d["scope"]
        self.means = [s["mean"] for s in d["states"]]
        self.links = [Link(s) if "delay" in s else None for s in d["states"]]
        self.next = []
        for s in d["states"]:
            nxt = [(j, w) for j, w in enumerate(s["next"]) if w > 0]
            self.next.append(Table([j for j, _ in nxt], [w for _, w in nxt]))


class StallModel:
    def __init__(self, d: dict | None) -> None:
        self.rate = d["rate"] if d else 0.0
        self.length = Table(d["length"]["values"], d["length"]["weights"]) \
            if d and self.rate > 0 else None


class Latency:
    """The latency model of the params reply, for the messages an agent receives."""

    def __init__(self, d: dict, dt: float) -> None:
        self.seed, self.dt = d["seed"], dt
        self.channel = {ch: Link(d[ch]) for ch in CODES}
        self.bursts = {ch: Bursts(d[ch]["bursts"]) for ch in CODES if "bursts" in d[ch]}
        self.links, self.link_bursts = {}, {}
        for x in d["links"]:
            ch = x.get("channel", "peer")
            ends = (x.get("from", WORLD), x.get("to", WORLD))
            self.links[(ch, *ends)] = Link(x)
            if "bursts" in x:
                self.link_bursts[(ch, *ends)] = Bursts(x["bursts"])
        st = d.get("stalls")
        self.own = StallModel(st)
        self.world_own = StallModel(st["world"]) if st and "world" in st else self.own
        self.by_agent = {a["id"]: StallModel(a) for a in (st or {}).get("agent", [])}
        sh = d.get("shared_stalls")
        self.shared = StallModel(sh)
        self.share = sh["share"] if sh else 0.0
        self.shared_world = sh["world"] if sh else False
        self.schedules: dict[int, list[bool]] = {}
        self.left: dict[int, int] = {}  # per process: the steps its current stall has left
        self.chains: dict[tuple, list[int]] = {}

    def values(self, ch: str, s: int, r: int) -> Link:
        key = (ch, s, WORLD) if ch == "actuate" else (ch, WORLD, r) if ch == "sense" \
            else (ch, s, r)
        return self.links.get(key, self.channel[ch])

    def bursts_of(self, ch: str, s: int, r: int) -> Bursts | None:
        if ch not in self.bursts:
            return None
        return self.link_bursts.get((ch, s, r), self.bursts[ch])

    def stalled(self, p: int, k: int) -> bool:
        flags = self.schedules.setdefault(p, [])
        if len(flags) <= k:
            self._extend(p, flags, k)
        return flags[k]

    def _extend(self, p: int, flags: list[bool], upto: int) -> None:
        own = self.world_own if p < 0 else self.by_agent.get(p, self.own)
        p_own = own.rate * self.dt
        hit = self.shared.rate > 0 and self.share > 0 and (p >= 0 or self.shared_world)
        p_shared = self.shared.rate * self.dt if hit else 0.0
        left = self.left.get(p, 0)
        while len(flags) <= upto:
            k, length = len(flags), 0
            if p_own > 0:
                u1, u2 = uniforms(self.seed, 5, p, -2, k)
                if u1 < p_own:
                    length = max(1, steps(own.length.draw(u2), self.dt))
            if p_shared > 0:
                e1, e2 = uniforms(self.seed, 6, -3, -3, k)
                if e1 < p_shared and uniforms(self.seed, 6, p, -3, k)[0] < self.share:
                    length = max(length, max(1, steps(self.shared.length.draw(e2), self.dt)))
            left = max(left - 1, length)
            flags.append(left > 0)
        self.left[p] = left

    def wake(self, p: int, k: int) -> int:
        while self.stalled(p, k):
            k += 1
        return k

    def state(self, ch: str, s: int, r: int, k: int) -> int:
        b = self.bursts[ch]
        if b.scope == "channel":
            s = r = -4
        else:
            b = self.link_bursts.get((ch, s, r), b)
        states = self.chains.setdefault((ch, s, r), [0])
        while len(states) <= k:
            u1, u2 = uniforms(self.seed, 20 + CODES[ch], s, r, len(states))
            now = states[-1]
            states.append(int(b.next[now].draw(u2)) if u1 < self.dt / b.means[now] else now)
        return states[k]

    def delivery(self, ch: str, s: int, r: int, k: int) -> int | None:
        """The step a message sent at k is delivered at; None: lost."""
        if self.stalled(s, k):
            return None
        m = self.values(ch, s, r)
        b = self.bursts_of(ch, s, r)
        if b is not None:
            m = b.links[self.state(ch, s, r, k)] or m
        u1, u2 = uniforms(self.seed, CODES[ch], s, r, k)
        if u2 < m.loss:
            return None
        return self.wake(r, k + steps(m.seconds(u1), self.dt))

    def min_delay(self, s: int, r: int) -> int:
        shortest = [self.values("peer", s, r).shortest()]
        b = self.bursts_of("peer", s, r)
        if b is not None:
            shortest += [m.shortest() for m in b.links if m is not None]
        return steps(min(shortest), self.dt)


# --- the law (law.md) ------------------------------------------------------------------------


def sat(x: float, m: float, law: dict) -> float:
    f = law["saturation_linear_fraction"]
    if law["saturation"] == "hard" or f >= 1.0:
        return m if x > m else -m if x < -m else x
    lin = f * m
    a = abs(x)
    if a <= lin:
        return x
    w = m - lin
    y = min(lin + w * math.tanh((a - lin) / w), m)
    return y if x > 0 else -y


def norm(x: float, y: float) -> float:
    return math.sqrt(x * x + y * y)


def law_command(law: dict, z, v, nbrs, others):
    """(u, gamma, beta, on flags, amax) of agent i; nbrs: (z_j, v_j, c_ji) by ascending j."""
    n = len(nbrs)
    sx = sy = svx = svy = 0.0
    for zj, _, c in nbrs:
        sx += zj[0] + c[0]
        sy += zj[1] + c[1]
    for _, vj, _ in nbrs:
        svx += vj[0]
        svy += vj[1]
    ex, ey = n * z[0] - sx, n * z[1] - sy
    ix = sat(law["eta"] * ex + v[0], law["M1"], law)
    iy = sat(law["eta"] * ey + v[1], law["M1"], law)
    g = (-sat(n * v[0] - svx + ix, law["M2"], law), -sat(n * v[1] - svy + iy, law["M2"], law))
    bx = by = 0.0
    on = []
    D, method = law["D"], law["method"]
    for o in others:
        p, q = o[0] - z[0], o[1] - z[1]
        dist = math.sqrt(p * p + q * q)
        if method == "rvf":
            w = 1.0
            if law["switch"] == "smooth":
                band = law["switch_band"]
                if dist >= D:
                    w = 0.0
                elif dist > D - band:
                    s = (D - dist) / band
                    w = s * s * (3.0 - 2.0 * s)
                flag = w > 0.0
            else:
                flag = dist <= D
            if flag:
                bx += w * (p - q)
                by += w * (p + q)
        elif method == "rpa":
            flag = dist <= D
            if flag and dist > 0.0:
                s = law["rpa_gain"] * (1.0 / dist - 1.0 / D) / (dist * dist) / dist
                bx += s * -p
                by += s * -q
        else:
            flag = False
        on.append(flag)
    b = (-law["epsilon"] * bx, -law["epsilon"] * by) if method == "rvf" else (bx, by)
    u = (g[0] + b[0], g[1] + b[1])
    amax = False
    a_max = law["a_max"]
    if law["a_max_enabled"] and norm(*u) > a_max:
        s = a_max / norm(*u)
        scaled = (u[0] * s, u[1] * s)
        while norm(*scaled) > a_max:
            s = math.nextafter(s, 0.0)
            scaled = (u[0] * s, u[1] * s)
        u, amax = scaled, True
    return u, g, b, on, amax


# --- the wire (protocol.md) ------------------------------------------------------------------

HEADER = struct.Struct("<2sBB")
SENSE_HEAD, READING = struct.Struct("<Iqdq4dH"), struct.Struct("<I2d")
BEACON_BODY = struct.Struct("<Iqqq4d")
COMMAND_HEAD = struct.Struct("<Iqq6dBqHH")


def body(payload: bytes, kind: int) -> bytes:
    if len(payload) < 4 or HEADER.unpack_from(payload) != (b"FL", VERSION, kind):
        raise ValueError("header")
    return payload[4:]


def pack(kind: int, data: bytes) -> bytes:
    return HEADER.pack(b"FL", VERSION, kind) + data


class Agent:
    def __init__(self, session, run: str, me: int, params: dict) -> None:
        spec = params["spec"]
        self.s, self.me, self.p = session, me, f"formation/{run}"
        self.mode = params["run"].get("mode", "lockstep")
        self.dt, self.steps = spec["dt"], round(spec["duration"] / spec["dt"])
        self.lat = Latency(spec["latency"], self.dt)
        start = {a["id"]: a for a in spec["agents"]}
        self.law = {**spec["control"], **start[me]["law"]}
        sensing = spec["sensing"]
        self.sensor = sensing["mode"] == "sensor"
        self.nbrs = sorted((e["from"], tuple(e["c"])) for e in spec["edges"] if e["to"] == me)
        self.peers = sorted({j for j, _ in self.nbrs}) if self.sensor else \
            sorted(a for a in start if a != me)
        z0 = {a: tuple(start[a]["position"]) for a in start}
        self.own = (-1, z0[me], tuple(start[me]["velocity"]))
        rng = next((r["range"] for r in sensing["ranges"] if r["id"] == me), sensing["range"])
        self.readings = [(j, z0[j]) for j in sorted(start) if j != me
                         and norm(z0[j][0] - z0[me][0], z0[j][1] - z0[me][1]) <= rng]
        self.heard = {j: (-1, z0[j], tuple(start[j]["velocity"])) for j in self.peers}
        self.wait_for = {j: self.lat.min_delay(j, me) for j in self.peers}
        self.upto = {j: -1 for j in self.peers}
        self.early: dict[int, set[int]] = {j: set() for j in self.peers}
        self.count = {j: 0 for j in self.peers}
        self.senses, self.beacons = [], []  # heaps of (due, seq, item)
        self.seq = 0
        self.step, self.waiting, self.missing = -1, None, set()
        self.computed = self.received = self.malformed = 0
        self.q: queue.Queue = queue.Queue()

    def declare(self) -> None:
        s, p, me, q = self.s, self.p, self.me, self.q
        self.subs = [s.declare_subscriber(f"{p}/sense/{me}", lambda x: q.put(("sense", x)))]
        tails = [str(j) for j in self.peers] if self.sensor else ["*"]
        for t in tails:
            self.subs.append(s.declare_subscriber(f"{p}/beacon/{t}",
                                                  lambda x: q.put(("beacon", x))))
            self.subs.append(s.declare_subscriber(f"{p}/hello/{t}",
                                                  lambda x: q.put(("hello", x))))
        self.subs.append(s.declare_subscriber(f"{p}/status", lambda x: q.put(("status", x))))
        self.subs.append(s.liveliness().declare_subscriber(
            f"{p}/alive/world", lambda x: q.put(("world", x)), history=True))
        self.pubs = {k: s.declare_publisher(f"{p}/{k}/{me}")
                     for k in ("hello", "beacon", "cmd", "report")}
        self.tokens = [s.liveliness().declare_token(f"{p}/alive/agent/{me}")]

    def run(self) -> int:
        self.declare()
        if not self.peers:  # it hears no one: its links are ready at once
            self.tokens.append(self.s.liveliness().declare_token(
                f"{self.p}/ready/agent/{self.me}"))
        hellos: set[int] = set()
        next_hello, started = 0.0, False
        while True:
            if not started and time.monotonic() >= next_hello:
                self.pubs["hello"].put(pack(HELLO, struct.pack("<I", self.me)))
                next_hello = time.monotonic() + 0.05
            try:
                what, sample = self.q.get(timeout=0.05 if not started else 5.0)
            except queue.Empty:
                continue
            data = sample.payload.to_bytes() if what != "world" else b""
            if what == "hello" and not started:
                try:
                    j = struct.unpack("<I", body(data, HELLO))[0]
                except (ValueError, struct.error):
                    self.malformed += 1
                    continue
                if j in self.heard and j not in hellos:
                    hellos.add(j)
                    if hellos == set(self.peers):
                        self.tokens.append(self.s.liveliness().declare_token(
                            f"{self.p}/ready/agent/{self.me}"))
            elif what == "sense":
                started = True
                self.on_sense(self.newest(data) if self.mode == "realtime" else data)
            elif what == "beacon":
                self.on_beacon(data)
            elif what == "status":
                try:
                    state = json.loads(body(data, STATUS))["state"]
                except (ValueError, KeyError, TypeError):
                    self.malformed += 1
                    continue
                if state in ("done", "error"):
                    return self.finish(0 if state == "done" else 1)
            elif what == "world" and sample.kind == zenoh.SampleKind.DELETE and started:
                return self.finish(0 if self.step == self.steps - 1 else 1)

    def newest(self, data: bytes) -> bytes:
        """Realtime: the newest SENSE queued; beacons queued meanwhile are taken first."""
        best, rest = data, []
        while True:
            try:
                what, sample = self.q.get_nowait()
            except queue.Empty:
                break
            if what == "sense":
                later = sample.payload.to_bytes()
                if self._step_of(later) > self._step_of(best):
                    best = later
                self.received += 1
            elif what == "beacon":
                self.on_beacon(sample.payload.to_bytes())
            else:
                rest.append((what, sample))
        for item in rest:
            self.q.put(item)
        return best

    @staticmethod
    def _step_of(data: bytes) -> int:
        try:
            return SENSE_HEAD.unpack_from(body(data, SENSE))[1]
        except (ValueError, struct.error):
            return -1

    def on_sense(self, data: bytes) -> None:
        try:
            raw = body(data, SENSE)
            a, k, _t, _sent, zx, zy, vx, vy, n = SENSE_HEAD.unpack_from(raw)
            rest = raw[SENSE_HEAD.size:]
            if a != self.me or len(rest) != n * READING.size:
                raise ValueError("form")
            readings = [(j, (x, y)) for j, x, y in READING.iter_unpack(rest)]
        except (ValueError, struct.error):
            self.malformed += 1
            return
        self.received += 1
        if k <= self.step:
            return
        due = self.lat.delivery("sense", WORLD, self.me, k)
        if due is not None:
            self._push(self.senses, due, (k, (zx, zy), (vx, vy), readings))
        self.step = k
        for stamp, z, v, seen in self._pop(self.senses, k):
            if stamp > self.own[0]:
                self.own = (stamp, z, v)
                self.readings = seen
        stamp, z, v = self.own
        self.pubs["beacon"].put(pack(BEACON, BEACON_BODY.pack(self.me, k, stamp,
                                                              time.monotonic_ns(), *z, *v)))
        self.waiting = k
        if self.mode == "lockstep":
            self.missing = {j for j in self.peers if self.upto[j] < k - self.wait_for[j]}
        self.try_finish()

    def on_beacon(self, data: bytes) -> None:
        try:
            j, k, sensed, _sent, zx, zy, vx, vy = BEACON_BODY.unpack(body(data, BEACON))
        except (ValueError, struct.error):
            self.malformed += 1
            return
        if j not in self.heard:  # its own (beacons mode subscribes to every beacon) or a
            self.malformed += j != self.me  # beacon of an agent it does not hear
            return
        self.count[j] += 1
        if self.mode == "lockstep" and k > self.upto[j]:
            self.early[j].add(k)
            while self.upto[j] + 1 in self.early[j]:
                self.upto[j] += 1
                self.early[j].discard(self.upto[j])
        due = self.lat.delivery("peer", j, self.me, k)
        if due is not None:
            if due <= self.step and self.mode == "realtime":
                self.hear(j, k, (zx, zy), (vx, vy))
            else:
                self._push(self.beacons, due, (j, k, (zx, zy), (vx, vy)))
        if self.waiting is not None and j in self.missing \
                and self.upto[j] >= self.waiting - self.wait_for[j]:
            self.missing.discard(j)
            self.try_finish()

    def hear(self, j: int, k: int, z, v) -> None:
        if k > self.heard[j][0]:
            self.heard[j] = (k, z, v)

    def try_finish(self) -> None:
        k = self.waiting
        if k is None or self.missing:
            return
        for j, step, z, v in self._pop(self.beacons, k):
            self.hear(j, step, z, v)
        _, z, v = self.own
        nbrs = [(self.heard[j][1], self.heard[j][2], c) for j, c in self.nbrs]
        if self.sensor:
            ids, others = [j for j, _ in self.readings], [z for _, z in self.readings]
        else:
            ids, others = self.peers, [self.heard[j][1] for j in self.peers]
        u, g, b, on, amax = law_command(self.law, z, v, nbrs, others)
        active = [j for j, flag in zip(ids, on, strict=True) if flag]
        heard = [(j, self.heard[j][0]) for j in self.peers] if self.mode == "realtime" else []
        msg = COMMAND_HEAD.pack(self.me, k, time.monotonic_ns(), *u, *g, *b, int(amax),
                                self.own[0], len(active), len(heard))
        msg += struct.pack(f"<{len(active)}I", *active)
        msg += b"".join(struct.pack("<Iq", j, s) for j, s in heard)
        self.pubs["cmd"].put(pack(COMMAND, msg))
        self.computed += 1
        self.waiting = None

    def _push(self, heap: list, due: int, item) -> None:
        self.seq += 1
        heapq.heappush(heap, (due, self.seq, item))

    @staticmethod
    def _pop(heap: list, step: int):
        while heap and heap[0][0] <= step:
            yield heapq.heappop(heap)[2]

    def finish(self, status: int) -> int:
        report = {"agent": self.me, "steps": self.computed, "senses": self.received,
                  "beacons": [{"from": j, "count": self.count[j]} for j in self.peers],
                  "malformed": self.malformed, "delays": [], "beacons_sent": self.computed,
                  "final": True}
        self.pubs["report"].put(pack(REPORT, json.dumps(report).encode()))
        return status


def fetch_params(session, run: str, wait: float) -> dict:
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline:
        for reply in session.get(f"formation/{run}/params", timeout=1.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.1)
    raise TimeoutError(f"no world of run '{run}' answered within {wait:g} s")


def config(args) -> zenoh.Config:
    if args.credentials:
        return zenoh.Config.from_file(os.path.join(args.credentials, f"agent-{args.id}.json5"))
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    return conf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--id", type=int, required=True)
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
    ap.add_argument("--credentials", default="", help="the run's credentials directory")
    ap.add_argument("--wait", type=float, default=30.0)
    args = ap.parse_args()
    session = zenoh.open(config(args))
    try:
        params = fetch_params(session, args.run, args.wait)
        if params.get("version") != VERSION:
            print(f"agent {args.id}: error: the world of run '{args.run}' speaks protocol "
                  f"version {params.get('version')}; this agent speaks version {VERSION}",
                  file=sys.stderr)
            return 2
        return Agent(session, args.run, args.id, params).run()
    except TimeoutError as exc:
        print(f"agent {args.id}: error: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())

"""Writes the test vectors of docs/spec/ from the project's own code.

    .venv/bin/python docs/spec/vectors/make.py

Every input is fixed (a seeded random.Random and hand-picked edge cases), so running it again
writes the same files; tests/test_spec_vectors.py checks the code against them, so a change of
the code that moves a single bit fails there until the spec (and these files) say so.
"""

from __future__ import annotations

import json
import random
import sys
import tomllib
from dataclasses import fields, replace
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
sys.path.insert(0, str(ROOT))

from agent import sensing  # noqa: E402
from agent.control import _norm, control  # noqa: E402
from agent.fatehash import link_hash, mix, steps, uniforms  # noqa: E402
from agent.formation import Neighbour  # noqa: E402
from agent.latency import WORLD, LatencyModel, LinkModel  # noqa: E402
from agent.links import Bursts  # noqa: E402
from agent.params import ControlParams  # noqa: E402
from agent.protocol import messages as M  # noqa: E402
from agent.protocol.reports import Report, Status  # noqa: E402
from agent.stalls import StallModel, Stalls  # noqa: E402
from agent.tables import Table  # noqa: E402

SEED_CASES = [0, 7, 5, 1, 2**63, 2**64 - 1, -1, 123456789]


def _hash_cases() -> list[dict]:
    rng = random.Random(1)
    cases = []
    ends = [(-1, 0), (0, -1), (2, 1), (-2, -2), (3, -2), (-3, -3), (5, -3), (-4, -4),
            (2**32 - 1, 0), (1, 2**32 - 1)]
    for seed in SEED_CASES:
        for code in (1, 2, 3, 4, 5, 6, 21, 22, 23):
            a, b = ends[rng.randrange(len(ends))]
            for k in (0, 1, rng.randrange(2, 10_000), 2**40 + 3):
                h = mix(link_hash(seed, code, a, b) ^ (k & (2**64 - 1)))
                h2 = mix(h ^ 0x5DEECE66D)
                u1, u2 = uniforms(seed, code, a, b, k)
                cases.append({"seed": seed, "code": code, "a": a, "b": b, "k": k,
                              "h1": f"{h:016x}", "h2": f"{h2:016x}", "u1": u1, "u2": u2})
    return cases


def _steps_cases() -> list[dict]:
    out = []
    for dt in (0.01, 0.005, 0.1, 0.02):
        for x in (0.0, 0.07, 0.05, 0.03, 0.0689, 0.01 * 3, 0.1 * 3, dt * 7, dt * 7 + 1e-12,
                  dt * 7 + 1e-9 * dt * 2, 1.0, 0.333, -0.01):
            out.append({"seconds": x, "dt": dt, "steps": steps(x, dt)})
    return out


def _table_cases() -> list[dict]:
    rng = random.Random(2)
    tables = [((0.0, 0.01, 0.02), (0.9, 0.08, 0.02)), ((0.02, 0.04), (3.0, 1.0)),
              ((0.01, 0.03, 0.2), (5.0, 3.0, 1.0)), ((1.0, 2.0), (0.1, 0.2)),
              ((5.0,), (1.0,))]
    out = []
    for values, weights in tables:
        t = Table(values, weights)
        for u in (0.0, 0.9, 0.98, 1.0 - 2**-53, rng.random(), rng.random(), 0.75):
            out.append({"values": list(values), "weights": list(weights), "u": u,
                        "draw": t.draw(u)})
    return out


def _message_cases() -> list[dict]:
    """Single messages on plain links: (seed, channel, src, dst, step, the link's values) ->
    U1, U2, the delay and the delivery step, with the edge cases: a delay of whole steps up
    to rounding, no jitter, loss 0 and near 1, the world's id, a large seed and step."""
    rng = random.Random(6)
    links = [LinkModel(0.05, 0.03, 0.1), LinkModel(0.07, 0.0, 0.0), LinkModel(0.0, 0.02, 0.5),
             LinkModel(0.0, 0.0, 0.0), LinkModel(0.01, 0.0, 0.999), LinkModel(0.3, 0.3, 0.0),
             LinkModel(0.0, 0.0, 0.0, Table((0.0, 0.01, 0.02), (0.9, 0.08, 0.02)))]
    out = []
    for m in links:
        for _ in range(12):
            ch = rng.choice(["sense", "peer", "actuate"])
            a, b = {"sense": (WORLD, rng.randrange(6)), "actuate": (rng.randrange(6), WORLD),
                    "peer": (rng.randrange(6), rng.randrange(6, 12))}[ch]
            seed = rng.choice([0, 7, 2**64 - 1, 987654321987])
            k = rng.choice([0, 1, rng.randrange(100_000), 2**33])
            model = LatencyModel(**{ch: m}, seed=seed)
            u1, u2 = uniforms(seed, {"sense": 1, "peer": 2, "actuate": 3}[ch], a, b, k)
            out.append({"seed": seed, "channel": ch, "from": a, "to": b, "step": k,
                        "dt": 0.01, "link": m.to_dict(explicit=True), "u1": u1, "u2": u2,
                        "lost": u2 < m.loss,
                        "delay": None if u2 < m.loss else m.seconds(u1),
                        "delivered": model.delivery(ch, a, b, k, 0.01)})
    return out


def _params_reply() -> dict:
    """A whole params reply: the stalls-and-bursts conformance scene's."""
    import tempfile

    import tomli_w

    from agent.protocol import encode_params
    from tools.conformance.kit import all_scenes
    from world.scenario import load

    scene = next(s for s in all_scenes() if s.name == "stalls-bursts")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.toml"
        path.write_text(tomli_w.dumps(scene.data))
        sc = load(path)
    reply = encode_params(sc.run_spec(), {}, {"mode": "lockstep", "clock": "monotonic",
                                              "host": "example", "time_origin_ns": 0})
    return json.loads(reply)


def _models() -> list[tuple[str, LatencyModel, float, list[int]]]:
    """(name, model, dt, agent ids) of the worked examples and of every part at once."""
    from world.scenario import from_data

    first = LatencyModel(peer=LinkModel(delay=0.05, jitter=0.03, loss=0.1), seed=7)
    second = LatencyModel(
        peer=LinkModel(delay=0.01, loss=0.1), seed=7,
        stalls=Stalls(agents=StallModel(rate=8.0, lengths=Table((0.02, 0.04), (3.0, 1.0)))),
        bursts={"peer": Bursts.gilbert_elliott(0.08, 0.03, LinkModel(delay=0.03))})
    data = tomllib.loads((ROOT / "configs" / "paper_ten_agents.toml").read_text())
    data["latency"] = tomllib.loads(
        (ROOT / "tests" / "data" / "every_latency_component.toml").read_text())["latency"]
    every = from_data(data, where="every", default_name="every").latency
    return [("latency.md worked example 1", first, 0.01, [1, 2]),
            ("latency.md worked example 2", second, 0.01, [1, 2]),
            ("every part (tests/data/every_latency_component.toml)", every, 0.01,
             [1, 2, 3, 4])]


def _model_case(name: str, m: LatencyModel, dt: float, ids: list[int], n: int) -> dict:
    links = [("sense", WORLD, i) for i in ids] + [("actuate", i, WORLD) for i in ids] + \
        [("peer", a, b) for a in ids for b in ids if a != b]
    return {
        "name": name, "dt": dt, "steps": n, "latency": m.to_dict(explicit=True),
        "deliveries": [{"channel": ch, "from": a, "to": b,
                        "delivered": [m.delivery(ch, a, b, k, dt) for k in range(n)]}
                       for ch, a, b in links],
        "stalled": [{"process": p, "stalled": [int(m.schedule(p, dt).stalled(k))
                                               for k in range(n)]} for p in [WORLD, *ids]],
        "min_delay_steps": [{"from": a, "to": b,
                             "steps": m.min_delay_steps("peer", a, b, dt)}
                            for a in ids for b in ids if a != b],
    }


# --- the law ---------------------------------------------------------------------------------

def _params(rng: random.Random, **over) -> ControlParams:
    p = ControlParams(M1=rng.choice([0.9, 0.5, 1.3]), M2=rng.choice([2.0, 1.7, 3.1]),
                      eta=rng.choice([1.0, 0.7, 1.9]), epsilon=rng.choice([29.0, 5.0, 12.3]),
                      D=rng.choice([1.0, 1.4]), a_max=rng.choice([2.0, 1.1, 0.3]))
    return replace(p, **over)


def _inputs(rng: random.Random, spread: float) -> tuple:
    def vec(s: float) -> tuple[float, float]:
        return (rng.uniform(-s, s), rng.uniform(-s, s))

    z, v = vec(spread), vec(1.5)
    nbrs = [(vec(spread), vec(1.5), vec(4.0)) for _ in range(rng.randrange(0, 4))]
    others = [(z[0] + rng.uniform(-1.5, 1.5), z[1] + rng.uniform(-1.5, 1.5))
              for _ in range(rng.randrange(0, 5))]
    return z, v, nbrs, others


def _law_case(p: ControlParams, z, v, nbrs, others, note: str) -> dict:
    cmd = control(z, v, [Neighbour(a, b, c) for a, b, c in nbrs], others, p)
    return {"note": note, "control": p.to_dict(), "z": list(z), "v": list(v),
            "neighbours": [{"z": list(a), "v": list(b), "c": list(c)} for a, b, c in nbrs],
            "others": [list(o) for o in others],
            "gamma": list(cmd.gamma), "beta": list(cmd.beta), "u": list(cmd.u),
            "active": list(cmd.active), "amax": cmd.amax_active}


def _law_cases() -> tuple[list[dict], dict]:
    rng = random.Random(3)
    kinds = [("rvf, hard saturation, step switch", {}),
             ("rpa", {"method": "rpa", "rpa_gain": 1.0}),
             ("rpa, gain 2.5", {"method": "rpa", "rpa_gain": 2.5}),
             ("none", {"method": "none"}),
             ("rvf, smooth saturation", {"saturation": "smooth",
                                         "saturation_linear_fraction": 0.8}),
             ("rvf, smooth saturation 0.5", {"saturation": "smooth",
                                             "saturation_linear_fraction": 0.5}),
             ("rvf, smooth switch", {"switch": "smooth", "switch_band": 0.2}),
             ("rvf, smooth switch 0.6, smooth saturation",
              {"switch": "smooth", "switch_band": 0.6, "saturation": "smooth"}),
             ("rvf, a_max off", {"a_max_enabled": False})]
    cases = []
    for note, over in kinds:
        for _ in range(24):
            cases.append(_law_case(_params(rng, **over), *_inputs(rng, 3.0), note))
    # the a_max rule: commands the bound scales, where the plain a_max u / |u| would not hold
    scaled = naive_over = 0
    amax_cases = []
    rng = random.Random(5)  # its own draws: the count below does not move with the others
    while scaled < 256:
        p = _params(rng, a_max=rng.uniform(0.05, 3.0))
        z, v, nbrs, others = _inputs(rng, 3.0)
        c = _law_case(p, z, v, nbrs, others, "a_max bound")
        if not c["amax"]:
            continue
        scaled += 1
        g, b = c["gamma"], c["beta"]
        u = (g[0] + b[0], g[1] + b[1])
        s = p.a_max / _norm(u)
        naive = (u[0] * s, u[1] * s)
        if naive != tuple(c["u"]):
            naive_over += 1
        amax_cases.append(c)
    return cases + amax_cases, {"a_max_scaled": scaled, "a_max_plain_formula_off": naive_over}


# --- the sensor ------------------------------------------------------------------------------

def _sensor_cases() -> dict:
    rng = random.Random(4)
    noise = []
    for seed in (0, 7, 2**64 - 1):
        for _ in range(12):
            z = (rng.uniform(-5, 5), rng.uniform(-5, 5))
            i, o, k = rng.randrange(0, 12), rng.randrange(0, 12), rng.randrange(0, 6000)
            amp = rng.choice([0.0, 0.01, 0.05, 0.2])
            noise.append({"seed": seed, "sensing": i, "sensed": o, "step": k, "noise": amp,
                          "z": list(z), "measured": list(sensing.measured(z, seed, i, o, k,
                                                                          amp))})
    prior = []
    for _ in range(8):
        pos = {a: (rng.uniform(-2, 2), rng.uniform(-2, 2)) for a in rng.sample(range(20), 6)}
        rngs = rng.choice([1.0, 1.5, 0.8])
        i = min(pos)
        prior.append({"agent": i, "range": rngs, "positions": [{"id": a, "z": list(z)}
                                                               for a, z in sorted(pos.items())],
                      "prior": [{"id": j, "z": list(z)}
                                for j, z in sensing.prior(i, pos.items(), rngs)]})
    edge = (0.6, 0.8)  # sqrt(0.36 + 0.64) is 1.0 exactly: within a range of 1.0
    prior.append({"agent": 0, "range": 1.0, "positions": [{"id": 0, "z": [0.0, 0.0]},
                                                          {"id": 1, "z": list(edge)}],
                  "prior": [{"id": 1, "z": list(edge)}]})
    return {"noise": noise, "prior": prior, "readings": _readings(rng)}


def _readings(rng: random.Random) -> list[dict]:
    """What the world's range sensor sends each agent at a step: the agents within its range
    (true positions), ascending id, at the positions measured (noise included)."""
    import numpy as np

    from agent.spec import AgentStart, RunSpec
    from world.sensing import RangeSensor

    out = []
    for case in range(6):
        ids = sorted(rng.sample(range(40), rng.randrange(3, 9)))
        z = [(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5)) for _ in ids]
        ranges = tuple((a, rng.choice([0.5, 1.4])) for a in ids[:2]) if case % 2 else ()
        sens = sensing.Sensing(sensing.SENSOR, rng.choice([0.8, 1.0]),
                               rng.choice([0.0, 0.03]), ranges)
        seed, k = rng.choice([0, 7, 2**64 - 1]), rng.randrange(10_000)
        spec = RunSpec(0.01, 1.0, ControlParams(), tuple(AgentStart(a, p) for a, p in
                                                         zip(ids, z, strict=True)),
                       (), LatencyModel(seed=seed), sens)
        arr = np.array(z)
        got = RangeSensor(spec).read(k, arr, arr.tolist())
        out.append({"seed": seed, "step": k, "range": sens.range, "noise": sens.noise,
                    "ranges": [{"id": a, "range": r} for a, r in ranges],
                    "positions": [{"id": a, "z": list(p)} for a, p in zip(ids, z, strict=True)],
                    "readings": [{"agent": a, "sensed": [{"id": j, "z": list(q)}
                                                         for j, q in r]}
                                 for a, r in zip(ids, got, strict=True)]})
    return out


# --- messages --------------------------------------------------------------------------------

def _messages() -> list[dict]:
    msgs = [
        M.Sense(3, 17, 0.17, 123456789, (1.25, -0.5), (0.1, 0.2), ((1, (0.3, 0.4)),
                                                                   (7, (-2.0, 1e-300)))),
        M.Sense(0, 0, 0.0, 0, (-3.0, 0.0), (0.0, 0.0), ()),
        M.Hello(4),
        M.BeaconMsg(2, 9, 8, 987654321, (0.5, 0.25), (-0.125, 3.0)),
        M.BeaconMsg(1, 0, -1, 0, (3.0, 0.0), (0.0, 0.0)),
        M.CommandMsg(5, 12, 42, (0.3, -1.9), (0.1, -0.2), (0.2, -1.7), True, (1, 9), 11, ()),
        M.CommandMsg(5, 12, 42, (0.0, -0.0), (0.0, 0.0), (0.0, 0.0), False, (), -1,
                     ((1, 10), (9, -1))),
        M.world_state(3, 0.03, (1, 2), [[1.0, 2.0], [3.0, 4.0]], [[0.0, 0.1], [0.2, 0.3]],
                      [[0.5, 0.5], [0.0, 0.0]], [2, -1]),
        Status("running", 10, {"step": 10, "steps": 100, "t": 0.1, "rtf": 2.5}),
        Status("done", 100, {"min_distance": 0.85}),
        Report(1, 100, 100, ((2, 100),), 0, (), 100, True),
    ]
    return [{"kind": m.KIND, "name": m.NAME, "json": m.to_json(), "hex": m.encode().hex()}
            for m in msgs]


def _delay_bins() -> dict:
    """REPORT's delays: a delay in microseconds -> its bin; a link's delays -> its figures."""
    from agent.delays import LinkDelays, bin_of, bin_upper_us

    edges = [0.0, 0.5, 1.0, 1.0000001, 1.05, bin_upper_us(10), bin_upper_us(10) * 1.0000001,
             86.0, 1234.5, 1e6, 1e8, 1e9, 1e12]
    bins = [{"us": d, "bin": bin_of(d)} for d in edges]
    rng = random.Random(7)
    links = []
    for n in (1, 3, 10, 57, 200):
        d = LinkDelays()
        for _ in range(n):
            d.add(rng.choice([0.3, 40.0, 86.0, 900.0]) * rng.uniform(0.5, 3.0), False)
        links.append(d.to_json())
    return {"bins": bins, "links": links}


def _step_counts() -> list[dict]:
    from agent.spec import RunSpec

    out = []
    for duration, dt in ((30.0, 0.01), (60.0, 0.01), (0.025, 0.01), (0.035, 0.01),
                         (1.0, 0.003), (10.0, 0.1), (0.3, 0.1), (2.5, 1.0), (3.5, 1.0)):
        spec = RunSpec(dt, duration, ControlParams(), (), (), LatencyModel(), sensing.Sensing())
        out.append({"duration": duration, "dt": dt, "steps": spec.steps})
    return out


def write(name: str, data: dict) -> None:
    """One JSON object; each entry of a top-level list on a line of its own (diffs stay
    readable, the files small)."""
    parts = []
    for key, value in data.items():
        if isinstance(value, list):
            rows = ",\n  ".join(json.dumps(x, separators=(",", ":")) for x in value)
            parts.append(f"{json.dumps(key)}: [\n  {rows}]")
        else:
            parts.append(f"{json.dumps(key)}: {json.dumps(value)}")
    (HERE / name).write_text("{\n" + ",\n".join(parts) + "\n}\n")


def main() -> None:
    ctl = [f.name for f in fields(ControlParams)]
    write("fates.json", {
        "about": "docs/spec/fates.md: uniforms (h1, h2 the 64-bit hashes in hex), steps, "
                 "table draws, and whole latency models in the params reply's form with the "
                 "delivery step (null: lost) of every message sent at steps 0..steps-1, "
                 "every process's stalled flags and each peer link's lockstep wait",
        "uniforms": _hash_cases(), "messages": _message_cases(), "steps": _steps_cases(),
        "tables": _table_cases(),
        "models": [_model_case(name, m, dt, ids, 400 if len(ids) > 2 else 60)
                   for name, m, dt, ids in _models()]})
    law, counts = _law_cases()
    write("law.json", {"about": "docs/spec/law.md: agent i's inputs -> gamma, beta, u, active, "
                                "amax; control holds every key of the params reply's "
                                f"spec.control ({', '.join(ctl)})",
                       "counts": counts, "cases": law})
    (HERE / "params.json").write_text(json.dumps(_params_reply(), indent=1) + "\n")
    write("sensor.json", {"about": "docs/spec/fates.md (noise) and README.md (the prior)",
                          **_sensor_cases()})
    write("messages.json", {"about": "docs/protocol.md: each message as its log JSON form "
                                     "and its bytes on the wire (hex)",
                            "messages": _messages(), "step_counts": _step_counts(),
                            "delay_bins": _delay_bins()["bins"],
                            "delay_figures": _delay_bins()["links"]})
    print(f"wrote {HERE}/*.json; a_max: {counts}")


if __name__ == "__main__":
    main()

"""The test vectors of docs/spec/vectors/ against the project's own code: the spec's numbers
and the code cannot drift apart. Each vector is checked bit for bit (floats compared as
their bytes, so -0.0 is not 0.0); ``docs/spec/vectors/make.py`` writes them.

Every test also reads its file as an outsider would, through the wire's own parsers
(``latency_from_json`` for the models, ``from_json`` for messages), so a vector whose form
the wire would not accept fails here too.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import replace

import pytest

from agent import sensing
from agent.control import control
from agent.fatehash import link_hash, mix, steps, uniforms
from agent.formation import Neighbour
from agent.latency import LatencyModel
from agent.params import ControlParams
from agent.protocol import decode_params, from_json, spec_to_json
from agent.protocol.latency import latency_from_json
from agent.sensing import Sensing
from agent.spec import RunSpec
from agent.tables import Table

from .conftest import ROOT

VECTORS = ROOT / "docs" / "spec" / "vectors"


def _load(name: str) -> dict:
    return json.loads((VECTORS / name).read_text())


def bits(x) -> bytes:
    """A float (or a vector of them) as its IEEE bytes: equal only when bit for bit."""
    if isinstance(x, list | tuple):
        return b"".join(bits(c) for c in x)
    return struct.pack("<d", x)


FATES = _load("fates.json")
LAW = _load("law.json")
SENSOR = _load("sensor.json")
MESSAGES = _load("messages.json")


def test_every_uniform_and_its_hashes():
    assert len(FATES["uniforms"]) >= 200
    for c in FATES["uniforms"]:
        h1 = mix(link_hash(c["seed"], c["code"], c["a"], c["b"]) ^ (c["k"] & (2**64 - 1)))
        assert f"{h1:016x}" == c["h1"], c
        assert f"{mix(h1 ^ 0x5DEECE66D):016x}" == c["h2"], c
        u1, u2 = uniforms(c["seed"], c["code"], c["a"], c["b"], c["k"])
        assert bits((u1, u2)) == bits((c["u1"], c["u2"])), c
        assert u1 == (int(c["h1"], 16) >> 11) * 2.0**-53  # as fates.md says U1 comes out


def test_single_messages_on_plain_links():
    cases = FATES["messages"]
    assert any(c["lost"] for c in cases) and any(c["from"] == -1 for c in cases)
    assert any(c["step"] >= 2**33 for c in cases) and any("delays" in c["link"] for c in cases)
    for c in cases:
        code = {"sense": 1, "peer": 2, "actuate": 3}[c["channel"]]
        u1, u2 = uniforms(c["seed"], code, c["from"], c["to"], c["step"])
        assert bits((u1, u2)) == bits((c["u1"], c["u2"])), c
        m = latency_from_json({"seed": c["seed"], "links": [],
                               **{ch: c["link"] if ch == c["channel"] else
                                  {"delay": 0.0, "jitter": 0.0, "loss": 0.0}
                                  for ch in ("sense", "peer", "actuate")}})
        link = m.link(c["channel"], c["from"], c["to"])
        assert (u2 < link.loss) == c["lost"], c
        if not c["lost"]:
            assert bits(link.seconds(u1)) == bits(c["delay"]), c
        assert m.delivery(c["channel"], c["from"], c["to"], c["step"], c["dt"]) == \
            c["delivered"], c


def test_a_whole_params_reply():
    """The reply an agent decodes (params.json): it reads back to the spec it says."""
    reply = json.loads((VECTORS / "params.json").read_text())
    assert reply["version"] == 3 and reply["run"]["clock"] == "monotonic"
    params = decode_params(json.dumps(reply).encode())
    assert spec_to_json(params.spec) == reply["spec"]
    assert params.spec.latency.correlated  # stalls and bursts: the parts that need the table


def test_steps_of_a_delay_and_table_draws():
    for c in FATES["steps"]:
        assert steps(c["seconds"], c["dt"]) == c["steps"], c
    assert {"seconds": 0.07, "dt": 0.01, "steps": 7} in FATES["steps"]
    for c in FATES["tables"]:
        assert Table(tuple(c["values"]), tuple(c["weights"])).draw(c["u"]) == c["draw"], c


@pytest.mark.parametrize("case", FATES["models"], ids=lambda c: c["name"])
def test_latency_models_from_their_wire_form(case):
    """Every message's delivery step, every process's stalls and every lockstep wait of a
    model read as an agent reads it from the params reply."""
    m = latency_from_json(case["latency"])
    dt, n = case["dt"], case["steps"]
    for link in case["deliveries"]:
        got = [m.delivery(link["channel"], link["from"], link["to"], k, dt) for k in range(n)]
        assert got == link["delivered"], (link["channel"], link["from"], link["to"])
    for p in case["stalled"]:
        assert [int(m.schedule(p["process"], dt).stalled(k)) for k in range(n)] == \
            p["stalled"], p["process"]
    for w in case["min_delay_steps"]:
        assert m.min_delay_steps("peer", w["from"], w["to"], dt) == w["steps"], w


def test_the_models_hold_what_they_are_for():
    """The vectors exercise what they claim: losses, stalls that hold a message back, and
    (the third model) every part at once."""
    every = FATES["models"][2]
    delivered = [d for link in every["deliveries"] for d in link["delivered"]]
    assert None in delivered  # losses
    late = [d - k for link in every["deliveries"] for k, d in enumerate(link["delivered"])
            if d is not None]
    assert max(late) >= 3 and min(late) == 0
    assert all(any(p["stalled"]) for p in every["stalled"])  # every process stalls
    lat = every["latency"]
    assert {"stalls", "shared_stalls"} <= set(lat) and "bursts" in lat["peer"]
    assert "delays" in lat["actuate"] and any("bursts" in x for x in lat["links"])


def _command(c: dict):
    p = ControlParams(**c["control"])
    nbrs = [Neighbour(tuple(n["z"]), tuple(n["v"]), tuple(n["c"])) for n in c["neighbours"]]
    return control(tuple(c["z"]), tuple(c["v"]), nbrs, [tuple(o) for o in c["others"]], p)


def test_the_law_bit_for_bit():
    for c in LAW["cases"]:
        cmd = _command(c)
        assert bits(cmd.gamma) == bits(c["gamma"]), c["note"]
        assert bits(cmd.beta) == bits(c["beta"]), c["note"]
        assert bits(cmd.u) == bits(c["u"]), c["note"]
        assert list(cmd.active) == c["active"] and cmd.amax_active == c["amax"], c["note"]


def test_the_law_cases_reach_every_branch():
    cases = LAW["cases"]
    notes = {c["note"] for c in cases}
    assert {"rpa", "none", "rvf, smooth switch", "rvf, smooth saturation", "a_max bound",
            "rvf, a_max off"} <= notes
    assert sum(c["amax"] for c in cases) >= 256
    assert any(any(c["active"]) for c in cases if c["note"] == "rpa")
    # the smooth switch's band is reached: beta neither the step switch's nor zero
    smooth = [c for c in cases if c["note"] == "rvf, smooth switch" and any(c["active"])]
    step = [_command({**c, "control": {**c["control"], "switch": "step"}}) for c in smooth]
    assert any(bits(s.beta) != bits(c["beta"]) for s, c in zip(step, smooth, strict=True))
    assert LAW["counts"]["a_max_plain_formula_off"] > 0  # the loop of law.md is needed


def test_a_law_one_ulp_off_fails_the_vectors():
    """What the conformance kit's broken agent does (a_max one ulp low) moves vectors."""
    off = 0
    for c in (c for c in LAW["cases"] if c["amax"]):
        p = ControlParams(**c["control"])
        p = replace(p, a_max=math.nextafter(p.a_max, 0.0))
        nbrs = [Neighbour(tuple(n["z"]), tuple(n["v"]), tuple(n["c"]))
                for n in c["neighbours"]]
        cmd = control(tuple(c["z"]), tuple(c["v"]), nbrs, [tuple(o) for o in c["others"]], p)
        off += bits(cmd.u) != bits(c["u"])
    assert off > 100


def test_sensor_noise_and_the_prior():
    for c in SENSOR["noise"]:
        got = sensing.measured(tuple(c["z"]), c["seed"], c["sensing"], c["sensed"], c["step"],
                               c["noise"])
        assert bits(got) == bits(c["measured"]), c
    assert any(c["noise"] > 0 for c in SENSOR["noise"])
    for c in SENSOR["prior"]:
        pos = [(p["id"], tuple(p["z"])) for p in c["positions"]]
        got = [{"id": j, "z": list(z)} for j, z in sensing.prior(c["agent"], pos, c["range"])]
        assert got == c["prior"], c


def test_the_range_sensors_readings():
    """What the world's sensor sends each agent (world/sensing.py), as sensor.json says."""
    import numpy as np

    from agent.spec import AgentStart
    from world.sensing import RangeSensor

    cases = SENSOR["readings"]
    assert any(c["ranges"] for c in cases) and any(c["noise"] > 0 for c in cases)
    assert any(r["sensed"] for c in cases for r in c["readings"])
    for c in cases:
        ranges = tuple((r["id"], r["range"]) for r in c["ranges"])
        agents = tuple(AgentStart(p["id"], tuple(p["z"])) for p in c["positions"])
        spec = RunSpec(0.01, 1.0, ControlParams(), agents, (), LatencyModel(seed=c["seed"]),
                       Sensing("sensor", c["range"], c["noise"], ranges))
        z = np.array([p["z"] for p in c["positions"]])
        got = RangeSensor(spec).read(c["step"], z, z.tolist())
        want = [tuple((s["id"], tuple(s["z"])) for s in r["sensed"]) for r in c["readings"]]
        assert [tuple((j, tuple(q)) for j, q in r) for r in got] == want, c


@pytest.mark.parametrize("m", MESSAGES["messages"], ids=lambda m: f'{m["name"]}')
def test_messages_bytes_and_json(m):
    msg = from_json(m["name"], m["json"])
    assert msg.encode().hex() == m["hex"]
    assert bytes.fromhex(m["hex"])[2] == 3  # the header's version
    assert type(msg).decode(bytes.fromhex(m["hex"])).to_json() == m["json"]


def test_step_counts():
    for c in MESSAGES["step_counts"]:
        spec = RunSpec(c["dt"], c["duration"], ControlParams(), (), (), LatencyModel(),
                       Sensing())
        assert spec.steps == c["steps"], c
    assert {"duration": 0.025, "dt": 0.01, "steps": 2} in MESSAGES["step_counts"]


def test_report_delay_bins_and_figures():
    """README.md, "REPORT": the bins and how p50, p95, p99 are read from them."""
    from agent.delays import BINS, LinkDelays, bin_of

    assert BINS - 1 == 378  # the top bin the spec names
    for c in MESSAGES["delay_bins"]:
        assert bin_of(c["us"]) == c["bin"], c
    assert {c["bin"] for c in MESSAGES["delay_bins"]} >= {0, 1, 378}
    for d in MESSAGES["delay_figures"]:
        link = LinkDelays.from_json(d)
        assert link.to_json() == d  # p50, p95, p99 come from the histogram and max alone

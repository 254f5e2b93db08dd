"""Closed runs (issue 11, point 1): credentials, authentication and the access-control policy
of tools/launch/security.py, on real Zenoh sessions, each in its own OS process (tests/zactor.py).

The first part drives sessions directly: the world is a zactor peer with the world's config
(usrpwd dictionary + deny-by-default ACL) and the declarations world/node.py makes; agents and
listeners are zactor clients with theirs. The second part (end to end) runs the project's own
processes: ``formation launch``, ``formation credentials`` + ``formation world/agent
--credentials``, and ``--insecure`` runs, against the reference simulator.

How "it was dropped" is shown without sleeping (the fence): Zenoh keeps the order of the
messages of one transport (same priority, reliable). So a test sends the forbidden message,
then an allowed one (the fence) on the same session, and waits for the fence to arrive: had
the forbidden one passed, it would have arrived first. Publishers report their matching
status: a forbidden put made through a publisher that matches a subscriber was really sent by
the client (a stock client drops puts nobody subscribes to before they leave it: write-side
filtering), so it is the world that dropped it; the world's trace log confirms it where noted.
"""

from __future__ import annotations

import copy
import json
import os
import stat

import pytest

from agent.zenoh_bus import free_port
from tools.launch.security import SecurityError, secure_configs, write_private

from . import procs
from .actors import Actors
from .conftest import TWO, run_formation

RUN = f"t{os.getpid()}"
P = f"formation/{RUN}"
# 0 hears 1; 1 hears 0 and 2; 2 hears 1.  So 0 does NOT hear 2.
IDS = [0, 1, 2]
HEARS = {0: [1], 1: [0, 2], 2: [1]}
ACL_TRACE = {"RUST_LOG": "zenoh::net::routing::interceptor::access_control=trace"}


def endpoint(scheme: str = "tcp") -> str:
    return f"{scheme}/127.0.0.1:{free_port()}"


@pytest.fixture
def actors():
    a = Actors()
    yield a
    a.close_all()


@pytest.fixture
def sec(tmp_path):
    sr = secure_configs(RUN, IDS, HEARS, ["recorder", "viewer"], tmp_path / "secret",
                        endpoint=endpoint())
    yield sr
    sr.remove()


def start_world(actors, config_file, env=None):
    """A world that declares what world/node.py declares (cmd/* and report/* included)."""
    w = actors.start(config_file, "world", env=env)
    w.cmd("sub", id="cmd", key=f"{P}/cmd/*")
    w.cmd("sub", id="report", key=f"{P}/report/*")
    w.cmd("sub", id="all", key=f"{P}/**")  # to see anything that would get through
    w.cmd("queryable", id="params", key=f"{P}/params", reply="PARAMS")
    w.cmd("livesub", id="alive", key=f"{P}/alive/agent/*")
    w.cmd("livesub", id="ready", key=f"{P}/ready/**")
    w.cmd("token", id="token", key=f"{P}/alive/world")
    for i in IDS:
        w.cmd("pub", id=f"sense{i}", key=f"{P}/sense/{i}", express=True)
    w.cmd("pub", id="status", key=f"{P}/status")
    w.cmd("pub", id="state", key=f"{P}/state")
    return w


def synced(actor):
    """Return once the world has processed everything ``actor`` sent so far (declarations
    included): the reply to a query comes back over the same transport, after them."""
    assert [r["ok"] for r in actor.get("sync", f"{P}/params")] == ["PARAMS"]
    return actor


def start_agent(actors, sr, i):
    """An agent subscribing as agent/node.py does in sensor mode: its own sense, status, and
    the beacons and hellos of its in-neighbours, one exact key each. Returns once the world
    has them."""
    a = actors.start(sr.config_files[f"agent-{i}"], f"agent-{i}")
    a.cmd("sub", id="sense", key=f"{P}/sense/{i}")
    a.cmd("sub", id="status", key=f"{P}/status")
    for j in HEARS[i]:
        a.cmd("sub", id=f"beacon{j}", key=f"{P}/beacon/{j}")
        a.cmd("sub", id=f"hello{j}", key=f"{P}/hello/{j}")
    a.cmd("livesub", id="world", key=f"{P}/alive/world")
    for k in ("beacon", "cmd", "hello", "report"):
        a.cmd("pub", id=k, key=f"{P}/{k}/{i}")
    return synced(a)


def start_recorder(actors, sr):
    r = actors.start(sr.config_files["recorder"], "recorder")
    r.cmd("sub", id="all", key=f"{P}/**")
    r.cmd("livesub", id="world", key=f"{P}/alive/world")
    r.cmd("token", id="ready", key=f"{P}/ready/recorder")
    return synced(r)


def keys_of(actor, sub):
    return [s["key"] for s in actor.samples(sub)]


# --------------------------------------------------------------------------------------------
# Credentials on disk.


def test_credentials_private_and_random(sec):
    assert stat.S_IMODE(os.lstat(sec.dir).st_mode) == 0o700
    files = [p for p in sec.dir.rglob("*") if p.is_file()]
    assert files and all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in files)
    names = {"world", "agent-0", "agent-1", "agent-2", "recorder", "viewer"}
    assert set(sec.passwords) == names == set(sec.config_files)
    assert len(set(sec.passwords.values())) == len(names)
    assert all(len(p) >= 40 for p in sec.passwords.values())  # 32 random bytes
    lines = sec.dictionary_file.read_text().splitlines()
    assert sorted(lines) == sorted(f"{n}:{sec.passwords[n]}" for n in names - {"world"})
    for n in names:  # each file is the config of that principal, nobody else's password
        text = sec.config_files[n].read_text()
        assert json.loads(text) == sec.of(n)
        assert [m for m in names - {n} if sec.passwords[m] in text] == []
    w = sec.world
    assert w["mode"] == "peer" and w["scouting"]["multicast"]["enabled"] is False
    assert w["access_control"]["default_permission"] == "deny"
    assert all(c["scouting"]["multicast"]["enabled"] is False
               and c["connect"]["endpoints"] == [sec.endpoint] and c["mode"] == "client"
               for c in [*sec.agents.values(), *sec.listeners.values()])
    sec.remove()
    assert not sec.dir.exists()


def test_credentials_are_never_overwritten(tmp_path, sec):
    # an existing file is never replaced, nor a symlink followed
    before = {p: p.read_bytes() for p in sec.dir.iterdir() if p.is_file()}
    with pytest.raises(FileExistsError):
        secure_configs(RUN, IDS, HEARS, ["recorder", "viewer"], sec.dir)
    assert {p: p.read_bytes() for p in sec.dir.iterdir() if p.is_file()} == before
    target = tmp_path / "elsewhere"
    target.write_text("theirs")
    (tmp_path / "trap").mkdir(mode=0o700)
    (tmp_path / "trap" / "users.txt").symlink_to(target)
    with pytest.raises(OSError):
        secure_configs(RUN, IDS, HEARS, [], tmp_path / "trap")
    assert target.read_text() == "theirs"


def test_private_dir_refuses_open_directory(tmp_path):
    d = tmp_path / "open"
    d.mkdir(mode=0o755)
    os.chmod(d, 0o755)
    with pytest.raises(SecurityError, match="mode 0700"):
        secure_configs(RUN, IDS, HEARS, [], d)
    (tmp_path / "link").symlink_to(tmp_path)
    with pytest.raises(SecurityError, match="not a directory"):
        secure_configs(RUN, IDS, HEARS, [], tmp_path / "link")
    with pytest.raises(SecurityError, match="run id"):
        secure_configs("a/b", IDS, HEARS, [], tmp_path / "x")


# --------------------------------------------------------------------------------------------
# Authentication.


def _creds(sec, user, password):
    c = copy.deepcopy(sec.agents[1])
    if user is None:
        del c["transport"]["auth"]
    else:
        c["transport"]["auth"]["usrpwd"] = {"user": user, "password": password}
    return c


@pytest.mark.slow
@pytest.mark.parametrize("case", ["none", "wrong password", "unknown user",
                                  "another agent's password", "the world's credentials"])
def test_no_session_without_valid_credentials(actors, sec, tmp_path, case):
    start_world(actors, sec.config_files["world"])
    user, password = {
        "none": (None, None),
        "wrong password": ("agent-1", "not-the-password"),
        "unknown user": ("mallory", "x" * 43),
        "another agent's password": ("agent-1", sec.passwords["agent-0"]),
        "the world's credentials": ("world", sec.passwords["world"]),
    }[case]
    cfg = write_private(tmp_path / "bad.json5", json.dumps(_creds(sec, user, password)))
    a = actors.start(cfg, case, expect_open=False)
    ev = a.wait_open()
    assert ev["ev"] == "open_error"
    # What a refused client is told: the same words as when nothing listens at all.
    assert "Unable to connect to any of" in ev["error"]
    assert a.close() == 3


@pytest.mark.slow
def test_valid_credentials_open(actors, sec):
    start_world(actors, sec.config_files["world"])
    for name in ("agent-0", "recorder", "viewer"):
        actors.start(sec.config_files[name], name)


# --------------------------------------------------------------------------------------------
# What an authenticated agent may put.


@pytest.mark.slow
def test_agent_own_keys_pass_others_dropped(actors, sec):
    w = start_world(actors, sec.config_files["world"], env=ACL_TRACE)
    rec = start_recorder(actors, sec)
    a0 = start_agent(actors, sec, 0)  # hears 1: the victim's beacons
    a1 = start_agent(actors, sec, 1)
    mallory = start_agent(actors, sec, 2)  # agent 2, authenticated, spoofing agent 1
    for k in ("cmd", "beacon", "hello", "report"):
        mallory.cmd("pub", id=f"spoof-{k}", key=f"{P}/{k}/1")
        # The client knows of a subscriber (the world's cmd/* and report/*, the recorder's
        # <run>/**), so it does send what follows: whatever is dropped is dropped by the world.
        mallory.matching(f"spoof-{k}")
        mallory.cmd("put", pub=f"spoof-{k}", payload="SPOOF")
        mallory.cmd("put", key=f"{P}/{k}/1", payload="SPOOF")  # session.put too
    # Forbidden keys of every other kind: the world's own.
    for key in ("sense/1", "state", "status", "params"):
        mallory.cmd("put", key=f"{P}/{key}", payload="SPOOF")
    for key in ("cmd/1", "beacon/1", "state", "cmd/2"):  # deletes: not even its own keys
        mallory.cmd("delete", key=f"{P}/{key}")
    # Fences, then what 2 may do.
    for k in ("cmd", "beacon", "hello", "report"):
        mallory.matching(k)
        mallory.cmd("put", pub=k, payload="OWN")
    w.sample("cmd", key=f"{P}/cmd/2", payload="OWN")
    w.sample("report", key=f"{P}/report/2", payload="OWN")
    w.sample("all", key=f"{P}/hello/2", payload="OWN")
    rec.sample("all", key=f"{P}/beacon/2", payload="OWN")
    a1.sample("beacon2", payload="OWN")
    # The world saw the forbidden puts and denied them on ingress:
    w.wait_stderr(f"unauthorized to Put (ingress) on {P}/cmd/1")
    w.wait_stderr(f"unauthorized to Put (ingress) on {P}/beacon/1")
    # Nothing that says SPOOF reached anyone, and no delete either.
    for actor, sub in [(w, "cmd"), (w, "report"), (w, "all"), (rec, "all"), (a0, "beacon1"),
                       (a0, "hello1"), (a1, "sense"), (a1, "status")]:
        assert [s for s in actor.samples(sub) if s["payload"] == "SPOOF"
                or "DELETE" in s["kind"]] == [], actor.name
    # And agent 1's own keys still pass.
    a1.matching("cmd")
    a1.cmd("put", pub="cmd", payload="OWN")
    a1.cmd("put", pub="beacon", payload="OWN")
    w.sample("cmd", key=f"{P}/cmd/1", payload="OWN")
    a0.sample("beacon1", payload="OWN")


@pytest.mark.slow
def test_agent_cannot_declare_another_agents_tokens(actors, sec):
    w = start_world(actors, sec.config_files["world"], env=ACL_TRACE)
    rec = start_recorder(actors, sec)
    mallory = actors.start(sec.config_files["agent-2"], "agent-2")
    for key in ("alive/agent/1", "ready/agent/1", "ready/agent/0", "ready/recorder",
                "alive/world"):
        mallory.cmd("token", id=key, key=f"{P}/{key}")
    mallory.cmd("token", id="own-alive", key=f"{P}/alive/agent/2")  # fence
    mallory.cmd("token", id="own-ready", key=f"{P}/ready/agent/2")
    w.sample("alive", key=f"{P}/alive/agent/2", kind="SampleKind.PUT")
    w.sample("ready", key=f"{P}/ready/agent/2", kind="SampleKind.PUT")
    w.wait_stderr(f"unauthorized to Declare/Undeclare Liveliness Token (ingress) on "
                  f"{P}/ready/agent/1")
    assert keys_of(w, "alive") == [f"{P}/alive/agent/2"]
    # ready/recorder is there once: the recorder's own, not agent 2's.
    assert sorted(keys_of(w, "ready")) == [f"{P}/ready/agent/2", f"{P}/ready/recorder"]
    # Undeclaring a token is checked too: agent 2 dropping its own is seen (DELETE).
    mallory.cmd("undeclare", id="own-ready")
    w.sample("ready", key=f"{P}/ready/agent/2", kind="SampleKind.DELETE")
    rec.close()
    w.sample("ready", key=f"{P}/ready/recorder", kind="SampleKind.DELETE")


@pytest.mark.slow
def test_listener_cannot_put_anything(actors, sec):
    w = start_world(actors, sec.config_files["world"], env=ACL_TRACE)
    a1 = start_agent(actors, sec, 1)
    start_recorder(actors, sec)
    # A listener with no subscriber of its own (its own subscribers would match its own
    # publishers locally: a listener's session may fool itself, nobody else).
    viewer = actors.start(sec.config_files["viewer"], "viewer")
    keys = [f"{P}/{k}" for k in ("state", "status", "sense/1", "cmd/1", "beacon/1", "hello/1")]
    for n, key in enumerate(keys):
        viewer.cmd("pub", id=f"p{n}", key=key)
        viewer.cmd("put", pub=f"p{n}", payload="SPOOF")
        viewer.cmd("put", key=key, payload="SPOOF")
    viewer.cmd("token", id="fake-ready", key=f"{P}/ready/recorder")
    # Fence: a query goes through the same transport, after the puts.
    assert [r["ok"] for r in viewer.get("q", f"{P}/params")] == ["PARAMS"]
    # (After the fence: the viewer's own get would also ask its own queryable, locally.)
    viewer.cmd("queryable", id="fake", key=f"{P}/params", reply="FAKE")
    w.wait_stderr(f"unauthorized to Declare/Undeclare Queryable (ingress) on {P}/params")
    # A stock client does not even send them: the world never told it of a subscriber.
    assert [e for e in viewer.events if e["ev"] == "matching" and e["matching"]] == []
    for actor, sub in [(w, "all"), (a1, "sense"), (a1, "status"), (a1, "beacon0")]:
        assert [s for s in actor.samples(sub) if s["payload"] == "SPOOF"] == []
    assert [r["ok"] for r in a1.get("q", f"{P}/params")] == ["PARAMS"]
    assert [e for e in viewer.events if e["ev"] == "query"] == []
    assert keys_of(w, "ready") == [f"{P}/ready/recorder"]  # the recorder's, once


@pytest.mark.slow
def test_listener_puts_are_dropped_by_the_world(actors, sec, tmp_path):
    """A modified listener client that sends anyway (simulated by letting it learn of the
    subscribers: egress declare_subscriber on <run>/**, no put right) is stopped by the
    world's ingress rule."""
    world = copy.deepcopy(sec.world)
    acl = world["access_control"]
    acl["rules"].append({"id": "leak-decl", "permission": "allow", "flows": ["egress"],
                         "messages": ["declare_subscriber"], "key_exprs": [f"{P}/**"]})
    next(p for p in acl["policies"] if p["id"] == "recorder")["rules"].append("leak-decl")
    wf = write_private(tmp_path / "world-leaky.json5", json.dumps(world))
    w = start_world(actors, wf, env=ACL_TRACE)
    a1 = start_agent(actors, sec, 1)
    rec = start_recorder(actors, sec)
    for k in ("state", "status", "sense/1", "cmd/1"):
        rec.cmd("pub", id=k, key=f"{P}/{k}")
        rec.matching(k)  # now the client does send
        rec.cmd("put", pub=k, payload="SPOOF")
    assert [r["ok"] for r in rec.get("q", f"{P}/params")] == ["PARAMS"]  # fence
    w.wait_stderr(f"unauthorized to Put (ingress) on {P}/state")
    w.wait_stderr(f"unauthorized to Put (ingress) on {P}/sense/1")
    for actor, sub in [(w, "all"), (w, "cmd"), (a1, "sense"), (a1, "status")]:
        assert actor.samples(sub) == []


@pytest.mark.slow
def test_fake_params_queryable_is_not_reachable(actors, sec):
    w = start_world(actors, sec.config_files["world"], env=ACL_TRACE)
    mallory = actors.start(sec.config_files["agent-2"], "agent-2")
    mallory.cmd("queryable", id="fake", key=f"{P}/params", reply="FAKE")
    mallory.cmd("token", id="fence", key=f"{P}/alive/agent/2")
    w.sample("alive", key=f"{P}/alive/agent/2")
    a1 = start_agent(actors, sec, 1)
    replies = a1.get("q", f"{P}/params")  # target ALL: every queryable the world knows
    assert [r["ok"] for r in replies] == ["PARAMS"]
    assert [e for e in mallory.events if e["ev"] == "query"] == []
    w.wait_stderr(f"unauthorized to Declare/Undeclare Queryable (ingress) on {P}/params")


# --------------------------------------------------------------------------------------------
# What must flow does.


@pytest.mark.slow
def test_beacons_route_to_those_who_hear(actors, sec):
    w = start_world(actors, sec.config_files["world"])
    a = {i: start_agent(actors, sec, i) for i in IDS}
    # Agent 0 also tries to listen to agent 2, which it may not hear.
    a[0].cmd("sub", id="beacon2", key=f"{P}/beacon/2")
    a[0].cmd("sub", id="beacon*", key=f"{P}/beacon/*")
    a[0].cmd("sub", id="everything", key=f"{P}/**")
    for i in IDS:
        a[i].matching("beacon")
        a[i].cmd("put", pub="beacon", payload=f"B{i}")
        a[i].matching("hello")
        a[i].cmd("put", pub="hello", payload=f"H{i}")
    for i in IDS:
        for j in HEARS[i]:
            a[i].sample(f"beacon{j}", key=f"{P}/beacon/{j}", payload=f"B{j}")
            a[i].sample(f"hello{j}", key=f"{P}/hello/{j}", payload=f"H{j}")
    # The world forwards 2's beacon to agent 1 (seen above); then it puts status, which
    # reaches agent 0 after anything the world sent it before.
    w.cmd("put", pub="status", payload="running")
    a[0].sample("status", payload="running")
    # Nothing of agent 2 reached agent 0, whatever it subscribed to. (Its beacon/* and **
    # subscribers were refused by the world, but they still get, inside agent 0's session,
    # what its allowed subscribers receive, and what agent 0 publishes itself.)
    got = [s["key"] for s in a[0].samples()]
    assert not [k for k in got if k.endswith("/2")], got
    assert keys_of(a[0], "beacon1") == [f"{P}/beacon/1"]  # exactly once


@pytest.mark.slow
def test_world_puts_replies_and_liveliness_reach(actors, sec):
    w = start_world(actors, sec.config_files["world"])
    rec = start_recorder(actors, sec)
    a = {i: start_agent(actors, sec, i) for i in IDS}
    for i in IDS:
        a[i].sample("world", key=f"{P}/alive/world", kind="SampleKind.PUT")
        a[i].cmd("token", id="alive", key=f"{P}/alive/agent/{i}")
        a[i].cmd("token", id="ready", key=f"{P}/ready/agent/{i}")
        assert [r["ok"] for r in a[i].get("q", f"{P}/params")] == ["PARAMS"]
    rec.sample("world", key=f"{P}/alive/world", kind="SampleKind.PUT")
    assert [r["ok"] for r in rec.get("q", f"{P}/params")] == ["PARAMS"]
    for i in IDS:
        w.sample("alive", key=f"{P}/alive/agent/{i}")
        w.sample("ready", key=f"{P}/ready/agent/{i}")
        w.matching(f"sense{i}")
        w.cmd("put", pub=f"sense{i}", payload=f"S{i}")
    w.sample("ready", key=f"{P}/ready/recorder")
    w.cmd("put", pub="status", payload="running")
    w.cmd("put", pub="state", payload="STATE")
    for i in IDS:
        assert a[i].sample("sense", payload=f"S{i}")["key"] == f"{P}/sense/{i}"
        a[i].sample("status", payload="running")
    # Each agent gets its own sense only; the recorder gets everything.
    rec.sample("all", key=f"{P}/state", payload="STATE")
    for i in IDS:
        rec.sample("all", key=f"{P}/sense/{i}")
        assert keys_of(a[i], "sense") == [f"{P}/sense/{i}"]
    # The world going away is seen by agents (token DELETE).
    w.close()
    a[1].sample("world", key=f"{P}/alive/world", kind="SampleKind.DELETE")


@pytest.mark.slow
def test_world_declarations_must_reach_publishers(actors, tmp_path):
    """Pitfall: without an egress declare_subscriber rule matching the *world's subscriber
    key* (cmd/* here), an agent's own allowed puts never leave the agent: the client only
    sends what it knows someone subscribes to (write-side filtering)."""
    sr = secure_configs(RUN, IDS, HEARS, [], tmp_path / "s", world_wildcard_subs=False,
                        endpoint=endpoint())
    w = start_world(actors, sr.config_files["world"])  # subscribes cmd/* and <run>/**
    a1 = start_agent(actors, sr, 1)
    # Write-side filtering starts once the world has answered the publisher's interest (a
    # put made before may still go out). The reply to a query comes after that answer.
    assert [r["ok"] for r in a1.get("q0", f"{P}/params")] == ["PARAMS"]
    a1.cmd("put", pub="cmd", payload="LOST")
    a1.cmd("put", key=f"{P}/cmd/1", payload="LOST")
    assert [r["ok"] for r in a1.get("q", f"{P}/params")] == ["PARAMS"]  # fence
    assert w.samples("cmd") == [] and w.samples("all") == []
    assert not [e for e in a1.events if e["ev"] == "matching" and e["id"] == "cmd"]
    # A world that subscribes to each agent's exact cmd key does get them.
    w.cmd("sub", id="cmd1", key=f"{P}/cmd/1")
    a1.matching("cmd")
    a1.cmd("put", pub="cmd", payload="OK")
    w.sample("cmd1", payload="OK")


@pytest.mark.slow
@pytest.mark.parametrize("style", ["exact", "wildcard"])
def test_hear_all_styles_agree(actors, tmp_path, style):
    """hear="all" as agent/node.py subscribes in beacons mode (beacon/*, hello/*), with the
    rules written with exact keys or with wildcards plus a deny on sense/<i>: same
    outcomes."""
    sr = secure_configs(RUN, IDS, HEARS, ["recorder"], tmp_path / "s", hear="all",
                        key_style=style, endpoint=endpoint())
    w = start_world(actors, sr.config_files["world"])
    a = {}
    for i in IDS:
        a[i] = actors.start(sr.config_files[f"agent-{i}"], f"agent-{i}")
        a[i].cmd("sub", id="beacons", key=f"{P}/beacon/{'*' if style == 'wildcard' else 0}")
        a[i].cmd("sub", id="sense", key=f"{P}/sense/{i}")
        a[i].cmd("pub", id="beacon", key=f"{P}/beacon/{i}")
        synced(a[i])
    a[0].matching("beacon")
    a[0].cmd("put", pub="beacon", payload="B0")
    for i in (1, 2):
        a[i].sample("beacons", key=f"{P}/beacon/0", payload="B0")
    # The wildcard rule allows formation/<run>/*/2 for agent 2: the deny on sense/2 wins.
    a[2].cmd("put", key=f"{P}/sense/2", payload="SPOOF")
    a[2].cmd("put", key=f"{P}/sense/1", payload="SPOOF")
    a[2].cmd("put", key=f"{P}/cmd/1", payload="SPOOF")
    a[2].cmd("put", key=f"{P}/cmd/2", payload="OWN")  # fence
    w.sample("cmd", key=f"{P}/cmd/2", payload="OWN")
    assert [s for s in w.samples("all") if s["payload"] == "SPOOF"] == []
    assert a[1].samples("sense") == []
    # (agent 2's own subscriber on sense/2 does get its SPOOF: local delivery in its own
    # session, which no ACL sees; an agent can only fool itself.)
    rules = sr.world["access_control"]["rules"]
    assert any("*" in k for r in rules for k in r["key_exprs"])
    if style == "exact":  # wildcards only in declarations and the listener's subscription
        assert all("*" not in k for r in rules if r["messages"] != ["declare_subscriber"]
                   for k in r["key_exprs"])


# --------------------------------------------------------------------------------------------
# Where a deny shows.


@pytest.mark.slow
def test_denies_are_silent_by_default_and_not_counted(actors, sec, tmp_path):
    """At zenoh's default log level (error) a denied put leaves no trace; this build of
    zenoh-python has no drop counters (no "stats" feature): the admin space's metrics hold
    the build info only."""
    world = copy.deepcopy(sec.world)
    world["adminspace"] = {"enabled": True, "permissions": {"read": True, "write": False}}
    wf = write_private(tmp_path / "world-admin.json5", json.dumps(world))
    w = start_world(actors, wf)
    mallory = start_agent(actors, sec, 2)
    mallory.cmd("pub", id="spoof", key=f"{P}/cmd/1")
    mallory.matching("spoof")
    for _ in range(10):
        mallory.cmd("put", pub="spoof", payload="SPOOF")
    mallory.matching("cmd")
    mallory.cmd("put", pub="cmd", payload="OWN")
    w.sample("cmd", key=f"{P}/cmd/2", payload="OWN")
    assert "".join(w.stderr) == ""
    zid = w.wait_open()["zid"]
    metrics = [r["ok"] for r in w.get("m", f"@/{zid}/peer/metrics")]
    assert len(metrics) == 1 and "zenoh_build_info" in metrics[0]
    assert "drop" not in metrics[0].lower() and "access" not in metrics[0].lower()
    # With the admin space on, a client still cannot read it (deny by default).
    assert mallory.get("m", f"@/{zid}/**") == []


# --------------------------------------------------------------------------------------------
# TLS (for runs across hosts): mutual TLS, certificate common names as ACL subjects.


@pytest.fixture
def tls_sec(tmp_path):
    sr = secure_configs(RUN, IDS, HEARS, ["recorder"], tmp_path / "secret",
                        endpoint=endpoint("tls"), tls_addresses=["127.0.0.1"])
    yield sr
    sr.remove()


def _variant(sr, tmp_path, name, change):
    c = copy.deepcopy(sr.agents[1])
    change(c["transport"])
    return write_private(tmp_path / f"{name}.json5", json.dumps(c))


@pytest.mark.slow
def test_mtls_session_acl_and_audit(actors, tls_sec):
    sr = tls_sec
    tls = sr.world["transport"]["link"]["tls"]
    assert tls["enable_mtls"] is True and sr.agents[1]["transport"]["link"]["tls"][
        "enable_mtls"] is True
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in (sr.dir / "tls").iterdir())
    # the CA's key is written nowhere: nobody can mint another certificate for the run
    assert [p.name for p in (sr.dir / "tls").iterdir() if p.name.startswith("ca")] == ["ca.pem"]
    w = start_world(actors, sr.config_files["world"])
    w.cmd("transports", id="t")
    a1 = start_agent(actors, sr, 1)
    a0 = start_agent(actors, sr, 0)
    a1.matching("cmd")
    a1.cmd("put", pub="cmd", payload="OWN")
    w.sample("cmd", key=f"{P}/cmd/1", payload="OWN")
    a1.cmd("put", pub="beacon", payload="B1")
    a0.sample("beacon1", payload="B1")
    # The world knows who is on each link: the certificate's common name.
    w.cmd("links")
    links = w.wait(lambda e: e["ev"] == "links")["links"]
    assert sorted(lk["auth"] for lk in links) == ["agent-0", "agent-1"]
    assert all(lk["dst"].startswith("tls/127.0.0.1:") for lk in links)
    assert len([e for e in w.events if e["ev"] == "transport"]) == 2


@pytest.mark.slow
@pytest.mark.parametrize("case", ["no certificate", "certificate but no enable_mtls",
                                  "certificate of another CA", "world not trusted",
                                  "wrong password", "plain tcp"])
def test_tls_refusals(actors, tls_sec, tmp_path, case):
    sr = tls_sec
    other = secure_configs(RUN, IDS, HEARS, [], tmp_path / "other",
                           endpoint=sr.endpoint, tls_addresses=["127.0.0.1"])

    def change(t):
        tls = t["link"]["tls"]
        if case == "no certificate":
            del tls["connect_certificate"], tls["connect_private_key"]
        elif case == "certificate but no enable_mtls":
            tls["enable_mtls"] = False  # zenoh then does not present the certificate
        elif case == "certificate of another CA":
            tls["connect_certificate"] = str(other.tls.certs["agent-1"][0])
            tls["connect_private_key"] = str(other.tls.certs["agent-1"][1])
        elif case == "world not trusted":  # as if someone else answered on the endpoint
            tls["root_ca_certificate"] = str(other.tls.ca)
        elif case == "wrong password":
            t["auth"]["usrpwd"]["password"] = sr.passwords["agent-0"]

    cfg = _variant(sr, tmp_path, "variant", change)
    if case == "plain tcp":
        c = json.loads(cfg.read_text())
        c["connect"]["endpoints"] = [sr.endpoint.replace("tls/", "tcp/")]
        c["transport"].pop("link")
        cfg = write_private(tmp_path / "tcp.json5", json.dumps(c))
    start_world(actors, sr.config_files["world"])
    a = actors.start(cfg, case, expect_open=False)
    assert a.wait_open()["ev"] == "open_error"
    assert a.close() == 3


@pytest.mark.slow
def test_certificate_and_user_must_name_the_same_principal(actors, tls_sec, tmp_path):
    """agent-1's password with agent-0's certificate: TLS and usrpwd both succeed, so the
    session opens, but no ACL subject matches (a subject ANDs username and common name): the
    world applies its default, deny, to everything it sends."""
    sr = tls_sec

    def change(t):
        t["link"]["tls"]["connect_certificate"] = str(sr.tls.certs["agent-0"][0])
        t["link"]["tls"]["connect_private_key"] = str(sr.tls.certs["agent-0"][1])

    w = start_world(actors, sr.config_files["world"], env={"RUST_LOG": "info"})
    w.cmd("transports", id="t")
    mixed = actors.start(_variant(sr, tmp_path, "mixed", change), "mixed")
    zid = mixed.wait_open()["zid"]
    w.wait_stderr(f"{zid} did not match any configured ACL subject")
    for key in ("cmd/0", "cmd/1", "beacon/0", "beacon/1", "state"):
        mixed.cmd("put", key=f"{P}/{key}", payload="SPOOF")
    mixed.cmd("token", id="t", key=f"{P}/alive/agent/1")
    mixed.close()
    # Fence: the world sees the transport close after everything sent before it.
    w.wait(lambda e: e["ev"] == "transport" and e["zid"] == zid and "DELETE" in e["kind"])
    assert w.samples() == []


# ============================================================================================
# End to end: the project's own processes, closed or open, against the reference simulator.

NAN, INF = float("nan"), float("inf")
E2E_SETS = ["scenario.duration=8"]  # 800 steps: long enough to attack while it runs


def reference(overrides=E2E_SETS):
    from world import scenario, simulator

    return simulator.simulate(scenario.load(TWO, list(overrides)))


def same_as_reference(saved, overrides=E2E_SETS) -> bool:
    from world.trajectory import Trajectory

    return Trajectory.load(saved).same_as(reference(overrides))


def set_args(overrides=E2E_SETS) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def plausible_spoofs(keys, victim: int, other: int, k: int, n: int = 200) -> dict[str, list]:
    """Messages that would steer the run if they were applied: well-formed, finite, inside
    the run's window, for agent ``victim``, from step k on (what the issue's probes sent)."""
    from agent.protocol import BeaconMsg, CommandMsg, Sense, Status, world_state

    steps = range(k, k + n)
    return {
        # (||u|| = 1.98: within the a_max = 2 the law bounds u by, as an honest command is)
        keys.cmd(victim): [CommandMsg(victim, s, 0, (1.4, -1.4), (1.4, -1.4), (0.0, 0.0),
                                      False, ()).encode() for s in steps],
        keys.beacon(victim): [BeaconMsg(victim, s, s, 0, (52.9, 51.1), (0.0, 0.0)).encode()
                              for s in steps],
        keys.sense(victim): [Sense(victim, s, s * 0.01, 0, (30.0, 30.0), (1.0, 1.0),
                                   ((other, (30.1, 30.0)),)).encode() for s in steps],
        keys.state: [world_state(s, s * 0.01, [victim, other], [[0.0, 0.0], [0.05, 0.0]],
                                 [[0.0, 0.0]] * 2, [[0.0, 0.0]] * 2).encode() for s in steps],
        keys.status: [Status("done", s, {"min_distance": 0.0038}).encode() for s in steps[:3]],
    }


def nan_spoofs(keys, victim: int, other: int, k: int) -> dict[str, list]:
    """The same kinds with non-finite values."""
    from agent.protocol import BeaconMsg, CommandMsg, Sense, world_state

    return {
        keys.cmd(victim): [CommandMsg(victim, k + 2, 0, (NAN, 0.0), (0.0, 0.0), (0.0, 0.0),
                                      False, ()).encode(),
                           CommandMsg(victim, k + 2, 0, (1.0, 0.0), (INF, 0.0), (0.0, 0.0),
                                      False, ()).encode()],
        keys.beacon(victim): [BeaconMsg(victim, k + 2, k, 0, (NAN, 1.0), (0.0, 0.0)).encode()],
        keys.sense(victim): [Sense(victim, k + 2, 0.0, 0, (1.0, NAN), (0.0, 0.0)).encode()],
        keys.state: [world_state(k, 0.0, [victim, other], [[NAN, 0.0], [0.0, 0.0]],
                                 [[0.0, 0.0]] * 2, [[0.0, 0.0]] * 2).encode()],
    }


class WorldProcess:
    """``formation world ... --events`` started by hand: its JSON lines, read as they come."""

    def __init__(self, *args) -> None:
        import queue
        import threading

        self.proc = procs.start("world", *args, "--events")
        self.events: list[dict] = []
        self._q: queue.Queue = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                self._q.put(json.loads(line))
            except ValueError:
                pass
        self._q.put(None)

    def wait(self, pred, timeout: float = 60.0, what: str = "an event") -> dict:
        import queue
        import time

        for ev in self.events:
            if pred(ev):
                return ev
        deadline = time.monotonic() + timeout
        while True:
            try:
                ev = self._q.get(timeout=max(deadline - time.monotonic(), 0.001))
            except queue.Empty:
                raise AssertionError(f"world: no {what} within {timeout} s; "
                                     f"events {self.events[-5:]}") from None
            if ev is None:
                raise AssertionError(f"world exited before {what}")
            self.events.append(ev)
            if pred(ev):
                return ev

    def at_step(self, min_step: int, timeout: float = 60.0) -> int:
        """Block until the world reports progress at ``min_step`` or later; that step."""
        return self.wait(lambda e: e.get("event") == "progress" and e["step"] >= min_step,
                         timeout, f"progress to step {min_step}")["step"]

    def stop(self) -> str:
        """Make sure it is gone (SIGKILL by pid if it still runs); its stderr."""
        import signal

        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self._reader.join(10)
        err = self.proc.stderr.read()
        self.proc.stdout.close()
        self.proc.stderr.close()
        return err


@pytest.mark.slow
def test_an_outsider_cannot_even_open_a_session_and_the_closed_run_is_the_reference(tmp_path):
    """`formation launch` (closed by default): a client without the run's credentials, or
    with guessed ones, trying all through the run, never gets a session, so none of its
    spoofed or NaN messages or fake tokens can be sent; the run is the reference bit for
    bit. (The same spoofs do steer an open run: the next test.)"""
    import zenoh

    from agent.protocol import Keys

    saved = tmp_path / "closed.npz"
    launcher = procs.start("launch", TWO, *set_args(), "--save", saved, "--json", "--no-record")
    attempts: dict[str, int] = {}
    try:
        found = procs.run_processes(launcher, 2)
        assert found["credentials"], "the launch is not closed"
        procs.wait_step(found, min_step=1)  # the world listens and runs: an insider sees it
        keys = Keys(found["run"])

        def guessed(user):
            c = procs.client_config(found["endpoint"])
            c.insert_json5("transport/auth/usrpwd",
                           json.dumps({"user": user, "password": "guess" * 9}))
            return c

        outsiders = {"no credentials": lambda: procs.client_config(found["endpoint"]),
                     "agent-1, guessed password": lambda: guessed("agent-1"),
                     "recorder, guessed password": lambda: guessed("recorder")}
        while launcher.poll() is None:
            for who, conf in outsiders.items():
                try:
                    session = zenoh.open(conf())
                except zenoh.ZError as exc:
                    assert "Unable to connect" in str(exc)
                    attempts[who] = attempts.get(who, 0) + 1
                    continue
                with session:  # it must not happen; if it does, show what it could do
                    for key, payloads in plausible_spoofs(keys, 1, 2, 1).items():
                        for p in payloads:
                            session.put(key, p)
                raise AssertionError(f"an outsider ({who}) opened a session with the world")
            try:
                launcher.wait(timeout=0.05)
            except Exception:
                pass
        out, err = launcher.communicate(timeout=120)
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    print(f"refused sessions during the run: {attempts}")
    assert set(attempts) == set(outsiders) and min(attempts.values()) >= 2
    summary = json.loads(out)
    assert summary["security"].startswith("closed")
    assert summary["malformed_messages"] == 0
    assert same_as_reference(saved)


@pytest.mark.slow
def test_the_same_spoofs_steer_an_open_run(tmp_path):
    """The control: against an --insecure run, the outsider's plausible commands for agent 1
    get in and change the trajectory (so the equality above is not vacuous), and the summary
    says the run was open."""
    import zenoh

    from agent.protocol import Keys

    saved = tmp_path / "open.npz"
    launcher = procs.start("launch", TWO, *set_args(), "--save", saved, "--json", "--no-record",
                           "--insecure")
    try:
        found = procs.run_processes(launcher, 2)
        assert found["credentials"] is None
        with zenoh.open(procs.client_config(found["endpoint"])) as session:
            k = procs.wait_step(found, min_step=1)
            for p in plausible_spoofs(Keys(found["run"]), 1, 2, k + 20)[Keys(found["run"]).cmd(1)]:
                session.put(Keys(found["run"]).cmd(1), p)
            out, err = launcher.communicate(timeout=120)
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    summary = json.loads(out)
    assert summary["security"].startswith("open (--insecure)")
    assert not same_as_reference(saved)


def _hexes(payloads) -> list[str]:
    return [p.hex() for p in payloads]


@pytest.mark.slow
def test_an_authenticated_agent_cannot_speak_for_another(tmp_path):
    """A run started by hand from `formation credentials`: the world, agents 1 and 2, and a
    rogue process holding agent 2's own credentials (as a compromised agent host would). The
    rogue publishes, through publishers that match subscribers (so its client really sends
    them), agent 1's commands and beacons, senses, states and a "done" status, plausible and
    NaN; it declares agent 1's tokens and a params queryable of another scenario. The world
    drops all of it (a listener of the run sees none of it before the rogue's fence, an
    allowed hello/2), counts nothing as malformed (nothing reached it), and the run is the
    reference bit for bit."""
    from agent.protocol import Hello, Keys, encode_params
    from world import scenario

    port = free_port()
    creds = tmp_path / "creds"
    r = run_formation("credentials", TWO, *set_args(), "--out", creds, "--run", RUN,
                      "--endpoint", f"tcp/127.0.0.1:{port}")
    assert r.returncode == 0, r.stderr
    keys = Keys(RUN)
    saved = tmp_path / "run.npz"
    actors = Actors()
    world = WorldProcess(TWO, *set_args(), "--run", RUN, "--credentials", creds, "--save",
                         saved)
    agents = []
    try:
        world.wait(lambda e: e.get("event") == "listening", what="listening")
        observer = actors.start(creds / "viewer.json5", "observer")  # a listener of the run
        observer.cmd("sub", id="all", key=f"{P}/**")
        rogue = actors.start(creds / "agent-2.json5", "rogue")
        # Before the agents exist: agent 1's tokens, then its own ready token. Had agent 1's
        # passed, the world would start now, with nobody there, and the run would fail.
        rogue.cmd("token", id="fake-alive-1", key=keys.agent_alive(1))
        rogue.cmd("token", id="fake-ready-1", key=keys.agent_ready(1))
        rogue.cmd("token", id="own-ready-2", key=keys.agent_ready(2))
        other = scenario.load(TWO, [*E2E_SETS, "controller.epsilon=3"])
        fake = encode_params(other.run_spec(), other.resolved, {"mode": "lockstep"})
        rogue.cmd("queryable", id="fake-params", key=keys.params, reply=fake.decode())
        assert world.wait(lambda e: e.get("event") == "agents")["ready"] == 1  # its own only
        agents = [procs.start("agent", "--run", RUN, "--id", str(a), "--credentials", creds)
                  for a in (1, 2)]
        k = world.at_step(1)
        spoofs = plausible_spoofs(keys, 1, 2, k + 10)
        for key, payloads in nan_spoofs(keys, 1, 2, k).items():
            spoofs[key] += payloads
        for n, (key, payloads) in enumerate(spoofs.items()):
            rogue.cmd("pub", id=f"spoof{n}", key=key)
            rogue.matching(f"spoof{n}")  # someone subscribes: the client does send
            rogue.cmd("puts", pub=f"spoof{n}", hexes=_hexes(payloads))
            rogue.cmd("puts", key=key, hexes=_hexes(payloads[:5]))  # session.put too
        # The fence: an allowed hello/2 (the real agent 2 said its last hello before step 0).
        def hellos():
            return len([e for e in observer.samples("all") if e["key"] == keys.hello(2)])

        before = hellos()
        rogue.cmd("put", key=keys.hello(2), hex=Hello(2).encode().hex())
        observer.wait(lambda e: hellos() > before, what="the rogue's fence")
        sent = {h for payloads in spoofs.values() for h in _hexes(payloads)}
        assert [s["key"] for s in observer.samples("all") if s["hex"] in sent] == []
        rogue.close()  # its tokens go: had agent 1's been accepted, agent 1 would "leave"
        done = world.wait(lambda e: e.get("event") in ("done", "error"), 120, "the end")
        assert done["event"] == "done", done
        for a in agents:
            _, err = a.communicate(timeout=30)
            assert a.returncode == 0, err
        assert world.proc.wait(timeout=30) == 0
    finally:
        actors.close_all()
        for a in agents:
            procs.stop(a)
        world.stop()
    assert done["summary"]["malformed_messages"] == 0
    assert same_as_reference(saved)


def malformed(keys, a: int, o: int, k: int) -> tuple[list, list]:
    """What an outsider may send an open run that is *not* a message of the run: non-finite
    values, steps outside the run's window (800 steps), ids the run does not have, payloads
    bigger than the run can send. (world's, agent a's): (key, payload) pairs; the world reads
    cmd/*, agent a its sense, the beacons and hellos of o, and the status."""
    from agent.protocol import BeaconMsg, CommandMsg, Hello, Sense

    def cmd(agent=a, step=k + 3, u=(1.0, 0.0), gamma=(0.0, 0.0), stamp=-1, active=(),
            heard=()):
        return CommandMsg(agent, step, 0, u, gamma, (0.0, 0.0), False, active, stamp,
                          heard).encode()

    def beacon(agent=o, step=k + 3, sensed=k, z=(1.0, 1.0)):
        return BeaconMsg(agent, step, sensed, 0, z, (0.0, 0.0)).encode()

    def sense(agent=a, step=k + 3, z=(1.0, 1.0), sensed=()):
        return Sense(agent, step, step * 0.01, 0, z, (0.0, 0.0), sensed).encode()

    world = [(keys.cmd(a), p) for p in (
        cmd(u=(NAN, 0.0)), cmd(u=(0.0, INF)), cmd(gamma=(-INF, 0.0)),  # non-finite
        cmd(step=10**15), cmd(step=-5), cmd(step=800), cmd(stamp=k + 9),  # outside the window
        cmd(agent=o), cmd(active=(99,)), cmd(heard=((99, k),)),  # ids that do not fit
        cmd(active=tuple(range(200))),  # bigger than any command of the run
    )] + [(keys.cmd(99), cmd(agent=99)), (keys.cmd("x"), cmd())]  # agents the run has not
    agent = [(keys.sense(a), p) for p in (
        sense(z=(NAN, 0.0)), sense(sensed=((o, (INF, 0.0)),)),
        sense(step=10**15), sense(step=-1), sense(step=800),
        sense(agent=o), sense(sensed=((99, (0.0, 0.0)),)),
        sense(sensed=tuple((j, (0.0, 0.0)) for j in range(3, 300))),  # bigger than any
    )] + [(keys.beacon(o), p) for p in (
        beacon(z=(NAN, 0.0)), beacon(step=10**15), beacon(step=-3), beacon(step=800),
        beacon(sensed=k + 7), beacon(agent=a),
    )] + [(keys.hello(o), Hello(a).encode()), (keys.hello(o), Hello(o).encode() + b"\0")]
    return world, agent


@pytest.mark.slow
def test_an_open_run_counts_and_drops_what_is_not_a_message_of_the_run(tmp_path):
    """--insecure: an outsider gets in, but NaN, out-of-window, foreign-id and oversized
    messages on every key the processes read are counted as malformed where they arrive
    (the world's summary per key; each agent's REPORT) and dropped: the run is the reference
    bit for bit."""
    import zenoh

    from agent.protocol import Keys, Report

    saved = tmp_path / "open.npz"
    launcher = procs.start("launch", TWO, *set_args(), "--save", saved, "--json", "--no-record",
                           "--insecure")
    reports = []
    try:
        found = procs.run_processes(launcher, 2)
        keys = Keys(found["run"])
        with zenoh.open(procs.client_config(found["endpoint"])) as session:
            sub = session.declare_subscriber(
                keys.report("*"), lambda s: reports.append(Report.decode(s.payload.to_bytes())))
            k = procs.wait_step(found, min_step=1)
            sent_world, sent_agents = [], {}
            for a, o in ((1, 2), (2, 1)):
                w, ag = malformed(keys, a, o, k)
                sent_world += w
                sent_agents[a] = ag
                for key, payload in w + ag:
                    session.put(key, payload)
            out, err = launcher.communicate(timeout=120)
            sub.undeclare()
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    summary = json.loads(out)
    expected = {}
    for key, _ in sent_world:
        expected[key] = expected.get(key, 0) + 1
    assert summary["malformed_by_key"] == expected
    assert summary["malformed_messages"] == len(sent_world)
    by_agent = {r.agent: r.malformed for r in reports}
    assert by_agent == {a: len(m) for a, m in sent_agents.items()}
    # and the summary says so too
    assert summary["malformed_at_agents"] == {str(a): len(m) for a, m in sent_agents.items()}
    print(f"malformed: world {len(sent_world)} (by key {summary['malformed_by_key']}), "
          f"agents {by_agent}")
    assert same_as_reference(saved)


@pytest.mark.slow
def test_a_status_outside_the_run_is_dropped_too(tmp_path):
    import zenoh

    from agent.protocol import Keys, Report, Status

    saved = tmp_path / "open.npz"
    launcher = procs.start("launch", TWO, *set_args(), "--save", saved, "--json", "--no-record",
                           "--insecure")
    reports = []
    try:
        found = procs.run_processes(launcher, 2)
        keys = Keys(found["run"])
        with zenoh.open(procs.client_config(found["endpoint"])) as session:
            sub = session.declare_subscriber(
                keys.report("*"), lambda s: reports.append(Report.decode(s.payload.to_bytes())))
            procs.wait_step(found, min_step=1)
            for step in (10**15, -3):
                session.put(keys.status, Status("done", step, {}).encode())
            out, err = launcher.communicate(timeout=120)
            sub.undeclare()
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    assert {r.agent: r.malformed for r in reports} == {1: 2, 2: 2}
    assert same_as_reference(saved)


# --------------------------------------------------------------------------------------------
# formation credentials: what it writes, and that it never writes over anything.


def _tree(d):
    return {str(p.relative_to(d)): (stat.S_IMODE(p.lstat().st_mode), p.read_bytes()
                                     if p.is_file() else None) for p in sorted(d.rglob("*"))}


@pytest.mark.parametrize("tls", [False, True], ids=["tcp", "tls"])
def test_formation_credentials_writes_private_files_once(tmp_path, tls):
    out = tmp_path / "creds"
    port = free_port()
    args = ["credentials", TWO, "--out", out, "--run", "demo"]
    args += (["--endpoint", f"tls/192.0.2.10:{port}", "--tls-address", "192.0.2.10"] if tls
             else ["--endpoint", f"tcp/127.0.0.1:{port}"])
    r = run_formation(*args)
    assert r.returncode == 0, r.stderr
    assert "formation agent --run demo --id I --credentials" in r.stderr
    assert stat.S_IMODE(out.lstat().st_mode) == 0o700
    tree = _tree(out)
    names = {"world", "agent-1", "agent-2", "recorder", "viewer"}
    assert {f"{n}.json5" for n in names} | {"users.txt", "run.json"} <= set(tree)
    assert all(mode == (0o600 if data is not None else 0o700) for mode, data in tree.values())
    if tls:
        assert {f"tls/{n}.{x}" for n in names for x in ("crt", "key")} | {"tls/ca.pem"} \
            <= set(tree)
    info = json.loads((out / "run.json").read_text())
    assert info["run"] == "demo" and info["agents"] == [1, 2] and info["tls"] is tls
    world = json.loads((out / "world.json5").read_text())
    assert world["access_control"]["default_permission"] == "deny"
    assert world["scouting"]["multicast"]["enabled"] is False
    # each agent may put on its own keys only (exact keys, sensor mode)
    rules = {r["id"]: r for r in world["access_control"]["rules"]}
    for pol in world["access_control"]["policies"]:
        puts = [k for rid in pol["rules"] for k in rules[rid]["key_exprs"]
                if rules[rid]["messages"] == ["put"] and rules[rid]["flows"] == ["ingress"]
                and rules[rid]["permission"] == "allow"]
        if pol["id"].startswith("agent-"):
            i = pol["id"].split("-")[1]
            assert sorted(puts) == sorted(f"formation/demo/{k}/{i}"
                                          for k in ("hello", "beacon", "cmd", "report"))
        else:
            assert puts == []  # listeners put nothing
    # again, into the same directory: refused, nothing changed
    again = run_formation(*args)
    assert again.returncode == 2 and "never overwritten" in again.stderr, again.stderr
    assert _tree(out) == tree


def test_formation_credentials_refuses_a_directory_others_can_read(tmp_path):
    d = tmp_path / "open"
    d.mkdir()
    os.chmod(d, 0o755)
    r = run_formation("credentials", TWO, "--out", d)
    assert r.returncode == 2 and "0700" in r.stderr, r.stderr
    assert list(d.iterdir()) == []
    (tmp_path / "link").symlink_to(d)
    r = run_formation("credentials", TWO, "--out", tmp_path / "link")
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1

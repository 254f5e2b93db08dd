"""Closed runs: per-run credentials and the Zenoh configurations that enforce them.

``secure_configs`` writes one user/password per principal of a run (``world``, ``agent-<i>``,
``host-<ids>`` for agents run together in one process, one per listener) into a private
directory, and returns the Zenoh configurations of:

- the world: a peer that listens (tcp/ or tls/ on the given endpoint), requires user-password
  authentication (``transport/auth/usrpwd/dictionary_file``) and enforces an ``access_control``
  policy whose default is deny;
- each agent and each listener: a client that connects with its own user and password.

Every config turns multicast and gossip scouting off (the world routes for its clients: nothing
needs gossip) and names only the endpoints it is given.

How the policy works (measured with eclipse-zenoh 1.10.2; docs/security.md,
tests/test_security.py):

Zenoh's ACL runs in the *world's* routing layer, on each client's transport, in two
directions. ``ingress`` checks what a client sends to the world, ``egress`` what the world
sends to a client. The world's own session is not filtered: its puts, its queryable, its
subscribers and its tokens are local. So for each flow of the protocol:

=================================  ==========  ==============================================
what                                flow        message (on the key of the message/declaration)
=================================  ==========  ==============================================
agent i publishes hello/beacon/cmd  ingress     put
  ... and its publisher must learn  egress      declare_subscriber (the world answers the
  that someone subscribes                       publisher's interest with the *subscriber's*
                                                key: cmd/*, report/* for the world's
                                                subscribers, formation/<run>/** for a
                                                listener's). Without it the client drops its
                                                own puts (write-side filtering), even
                                                session.put.
agent i subscribes to what it hears ingress     declare_subscriber (the *declared* key must be
                                                inside a rule key: an exact rule beacon/2 does
                                                not admit a subscriber on beacon/*)
  ... and gets it                   egress      put
agent i's tokens alive/ready        ingress     liveliness_token
agent i watches alive/world         ingress     declare_liveliness_subscriber
  ... and sees the world's token    egress      liveliness_token
agent i asks params                 ingress     query
  ... and gets the world's answer   egress      reply
listener subscribes <run>/**        ingress     declare_subscriber (rule key <run>/**)
  ... and receives                  egress      put (exact list of every key of the run)
recorder's ready/recorder token     ingress     liveliness_token
=================================  ==========  ==============================================

Nothing else is allowed, so with deny by default: no client can put sense/state/status, declare
a queryable (no fake params), reply, delete, or declare anyone else's token; and the world
forwards agent j's beacon to agent i only if i may hear j.

Passwords never go on a command line: each principal's whole config is written to its own
0600 file (``SecureRun.config_files``); a child process gets the path and opens
``zenoh.Config.from_file(path)``. ``SecureRun.remove()`` deletes the directory. The files
themselves (private directory and files, passwords, TLS material) are tools/launch/credentials.py's.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.options import host_principal, id_ranges
from tools.launch.credentials import (
    WORLD,
    SecurityError,
    TlsFiles,
    make_tls,
    new_password,
    private_dir,
    write_private,
)

ROOT = "formation"
_NAME_RE = re.compile(r"^[A-Za-z0-9_\-]+$")

HEAR_MODES = ("neighbours", "all")
KEY_STYLES = ("exact", "wildcard")


def agent_user(i: int) -> str:
    return f"agent-{i}"


# --------------------------------------------------------------------------------------------
# The ACL.


class _Acl:
    """Builds access_control rules/subjects/policies, one subject per principal."""

    def __init__(self) -> None:
        self.rules: list[dict] = []
        self.subjects: list[dict] = []
        self.policies: list[dict] = []

    def principal(self, name: str, cert_cn: bool,
                  grants: Sequence[tuple[str, str, Sequence[str], Sequence[str]]]) -> None:
        """``grants``: (permission, flow, messages, key_exprs). The subject is the username,
        and also the certificate's common name when TLS is on (both must match: zenoh ANDs
        the properties of one subject)."""
        subject: dict[str, Any] = {"id": name, "usernames": [name]}
        if cert_cn:
            subject["cert_common_names"] = [name]
        self.subjects.append(subject)
        ids = []
        for n, (permission, flow, messages, keys) in enumerate(grants):
            if not keys:
                continue
            rid = f"{name}/{n}"
            self.rules.append({"id": rid, "permission": permission, "flows": [flow],
                               "messages": list(messages), "key_exprs": sorted(set(keys))})
            ids.append(rid)
        self.policies.append({"id": name, "rules": ids, "subjects": [name]})

    def config(self) -> dict:
        return {"enabled": True, "default_permission": "deny", "rules": self.rules,
                "subjects": self.subjects, "policies": self.policies}


def _acl(run: str, ids: Sequence[int], hears: Mapping[int, Sequence[int]],
         listeners: Sequence[str], recorder: str | None, key_style: str, peer_liveliness: bool,
         world_wildcard_subs: bool, cert_cn: bool,
         hosts: Mapping[str, Sequence[int]] | None = None) -> dict:
    p = f"{ROOT}/{run}"
    acl = _Acl()
    # The keys subscribers use, as the world forwards them in declarations to publishers.
    # Exact keys are what agents subscribe to in "neighbours" mode; wildcards are what the
    # world (cmd/*, report/*) and listeners (<run>/**) declare. Declarations are rare (cached
    # per key), so wildcards here cost nothing per message; they only tell a client that some
    # subscriber exists.
    decl_wild = [f"{p}/**"] if listeners else []
    if world_wildcard_subs:
        decl_wild += [f"{p}/cmd/*", f"{p}/report/*"]
    def grants(i: int) -> list:
        return _agent_grants(p, i, hears[i], decl_wild, key_style == "wildcard",
                             peer_liveliness)

    for i in ids:
        acl.principal(agent_user(i), cert_cn, grants(i))
    # A host (agent/host.py) may do what each of its agents may, and nothing else: no key of
    # another host's agents.
    for name, members in (hosts or {}).items():
        acl.principal(name, cert_cn, [g for i in members for g in grants(i)])
    everything = [f"{p}/{k}/{i}" for i in ids for k in ("sense", "hello", "beacon", "cmd",
                                                         "report")] + [f"{p}/state", f"{p}/status"]
    for name in listeners:
        grants = [
            ("allow", "ingress", ["declare_subscriber"], [f"{p}/**"]),
            ("allow", "egress", ["put"], [f"{p}/**"] if key_style == "wildcard" else everything),
            ("allow", "ingress", ["query"], [f"{p}/params"]),
            ("allow", "egress", ["reply"], [f"{p}/params"]),
            ("allow", "ingress", ["declare_liveliness_subscriber"], [f"{p}/alive/world"]),
            ("allow", "egress", ["liveliness_token"], [f"{p}/alive/world"]),
        ]
        if name == recorder:
            grants.append(("allow", "ingress", ["liveliness_token"], [f"{p}/ready/recorder"]))
        acl.principal(name, cert_cn, grants)
    return acl.config()


def _agent_grants(p: str, i: int, heard: Sequence[int], decl_wild: list[str], wild: bool,
                  peer_liveliness: bool) -> list[tuple[str, str, list[str], list[str]]]:
    """What agent i may send, declare and receive (see the table in the module doc)."""
    own_out = [f"{p}/{k}/{i}" for k in ("hello", "beacon", "cmd", "report")]
    if wild:
        hear = [f"{p}/sense/{i}", f"{p}/status", f"{p}/beacon/*", f"{p}/hello/*"]
        live = [f"{p}/alive/world"] + ([f"{p}/alive/agent/*"] if peer_liveliness else [])
        put_in = [f"{p}/*/{i}"]  # every key ending in i, minus sense/i (deny, below)
        decl = own_out + decl_wild + [f"{p}/beacon/*", f"{p}/hello/*"]
    else:
        hear = [f"{p}/sense/{i}", f"{p}/status"] + [f"{p}/beacon/{j}" for j in heard] + \
            [f"{p}/hello/{j}" for j in heard]
        live = [f"{p}/alive/world"] + ([f"{p}/alive/agent/{j}" for j in heard]
                                        if peer_liveliness else [])
        put_in = own_out
        decl = own_out + decl_wild
    grants = [
        ("allow", "ingress", ["put"], put_in),
        ("allow", "egress", ["declare_subscriber"], decl),
        ("allow", "ingress", ["declare_subscriber"], hear),
        ("allow", "egress", ["put"], hear),
        ("allow", "ingress", ["liveliness_token"],
         [f"{p}/alive/agent/{i}", f"{p}/ready/agent/{i}"]),
        ("allow", "ingress", ["declare_liveliness_subscriber"], live),
        ("allow", "egress", ["liveliness_token"], live),
        ("allow", "ingress", ["query"], [f"{p}/params"]),
        ("allow", "egress", ["reply"], [f"{p}/params"]),
    ]
    if wild:  # deny wins over allow in zenoh's decision
        grants.append(("deny", "ingress", ["put"], [f"{p}/sense/{i}"]))
    return grants


# --------------------------------------------------------------------------------------------
# The configs.


@dataclass
class SecureRun:
    """What ``secure_configs`` made. Configs are plain dicts (JSON5-compatible); ``config``
    turns one into a ``zenoh.Config``. ``config_files`` holds each one as a 0600 JSON file."""

    run: str
    dir: Path
    endpoint: str
    dictionary_file: Path
    passwords: dict[str, str]
    world: dict
    agents: dict[int, dict]
    listeners: dict[str, dict]
    config_files: dict[str, Path] = field(default_factory=dict)
    tls: TlsFiles | None = None
    hosts: dict[str, dict] = field(default_factory=dict)  # host principal -> its config

    def of(self, name: str) -> dict:
        """The config dict of a principal: "world", "agent-<i>" or a listener's name."""
        if name == WORLD:
            return self.world
        if name in self.listeners:
            return self.listeners[name]
        if name in self.hosts:
            return self.hosts[name]
        m = re.fullmatch(r"agent-(\d+)", name)
        if m and int(m.group(1)) in self.agents:
            return self.agents[int(m.group(1))]
        raise KeyError(name)

    def config(self, name: str):
        import zenoh

        return zenoh.Config.from_json5(json.dumps(self.of(name)))

    def remove(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


def _base(mode: str) -> dict:
    # as agent.zenoh_bus.make_config's own: no scouting beyond the endpoints, no shared memory
    return {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "listen": {"endpoints": []},
        "connect": {"endpoints": []},
        "transport": {"shared_memory": {"enabled": False}},
    }


def _tls_link(tls: TlsFiles, name: str, listen: bool) -> dict:
    cert, key = tls.certs[name]
    # enable_mtls must be true on BOTH sides: a client without it does not present its
    # certificate even when connect_certificate is set, and the world then refuses it
    # ("peer sent no certificates").
    d: dict[str, Any] = {"root_ca_certificate": str(tls.ca), "enable_mtls": True}
    if listen:
        d |= {"listen_certificate": str(cert), "listen_private_key": str(key)}
    else:
        d |= {"connect_certificate": str(cert), "connect_private_key": str(key),
              "verify_name_on_connect": True}
    return {"link": {"tls": d}}


def _check_run(run: str, agent_ids: Sequence[int], in_neighbours: Mapping[int, Sequence[int]],
               listeners: Sequence[str], hear: str, key_style: str
               ) -> tuple[list[int], dict[int, list[int]]]:
    """The ids and who hears whom, or SecurityError saying what cannot be secured."""
    if not _NAME_RE.match(run):
        raise SecurityError(f"run id {run!r}: use letters, digits, '_' and '-' only")
    if hear not in HEAR_MODES or key_style not in KEY_STYLES:
        raise SecurityError(f"hear must be one of {HEAR_MODES}, key_style one of {KEY_STYLES}")
    if key_style == "wildcard" and hear != "all":
        raise SecurityError("wildcard rules cannot express per-neighbour hearing: use "
                            "key_style='exact' with hear='neighbours'")
    ids = [int(i) for i in agent_ids]
    if len(set(ids)) != len(ids) or any(i < 0 or i >= 2**32 for i in ids):
        raise SecurityError("agent ids must be distinct integers in [0, 2^32)")
    for name in listeners:
        if not _NAME_RE.match(name) or name == WORLD or name.startswith(("agent-", "host-")):
            raise SecurityError(f"listener name {name!r}: letters, digits, '_' and '-', and "
                                f"not 'world' nor 'agent-...' nor 'host-...'")
    if len(set(listeners)) != len(listeners):
        raise SecurityError("listener names must be distinct")
    if hear == "all":
        return ids, {i: [j for j in ids if j != i] for i in ids}
    hears = {}
    for i in ids:
        bad = [j for j in in_neighbours.get(i, ()) if j not in ids or j == i]
        if bad:
            raise SecurityError(f"agent {i}: in-neighbours {bad} are not other agents")
        hears[i] = sorted(set(int(j) for j in in_neighbours.get(i, ())))
    return ids, hears


def _check_hosts(ids: Sequence[int], hosts: Sequence[Sequence[int]]) -> dict[str, list[int]]:
    """Each group of ``hosts`` of two agents or more, by its principal's name; SecurityError
    for an agent the run has not or one in two groups."""
    out: dict[str, list[int]] = {}
    where: dict[int, str] = {}
    for members in hosts:
        group = sorted(int(i) for i in members)
        name = host_principal(group)
        for i in group:
            if i not in ids:
                raise SecurityError(f"host {id_ranges(group)}: the run has no agent {i}")
            if i in where:
                raise SecurityError(f"hosts {where[i]} and {id_ranges(group)} both hold "
                                    f"agent {i}; an agent runs in one process only")
            where[i] = id_ranges(group)
        if len(group) > 1:
            out[name] = group
    return out


def _client(name: str, endpoint: str, password: str, tls: TlsFiles | None) -> dict:
    c = _base("client")
    c["connect"]["endpoints"] = [endpoint]
    c["transport"]["auth"] = {"usrpwd": {"user": name, "password": password}}
    if tls:
        c["transport"] |= _tls_link(tls, name, listen=False)
    return c


def secure_configs(run: str, agent_ids: Sequence[int],
                   in_neighbours: Mapping[int, Sequence[int]], listeners: Sequence[str],
                   dir: str | os.PathLike, *, endpoint: str = "tcp/127.0.0.1:7447",
                   hear: str = "neighbours", key_style: str = "exact",
                   recorder: str | None = "recorder", peer_liveliness: bool = False,
                   world_wildcard_subs: bool = True,
                   tls_addresses: Sequence[str] | None = None,
                   hosts: Sequence[Sequence[int]] = ()) -> SecureRun:
    """Credentials and configs for one closed run.

    - ``in_neighbours[i]``: the agents agent i listens to (N_i). With ``hear="all"`` every
      agent may hear every other.
    - ``key_style="exact"``: every rule lists exact keys; agents must then subscribe to each
      neighbour's beacon/<j> and hello/<j> (what agent/node.py does in sensing mode
      "sensor"). ``"wildcard"`` writes the same permissions with wildcards (only with
      hear="all"): what "beacons" mode needs, its agents subscribing to beacon/* and hello/*.
    - ``world_wildcard_subs``: the world subscribes to cmd/* and report/* (as world/node.py
      does); those declarations must reach each agent's publishers (see the module doc).
    - ``peer_liveliness``: also let agents watch the alive/agent/<j> tokens of the agents they
      hear (older agent code did; protocol v2 agents watch alive/world only).
    - ``tls_addresses``: if given, make a CA and certificates and use ``tls/`` with mutual
      TLS; the endpoint must then be ``tls/...`` and its host among these addresses.
    - ``dir``: the private directory to create (0700); everything secret goes there.
    - ``hosts``: groups of agents run in one process each (agent/host.py): a principal each,
      allowed exactly its agents' keys."""
    ids, hears = _check_run(run, agent_ids, in_neighbours, listeners, hear, key_style)
    host_ids = _check_hosts(ids, hosts)
    use_tls = tls_addresses is not None
    if use_tls != endpoint.startswith("tls/"):
        raise SecurityError(f"endpoint {endpoint!r}: tls/ endpoints go with tls_addresses")
    d = private_dir(Path(dir))
    names = [WORLD] + [agent_user(i) for i in ids] + list(host_ids) + list(listeners)
    passwords = {n: new_password() for n in names}
    # The dictionary names the users that may connect to the world: agents and listeners.
    # The world's own credential is for when it connects to another node (a router across
    # hosts); nothing connects to the world as "world".
    dictionary = write_private(d / "users.txt", "".join(
        f"{n}:{passwords[n]}\n" for n in names if n != WORLD))
    tls = make_tls(d / "tls", names, tls_addresses) if use_tls else None

    world = _base("peer")
    world["listen"]["endpoints"] = [endpoint]
    world["transport"]["auth"] = {"usrpwd": {"user": WORLD, "password": passwords[WORLD],
                                             "dictionary_file": str(dictionary)}}
    if tls:
        world["transport"] |= _tls_link(tls, WORLD, listen=True)
    world["access_control"] = _acl(run, ids, hears, list(listeners), recorder, key_style,
                                   peer_liveliness, world_wildcard_subs, cert_cn=use_tls,
                                   hosts=host_ids)

    def client(name: str) -> dict:
        return _client(name, endpoint, passwords[name], tls)
    out = SecureRun(run=run, dir=d, endpoint=endpoint, dictionary_file=dictionary,
                    passwords=passwords, world=world,
                    agents={i: client(agent_user(i)) for i in ids},
                    listeners={n: client(n) for n in listeners}, tls=tls,
                    hosts={n: client(n) for n in host_ids})
    for n in names:
        out.config_files[n] = write_private(d / f"{n}.json5", json.dumps(out.of(n), indent=2))
    return out


# --------------------------------------------------------------------------------------------
# For a scenario: what formation launch and formation credentials make.

LISTENERS = ("recorder", "viewer")
RUN_FILE = "run.json"  # what the credentials are for: run id, endpoint, agents, sensing mode


def for_scenario(sc, run: str, dir: str | os.PathLike, endpoint: str, *,
                 listeners: Sequence[str] = LISTENERS,
                 tls_addresses: Sequence[str] | None = None,
                 hosts: Sequence[Sequence[int]] = ()) -> SecureRun:
    """Credentials and configs for run ``run`` of scenario ``sc``: in sensor mode every
    agent may hear its in-neighbours only (exact keys), in beacons mode everyone; each of
    ``hosts`` (agents run together in one process) a principal of its own."""
    sensor = sc.sensing.mode == "sensor"
    hears = {a: list(sc.hears(a)) for a in sc.ids}
    sr = secure_configs(run, sc.ids, hears, list(listeners), dir, endpoint=endpoint,
                        hear="neighbours" if sensor else "all",
                        key_style="exact" if sensor else "wildcard",
                        recorder="recorder" if "recorder" in listeners else None,
                        tls_addresses=tls_addresses, hosts=hosts)
    write_private(Path(dir) / RUN_FILE, json.dumps({
        "run": run, "endpoint": endpoint, "agents": list(sc.ids),
        "sensing": sc.sensing.mode, "tls": tls_addresses is not None,
        "listeners": list(listeners), "hosts": list(sr.hosts)}, indent=2))
    return sr


def run_info(dir: str | os.PathLike) -> dict[str, Any]:
    """What ``for_scenario`` wrote to ``dir``; SecurityError if it is not such a directory."""
    path = Path(dir) / RUN_FILE
    try:
        info = json.loads(path.read_text())
        if not isinstance(info, dict) or not {"run", "endpoint", "agents"} <= set(info):
            raise ValueError("missing keys")
    except (OSError, ValueError) as exc:
        raise SecurityError(f"{dir}: not a directory of run credentials ({path}: {exc}); "
                            "make one with formation credentials") from exc
    return info


def check_hosts(dir: str | os.PathLike, groups: Sequence[Sequence[int]]) -> None:
    """SecurityError unless ``dir`` holds a principal for each group of agents run in one
    process (made by ``formation credentials --host``)."""
    for group in groups:
        name = host_principal(group)
        if len(group) > 1 and not (Path(dir) / f"{name}.json5").is_file():
            raise SecurityError(f"no credentials for the host of agents {id_ranges(group)} "
                                f"there; make them with formation credentials --host "
                                f"{id_ranges(group)}")

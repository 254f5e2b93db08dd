"""A Zenoh session in a process of its own, driven over stdin/stdout (one JSON object a line).

    python tests/zactor.py CONFIG_FILE

Test harness of tests/test_security.py and tests/test_netns.py (driven by tests/actors.py).
It opens ``zenoh.Config.from_file(CONFIG_FILE)`` and prints ``{"ev": "open", "zid": ...}``
(or ``{"ev": "open_error", "error": ...}`` and exits 3). Then each command line is executed in
order and answered with ``{"ev": "done", "seq": n}`` (or ``{"ev": "error", "seq": n, ...}``),
so a test knows that a declaration was made before it goes on. Asynchronous events:

- ``{"ev": "sample", "id": sub, "key": k, "payload": text, "hex": bytes as hex, "kind": ...}``
  (subscribers, liveliness subscribers: kind "SampleKind.PUT" or "SampleKind.DELETE"),
- ``{"ev": "matching", "id": pub, "matching": bool}`` (publishers' matching listener),
- ``{"ev": "reply", "id": get, "ok": text | None, "key": k, "err": text | None}`` then
  ``{"ev": "get_done", "id": get}``,
- ``{"ev": "query", "id": qbl, "key": k}`` (a queryable that was asked).

Commands: {"op": "sub" | "livesub", "id", "key", "history"?}, {"op": "pub", "id", "key"},
{"op": "put", "key" | "pub", "payload" | "hex"}, {"op": "puts", "key" | "pub", "hexes"},
{"op": "delete", "key"},
{"op": "token", "id", "key"}, {"op": "queryable", "id", "key", "reply"},
{"op": "get", "id", "key", "timeout"?, "target"?}, {"op": "undeclare", "id"},
{"op": "transports", "id"} (transport events: {"ev": "transport", "kind", "zid"}),
{"op": "links"} (one {"ev": "links"} with each link's auth identifier: the TLS certificate's
common name), {"op": "close"}.

Zenoh's log goes to stderr (RUST_LOG; zenoh-python writes it to fd 1, which is moved to fd 2
here). The session is closed on "close", on EOF of stdin and on SIGTERM.
"""

from __future__ import annotations

import gzip
import json
import os
import signal
import sys
import threading

import zenoh

_out_lock = threading.Lock()
# zenoh-python's log (init_log_from_env_or, RUST_LOG) is written to file descriptor 1, in
# colour, even into a pipe. Keep the events on a private copy of the original stdout and send
# fd 1 (the log) to stderr, where the harness collects it.
_events = os.fdopen(os.dup(1), "w", buffering=1)
os.dup2(2, 1)
sys.stdout = sys.stderr


def emit(**ev) -> None:
    with _out_lock:
        _events.write(json.dumps(ev) + "\n")
        _events.flush()


def raw(payload: zenoh.ZBytes, encoding: zenoh.Encoding | None = None) -> bytes:
    data = payload.to_bytes()
    if encoding is not None and "gzip" in str(encoding):  # the admin space's metrics
        data = gzip.decompress(data)
    return data


def text(payload: zenoh.ZBytes, encoding: zenoh.Encoding | None = None) -> str:
    return raw(payload, encoding).decode("utf-8", "replace")


def main(config_file: str) -> int:
    zenoh.init_log_from_env_or("error")
    try:
        session = zenoh.open(zenoh.Config.from_file(config_file))
    except Exception as exc:  # ZError: the session could not be opened
        emit(ev="open_error", error=" ".join(str(exc).split()))
        return 3

    def on_term(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    entities: dict[str, object] = {}
    emit(ev="open", zid=str(session.zid()))
    try:
        for seq, line in enumerate(sys.stdin):
            cmd = json.loads(line)
            op = cmd["op"]
            try:
                if op == "close":
                    emit(ev="done", seq=seq)
                    break
                run(session, entities, cmd)
                emit(ev="done", seq=seq)
            except Exception as exc:
                emit(ev="error", seq=seq, op=op, error=" ".join(str(exc).split()))
    except KeyboardInterrupt:
        pass
    finally:
        for e in reversed(list(entities.values())):
            try:
                e.undeclare()
            except Exception:
                pass
        session.close()
    return 0


def _sample(ident: str, s: zenoh.Sample) -> None:
    data = s.payload.to_bytes()
    emit(ev="sample", id=ident, key=str(s.key_expr), payload=data.decode("utf-8", "replace"),
         hex=data.hex(), kind=str(s.kind))


def run(session: zenoh.Session, entities: dict, cmd: dict) -> None:
    op, ident = cmd["op"], cmd.get("id")
    if op == "sub":
        entities[ident] = session.declare_subscriber(cmd["key"],
                                                     lambda s, i=ident: _sample(i, s))
    elif op == "livesub":
        entities[ident] = session.liveliness().declare_subscriber(
            cmd["key"], lambda s, i=ident: _sample(i, s), history=cmd.get("history", True))
    elif op == "pub":
        pub = session.declare_publisher(cmd["key"], express=cmd.get("express", False))
        entities[ident] = pub
        entities[ident + "#matching"] = pub.declare_matching_listener(
            lambda st, i=ident: emit(ev="matching", id=i, matching=st.matching))
    elif op == "put":
        payload = bytes.fromhex(cmd["hex"]) if "hex" in cmd else cmd["payload"]
        if "pub" in cmd:
            entities[cmd["pub"]].put(payload)
        else:
            session.put(cmd["key"], payload)
    elif op == "puts":  # many payloads (hex) in one command, each as "put" would
        target = entities[cmd["pub"]] if "pub" in cmd else None
        for h in cmd["hexes"]:
            if target is not None:
                target.put(bytes.fromhex(h))
            else:
                session.put(cmd["key"], bytes.fromhex(h))
    elif op == "delete":
        session.delete(cmd["key"])
    elif op == "token":
        entities[ident] = session.liveliness().declare_token(cmd["key"])
    elif op == "queryable":
        reply = cmd["reply"]

        def on_query(q, i=ident):
            emit(ev="query", id=i, key=str(q.key_expr))
            q.reply(q.key_expr, reply)

        entities[ident] = session.declare_queryable(cmd["key"], on_query)
    elif op == "get":
        def ask(i=ident):
            target = getattr(zenoh.QueryTarget, cmd.get("target", "BEST_MATCHING"))
            for r in session.get(cmd["key"], timeout=cmd.get("timeout", 2.0), target=target):
                if r.ok is not None:
                    emit(ev="reply", id=i, key=str(r.ok.key_expr),
                         ok=text(r.ok.payload, r.ok.encoding), err=None)
                else:
                    emit(ev="reply", id=i, key=None, ok=None, err=text(r.err.payload))
            emit(ev="get_done", id=i)

        threading.Thread(target=ask, daemon=True).start()
    elif op == "undeclare":
        entities.pop(ident).undeclare()
    elif op == "transports":  # the world's audit trail: who connects and leaves
        entities[ident] = session.info.declare_transport_events_listener(
            lambda e, i=ident: emit(ev="transport", id=i, kind=str(e.kind),
                                    zid=str(e.transport.zid),
                                    whatami=str(e.transport.whatami)),
            history=True)
    elif op == "links":
        emit(ev="links", links=[{"src": str(lk.src), "dst": str(lk.dst),
                                 "auth": str(lk.auth_identifier), "zid": str(lk.zid),
                                 "interfaces": list(lk.interfaces)}
                                for lk in session.info.links()])
    else:
        raise ValueError(f"unknown op {op!r}")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))

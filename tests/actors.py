"""Test harness: Zenoh sessions in separate OS processes (tests/zactor.py), driven by a test.

Readiness is event-driven: every command is acknowledged after it ran, publishers report
their matching status (a subscriber the world told them about), and ``wait`` blocks on a
condition variable until an event arrives or the timeout passes. No fixed sleeps. Every
process is stopped by its pid (``Actor.close``), never by name.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

HERE = Path(__file__).resolve().parent
ZACTOR = HERE / "zactor.py"


class Actor:
    """One zactor.py process. ``prefix`` runs it under another command (``ip netns exec NS``).
    Stop it with ``close()`` (by its pid; never by name)."""

    def __init__(self, config_file: str | os.PathLike, name: str = "",
                 prefix: Sequence[str] = (), env: dict | None = None) -> None:
        self.name = name or Path(config_file).stem
        self.proc = subprocess.Popen(
            [*prefix, sys.executable, str(ZACTOR), str(config_file)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
        self.events: list[dict] = []
        self.stderr: list[str] = []
        self._cond = threading.Condition()
        self._seq = 0
        self._readers = [threading.Thread(target=self._read, daemon=True),
                         threading.Thread(target=self._read_err, daemon=True)]
        for t in self._readers:
            t.start()

    # --- plumbing ---------------------------------------------------------------------------

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                ev = json.loads(line)
            except ValueError:
                ev = {"ev": "garbage", "line": line}
            with self._cond:
                self.events.append(ev)
                self._cond.notify_all()
        with self._cond:
            self.events.append({"ev": "eof"})
            self._cond.notify_all()

    def _read_err(self) -> None:
        for line in self.proc.stderr:
            with self._cond:
                self.stderr.append(line)
                self._cond.notify_all()

    def wait_stderr(self, text: str, timeout: float = 10.0) -> str:
        """Block until a line of the actor's stderr (zenoh's log) contains ``text``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.stderr:
                    if text in line:
                        return line
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"{self.name}: {text!r} not logged within {timeout} s")
                self._cond.wait(left)

    def wait(self, pred: Callable[[dict], bool], timeout: float = 10.0, what: str = "") -> dict:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for ev in self.events:
                    if pred(ev):
                        return ev
                left = deadline - time.monotonic()
                if left <= 0 or any(e["ev"] == "eof" for e in self.events):
                    raise AssertionError(
                        f"{self.name}: no event {what or pred} within {timeout} s; events "
                        f"{self.events[-10:]}; stderr {''.join(self.stderr)[-2000:]}")
                self._cond.wait(left)

    def samples(self, sub: str | None = None) -> list[dict]:
        with self._cond:
            return [e for e in self.events if e["ev"] == "sample"
                    and (sub is None or e["id"] == sub)]

    # --- the session --------------------------------------------------------------------------

    def wait_open(self, timeout: float = 15.0) -> dict:
        return self.wait(lambda e: e["ev"] in ("open", "open_error"), timeout, "open")

    def cmd(self, op: str, timeout: float = 10.0, **args) -> dict:
        """Run a command in the actor; returns once it was executed there."""
        seq = self._seq
        self._seq += 1
        self.proc.stdin.write(json.dumps({"op": op, **args}) + "\n")
        self.proc.stdin.flush()
        ev = self.wait(lambda e: e.get("seq") == seq and e["ev"] in ("done", "error"),
                       timeout, f"ack of {op}")
        if ev["ev"] == "error":
            raise AssertionError(f"{self.name}: {op} {args} failed: {ev['error']}")
        return ev

    def sample(self, sub: str, key: str | None = None, payload: str | bytes | None = None,
               timeout: float = 10.0, kind: str | None = None) -> dict:
        """Block until subscriber ``sub`` got a sample (on ``key``, with ``payload``: text, or
        bytes compared exactly)."""
        def same(e):
            if payload is None:
                return True
            if isinstance(payload, bytes):
                return e["hex"] == payload.hex()
            return e["payload"] == payload

        return self.wait(lambda e: e["ev"] == "sample" and e["id"] == sub
                         and (key is None or e["key"] == key) and same(e)
                         and (kind is None or e["kind"] == kind),
                         timeout, f"sample {sub} {key} {payload!r} {kind}")

    def matching(self, pub: str, timeout: float = 10.0) -> dict:
        return self.wait(lambda e: e["ev"] == "matching" and e["id"] == pub and e["matching"],
                         timeout, f"matching subscriber for {pub}")

    def get(self, ident: str, key: str, timeout: float = 2.0, target: str = "ALL") -> list[dict]:
        """Query ``key`` (every queryable: target ALL) and return the replies."""
        ident = f"{ident}#{self._seq}"  # each get its own id, whatever the caller names it
        self.cmd("get", id=ident, key=key, timeout=timeout, target=target)
        self.wait(lambda e: e["ev"] == "get_done" and e["id"] == ident, timeout + 5,
                  f"end of get {ident}")
        return [e for e in self.events if e["ev"] == "reply" and e["id"] == ident]

    def close(self, timeout: float = 5.0) -> int:
        """Close the session and wait for the process; SIGKILL it (by pid) if it hangs."""
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write(json.dumps({"op": "close"}) + "\n")
                self.proc.stdin.flush()
                self.proc.stdin.close()
            except (BrokenPipeError, ValueError):
                pass
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)  # by its pid
                self.proc.wait(5)
        # the process is gone: its pipes reach EOF, the readers end; then close them
        for t in self._readers:
            t.join(5)
        for f in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            try:
                f.close()
            except (BrokenPipeError, OSError):
                pass
        return self.proc.returncode


class Actors:
    """Every actor a test starts, closed at the end whatever happens (use as a fixture)."""

    def __init__(self) -> None:
        self.all: list[Actor] = []

    def start(self, config_file, name: str = "", prefix: Sequence[str] = (),
              expect_open: bool = True, env: dict | None = None) -> Actor:
        a = Actor(config_file, name, prefix, env)
        self.all.append(a)
        ev = a.wait_open()
        if expect_open and ev["ev"] != "open":
            raise AssertionError(f"{a.name}: session did not open: {ev}; "
                                 f"{''.join(a.stderr)[-2000:]}")
        return a

    def close_all(self) -> None:
        for a in reversed(self.all):
            a.close()
        self.all.clear()

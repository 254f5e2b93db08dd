"""Linux network namespaces as stand-in hosts, for tests/test_netns.py (issue 11, point 6).

``NetnsLab(n)`` makes n namespaces: the first (the world's "host") holds a bridge ``br0``
with address 10.201.0.1/24; each other one is joined to it by a veth pair and has
10.201.0.<k+1>/24 on its ``eth0``. Every namespace has its own loopback up, IPv6 off, and no
route other than 10.201.0.0/24: nothing sent inside can leave these namespaces (none is
connected to the host's namespace). Names include the pid of the test process, so two runs
never collide; ``down()`` deletes them all, and ``up()`` first removes namespaces left by a
test process of ours that died (its pid is gone).

Run a command in namespace ``k`` with ``lab.prefix(k) + [argv...]`` (``ip netns exec NAME``;
ip execs the command, so the child keeps the pid Popen returns and can be stopped by it).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess

SUBNET = "10.201.0"
PREFIX = "fltest"  # namespaces are named fltest<pid>-<k>


class LabUnavailable(RuntimeError):
    """Namespaces cannot be made here (not root, no ip, no permission...)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and r.returncode != 0:
        raise LabUnavailable(f"ip {' '.join(args)}: {r.stderr.strip() or r.returncode}")
    return r


def _namespaces() -> list[str]:
    r = _ip("netns", "list", check=False)
    return [line.split()[0] for line in r.stdout.splitlines() if line.strip()]


def remove_stale() -> list[str]:
    """Delete namespaces named like ours whose creating process no longer exists."""
    gone = []
    for ns in _namespaces():
        m = re.fullmatch(rf"{PREFIX}(\d+)-\d+", ns)
        if m and not os.path.exists(f"/proc/{m.group(1)}"):
            _ip("netns", "del", ns, check=False)
            gone.append(ns)
    return gone


class NetnsLab:
    def __init__(self, n: int = 3) -> None:
        if n < 2:
            raise ValueError("a lab needs the world's namespace and at least one other")
        self.n = n
        self.names = [f"{PREFIX}{os.getpid()}-{k}" for k in range(n)]
        self.created: list[str] = []

    def address(self, k: int) -> str:
        return f"{SUBNET}.{k + 1}"

    def prefix(self, k: int) -> list[str]:
        return ["ip", "netns", "exec", self.names[k]]

    def run(self, k: int, *argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([*self.prefix(k), *argv], capture_output=True, text=True,
                              timeout=20)

    def up(self) -> NetnsLab:
        if os.geteuid() != 0:
            raise LabUnavailable("network namespaces need root (euid is not 0)")
        if shutil.which("ip") is None:
            raise LabUnavailable("the ip command (iproute2) is not installed")
        remove_stale()
        try:
            for ns in self.names:
                _ip("netns", "add", ns)
                self.created.append(ns)
            world = self.names[0]
            for k, ns in enumerate(self.names):
                # IPv6 off: no link-local chatter, the only addresses are ours.
                self.run(k, "sysctl", "-qw", "net.ipv6.conf.all.disable_ipv6=1")
                self.run(k, "sysctl", "-qw", "net.ipv6.conf.default.disable_ipv6=1")
                _ip("-n", ns, "link", "set", "lo", "up")
            # forward_delay 0 and no STP: a port forwards as soon as it is up.
            _ip("-n", world, "link", "add", "br0", "type", "bridge", "forward_delay", "0",
                "stp_state", "0")
            _ip("-n", world, "addr", "add", f"{self.address(0)}/24", "dev", "br0")
            _ip("-n", world, "link", "set", "br0", "up")
            for k in range(1, self.n):
                ns = self.names[k]
                # Created directly in the two namespaces: nothing appears on the host.
                _ip("-n", world, "link", "add", f"v{k}", "type", "veth", "peer", "name",
                    "eth0", "netns", ns)
                _ip("-n", world, "link", "set", f"v{k}", "master", "br0")
                _ip("-n", world, "link", "set", f"v{k}", "up")
                _ip("-n", ns, "addr", "add", f"{self.address(k)}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
        except (LabUnavailable, subprocess.TimeoutExpired) as exc:
            self.down()
            raise LabUnavailable(str(exc)) from None
        return self

    def routes(self, k: int) -> list[str]:
        return [line for line in _ip("-n", self.names[k], "-4", "route").stdout.splitlines()
                if line.strip()]

    def down(self) -> None:
        """Delete every namespace made (veths and the bridge go with them). Processes still
        inside would keep a namespace alive: stop them first, by pid."""
        for ns in reversed(self.created):
            _ip("netns", "del", ns, check=False)
        self.created.clear()

    def __enter__(self) -> NetnsLab:
        return self.up()

    def __exit__(self, *exc) -> None:
        self.down()

"""Supervision that leaves nothing behind (issue 11, point 4), 20 of 20 times.

Each trial starts a real ``formation launch`` with its own TMPDIR (so the launcher's
``formation-launch-*`` directory is the only one there), finds the processes of its run by
walking /proc (the run id on their command line, or the launcher's pid in their
environment), keeps each one's stderr open through /proc/<pid>/fd/2, signals the launcher, and
then waits (pidfds: an event, not a sleep) for every process of the run to be gone. A process
still there after the deadline is stopped by its pid and the trial fails; so does a
temporary directory left behind or a traceback in a child's stderr.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from agent.lifeline import ENV as PARENT_ENV

from . import procs
from .conftest import ROOT, TEN, TWO

pytestmark = pytest.mark.slow  # real processes

TRIALS = 20
DEADLINE = 2.0  # [s] from the signal to the last process of the run


def run_pids(run: str, launcher: int) -> list[int]:
    """Every live process of the run: its id on the command line, or the launcher's pid in
    its environment (a child between fork and exec, or before it parsed --run)."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit() or int(p.name) == launcher:
            continue
        pid = int(p.name)
        try:
            env = (p / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if (run in procs.cmdline(pid) or f"{PARENT_ENV}={launcher}".encode() in env) \
                and procs.alive(pid):
            out.append(pid)
    return out


def wait_gone(pids, deadline: float) -> None:
    """Block until every process in ``pids`` has exited or ``deadline`` (monotonic) passes."""
    fds = []
    for pid in pids:
        try:
            fds.append(os.pidfd_open(pid))
        except OSError:  # already gone
            pass
    try:
        waiter = select.poll()
        for fd in fds:
            waiter.register(fd, select.POLLIN)
        left = set(fds)
        while left and (timeout := deadline - time.monotonic()) > 0:
            for fd, _ in waiter.poll(timeout * 1000):
                waiter.unregister(fd)
                left.discard(fd)
    finally:
        for fd in fds:
            os.close(fd)


@dataclass
class Trial:
    """One launch, signalled at some moment; what it left behind."""

    tmp: Path
    args: tuple
    launcher: subprocess.Popen | None = None
    run: str = ""
    stderr: dict[int, object] = field(default_factory=dict)  # pid -> its stderr, kept open
    agents_at_signal: int = 0
    hold: int = 0  # > 0: the launcher holds its spawning after that many agents (held_launch)

    @property
    def held(self) -> Path:
        """The file the held launcher writes when it holds (tests/held_launch.py)."""
        return self.tmp.parent / f"{self.tmp.name}.held"

    def start(self) -> Trial:
        self.tmp.mkdir()
        env = {**procs.env(), "TMPDIR": str(self.tmp)}
        entry = ["tests.held_launch", str(self.hold), str(self.held)] if self.hold else ["tools"]
        self.launcher = subprocess.Popen(
            [sys.executable, "-m", *entry, "launch", *map(str, self.args)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT,
            start_new_session=True)
        return self

    def children(self) -> dict[str, list[int]]:
        kids: dict[str, list[int]] = {"world": [], "agent": [], "record": []}
        for pid in procs.children(self.launcher.pid):
            cl = procs.cmdline(pid)
            for kind in kids:
                if kind in cl:
                    kids[kind].append(pid)
                    if kind == "world" and "--run" in cl:
                        self.run = cl[cl.index("--run") + 1]
        return kids

    def wait_for(self, what, timeout: float = 60.0) -> None:
        procs.wait_for(lambda: self.launcher.poll() is not None or what(self.children()),
                       timeout, "the launch to get there", interval=0.005)
        assert self.launcher.poll() is None, self.launcher.communicate()[1]

    def keep_stderr(self) -> None:
        for pid in run_pids(self.run, self.launcher.pid):
            if pid not in self.stderr:
                try:
                    self.stderr[pid] = open(f"/proc/{pid}/fd/2", "rb")  # noqa: SIM115
                except OSError:
                    pass

    def signal(self, sig: int) -> dict:
        """Signal the launcher; the trial's outcome."""
        assert self.run, "no world yet"
        self.keep_stderr()
        self.agents_at_signal = len(self.children()["agent"])
        os.kill(self.launcher.pid, sig)
        sent = time.monotonic()
        # the launcher is a process of the run too: every one gone by the deadline
        wait_gone([self.launcher.pid, *run_pids(self.run, self.launcher.pid)], sent + DEADLINE)
        launcher_left = self.launcher.poll() is None
        wait_gone(run_pids(self.run, self.launcher.pid), sent + DEADLINE)  # spawned meanwhile
        left = run_pids(self.run, self.launcher.pid)
        gone_after = time.monotonic() - sent
        for pid in left:  # fail, but leave nothing behind
            os.kill(pid, signal.SIGKILL)
        if launcher_left:
            left.append(self.launcher.pid)
        _, err = self.launcher.communicate(timeout=30)
        tracebacks = {}
        for pid, f in self.stderr.items():
            text = f.read().decode(errors="replace")
            f.close()
            if "Traceback" in text:
                tracebacks[pid] = text[-1500:]
        return {"left": left, "gone_after": gone_after,
                "tmp_left": [p.name for p in self.tmp.iterdir()], "tracebacks": tracebacks,
                "rc": self.launcher.returncode, "stderr": err}

    def abort(self) -> None:
        if self.launcher is not None and self.launcher.poll() is None:
            os.kill(self.launcher.pid, signal.SIGKILL)
            self.launcher.communicate(timeout=30)
        for f in self.stderr.values():
            f.close()


def judge(results: list[dict], what: str) -> None:
    bad = [r for r in results if r["left"] or r["tmp_left"] or r["tracebacks"]]
    worst = max(r["gone_after"] for r in results)
    print(f"{what}: {len(results) - len(bad)} of {len(results)} left nothing behind "
          f"{DEADLINE:g} s after the signal (slowest: {worst:.2f} s)")
    assert bad == [], bad


def _moments(k: int) -> str:
    return ("spawning", "agents up", "running")[k % 3]


def _until(trial: Trial, moment: str) -> None:
    if moment == "spawning":  # the world listens: the launcher starts the others
        trial.wait_for(lambda kids: trial.run and (kids["record"] or kids["agent"]))
    else:
        trial.wait_for(lambda kids: len(kids["agent"]) == 2 and trial.run)
        if moment == "running":
            procs.wait_running(trial_endpoint(trial), trial.run, min_step=1,
                               credentials=trial_credentials(trial))


def trial_endpoint(trial: Trial) -> str:
    cl = procs.cmdline(trial.children()["agent"][0])
    return cl[cl.index("--connect") + 1]


def trial_credentials(trial: Trial) -> str:
    cl = procs.cmdline(trial.children()["agent"][0])
    return cl[cl.index("--credentials") + 1]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_a_signalled_launcher_leaves_nothing_behind(tmp_path, sig):
    """SIGTERM (which is Ctrl-C) and SIGKILL of the launcher, while it spawns (the recorder
    and agents, once the world listens), once every process is up, and while the run runs:
    20 of 20 leave no process of the run after 2 s, no temporary directory, no traceback."""
    results = []
    for k in range(TRIALS):
        # with a recorder every other trial: at every moment, over the three moments
        record = ["--record", tmp_path / f"r{k}.mcap"] if k % 2 == 0 else ["--no-record"]
        trial = Trial(tmp_path / f"t{k}", (TWO, *record, "--save", tmp_path / f"s{k}.npz",
                                           "--json")).start()
        try:
            _until(trial, _moments(k))
            results.append(trial.signal(sig))
        finally:
            trial.abort()
        if sig == signal.SIGTERM:  # as Ctrl-C: status 130, no traceback, and where the
            # partial trajectory and the log are (the world saves it once it has a run)
            err, save, log = results[-1]["stderr"], tmp_path / f"s{k}.npz", record[1:]
            assert results[-1]["rc"] == 130, err
            assert "Traceback" not in err and "formation: interrupted" in err
            assert save.exists() or _moments(k) != "running"
            for path in (save, *log):
                assert (f"is in {path}" in err) == path.exists(), err
    judge(results, signal.Signals(sig).name)


def test_ctrl_c_while_agents_are_spawned_leaves_no_orphan(tmp_path):
    """SIGINT to the launcher while it starts the ten agents, after 1 to 9 of them exist:
    20 of 20 leave no process of the run after 2 s (no orphan), no temporary directory. The
    launcher holds its spawning after the n-th agent (tests/held_launch.py), so every signal
    lands there, whatever the machine's load (hoping for the moment, 0 to 6 of 20 did at
    load 20: issue 23)."""
    results = []
    for k in range(TRIALS):
        n = 1 + k % 9
        trial = Trial(tmp_path / f"t{k}", (TEN, "--no-record", "--json"), hold=n).start()
        try:
            trial.wait_for(lambda kids, t=trial: t.held.exists() and t.run)
            results.append(trial.signal(signal.SIGINT))
        finally:
            trial.abort()
        assert trial.agents_at_signal == n, (n, trial.agents_at_signal)
        assert results[-1]["rc"] == 130, results[-1]["stderr"]
    judge(results, "Ctrl-C while spawning")


def _short_lease(creds: Path, ms: int) -> None:
    """Every principal's Zenoh config with a lease of ``ms`` (Zenoh's default: 10 s)."""
    for path in creds.glob("*.json5"):
        c = json.loads(path.read_text())
        c["transport"].setdefault("link", {})["tx"] = {"lease": ms, "keep_alive": 4}
        fd = os.open(path, os.O_WRONLY | os.O_TRUNC)
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(c))


def test_a_paused_agent_is_counted_late_and_told_the_truth(tmp_path):
    """Realtime, closed, with a 2 s Zenoh lease: agent 2 stopped with SIGSTOP for 4 s. While
    it is paused the world counts it late (progress: late_agents); its link expires and the
    world integrates it with zero input; continued, the agent says it was stopped, not that
    the world left; the run completes."""
    import zenoh

    from agent.protocol import Keys, ProtocolError, Status

    creds = tmp_path / "creds"
    sets = ["--set", "scenario.duration=10"]
    r = procs.subprocess.run([sys.executable, "-m", "tools", "credentials", TWO, *sets,
                              "--out", creds, "--endpoint", f"tcp/127.0.0.1:{_port()}"],
                             capture_output=True, text=True, env=procs.env(), cwd=ROOT,
                             timeout=60)
    assert r.returncode == 0, r.stderr
    _short_lease(creds, 2000)
    run = json.loads((creds / "run.json").read_text())["run"]
    launcher = procs.start("launch", TWO, *sets, "--mode", "realtime", "--credentials", creds,
                           "--json", "--no-record")
    late: list[tuple[int, int]] = []

    def on_status(sample):
        try:
            st = Status.decode(sample.payload.to_bytes())
        except ProtocolError:
            return
        if st.state == "running":
            late.append((st.step, st.info.get("late_agents", 0)))

    try:
        found = procs.run_processes(launcher, 2)
        conf = zenoh.Config.from_file(str(creds / "viewer.json5"))
        with zenoh.open(conf) as session:
            sub = session.declare_subscriber(Keys(run).status, on_status)
            procs.wait_for(lambda: late and late[-1][0] >= 150, 30, "the run to step 150")
            agent = found["agents"][2]
            os.kill(agent, signal.SIGSTOP)
            stopped = late[-1][0]
            try:
                procs.wait_for(lambda: late[-1][0] >= stopped + 400, 30, "4 s of the run")
            finally:
                os.kill(agent, signal.SIGCONT)
            paused = [n for step, n in late if step > stopped + 150]
            out, err = launcher.communicate(timeout=60)
            sub.undeclare()
    finally:
        procs.stop(launcher)
    assert launcher.returncode == 0, err
    assert paused and max(paused) >= 1, late  # counted late while paused
    summary = json.loads(out)
    rt = summary["realtime"]
    assert "2" in rt["dead_agents"], rt  # its link expired: zero input from then on
    # Missed while paused, until its 2 s lease expired (dead agents miss no more deadlines):
    # every step from the pause to its death, give or take the status period.
    dead = rt["dead_agents"]["2"]
    assert stopped + 150 <= dead <= stopped + 400, (stopped, rt)
    assert rt["missed_deadline"] >= dead - stopped - 30, (stopped, rt)
    assert "agent 2" in err and "was stopped (SIGSTOP or Ctrl-Z) and continued" in err, err
    assert "the world left" not in err


def _port() -> int:
    from agent.zenoh_bus import free_port

    return free_port()


def _mask(pid: int, field: str) -> int:
    """A signal mask of process ``pid`` from /proc (SigCgt: handled, SigIgn: ignored)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0
    return next(int(line.split()[1], 16) for line in status.splitlines()
                if line.startswith(field + ":"))


def _program_started(pid: int) -> bool:
    """The program's first line has run: it handles SIGTERM then (tools/__main__.py's first
    act). Before, the interpreter is still starting (its site imports take longer the busier
    the machine), no line of the program has run and the signal's default action is all
    there is, so the moments under test are counted from here, not from the interpreter's
    start: a precondition that does not depend on the machine's load."""
    return bool(_mask(pid, "SigCgt") >> (signal.SIGTERM - 1) & 1)


START_UP = (0.1, 0.15, 0.25, 0.35, 0.5, 0.65, 0.9)  # [s] after the program's first line, while
# the launcher imports, parses, makes its temporary directory and credentials, starts the world
EARLY_DIR = 5  # SIGKILL trials the moment its temporary directory appears


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT],
                         ids=["SIGKILL", "SIGTERM", "SIGINT ignored by the shell"])
def test_a_signal_at_any_moment_of_start_up_ends_the_launch_with_its_line(tmp_path, sig):
    """Issue 24, item 8: SIGKILL of the launcher after it made its temporary directory but
    before its first child left the run's passwords behind (4 of 5 trials aimed at that
    moment); SIGTERM in the first half second exited 143 with no message; SIGINT from a
    shell that ignores it was lost. At each moment of start-up (counted from the program's
    first line: before, it has made nothing and runs none of the program), the
    temporary directory is gone once every process is, and SIGTERM and SIGINT end it with
    "formation: interrupted" and 130."""
    results = []
    moments = [*START_UP, *(["dir"] * EARLY_DIR if sig == signal.SIGKILL else [])]
    for k, after in enumerate(moments):
        tmp = tmp_path / f"t{k}"
        tmp.mkdir()
        env = {**procs.env(), "TMPDIR": str(tmp)}
        ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) \
            if sig == signal.SIGINT else None
        launcher = subprocess.Popen(
            [sys.executable, "-m", "tools", "launch", str(TWO), "--no-record", "--set",
             "scenario.duration=30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True, env=env, cwd=ROOT, start_new_session=True, preexec_fn=ignore)
        pid = launcher.pid
        try:
            if after == "dir":
                procs.wait_for(lambda tmp=tmp: any(tmp.iterdir()), 60,
                               "the launcher's temporary directory", interval=0.0005)
            else:
                procs.wait_for(lambda pid=pid: _program_started(pid), 30,
                               "the program's first line", interval=0.001)
                time.sleep(after)  # the moment under test, not a wait for readiness
            kids = procs.children(pid)
            os.kill(pid, sig)
            _, err = launcher.communicate(timeout=60)
            wait_gone(kids, time.monotonic() + 10)
            procs.wait_for(lambda tmp=tmp: not any(tmp.iterdir()), 10,
                           "the temporary directory to be removed")
        finally:
            if launcher.poll() is None:
                os.kill(pid, signal.SIGKILL)
                launcher.communicate(timeout=30)
        results.append((after, launcher.returncode, err.strip().splitlines()[-1:]))
        assert "Traceback" not in err, err
        if sig != signal.SIGKILL:
            assert launcher.returncode == 130, (after, err)
            assert err.strip().splitlines()[-1] == "formation: interrupted", (after, err)
    print(f"{signal.Signals(sig).name}: {results}")

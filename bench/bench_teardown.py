"""How fast a run ends when its launcher is signalled (issue 11, point 4), measured in one run.

Run from the repository root (about two minutes on two cores; --quick under one):

    python bench/bench_teardown.py [--quick] [--trials 12] [--load 0,4]

The test (tests/test_supervision.py) asks that SIGTERM or SIGKILL of the launcher leaves no
process of the run after 2 s, 20 of 20 times. This says by how much it holds, and what the
end is made of:

1. A signal heard in a blocked wait: a ZenohBus blocked in ``recv`` with a 30 s deadline, a
   signal with a Python handler sent at a random moment; the time until the handler runs,
   with the bus's wake-up fd and without (zenoh-python looks for signals every 100 ms or so).
2. The end of one process: a child that imports what the world imports and opens and
   closes a Zenoh session, then ends through ``agent.lifeline.leave``, or with
   ``FORMATION_FULL_EXIT=1`` through the interpreter's teardown; from its last line to its
   exit, as its parent sees it (a pidfd).
3. The whole run: the test's own trials (SIGTERM of the launcher while it spawns the recorder,
   once the agents are up, while the run runs; two-agent scenario), from the signal to the last
   process of the run gone, with ``leave`` and with the full teardown, alternated, with
   ``--load`` CPUs of busy processes (tools/launch/load.py) beside them, as a loaded machine.

Every session is on 127.0.0.1 with multicast scouting off; every process is stopped by its
pid. The machine is shared: how busy it was before the start is printed.
"""

from __future__ import annotations

import argparse
import os
import random
import select
import signal
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import machine  # noqa: E402

DEADLINE = 2.0  # [s] the test's


class _Heard(Exception):
    pass


def signal_latency(wake: bool, n: int) -> list[float]:
    """Seconds from a signal to its handler, for a loop blocked in a bus's recv."""
    import agent.zenoh_bus as zb

    install = zb._SignalWaker.install
    if not wake:
        zb._SignalWaker.install = classmethod(lambda cls, w: None)

    def handler(signum, frame):
        raise _Heard

    old = signal.signal(signal.SIGUSR2, handler)
    bus = zb.ZenohBus.open(zb.make_config("peer", listen=[zb.loopback(zb.free_port())]))
    out: list[float] = []
    try:
        ch = bus.channel("bench/sense/1")
        for _ in range(n):
            sent: list[float] = []

            def send(sent=sent):
                while bus._blocked is None:
                    time.sleep(0.001)
                time.sleep(random.uniform(0.02, 0.25))
                sent.append(time.monotonic())
                os.kill(os.getpid(), signal.SIGUSR2)

            t = threading.Thread(target=send)
            t.start()
            try:
                bus.recv(ch, timeout=30.0)
            except _Heard:
                out.append(time.monotonic() - sent[0])
            t.join()
    finally:
        bus.close()
        signal.signal(signal.SIGUSR2, old)
        zb._SignalWaker.install = install
    return out


CHILD = textwrap.dedent("""
    import sys
    # what the world and the launcher hold
    import world.main, world.node, tools.log.recorder, tools.launch.supervisor
    from agent.zenoh_bus import ZenohBus, free_port, loopback, make_config
    from agent.lifeline import run_and_leave
    ZenohBus.open(make_config("peer", listen=[loopback(free_port())])).close()
    def main():
        print("done", flush=True)
        return 0
    run_and_leave(main)
""")


def exit_time(full: bool) -> float:
    """Seconds from the child's last line to its exit."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("FORMATION_FULL_EXIT", None)
    if full:
        env["FORMATION_FULL_EXIT"] = "1"
    p = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, env=env,
                         cwd=ROOT)
    fd = os.pidfd_open(p.pid)
    try:
        line = p.stdout.readline()
        t0 = time.monotonic()
        assert line == b"done\n", line
        select.select([fd], [], [], 30)
        t1 = time.monotonic()
    finally:
        os.close(fd)
        p.wait()
        p.stdout.close()
    assert p.returncode == 0, p.returncode
    return t1 - t0


def launcher_ends(full: bool, trials: int, tmp: Path) -> list[tuple[str, float, bool]]:
    """(moment, seconds from the signal to the last process gone, left nothing) per trial."""
    from tests import test_supervision as ts
    from tests.conftest import TWO

    saved = os.environ.pop("FORMATION_FULL_EXIT", None)
    if full:
        os.environ["FORMATION_FULL_EXIT"] = "1"  # the launcher's children inherit it
    out = []
    try:
        for k in range(trials):
            record = ["--record", tmp / f"r{k}.mcap", "--overwrite"] if k % 3 == 0 \
                else ["--no-record"]
            trial = ts.Trial(tmp / f"t{'f' if full else 'l'}{k}-{time.time_ns()}",
                             (TWO, *record, "--save", tmp / f"s{k}.npz", "--json")).start()
            try:
                ts._until(trial, ts._moments(k))
                r = trial.signal(signal.SIGTERM)
            finally:
                trial.abort()
            ok = not (r["left"] or r["tmp_left"] or r["tracebacks"])
            out.append((ts._moments(k), r["gone_after"], ok))
    finally:
        os.environ.pop("FORMATION_FULL_EXIT", None)
        if saved is not None:
            os.environ["FORMATION_FULL_EXIT"] = saved
    return out


def start_load(cpus: float) -> list[subprocess.Popen]:
    from tools.launch.load import shares

    return [subprocess.Popen([sys.executable, "-m", "tools.launch.load", repr(s)], cwd=ROOT)
            for s in shares(cpus)]


def stop_load(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()  # by its pid: Popen.kill sends SIGKILL to p.pid
        p.wait()


def ms(xs) -> str:
    return f"{1000 * statistics.median(xs):7.1f} {1000 * max(xs):7.1f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats and trials")
    ap.add_argument("--trials", type=int, default=12, help="launches per variant and load")
    ap.add_argument("--load", default="0,4",
                    help="comma-separated CPUs of busy processes beside the launches")
    args = ap.parse_args()
    n_sig, n_exit, trials = (10, 5, 6) if args.quick else (30, 12, args.trials)
    loads = [float(x) for x in args.load.split(",")]

    machine.quiet_start(30 if args.quick else 120)
    print(f"commit {machine.git_state()}; {os.cpu_count()} CPUs\n")

    print("1. a signal heard by a loop blocked in recv (30 s deadline), ms: median, max")
    for wake in (False, True):
        xs = signal_latency(wake, n_sig)
        print(f"   {'with the wake-up fd   ' if wake else 'without (Zenoh alone)'}  {ms(xs)}"
              f"   ({len(xs)} signals)")

    print("\n2. one process's end after its last line (world's imports, a session), ms: "
          "median, max")
    runs: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(n_exit):
        for full in (True, False):  # alternated: drift hits both alike
            runs[full].append(exit_time(full))
    print(f"   full teardown (FORMATION_FULL_EXIT=1)  {ms(runs[True])}")
    print(f"   agent.lifeline.leave                   {ms(runs[False])}")

    print(f"\n3. SIGTERM of the launcher to the last process of the run gone ({trials} trials "
          "each: spawning with a recorder, agents up, running), ms: median, max; "
          f"deadline {1000 * DEADLINE:.0f}")
    print(f"   {'load':>5} {'exit':<14} {'median':>7} {'max':>7}  left nothing")
    with tempfile.TemporaryDirectory(prefix="bench-teardown-") as d:
        for cpus in loads:
            load = start_load(cpus)
            try:
                for full in (True, False):
                    res = launcher_ends(full, trials, Path(d))
                    ok = sum(r[2] for r in res)
                    print(f"   {cpus:5g} {'full teardown' if full else 'leave':<14} "
                          f"{ms([r[1] for r in res])}  {ok} of {len(res)}", flush=True)
            finally:
                stop_load(load)
    return 0


if __name__ == "__main__":
    sys.exit(main())

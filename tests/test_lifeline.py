"""How every entry point ends (agent/lifeline.py ``run_and_leave``): with main's status, after
atexit's functions and with stdout and stderr flushed, without the interpreter's teardown,
unless a non-daemon thread still runs. Each case is a real child interpreter."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import pytest

from .conftest import ROOT

PRELUDE = """
import atexit, sys, threading, time
from agent.lifeline import run_and_leave

class Teardown:  # a module global: the interpreter's teardown deletes it, and it says so
    def __del__(self):
        sys.stdout.write("teardown ran\\n")
        sys.stdout.flush()

kept = Teardown()
atexit.register(lambda: sys.stdout.write("atexit ran\\n"))
"""


def child(body: str, stdout=subprocess.PIPE) -> subprocess.CompletedProcess:
    code = PRELUDE + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], stdout=stdout,
                          stderr=subprocess.PIPE, text=True, cwd=ROOT, timeout=60)


def test_the_teardown_itself_runs_without_leave():
    """The control case: a plain exit deletes the module global (else the next test could
    not tell a skipped teardown from one that prints nothing)."""
    r = child("sys.stdout.write('unflushed'); sys.exit(3)")
    assert r.returncode == 3
    assert "teardown ran" in r.stdout


def test_leave_keeps_the_status_the_output_and_atexit_and_skips_the_teardown():
    r = child("sys.stdout.write('unflushed, '); run_and_leave(lambda: 7)")
    assert r.returncode == 7, r.stderr
    assert r.stdout == "unflushed, atexit ran\n"  # flushed, atexit run, no teardown
    assert r.stderr == ""


def test_an_interrupt_or_an_argparse_exit_becomes_the_status():
    r = child("""
        def main():
            raise KeyboardInterrupt
        run_and_leave(main)
    """)
    assert (r.returncode, r.stderr) == (130, "")
    r = child("""
        import argparse
        p = argparse.ArgumentParser(prog="x")
        p.add_argument("--n", type=int)
        run_and_leave(lambda: p.parse_args(["--n", "two"]) and 0)
    """)
    assert r.returncode == 2
    assert "invalid int value" in r.stderr and "Traceback" not in r.stderr
    assert r.stdout == "atexit ran\n"


def test_an_import_that_a_signal_broke_ends_an_entry_point_quietly(tmp_path):
    """A SIGTERM that lands inside numpy's import comes out of it as an ImportError
    ("PyCapsule_Import could not import module "datetime""), and a child of a launcher
    stopped as it started showed that traceback (1 of 20 SIGTERMs in
    test_supervision). After a signal, an entry point (``enter``) ends with 130 and no
    traceback; with no signal, the same error is the error it is."""
    (tmp_path / "broken_import.py").write_text(
        "import os, signal\n"
        "if os.environ.get('SIGNAL_FIRST'):\n"
        "    try:\n"
        "        os.kill(os.getpid(), signal.SIGTERM)  # _unwind: a KeyboardInterrupt here\n"
        "    except KeyboardInterrupt:\n"
        "        pass\n"
        "raise ImportError('PyCapsule_Import could not import module \"datetime\"')\n")
    code = ("import sys; sys.path.insert(0, sys.argv[1])\n"
            "from agent import lifeline\n"
            "lifeline.unwind_on_signals()\n"
            "lifeline.enter('broken_import')\n")
    for first, want in (("1", 130), ("", 1)):
        env = {**os.environ, "SIGNAL_FIRST": first}
        r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                           text=True, cwd=ROOT, timeout=60, env=env)
        assert r.returncode == want, r.stderr
        assert ("Traceback" in r.stderr) == (want == 1), r.stderr


def test_a_running_non_daemon_thread_gets_the_normal_exit_which_joins_it():
    r = child("""
        def work():
            time.sleep(0.3)
            sys.stdout.write("thread done\\n")
        threading.Thread(target=work).start()
        run_and_leave(lambda: 4)
    """)
    assert r.returncode == 4, r.stderr
    assert "thread done" in r.stdout and "atexit ran" in r.stdout


def test_a_reader_that_went_away_costs_no_message_and_no_status():
    """stdout a pipe nobody reads any more (the launcher died), with output still in its
    buffer: leave keeps main's status and says nothing about it. (A plain exit prints
    'Exception ignored ... BrokenPipeError' and exits 120: the control case.)"""
    import os

    code = textwrap.dedent("""
        import sys
        from agent.lifeline import run_and_leave
        print("x" * 10)  # buffered: the flush at the end finds no reader
        END
    """)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    out = {}
    for end in ("run_and_leave(lambda: 5)", "sys.exit(5)"):
        r_fd, w_fd = os.pipe()
        os.close(r_fd)
        with os.fdopen(w_fd, "w") as w:
            out[end] = subprocess.run([sys.executable, "-c", code.replace("END", end)],
                                      stdout=w, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                                      env=env, timeout=60)
    plain = out["sys.exit(5)"]
    assert (plain.returncode, "BrokenPipeError" in plain.stderr) == (120, True)
    left = out["run_and_leave(lambda: 5)"]
    assert (left.returncode, left.stderr) == (5, "")


def test_a_session_left_open_by_an_interrupt_does_not_keep_the_process():
    """A KeyboardInterrupt (a SIGTERM) that lands after a run and before its bus is closed
    leaves zenoh-python's callback threads, which are not daemons, waiting for samples: the
    interpreter's exit joined them for ever. The process ends all the same, with 130.
    (The timeout is a hang detector, not a speed limit.)"""
    r = child("""
        from agent.zenoh_bus import ZenohBus, free_port, loopback, make_config

        def main():
            bus = ZenohBus.open(make_config("peer", listen=[loopback(free_port())]))
            bus.listen("t/status", "status")  # a callback subscriber: a zenoh-python thread
            bus.watch("t/alive/*", "alive")
            raise KeyboardInterrupt  # before bus.close(): as a signal can land
        run_and_leave(main)
    """)
    assert (r.returncode, r.stderr) == (130, ""), r.stderr
    assert r.stdout == "atexit ran\n"


def test_only_zenoh_s_own_callback_threads_are_not_waited_for():
    """The exit waits for a non-daemon thread of ours, not for zenoh-python's callback
    threads: told apart by the name Python gives them (checked here against the zenoh-python
    installed, whose naming the test would catch changing)."""
    import threading

    from agent.lifeline import _joined_at_exit
    from agent.zenoh_bus import ZenohBus, free_port, loopback, make_config

    stop = threading.Event()
    ours = threading.Thread(target=stop.wait, name="ours")
    ours.start()
    bus = None
    try:
        bus = ZenohBus.open(make_config("peer", listen=[loopback(free_port())]))
        before = set(threading.enumerate())
        bus.listen("t/status", "status")
        zenoh_threads = [t for t in threading.enumerate() if t not in before]
        assert zenoh_threads and not any(t.daemon for t in zenoh_threads)
        joined = _joined_at_exit()
        assert ours in joined
        assert not set(zenoh_threads) & set(joined)
    finally:
        if bus is not None:
            bus.close()
        stop.set()
        ours.join()


def test_signals_wait_for_the_end_of_a_deferred_block():
    """SIGINT (with the entry points' handler) inside ``signals_deferred``, nested: the blocks
    run to their end, then comes one KeyboardInterrupt; the handler is never swapped."""
    import os
    import signal

    from agent.lifeline import _unwind, signals_deferred

    before = signal.signal(signal.SIGINT, _unwind)
    finished = []
    try:
        with pytest.raises(KeyboardInterrupt):
            with signals_deferred():
                with signals_deferred():
                    os.kill(os.getpid(), signal.SIGINT)
                    for _ in range(100):  # bytecodes and sleeps: where the handler runs
                        time.sleep(0.001)
                    assert signal.getsignal(signal.SIGINT) is _unwind
                    finished.append("inner")
                os.kill(os.getpid(), signal.SIGINT)  # a second one: still one interrupt
                time.sleep(0.01)
                finished.append("outer")
        assert finished == ["inner", "outer"]
        with signals_deferred():  # nothing left over from the two signals
            time.sleep(0.01)
    finally:
        signal.signal(signal.SIGINT, before)


def test_a_signal_while_leaving_does_not_cut_the_leaving():
    """A second signal that lands while the process leaves (here from an atexit function,
    with a session left open by the first): no traceback, main's status, the process ends."""
    r = child("""
        import os, signal
        from agent.zenoh_bus import ZenohBus, free_port, loopback, make_config

        def main():
            bus = ZenohBus.open(make_config("peer", listen=[loopback(free_port())]))
            bus.listen("t/status", "status")
            atexit.register(os.kill, os.getpid(), signal.SIGINT)  # runs inside leave
            raise KeyboardInterrupt
        run_and_leave(main)
    """)
    assert (r.returncode, r.stderr) == (130, ""), r.stderr


def test_only_files_this_run_wrote_are_named_after_an_interrupt(tmp_path, capsys):
    """An interrupted launch names the log and the trajectory it wrote, not files that were
    there before (a log it was to overwrite, an old .npz)."""
    from tools.commands.launch import _kept, _stamp

    log, save = tmp_path / "run.mcap", tmp_path / "run.npz"
    log.write_bytes(b"old log")
    save.write_bytes(b"old npz")
    before = {p: _stamp(p) for p in (log, str(save))}
    _kept(log, str(save), before)
    assert capsys.readouterr().err == ""
    log.write_bytes(b"this run's log")  # the recorder truncated and wrote it
    _kept(log, str(save), before)
    err = capsys.readouterr().err
    assert f"the log of the run so far is in {log}" in err and str(save) not in err
    fresh = tmp_path / "fresh.npz"
    before = {fresh: _stamp(fresh)}
    fresh.write_bytes(b"npz")
    _kept(None, fresh, before)
    assert f"trajectory is in {fresh}" in capsys.readouterr().err

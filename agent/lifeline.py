"""A process that ``formation launch`` started ends when the launcher does, however it ends.

The launcher puts its pid in the environment (``FORMATION_PARENT``). The child asks the kernel
for a signal when its parent dies (``prctl(PR_SET_PDEATHSIG)``, Linux), which unwinds it like
Ctrl-C: sessions closed, one line on stderr, no traceback. The signal is SIGUSR1, handled once:
the kernel sends it for every thread that inherited the request (Zenoh's threads too), and a
second KeyboardInterrupt in the middle of the unwinding would break it (a traceback, a session
not closed). If the launcher is already gone when the child starts, the child does not start
at all.

A launcher killed outright cannot remove its temporary directory (the run's credentials, the
children's stderr). It names it in ``FORMATION_LAUNCH_DIR``, and its children remove it when
they see it die (the first one does; the others' open files live on until they close them);
a child still there ``ORPHAN_GRACE`` seconds later ends itself.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import importlib
import os
import select
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import NoReturn

ENV = "FORMATION_PARENT"
DIR_ENV = "FORMATION_LAUNCH_DIR"
DIR_PREFIX = "formation-launch-"  # tools/launch/supervisor.py's temporary directories: nothing else
FULL_EXIT_ENV = "FORMATION_FULL_EXIT"  # "1": exit through the interpreter's teardown
ORPHAN_GRACE = 1.5  # [s] from the launcher's death to this process's end, at the latest
_PR_SET_PDEATHSIG = 1
_removing = threading.Lock()
_bound = False
_orphaned = threading.Event()  # the parent-death signal came
_resumed: list[float] = []  # monotonic times this process was continued after a stop


def watch_stops() -> None:
    """Note when the process is continued (SIGCONT) after being stopped (SIGSTOP, Ctrl-Z):
    its links may have expired meanwhile, and it should say so rather than blame others."""
    def on_continue(signum, frame) -> None:
        _resumed.append(time.monotonic())

    signal.signal(signal.SIGCONT, on_continue)


def resumed_within(seconds: float) -> bool:
    """Whether the process was continued after a stop within the last ``seconds``."""
    return bool(_resumed) and time.monotonic() - _resumed[-1] <= seconds


def _remove_launch_dir(parent: int, directory: str | None) -> None:
    """Remove the launcher's temporary directory if the launcher is gone. Called by the
    watcher (which an exiting process may cut short) and at exit (which a hung one never
    reaches)."""
    path = Path(directory) if directory else None
    gone = os.getppid() != parent or _orphaned.is_set()
    if not gone or path is None or not path.is_absolute() \
            or not path.name.startswith(DIR_PREFIX):
        return
    # Every child of the launcher does this at once: one's pass can find what another is
    # deleting, so each goes on until the directory is gone (the lock: not at exit while the
    # watcher is at it, which the exit would cut short)
    with _removing:
        for _ in range(5):
            if not os.path.lexists(path):
                return
            shutil.rmtree(path, ignore_errors=True)


def _when_orphaned(parent: int, directory: str | None) -> None:
    """A daemon thread: wait until the launcher is gone, then remove its temporary directory
    (nobody else will) and make sure this process ends within ``ORPHAN_GRACE``: the
    parent-death signal unwinds it, and ``leave`` no longer waits for Zenoh's callback
    threads (which kept about 1 run in 20 from ending), but whatever else may hang in an
    unwinding does not outlive the launcher by more than this."""
    try:
        fd = os.pidfd_open(parent)
    except OSError:  # already gone, or no pidfd here: poll
        fd = None
    if fd is not None:
        try:
            if os.getppid() == parent:
                waiter = select.poll()
                waiter.register(fd, select.POLLIN)
                waiter.poll()  # readable when the launcher has exited
        finally:
            os.close(fd)
    else:
        while os.getppid() == parent:
            time.sleep(0.1)
    _remove_launch_dir(parent, directory)
    time.sleep(ORPHAN_GRACE)
    try:
        sys.stderr.flush()
    finally:
        os._exit(143)  # 128 + SIGTERM: ended by the launcher's end


_PDEATHSIG = signal.SIGUSR1


_signalled = False  # _unwind ran once: what ends the process now is the interruption
_deferring = 0  # > 0: inside signals_deferred (or leaving): _unwind notes, does not raise
_deferred = False  # a signal came meanwhile


def _unwind(signum, frame) -> None:
    """The handler of SIGINT in every entry point, of SIGTERM in the launcher and its
    children, and (through _parent_died) of the parent-death signal: Ctrl-C's
    KeyboardInterrupt, unless signals are deferred."""
    global _deferred, _signalled
    _signalled = True
    _deferred = bool(_deferring)
    if not _deferring:
        raise KeyboardInterrupt


def unwind_on_signals() -> None:
    """SIGINT and SIGTERM unwind this process as Ctrl-C does (KeyboardInterrupt): the
    default for SIGTERM would end it on the spot, cleaning nothing. (SIGINT too: a shell
    that started the process in the background, or nohup, may have left it ignored.)"""
    signal.signal(signal.SIGINT, _unwind)
    signal.signal(signal.SIGTERM, _unwind)


def _parent_died(signum, frame) -> None:
    signal.signal(signum, signal.SIG_IGN)  # the same news again, from another thread of ours
    # The kernel says so when the launcher's thread that started us ends: its other threads
    # may still be ending, and getppid() still name it, until after we are gone.
    _orphaned.set()
    _unwind(signum, frame)


def bind_to_parent() -> None:
    """Bind this process to the launcher named in the environment (once; the entry points
    do it before their heavy imports, and the commands again, which does nothing)."""
    global _bound
    pid = os.environ.get(ENV)
    if not pid or _bound:
        return  # started by hand, or bound already
    _bound = True
    try:
        parent = int(pid)
    except ValueError:
        return
    # First what cleans up, then SIGTERM as Ctrl-C (the default would end the process on the
    # spot, cleaning nothing), and only then the request for a signal when the launcher dies.
    directory = os.environ.get(DIR_ENV)
    atexit.register(_remove_launch_dir, parent, directory)
    threading.Thread(target=_when_orphaned, args=(parent, directory), name="lifeline",
                     daemon=True).start()
    signal.signal(signal.SIGTERM, _unwind)
    signal.signal(_PDEATHSIG, _parent_died)
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(_PDEATHSIG), 0, 0, 0)
    except (OSError, AttributeError, ValueError):  # not Linux: the launcher's SIGTERM still works
        pass
    if os.getppid() != parent:  # it died before we could ask: nothing to take part in
        sys.exit(143)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Within the block, SIGINT, SIGTERM and the parent-death signal wait: the
    KeyboardInterrupt they stand for comes once the block is over. For what must not be cut
    half-way: a child being registered by the launcher, the launcher stopping its children, a
    log or a trajectory being finished, a Zenoh session being closed (one cut half-way kept
    zenoh-python's callback threads waiting: ``_joined_at_exit``).

    Only this module's handler defers (``_unwind``: SIGINT in every entry point, SIGTERM in
    the launcher and its children); signals left to the system (SIG_DFL, SIG_IGN) or handled
    by others act as they would. In the main thread only, where Python runs its handlers:
    elsewhere nothing can cut the block. The handlers are not swapped: a counter says that
    signals wait, so a signal that lands as the block begins or ends is never lost."""
    global _deferring, _deferred
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _deferring += 1  # a signal before this is raised here, before the block
    try:
        yield
    finally:
        _deferring -= 1  # one after this is raised by the handler itself
        if not _deferring and _deferred:
            _deferred = False
            raise KeyboardInterrupt


def enter(module: str) -> NoReturn:
    """The body of an entry point (``python -m agent|world|tools``): import ``module`` and exit
    with what its ``main()`` returns."""

    def body() -> int | None:
        try:
            return importlib.import_module(module).main()
        except Exception:
            # A signal that lands inside an import can come out as another error: numpy's C
            # extension turns the KeyboardInterrupt into an ImportError ("PyCapsule_Import
            # could not import module "datetime""), a traceback a launcher interrupted as it
            # started its children showed (1 in 20 SIGTERMs). After a signal it is the
            # signal's: the process ends quietly with 130, as it would have.
            if not _signalled:
                raise
            return 130

    run_and_leave(body)


def enter_command(main: Callable[[], int | None], name: str) -> NoReturn:
    """``run_and_leave`` for a command a user starts (``formation``): SIGINT and SIGTERM
    unwind it from the first moment (a shell may have left SIGINT ignored, and SIGTERM's
    default ends a process silently), and one that lands before the command handles it
    (while it imports, parses its options, makes its temporary directory) ends it with one
    line, ``NAME: interrupted``, and status 130, as Ctrl-C later does."""
    unwind_on_signals()

    def guarded() -> int | None:
        try:
            return main()
        except (KeyboardInterrupt, Exception) as exc:
            # (a KeyboardInterrupt inside an import can come out as another error: numpy's
            # C extension turns it into an ImportError; after a signal, it is the signal's)
            if not isinstance(exc, KeyboardInterrupt) and not _signalled:
                raise
            print(f"{name}: interrupted", file=sys.stderr, flush=True)
            return 130

    run_and_leave(guarded)


def run_and_leave(main: Callable[[], int | None]) -> NoReturn:
    """Run ``main`` and end the process with its status (``leave``). A SIGTERM, or the
    launcher's end, that lands before main handles it (while importing, or while the command
    line is parsed) ends the process quietly with 130, as Ctrl-C would: no traceback."""
    if threading.current_thread() is threading.main_thread() \
            and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _unwind)  # Ctrl-C as before, but one that can wait
    try:
        code = main()
    except KeyboardInterrupt:
        code = 130
    except SystemExit as exc:  # argparse's errors and --help: their message is out already
        if exc.code is not None and not isinstance(exc.code, int):
            raise
        code = exc.code
    code = code or 0
    while True:  # a signal can land before leave defers them: then it is an interruption
        try:
            leave(code)
        except KeyboardInterrupt:
            code = 130


ZENOH_CALLBACK_THREAD = "(pyo3-closure)"  # how Python names zenoh-python's callback threads


def _joined_at_exit() -> list[threading.Thread]:
    """The threads the interpreter's exit would wait for: the non-daemon ones, but not
    zenoh-python's callback threads. Those wait for the samples of a subscriber until its
    session is closed, and Python can raise KeyboardInterrupt between any two bytecodes, so
    a signal can land after a run ended and before its session's close begins: the exit then
    waited for them for ever (an agent SIGTERMed as it found the world gone: 17 times in 80
    such races before this, measured; docs/performance.md). They hold nothing that needs
    to be written."""
    main = threading.main_thread()
    return [t for t in threading.enumerate() if t is not main and t.is_alive()
            and not t.daemon and not t.name.endswith(ZENOH_CALLBACK_THREAD)]


def leave(code: int) -> NoReturn:
    """End the process now with ``code``, once what an exit must do is done: atexit's
    functions (the launch directory's removal among them) and stdout and stderr flushed.

    What is skipped is the interpreter's teardown, which frees every object one by one:
    50-125 ms of CPU in the world and 60 ms in the launcher, against 5 ms for what the world
    does when it is interrupted (measured). At the end of a run the launcher stops the world
    and the agents, then the recorder, then itself, each waiting for the one before: on a
    loaded machine each teardown takes ten times as long, and together they took a run's
    end past 2 s. Every file the processes write is closed by the code that writes it.

    The normal exit is taken with a non-daemon thread still running (a pool a command left
    open: the teardown joins it; ``_joined_at_exit``), and with ``FORMATION_FULL_EXIT=1`` in
    the environment (the baseline of bench/bench_teardown.py)."""
    global _deferring
    _deferring += 1  # ending already: a second signal must not cut this short
    if os.environ.get(FULL_EXIT_ENV) == "1" or _joined_at_exit():
        _deferring -= 1  # a join may hang: Ctrl-C may cut it
        sys.exit(code)
    atexit._run_exitfuncs()  # noqa: SLF001 (what sys.exit would run; CPython keeps it)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # the reader is gone (a dead launcher), or closed
            pass
    os._exit(code)

"""Ctrl-C and SIGTERM from a command's first line, and in the worker processes it starts.

A command installs :func:`exit_on_signals` as the first thing its entry module does, before any
heavy import: until :func:`mr_strut_model.outputs.install_signal_handlers` takes over, a signal
ends the process at once with one line (nothing can have been written yet); once the command has
finished, a signal changes nothing, up to and through the interpreter's exit.  This module imports
only the standard library's ``atexit``, ``os``, ``signal`` and ``threading``, so that it loads in
well under a millisecond.  What precedes it (the interpreter's own start-up, about 20 ms) is
Python's.

Worker processes leave interrupts to their parent: :func:`workers_start_blocked` holds SIGINT and
SIGTERM back while the parent forks them, so a child never runs the parent's handlers, and
:func:`worker_leaves_interrupts_to_parent` (the pool's initializer) ignores SIGINT (a terminal's
Ctrl-C reaches the whole process group; the parent stops the workers) and lets SIGTERM end the
worker at once (how the parent stops it).
"""

from __future__ import annotations

import atexit
import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_finished = False


def command_finished() -> None:
    """The command has ended (its outputs are in place or gone): a signal changes nothing now."""
    global _finished
    _finished = True


def _ignore_at_exit() -> None:
    # The interpreter's shutdown puts the system's handlers back in place of Python's, and those
    # end the process by the signal (exit -2, silently) after the command succeeded; an ignored
    # signal it leaves ignored.  atexit runs before that point.
    for s in _SIGNALS:
        signal.signal(s, signal.SIG_IGN)


def exit_on_signals(prog: str) -> None:
    """Until a command's own handlers replace them: SIGINT and SIGTERM end the process at once
    with one line, ``PROG: interrupted (SIGINT); nothing written``, and exit 128 + the signal."""
    def leave(signum: int, frame: FrameType | None) -> None:
        if _finished:
            return
        os.write(2, f"{prog}: interrupted ({signal.Signals(signum).name}); nothing written\n".encode())
        os._exit(128 + signum)

    if threading.current_thread() is threading.main_thread():
        for s in _SIGNALS:
            signal.signal(s, leave)
        atexit.register(_ignore_at_exit)


@contextmanager
def workers_start_blocked() -> Iterator[None]:
    """SIGINT and SIGTERM are held back in the calling thread inside the block (processes forked
    there start with them blocked, and threads started there keep them blocked: the main thread
    takes every signal); a signal that arrived meanwhile is delivered when the block ends."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def worker_leaves_interrupts_to_parent() -> None:
    """A worker process's first act (the pool's initializer): SIGINT ignored, SIGTERM ends it at
    once, then the signals its parent held back during the fork are let through."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


def stop_workers_now(pool: object) -> None:
    """Interrupted or failed: a process pool's workers end now, not after their jobs, so that the
    caller can remove what they were writing (``pool`` is a ``ProcessPoolExecutor``)."""
    workers = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)  # type: ignore[attr-defined]
    for w in workers:
        w.terminate()
    for w in workers:
        w.join(10.0)


__all__ = ["command_finished", "exit_on_signals", "stop_workers_now", "worker_leaves_interrupts_to_parent",
           "workers_start_blocked"]

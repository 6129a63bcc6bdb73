"""Ctrl-C and SIGTERM: the handler only records the request; the work stops at a safe point.

Outside :func:`deferring` nothing is being written, so a signal ends the
process at once with one ``error:`` line (exit 130 for SIGINT, 143 for
SIGTERM). Inside it, the handler only records the signal, and the work polls
:func:`check` at safe points (the runner between slices of the run and before a
result is marked complete), which raises :class:`Interrupted` from ordinary
code, never from the handler, so that no clean-up (an h5py weakref callback)
can swallow it. Handlers exist only between :func:`install` and
:func:`restore`, i.e. while the command line runs.
"""

from __future__ import annotations

# only what the interpreter has loaded already: this module is imported before the handlers exist
import os
import signal

HANDLED = (signal.SIGINT, signal.SIGTERM)
WORDS: dict[int, str] = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}


class Interrupted(KeyboardInterrupt):
    """A recorded SIGINT or SIGTERM, raised at a safe point; ``exit_code`` is 128 + the signal number."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"{WORDS[signum]} by {signal.Signals(signum).name}")
        self.signum = signum
        self.exit_code = 128 + signum
        self.word = WORDS[signum]


class _State:
    pending: int | None = None
    depth = 0
    previous: dict[int, signal._HANDLER] = {}  # (typeshed's name; annotations are not evaluated)


def install() -> bool:
    """Handle SIGINT and SIGTERM until :func:`restore`; False (nothing done) off the main thread."""
    _State.pending, _State.depth = None, 0
    try:
        _State.previous = {s: signal.signal(s, _handler) for s in HANDLED}
    except ValueError:  # not the main thread: signals go to the main thread anyway
        return False
    return True


def restore() -> None:
    """Put back the handlers :func:`install` replaced."""
    for signum, previous in _State.previous.items():
        signal.signal(signum, previous)
    _State.previous = {}


def _handler(signum: int, _frame: object) -> None:
    if _State.depth == 0:
        os.write(2, f"error: {WORDS[signum]}; nothing is being written\n".encode())
        os._exit(128 + signum)
    if _State.pending is None:
        _State.pending = signum


class deferring:  # noqa: N801  (used as a function: ``with deferring():``)
    """While inside, a signal is only recorded (for :func:`check`); nested use is fine."""

    def __enter__(self) -> None:
        _State.depth += 1

    def __exit__(self, *_exc: object) -> None:
        _State.depth -= 1


def pending() -> int | None:
    """The first signal recorded and not yet raised, if any."""
    return _State.pending


def check() -> None:
    """Raise :class:`Interrupted` if a signal was recorded (a safe point)."""
    if _State.pending is not None:
        signum, _State.pending = _State.pending, None
        raise Interrupted(signum)

"""SIGTERM / SIGINT for the entry points: stop cleanly instead of dying with workers and temp folders left.

:func:`install` makes SIGTERM and SIGINT raise :class:`Terminated` in the main thread, so ``finally`` blocks
run: a world build stops its worker processes and removes its ``.tmp-*`` folder, a synth run leaves its
partial-folder marker, and the entry point exits with status ``128 + signal`` (143 for SIGTERM, 130 for
SIGINT).

During ``trainer.fit`` Lightning installs its own SIGTERM handler and calls the one it replaced (this one)
from it. While Lightning's handler is the installed one, a signal does not raise here: Lightning finishes
the current batch and raises ``SIGTERMException``, after which ``vusnet-train`` saves ``last.ckpt`` and
records status ``interrupted``. SIGINT is routed the same way. A second signal while waiting for the
batch raises at once.
"""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Callable, Iterator

#: Signals handled.
SIGNALS = (signal.SIGTERM, signal.SIGINT)


class Terminated(BaseException):  # noqa: N818 - it is a request to stop, not an error
    """Raised in the main thread when the process receives SIGTERM or SIGINT (``signum``)."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(f"received {signal.Signals(signum).name}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


class _Handler:
    """The handler object (one per :func:`install`); tells itself apart from a handler that wraps it."""

    def __init__(self) -> None:
        self.deferred = 0
        self._forwarding = False

    def __call__(self, signum: int, frame) -> None:
        if self._forwarding:  # called back by the handler this one forwards to
            return
        installed = signal.getsignal(signal.SIGTERM)
        if installed is self or not callable(installed):
            raise Terminated(signum)
        # Another handler (Lightning's) wraps this one: let it stop at the end of the batch.
        self.deferred += 1
        if self.deferred > 1:
            raise Terminated(signum)
        if signum == signal.SIGINT:  # Lightning watches SIGTERM only: hand it the request
            self._forwarding = True
            try:
                installed(signal.SIGTERM, frame)
            finally:
                self._forwarding = False


_ACTIVE: _Handler | None = None


def install() -> Callable[[], None]:
    """Make SIGTERM/SIGINT raise :class:`Terminated` (main thread only; elsewhere a no-op). Returns a function
    that restores the previous handlers."""
    global _ACTIVE
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    handler = _Handler()
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    for s in SIGNALS:
        signal.signal(s, handler)
    _ACTIVE = handler

    def restore() -> None:
        global _ACTIVE
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
        _ACTIVE = None

    return restore


@contextlib.contextmanager
def handled() -> Iterator[None]:
    """``with handled():`` runs the body with :func:`install`'s handlers and exits the process with
    ``128 + signal`` when it is terminated (after the ``finally`` blocks inside it have run)."""
    restore = install()
    try:
        yield
    except Terminated as exc:
        print(f"\n{exc}: stopped", file=sys.stderr, flush=True)
        raise SystemExit(exc.exit_code) from None
    finally:
        restore()


def reset_deferral() -> None:
    """Forget a signal handed to Lightning (call when the fit it was meant for has ended)."""
    if _ACTIVE is not None:
        _ACTIVE.deferred = 0

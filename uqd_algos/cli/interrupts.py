"""Ctrl-C and SIGTERM: what a stopped command keeps, and its exit status.

``uqd run`` takes both signals as interrupts that wait while its files are written
(:data:`INTERRUPTS`); every command says in one line what an interrupt left (:data:`KEPT`) and
exits with :data:`INTERRUPTED`'s status.
"""

from __future__ import annotations

import contextlib
import signal

__all__ = ["INTERRUPTED", "INTERRUPTS", "KEPT", "Interrupts", "Terminated"]


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as an interrupt so that ``uqd run`` stops as it does for Ctrl-C."""

    signal = signal.SIGTERM


class Interrupts:
    """SIGINT and SIGTERM as interrupts for ``uqd run``, held back while its files are written.

    Only for ``uqd run``: a sweep's driver killed by SIGTERM must end at once (its workers
    watch it), not wait for its pool's runs. A signal that comes in a :meth:`deferred` block
    (a log point's rows and checkpoint being written) is raised as the block ends.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.held, self.pending = 0, None

    def _raise(self, signum: int) -> None:
        raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt

    def _handle(self, signum, frame) -> None:
        if self.held:
            self.pending = signum
        else:
            self._raise(signum)

    @contextlib.contextmanager
    def installed(self, enabled: bool):
        """Handles both signals while the block runs (in the main thread only)."""
        import threading

        if not enabled or threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {  # a signal the process was told to ignore (a background job) stays so
            sig: signal.signal(sig, self._handle)
            for sig in self.SIGNALS
            if signal.getsignal(sig) is not signal.SIG_IGN
        }
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.held, self.pending = 0, None

    @contextlib.contextmanager
    def deferred(self):
        """A signal that comes while the block runs is raised as it ends."""
        self.held += 1
        try:
            yield
        finally:
            self.held -= 1
            if not self.held and self.pending is not None:
                signum, self.pending = self.pending, None
                self._raise(signum)


INTERRUPTS = Interrupts()
"""The one handler of the process (``uqd run`` installs it, its log points defer it)."""

INTERRUPTED = (128 + signal.SIGINT, 128 + signal.SIGTERM)
"""The exit statuses of an interrupted command (130 for Ctrl-C, 143 for SIGTERM)."""

KEPT = {
    "sweep": "the finished runs and their checkpoints are kept: run the same command again "
    "to resume",
}
"""What a command stopped part way (interrupted, or an ``OSError``) keeps, by command
(``uqd run`` reads it off its checkpoint)."""

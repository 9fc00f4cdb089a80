"""Child processes that never outlive the command that started them.

Every process ``pricemaker run`` starts (emulator, bidder, trainer, view, a Rerun viewer)
is a fresh interpreter or binary (exec, so no Zenoh state crosses a ``fork``) in its own
process group, which the kernel sends SIGTERM when its parent dies (Linux
``PR_SET_PDEATHSIG``: this covers a SIGKILL of the parent, which no handler can catch).
:meth:`Child.stop` stops the whole group (a wrapper and what it started), SIGTERM first,
SIGKILL after a grace period. :func:`install_stop_handlers` turns SIGINT and SIGTERM into
a :class:`StopEvent` for the services, and :func:`terminate_on_sigterm` turns SIGTERM into
``KeyboardInterrupt`` for commands whose clean-up runs in ``finally`` blocks.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["Child", "StopEvent", "install_stop_handlers", "start", "terminate_on_sigterm"]

log = logging.getLogger(__name__)

_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # runs in the child between fork and exec
    os.setsid()  # its own session and process group: Ctrl-C at a terminal reaches only us
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Child:
    """One started process (the leader of its own process group)."""

    name: str
    popen: subprocess.Popen

    @property
    def pid(self) -> int:
        return int(self.popen.pid)

    def poll(self) -> int | None:
        return self.popen.poll()

    def wait(self, timeout_s: float | None = None) -> int:
        return int(self.popen.wait(timeout_s))

    def _signal_group(self, sig: int) -> None:
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass

    def stop(self, grace_s: float = 10.0) -> int:
        """SIGTERM to the whole group, SIGKILL to it after ``grace_s``; the exit code."""
        if self.popen.poll() is None:
            self._signal_group(signal.SIGTERM)
            try:
                self.popen.wait(grace_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %.0f s: killed", self.name, grace_s)
                self._signal_group(signal.SIGKILL)
                self.popen.wait()
        # What the leader started may outlive it (a wrapper's binary): stop them too.
        self._signal_group(signal.SIGKILL)
        return int(self.popen.returncode)


def start(name: str, argv: Sequence[str], **popen_kwargs: object) -> Child:
    """Start ``argv`` as a child in its own process group that dies with this process.

    Must be called from the main thread: Linux delivers the parent-death signal when the
    *thread* that forked exits."""
    return Child(name, subprocess.Popen(list(argv), preexec_fn=_die_with_parent,
                                        **popen_kwargs))  # type: ignore[call-overload]


class StopEvent(threading.Event):
    """Set by SIGINT or SIGTERM; remembers which (exit with ``128 + signum``)."""

    signum: int | None = None

    @property
    def exit_code(self) -> int:
        return 128 + self.signum if self.signum else 0


def install_stop_handlers() -> StopEvent:
    """SIGINT and SIGTERM set the returned event (the service finishes its step and stops)."""
    stop = StopEvent()

    def handler(signum, frame) -> None:  # noqa: ARG001
        log.info("signal %d: stopping", signum)
        stop.signum = signum
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command is, so that its ``finally`` blocks run."""


def terminate_on_sigterm() -> None:
    def handler(signum, frame) -> None:  # noqa: ARG001
        raise Terminated(f"signal {signum}")

    signal.signal(signal.SIGTERM, handler)

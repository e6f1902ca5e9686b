"""Fault isolation: an environment that raises or hangs costs one judgement, not a campaign.

Why a signal timer and not a thread or a process per rollout: rollouts are short and
millions of them run per campaign, so shipping each to another process would cost more
than the rollout, and a Python thread cannot be stopped from outside. ``setitimer``
(ITIMER_REAL) in the thread that runs the rollout raises ``EnvTimeout`` inside the
hanging call as soon as the interpreter regains control (a ``time.sleep``, a Python
loop, most blocking system calls). Oracles run in a process's main thread both in the
campaign's own process and in every ``ProcessExecutor`` worker, so the timer is
available wherever rollouts run. One timer is armed per batch of rollouts (two system
calls per batch), so the guard costs nothing measurable. Off the main thread, or on a
platform without ``setitimer``, the guard is a no-op (exceptions are still isolated).

A hang inside C code that never returns to the interpreter is not interrupted; a
worker process stuck that way is the one case a timeout cannot rescue.
"""

from __future__ import annotations

import signal
import threading
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class EnvTimeout(Exception):
    """An environment call ran past its deadline."""


class EnvironmentFault(Exception):
    """An environment (or adapter helper) raised or hung; carries what to record."""

    def __init__(self, kind: str, error: str) -> None:
        super().__init__(error)
        self.kind = kind
        """``exception`` or ``timeout``."""
        self.error = error


def _can_time() -> bool:
    return hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()


@contextmanager
def deadline(seconds: float | None) -> Iterator[None]:
    """Raise ``EnvTimeout`` in this block once ``seconds`` have passed (None: no limit).

    Nested deadlines are not needed by the engine; an outer timer is saved and restored
    so that a nested use cannot silently disarm it."""
    if seconds is None or seconds <= 0 or not _can_time():
        yield
        return
    armed = [True]

    def on_alarm(_signum: int, _frame: Any) -> None:
        if armed[0]:
            armed[0] = False
            raise EnvTimeout(f"no answer within {seconds:g} s")

    previous_handler = signal.signal(signal.SIGALRM, on_alarm)
    previous_timer = signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        armed[0] = False
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous_handler)
        if previous_timer[0] > 0:
            signal.setitimer(signal.ITIMER_REAL, *previous_timer)


def describe(err: BaseException) -> tuple[str, str]:
    """(kind, text) for an error record: the exception and where it was raised."""
    if isinstance(err, EnvironmentFault):
        return err.kind, err.error
    kind = "timeout" if isinstance(err, EnvTimeout) else "exception"
    frames = traceback.extract_tb(err.__traceback__)
    where = f" (at {frames[-1].filename}:{frames[-1].lineno})" if frames else ""
    return kind, f"{type(err).__name__}: {err}{where}"

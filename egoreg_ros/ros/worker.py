"""Registration off the caller's thread: a single-slot mailbox, a rate limit and counters. No ROS.

The node's executor thread hands every eligible frame to :meth:`RegistrationWorker.offer`,
which never blocks: the frame goes into a one-frame mailbox, replacing (and counting as
dropped) a frame that was waiting there. A worker thread takes the newest frame from the
mailbox, no sooner than ``1 / max_rate_hz`` after the previous registration started, runs
``localize(frame)`` and hands the outcome to ``on_result``. So registration always works on
the newest eligible frame, and frames that arrive while it is busy (or rate-limited) are
dropped and counted.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

log = logging.getLogger(__name__)


@dataclass
class Frame:
    """One eligible frame on its way to registration."""
    stamp_ns: int
    gray: Any                     # (H, W) uint8
    camera: Any                   # CameraPose (intrinsics)
    window: Any = None            # front-end window snapshot (immutable) or None
    name: str = ""
    frame_id: str = ""            # the image header's frame_id (the camera optical frame)
    received: float = field(default_factory=time.monotonic)   # monotonic time it was offered
    job: Any = None               # the continuous localizer's Job for this frame, if it runs


@dataclass
class Outcome:
    """What the worker hands to ``on_result`` for each registration attempt."""
    frame: Frame
    result: Any                   # the localizer's PoseResult, None if it raised
    error: str                    # "" or the exception text
    started: float                # monotonic
    finished: float               # monotonic


@dataclass
class WorkerStats:
    offered: int = 0
    dropped: int = 0              # replaced in the mailbox before registration (busy / rate limit)
    attempted: int = 0
    succeeded: int = 0
    failed: int = 0               # localizer returned success=False
    errors: int = 0               # localizer raised


class RegistrationWorker:
    """Runs ``localize`` on the newest offered frame in a background thread."""

    def __init__(self, localize: Callable[[Frame], Any], on_result: Callable[[Outcome], None],
                 max_rate_hz: float = 0.0, clock: Callable[[], float] = time.monotonic):
        self._localize = localize
        self._on_result = on_result
        self._min_period = 1.0 / max_rate_hz if max_rate_hz and max_rate_hz > 0 else 0.0
        self._clock = clock
        self._cond = threading.Condition()
        self._slot: Frame | None = None
        self._stopping = False
        self._busy = False
        self._last_start = -float("inf")
        self.stats = WorkerStats()
        self._thread = threading.Thread(target=self._run, name="egoreg-registration", daemon=True)

    def start(self) -> "RegistrationWorker":
        self._thread.start()
        return self

    @property
    def busy(self) -> bool:
        return self._busy

    def offer(self, frame: Frame) -> bool:
        """Put ``frame`` in the mailbox; returns False if it replaced a waiting frame (one dropped)."""
        with self._cond:
            self.stats.offered += 1
            replaced = self._slot is not None
            if replaced:
                self.stats.dropped += 1
            self._slot = frame
            self._cond.notify()
        return not replaced

    def set_rate(self, max_rate_hz: float) -> None:
        """Change the rate limit (takes effect from the next registration)."""
        with self._cond:
            self._min_period = 1.0 / max_rate_hz if max_rate_hz and max_rate_hz > 0 else 0.0
            self._cond.notify()

    def discard(self) -> bool:
        """Drop the frame waiting in the mailbox (counted as dropped); True if there was one."""
        with self._cond:
            if self._slot is None:
                return False
            self._slot = None
            self.stats.dropped += 1
            return True

    def count_dropped(self) -> None:
        """Count a frame whose result the caller discards (stale after a map swap or a reset) as dropped."""
        with self._cond:
            self.stats.dropped += 1

    def stop(self, timeout: float = 10.0) -> bool:
        """Stop taking frames, let a running registration finish, join; True if the thread ended."""
        with self._cond:
            self._stopping = True
            if self._slot is not None:
                self.stats.dropped += 1
                self._slot = None
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _take(self) -> Frame | None:
        with self._cond:
            while True:
                if self._stopping:
                    return None
                if self._slot is not None:
                    wait = self._last_start + self._min_period - self._clock()
                    if wait <= 0:
                        frame, self._slot = self._slot, None
                        self._busy = True
                        return frame
                    self._cond.wait(wait)
                else:
                    self._cond.wait()

    def _run(self) -> None:
        while True:
            frame = self._take()
            if frame is None:
                return
            started = self._clock()
            self._last_start = started
            result, error = None, ""
            try:
                result = self._localize(frame)
            except Exception as exc:  # a failing registration must not kill the worker
                error = f"{type(exc).__name__}: {exc}"
                log.exception("registration of frame %s raised", frame.name or frame.stamp_ns)
            finished = self._clock()
            with self._cond:
                self.stats.attempted += 1
                if error:
                    self.stats.errors += 1
                elif getattr(result, "success", False):
                    self.stats.succeeded += 1
                else:
                    self.stats.failed += 1
            try:
                self._on_result(Outcome(frame, result, error, started, finished))
            except Exception:
                log.exception("publishing the result of frame %s failed", frame.name or frame.stamp_ns)
            finally:
                self._busy = False

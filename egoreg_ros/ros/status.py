"""The localizer's health, counted and summarised for ``/diagnostics``; no ROS import.

The node counts what happens to every frame (received, undecodable, waiting for intrinsics,
pruned, dropped, registered, failed) and keeps the recent registration latencies; this module
turns that into one status (level, message, key/value pairs) that the node wraps in a
``diagnostic_msgs/DiagnosticStatus``.

Levels: OK when the last registration succeeded; WARN while no frames arrive, while waiting
for CameraInfo, or when the last registration failed; ERROR after the localizer raised, or
after :data:`ERROR_AFTER_FAILURES` consecutive failed registrations.
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

OK, WARN, ERROR = 0, 1, 2      # diagnostic_msgs/DiagnosticStatus levels
ERROR_AFTER_FAILURES = 10


@dataclass
class StatusReport:
    level: int
    message: str
    values: list[tuple[str, str]] = field(default_factory=list)


class LocalizerStatus:
    """Thread-safe counters of the node's frames and registrations."""

    def __init__(self, latency_window: int = 100):
        self._lock = threading.Lock()
        self.received = 0
        self.decode_failed = 0
        self.waiting_for_camera_info = 0
        self.rejected = 0                 # wrong size for the intrinsics, ...
        self.registered = 0
        self.failed = 0
        self.errors = 0
        self.consecutive_failures = 0
        self.last_reason = ""
        self.last_error = ""
        self.last_inliers = 0
        self.last_matches = 0
        self.last_stamp_ns = 0
        self._latencies = deque(maxlen=latency_window)   # seconds, offer -> publish
        self._attempt_times = deque(maxlen=latency_window)
        # continuous localization: per-frame sources, the state, the camera-thread tracking time
        self.sources = {s: 0 for s in ("registered", "tracked", "gated", "lost", "pruned")}
        self.verdicts: dict[str, int] = {}
        self.state = ""                   # "" (not tracking), lost, tracking, registered
        self.last_tracked_points = 0
        self._track_times = deque(maxlen=latency_window)

    def count(self, what: str) -> None:
        with self._lock:
            setattr(self, what, getattr(self, what) + 1)

    def record(self, *, success: bool, reason: str, inliers: int, matches: int, latency_s: float,
               stamp_ns: int, finished: float, error: str = "") -> None:
        """One registration attempt (``finished``: monotonic time it ended)."""
        with self._lock:
            self._attempt_times.append(finished)
            self.last_stamp_ns = stamp_ns
            self.last_inliers, self.last_matches = int(inliers), int(matches)
            if error:
                self.errors += 1
                self.consecutive_failures += 1
                self.last_error = error
                self.last_reason = error
            elif success:
                self.registered += 1
                self.consecutive_failures = 0
                self.last_reason = ""
                self._latencies.append(latency_s)
            else:
                self.failed += 1
                self.consecutive_failures += 1
                self.last_reason = reason

    def record_frame(self, source: str, state: str, track_time_s: float, tracked_points: int) -> None:
        """One frame of the continuous localizer (its source, the state after it)."""
        with self._lock:
            self.sources[source] = self.sources.get(source, 0) + 1
            self.state = state
            self.last_tracked_points = int(tracked_points)
            self._track_times.append(float(track_time_s))

    def record_verdict(self, verdict: str) -> None:
        """What the gate made of one registration (accepted, confirmed, gated, rejected, ...)."""
        with self._lock:
            self.verdicts[verdict] = self.verdicts.get(verdict, 0) + 1

    def report(self, *, frames: int, pruned: int, dropped: int, waiting_topic: str = "",
               image_topic: str = "") -> StatusReport:
        """The current status; ``frames``/``pruned`` from the front end, ``dropped`` from the worker."""
        with self._lock:
            lat = np.array(self._latencies) * 1e3
            times = list(self._attempt_times)
            rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) >= 2 and times[-1] > times[0] else 0.0
            attempts = self.registered + self.failed + self.errors
            values = [
                ("frames_received", self.received), ("frames_decode_failed", self.decode_failed),
                ("frames_waiting_for_camera_info", self.waiting_for_camera_info),
                ("frames_rejected", self.rejected), ("frames_front_end", frames),
                ("frames_pruned", pruned), ("frames_dropped", dropped),
                ("registrations", attempts), ("registered", self.registered), ("failed", self.failed),
                ("errors", self.errors), ("consecutive_failures", self.consecutive_failures),
                ("last_inliers", self.last_inliers), ("last_matches", self.last_matches),
                ("last_latency_ms", f"{lat[-1]:.1f}" if lat.size else ""),
                ("median_latency_ms", f"{np.median(lat):.1f}" if lat.size else ""),
                ("p95_latency_ms", f"{np.percentile(lat, 95):.1f}" if lat.size else ""),
                ("registration_rate_hz", f"{rate:.2f}"),
                ("last_failure_reason", self.last_reason),
            ]
            if self.state:
                trk = np.array(self._track_times) * 1e3
                v = self.verdicts
                values += [
                    ("state", self.state), ("tracked_points", self.last_tracked_points),
                    ("poses_registered", self.sources["registered"]), ("poses_tracked", self.sources["tracked"]),
                    ("frames_gated", self.sources["gated"]), ("frames_lost", self.sources["lost"]),
                    ("registrations_accepted", sum(v.get(k, 0) for k in ("accepted", "confirmed", "recovered",
                                                                          "cold_start"))),
                    ("registrations_gated", v.get("gated", 0) + v.get("provisional", 0)),
                    ("registrations_rejected", v.get("rejected", 0) + v.get("stale", 0)),
                    ("tracking_latency_median_ms", f"{np.median(trk):.2f}" if trk.size else ""),
                    ("tracking_latency_p95_ms", f"{np.percentile(trk, 95):.2f}" if trk.size else ""),
                ]
            if self.errors and self.last_error and (self.last_reason == self.last_error):
                level, message = ERROR, f"localizer error: {self.last_error}"
            elif self.consecutive_failures >= ERROR_AFTER_FAILURES:
                level, message = ERROR, (f"{self.consecutive_failures} registrations failed in a row "
                                         f"(last: {self.last_reason})")
            elif self.received == 0:
                level, message = WARN, f"no images received on {image_topic or 'the image topic'}"
            elif attempts == 0 and self.waiting_for_camera_info:
                level, message = WARN, f"waiting for CameraInfo on {waiting_topic or 'the camera_info topic'}"
            elif attempts == 0:
                level, message = WARN, "no registration yet"
            elif self.consecutive_failures:
                level, message = WARN, f"last registration failed: {self.last_reason}"
            else:
                level, message = OK, f"registered ({self.last_inliers} inliers)"
            if self.state in ("tracking", "registered") and level != ERROR:
                level, message = OK, f"{self.state} ({self.last_tracked_points} points)"
            elif self.state == "lost" and level == OK:
                level, message = WARN, "lost: waiting for a registration"
        return StatusReport(level, message, [(k, str(v)) for k, v in values])

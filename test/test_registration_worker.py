"""The registration worker (mailbox, drops, rate limit, errors, shutdown) and the status summary."""
from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import pytest

from egoreg_ros.ros.status import ERROR, ERROR_AFTER_FAILURES, OK, WARN, LocalizerStatus
from egoreg_ros.ros.worker import Frame, RegistrationWorker


def _frame(i):
    return Frame(stamp_ns=i, gray=None, camera=None, name=str(i))


def _wait(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def test_busy_worker_registers_the_newest_frame_and_counts_drops():
    gate = threading.Event()
    seen, outcomes = [], []

    def localize(frame):
        seen.append(frame.stamp_ns)
        if frame.stamp_ns == 0:
            gate.wait(30)
        return SimpleNamespace(success=True)

    w = RegistrationWorker(localize, outcomes.append).start()
    w.offer(_frame(0))
    assert _wait(lambda: seen == [0])
    accepted = [w.offer(_frame(i)) for i in range(1, 6)]       # while frame 0 is being registered
    assert not outcomes and w.busy                             # offering never waited for the worker
    assert accepted == [True, False, False, False, False]
    gate.set()
    assert _wait(lambda: len(outcomes) == 2)
    assert seen == [0, 5]                                      # the newest frame, not the oldest
    assert (w.stats.offered, w.stats.dropped, w.stats.succeeded) == (6, 4, 2)
    assert w.stop()


class FakeClock:
    """The worker's injectable clock, advanced by the test (binary fractions: exact sums)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_rate_limit_spaces_registration_starts():
    """16 Hz limit, a frame every 1/128 s of the fake clock: registrations start at fake times
    0, 1/16, 2/16, ... (the frame offered at that moment) and every other frame is dropped; the
    last frame waits in the mailbox until the clock allows it. No real-time sleep is involved."""
    clock = FakeClock()
    starts, names = [], []

    def localize(frame):
        starts.append(clock())
        names.append(frame.stamp_ns)
        return SimpleNamespace(success=True)

    w = RegistrationWorker(localize, lambda o: None, max_rate_hz=16.0, clock=clock).start()
    try:
        period, n = 1 / 16, 40
        for i in range(n):
            clock.t = i / 128
            before = w.stats.attempted
            w.offer(_frame(i))
            if not starts or clock.t >= starts[-1] + period:     # due: the worker takes this frame
                assert _wait(lambda: w.stats.attempted == before + 1), i
        assert names == [0, 8, 16, 24, 32]
        assert w.stats.attempted + w.stats.dropped == n - 1        # frame 39 waits in the mailbox
        clock.t = 1.0
        assert _wait(lambda: w.stats.attempted == 6)
        assert names[-1] == n - 1 and starts == [0.0, 0.0625, 0.125, 0.1875, 0.25, 1.0]
        assert w.stats.dropped == n - 6
    finally:
        assert w.stop()


def test_exceptions_and_failures_are_counted_and_the_worker_survives():
    outcomes = []

    def localize(frame):
        if frame.stamp_ns == 1:
            raise RuntimeError("boom")
        return SimpleNamespace(success=frame.stamp_ns != 2, reason="too few inliers (3 < 12)")

    w = RegistrationWorker(localize, outcomes.append).start()
    for i in (1, 2, 3):
        w.offer(_frame(i))
        assert _wait(lambda: len(outcomes) == i)
    assert outcomes[0].result is None and "RuntimeError: boom" in outcomes[0].error
    assert (w.stats.errors, w.stats.failed, w.stats.succeeded) == (1, 1, 1)
    assert w.stop()


def test_stop_lets_the_running_registration_finish_and_joins():
    done, gate = [], threading.Event()

    def slow(frame):
        gate.wait(30)
        done.append(frame.stamp_ns)
        return SimpleNamespace(success=True)

    w = RegistrationWorker(slow, lambda o: None).start()
    w.offer(_frame(1))
    assert _wait(lambda: w.busy)
    w.offer(_frame(2))                       # waiting: discarded by stop
    stopped = []
    t = threading.Thread(target=lambda: stopped.append(w.stop(timeout=30)))
    t.start()
    assert _wait(lambda: w._stopping)        # stop() has begun while frame 1 is being registered
    gate.set()                               # ... which then finishes
    t.join(30)
    assert stopped == [True]
    assert done == [1] and w.stats.dropped == 1


def test_status_levels_and_values():
    s = LocalizerStatus()
    r = s.report(frames=0, pruned=0, dropped=0, image_topic="/cam")
    assert r.level == WARN and "no images received on /cam" in r.message
    s.count("received")
    s.count("waiting_for_camera_info")
    r = s.report(frames=0, pruned=0, dropped=0, waiting_topic="/info")
    assert r.level == WARN and "waiting for CameraInfo on /info" in r.message
    for k, lat in enumerate([0.1, 0.2, 0.3, 0.4]):
        s.record(success=True, reason="", inliers=50, matches=80, latency_s=lat, stamp_ns=k, finished=float(k))
    r = s.report(frames=10, pruned=3, dropped=2)
    v = dict(r.values)
    assert r.level == OK and "50 inliers" in r.message
    assert v["registered"] == "4" and v["frames_pruned"] == "3" and v["frames_dropped"] == "2"
    assert float(v["median_latency_ms"]) == pytest.approx(250.0) and float(v["registration_rate_hz"]) == 1.0
    s.record(success=False, reason="too few inliers (7 < 12)", inliers=7, matches=30, latency_s=0.1,
             stamp_ns=9, finished=5.0)
    r = s.report(frames=10, pruned=3, dropped=2)
    assert r.level == WARN and "too few inliers (7 < 12)" in r.message
    for k in range(ERROR_AFTER_FAILURES):
        s.record(success=False, reason="no matches", inliers=0, matches=0, latency_s=0.1, stamp_ns=k,
                 finished=6.0 + k)
    assert s.report(frames=0, pruned=0, dropped=0).level == ERROR
    s.record(success=False, reason="", error="MemoryError: x", inliers=0, matches=0, latency_s=0.0,
             stamp_ns=1, finished=30.0)
    r = s.report(frames=0, pruned=0, dropped=0)
    assert r.level == ERROR and "localizer error: MemoryError: x" in r.message
    s.record(success=True, reason="", inliers=40, matches=60, latency_s=0.1, stamp_ns=2, finished=31.0)
    assert s.report(frames=0, pruned=0, dropped=0).level == OK

"""``egoreg bench soak``'s RSS sampling and summary (the benchmark itself runs by hand)."""
import os
import subprocess
import sys

from egoreg_ros.benchmarks.soak import rss_bytes, summarize_rss


def test_rss_of_a_live_and_a_gone_process():
    p = subprocess.Popen([sys.executable, "-c", "b = b\"x\" * (64 << 20); import time; time.sleep(30)"])
    try:
        import time
        deadline = time.monotonic() + 20
        while (rss_bytes(p.pid) or 0) < 64 << 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert rss_bytes(p.pid) >= 64 << 20          # the 64 MiB it touched are resident
    finally:
        p.kill()
        p.wait()
    assert rss_bytes(p.pid) is None
    assert rss_bytes(os.getpid()) > 0


def test_summary_start_one_minute_end_max():
    mib = 2**20
    samples = [(0.0, 100 * mib), (10.0, 150 * mib), (60.0, 200 * mib), (70.0, 260 * mib), (120.0, 210 * mib)]
    s = summarize_rss(samples)
    assert (s["rss_start_mib"], s["rss_after_1_min_mib"], s["rss_end_mib"], s["rss_max_mib"]) == (100, 200, 210, 260)
    assert s["end_vs_1_min_percent"] == 5.0 and s["samples"] == 5
    assert summarize_rss([(0.0, 100 * mib)])["rss_after_1_min_mib"] == 100   # shorter than a minute
    assert summarize_rss([]) == {}

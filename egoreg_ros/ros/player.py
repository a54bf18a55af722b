"""Publish a rosbag2 recording over rclpy with its timing: a stand-in for ``ros2 bag play``.

Messages are read with rosbags in log-time order and published as the serialized CDR bytes
they were recorded as, with publishers of the recorded message types, spaced by the recorded
log times divided by ``rate``. QoS is what ``ros2 bag play`` offers for topics recorded
without QoS profiles: reliable, volatile, keep-last 10 (compatible with sensor-data
subscribers). ``restamp`` shifts every ``std_msgs/Header`` stamp by (wall clock at start -
first recorded time), so stamps look live and stamp-to-publication latency can be measured;
the shift is written into the CDR bytes (a Header-first message has its stamp at bytes 4-12).
"""
from __future__ import annotations

import importlib
import logging
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from ..io.bag import BagError, open_bag_reader, jazzy_typestore

log = logging.getLogger(__name__)

HEADER_TYPE = "std_msgs/msg/Header"
_CDR_LE = b"\x00\x01"


@dataclass
class PlayStats:
    published: int = 0
    loops: int = 0
    duration_s: float = 0.0
    interrupted: bool = False


def message_class(msgtype: str):
    """'sensor_msgs/msg/Image' -> the rclpy message class (ImportError if not installed)."""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def header_first(msgtype: str) -> bool:
    """True if ``msgtype``'s first field is a std_msgs/Header (its stamp then sits at CDR bytes 4-12)."""
    try:
        first = jazzy_typestore().fielddefs[msgtype][1][0]
    except (KeyError, IndexError):
        return False
    return first[1][1] == HEADER_TYPE


def shift_stamp(raw: bytes, offset_ns: int) -> bytes:
    """The CDR message ``raw`` (Header first) with its header stamp moved by ``offset_ns``."""
    if raw[:2] not in (_CDR_LE, b"\x00\x00"):
        return raw
    fmt = "<iI" if raw[:2] == _CDR_LE else ">iI"
    sec, nsec = struct.unpack_from(fmt, raw, 4)
    total = sec * 10**9 + nsec + offset_ns
    out = bytearray(raw)
    struct.pack_into(fmt, out, 4, total // 10**9, total % 10**9)
    return bytes(out)


def play(path, *, rate: float = 1.0, loop: bool = False, topics: list[str] | None = None,
         wait_for_subscribers: int = 0, wait_timeout_s: float = 10.0, restamp: bool = False,
         node_name: str = "egoreg_bag_player", context=None, reliability: str = "reliable") -> PlayStats:
    """Publish the bag at ``path``; rclpy must be initialised (``context``: its Context or None).
    ``reliability``: "reliable" (as ros2 bag play) or "best_effort" (as many camera drivers)."""
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    if not rate > 0:
        raise BagError(f"rate must be > 0, got {rate}")
    path = Path(path)
    reader = open_bag_reader(path)
    node = Node(node_name, context=context)
    stats = PlayStats()
    try:
        available = reader.topics
        if topics:
            missing = [t for t in topics if t not in available]
            if missing:
                raise BagError(f"bag {path} has no topic(s) {', '.join(missing)}; its topics: "
                               f"{', '.join(sorted(available)) or 'none'}")
        chosen = [c for c in reader.connections if not topics or c.topic in topics]
        if reliability not in ("reliable", "best_effort"):
            raise BagError(f"reliability must be reliable or best_effort, got {reliability!r}")
        qos = QoSProfile(depth=10, durability=DurabilityPolicy.VOLATILE,
                         reliability=ReliabilityPolicy.RELIABLE if reliability == "reliable"
                         else ReliabilityPolicy.BEST_EFFORT)
        pubs, stamped = {}, {}
        for c in chosen:
            if c.topic in pubs:
                continue
            try:
                cls = message_class(c.msgtype)
            except (ImportError, AttributeError, ValueError):
                log.warning("not playing %s: message type %s is not installed", c.topic, c.msgtype)
                continue
            pubs[c.topic] = node.create_publisher(cls, c.topic, qos)
            stamped[c.topic] = header_first(c.msgtype)
        if not pubs:
            raise BagError(f"nothing to play in {path}")
        _wait_for_subscribers(node, pubs, wait_for_subscribers, wait_timeout_s)
        if not node.context.ok():
            stats.interrupted = True
            return stats
        conns = [c for c in chosen if c.topic in pubs]
        t_play = time.monotonic()
        try:
            _play_loop(reader, conns, pubs, stamped, node.context, rate, loop, restamp, stats)
        except KeyboardInterrupt:
            stats.interrupted = True
        if not stats.interrupted:
            time.sleep(0.3)  # let reliable transports deliver the last samples before the node goes
        stats.duration_s = time.monotonic() - t_play
        return stats
    finally:
        node.destroy_node()
        reader.close()


def _play_loop(reader, conns, pubs, stamped, context, rate, loop, restamp, stats) -> None:
    """Publish the messages in recorded time order (again and again with ``loop``) until done or shut down."""
    while not stats.interrupted:
        first_log = None
        t0 = time.monotonic()
        offset = 0
        for conn, log_ns, raw in reader.messages(connections=conns):
            if first_log is None:
                first_log = log_ns
                offset = time.time_ns() - log_ns if restamp else 0
            due = t0 + (log_ns - first_log) / 1e9 / rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            data = bytes(raw)
            if restamp and stamped[conn.topic]:
                data = shift_stamp(data, offset)
            if not _publish(pubs[conn.topic], data, context):
                stats.interrupted = True     # SIGINT/SIGTERM shut the context down
                break
            stats.published += 1
        stats.loops += 1
        if not loop or first_log is None:
            break


def _publish(pub, data: bytes, context) -> bool:
    """Publish; False if the context was shut down (by a signal) instead."""
    if not context.ok():
        return False
    try:
        pub.publish(data)
    except Exception:
        if not context.ok():
            return False
        raise
    return True


def _wait_for_subscribers(node, pubs: dict, n: int, timeout_s: float) -> None:
    if n <= 0:
        return
    deadline = time.monotonic() + timeout_s
    while True:
        short = {t: p.get_subscription_count() for t, p in pubs.items() if p.get_subscription_count() < n}
        if not short:
            time.sleep(0.3)   # the subscribers' side of the match settles too
            return
        if time.monotonic() > deadline:
            log.warning("starting without %d subscriber(s) on: %s", n,
                        ", ".join(f"{t} ({k})" for t, k in sorted(short.items())))
            return
        time.sleep(0.05)

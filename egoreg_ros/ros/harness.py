"""Replaying a recording to the localizer node over real DDS, and collecting its output like an AR app.

Used by the node's DDS tests and by ``egoreg bench replay``. The node and ``egoreg bag play``
run as subprocesses; :class:`PoseCollector` subscribes in this process to ``~/pose``,
``~/path``, ``/diagnostics`` and ``/ground_truth``. Each replay gets its own ROS_DOMAIN_ID
(:func:`allocate_domain_id`) and discovery limited to this machine
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), so parallel runs never hear each other and no
traffic leaves the loopback. Children run ``sys.executable`` with an explicit environment: the
ros-jazzy wheels' bootstrapper re-executes the interpreter once to set LD_LIBRARY_PATH and
marks the environment (_ROS_WHEELS_BOOTSTRAP_COMPLETE); children inherit both, so they do not
re-execute, and the pid Popen returns is the interpreter running the node (signals reach it).

An end-to-end replay is a few lines::

    run = run_replay(bag, {"map_path": str(map_dir), "method": "sift"}, allocate_domain_id())
    errors = match_ground_truth(run.poses, run.ground_truth)
"""
from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import quat_to_rotmat, rotation_angle_deg

PACKAGE_ROOT = Path(__file__).resolve().parents[2]   # the folder holding egoreg_ros/
NODE_NAME = "egoreg_localizer"
DIAG_WAIT_S = 1.2   # a little over one diagnostics period, so the final counters are seen
_used_domains: set[int] = set()


def domain_id_range() -> tuple[int, int]:
    """The ROS_DOMAIN_IDs replays may use: 1..200, or ``EGOREG_DOMAIN_IDS=LO-HI`` (for test runs
    that share a machine with other runs: give each its own range)."""
    text = os.environ.get("EGOREG_DOMAIN_IDS", "").strip()
    if not text:
        return 1, 200
    try:
        lo, hi = (int(v) for v in text.split("-"))
    except ValueError:
        raise ValueError(f"EGOREG_DOMAIN_IDS must be LO-HI (e.g. 100-150), got {text!r}") from None
    if not 0 <= lo <= hi <= 232:
        raise ValueError(f"EGOREG_DOMAIN_IDS {text!r} is not a range within 0..232")
    return lo, hi


def allocate_domain_id() -> int:
    """A ROS_DOMAIN_ID in :func:`domain_id_range` not used before by this process (random:
    parallel workers differ)."""
    rng = random.Random(os.getpid() * 7919 + time.monotonic_ns())
    lo, hi = domain_id_range()
    if len(_used_domains) > hi - lo:
        raise RuntimeError(f"every ROS_DOMAIN_ID in {lo}..{hi} is used by this process")
    while True:
        d = rng.randint(lo, hi)
        if d not in _used_domains:
            _used_domains.add(d)
            return d


def ros_env(domain_id: int, **extra) -> dict:
    """This process's environment for a child on ``domain_id``, with this package first on the path."""
    env = dict(os.environ)
    env.update({
        "ROS_DOMAIN_ID": str(domain_id),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "PYTHONPATH": os.pathsep.join([str(PACKAGE_ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]),
        "PYTHONUNBUFFERED": "1",
        "RCUTILS_COLORIZED_OUTPUT": "0",
        "RCUTILS_LOGGING_BUFFERED_STREAM": "0",
    })
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.update({k: str(v) for k, v in extra.items()})
    return env


class RosProcess:
    """A child process whose stdout/stderr go to files (no pipe can fill up and block it)."""

    def __init__(self, args: list[str], env: dict, name: str):
        self.name = name
        self._dir = tempfile.mkdtemp(prefix=f"egoreg-{name}-")
        self._out = open(os.path.join(self._dir, "stdout"), "w+")
        self._err = open(os.path.join(self._dir, "stderr"), "w+")
        self.proc = subprocess.Popen(args, env=env, stdout=self._out, stderr=self._err, stdin=subprocess.DEVNULL)

    def poll(self):
        return self.proc.poll()

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        """Send ``sig`` and wait; kill after ``timeout`` (then the test sees -9)."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    @property
    def stdout(self) -> str:
        self._out.flush()
        return Path(self._out.name).read_text()

    @property
    def stderr(self) -> str:
        self._err.flush()
        return Path(self._err.name).read_text()

    def log(self) -> str:
        return f"--- {self.name} stdout\n{self.stdout}\n--- {self.name} stderr\n{self.stderr}"

    def close(self) -> None:
        """Kill the process if it still runs and remove its log files (read them before)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self._out.close()
        self._err.close()
        shutil.rmtree(self._dir, ignore_errors=True)


def ros_param_args(params: dict) -> list[str]:
    args = []
    for k, v in params.items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        args += ["-p", f"{k}:={v}"]
    return args


def start_node(domain_id: int, params: dict, *, node_script: str | None = None, env: dict | None = None,
               params_file: str | None = None, ros_args: list[str] | None = None) -> RosProcess:
    """The localizer node (``python -m egoreg_ros.ros.node``, or ``node_script`` that runs node.main);
    ``ros_args``: more --ros-args (``["-r", "__ns:=/rig"]``)."""
    cmd = [sys.executable, str(node_script)] if node_script else [sys.executable, "-m", "egoreg_ros.ros.node"]
    cmd += ["--ros-args"] + (["--params-file", params_file] if params_file else []) + ros_param_args(params)
    cmd += list(ros_args or [])
    return RosProcess(cmd, ros_env(domain_id, **(env or {})), "node")


def start_bag_play(domain_id: int, bag, *, rate: float = 1.0, wait_for_subscribers: int = 1,
                   wait_timeout: float = 15.0, restamp: bool = False, topics=None, qos: str = "reliable",
                   env: dict | None = None) -> RosProcess:
    cmd = [sys.executable, "-m", "egoreg_ros", "bag", "play", str(bag), "--rate", str(rate),
           "--wait-for-subscribers", str(wait_for_subscribers), "--wait-timeout", str(wait_timeout),
           "--qos", qos]
    if restamp:
        cmd.append("--restamp")
    if topics:
        cmd += ["--topics", *topics]
    return RosProcess(cmd, ros_env(domain_id, **(env or {})), "bag-play")


# ----------------------------------------------------------------------- the AR-app stand-in
@dataclass
class ReceivedPose:
    stamp_ns: int
    received_ns: int        # wall clock at reception
    frame_id: str
    position: np.ndarray
    qvec: np.ndarray        # (qw, qx, qy, qz), world_from_cam
    covariance: np.ndarray  # 6x6


@dataclass
class ReceivedDiagnostics:
    level: int
    message: str
    values: dict


class PoseCollector:
    """Subscribes like an AR app: ~/pose (reliable), ~/path, /diagnostics, /ground_truth."""

    def __init__(self, domain_id: int, node_name: str = NODE_NAME):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context, domain_id=domain_id)   # not this process's argv (a bench flag like compressed:=true read as a remap)
        self.node = rclpy.create_node("ar_app_stand_in", context=self.context)
        self.lock = threading.Lock()
        self.poses: list[ReceivedPose] = []
        self.ground_truth: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.diagnostics: list[ReceivedDiagnostics] = []
        self.path_lengths: list[int] = []
        self.pose_topic = f"/{node_name}/pose"
        self.node_basename = node_name.rsplit("/", 1)[-1]
        reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(PoseWithCovarianceStamped, self.pose_topic, self._on_pose, reliable)
        self.node.create_subscription(PathMsg, f"/{node_name}/path", self._on_path, latched)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, reliable)
        # best effort: matches the player whichever reliability it plays with (a reliable
        # subscription never hears a best-effort player: no errors could be scored)
        any_player = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(PoseStamped, "/ground_truth", self._on_gt, any_player)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        from rclpy.executors import ExternalShutdownException
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except (ExternalShutdownException, Exception):
            pass

    def _on_pose(self, msg):
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        rp = ReceivedPose(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, time.time_ns(),
                          msg.header.frame_id, np.array([p.x, p.y, p.z]), np.array([o.w, o.x, o.y, o.z]),
                          np.array(msg.pose.covariance, dtype=np.float64).reshape(6, 6))
        with self.lock:
            self.poses.append(rp)

    def _on_path(self, msg):
        with self.lock:
            self.path_lengths.append(len(msg.poses))

    def _on_gt(self, msg):
        p, o = msg.pose.position, msg.pose.orientation
        with self.lock:
            self.ground_truth[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = (
                np.array([p.x, p.y, p.z]), np.array([o.w, o.x, o.y, o.z]))

    def _on_diag(self, msg):
        with self.lock:
            for s in msg.status:
                if s.name.startswith(self.node_basename):
                    level = s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)
                    self.diagnostics.append(ReceivedDiagnostics(level, s.message,
                                                                {kv.key: kv.value for kv in s.values}))

    def pose_publishers(self) -> int:
        return self.node.count_publishers(self.pose_topic)

    def wait_for(self, predicate, timeout: float, poll: float = 0.05) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if predicate(self):
                    return True
            time.sleep(poll)
        with self.lock:
            return bool(predicate(self))

    def last_diagnostics(self) -> ReceivedDiagnostics | None:
        with self.lock:
            return self.diagnostics[-1] if self.diagnostics else None

    def close(self):
        self.context.try_shutdown()
        self._thread.join(5)
        self.node.destroy_node()


# ----------------------------------------------------------------------- a whole replay
@dataclass
class ReplayRun:
    poses: list[ReceivedPose]
    ground_truth: dict
    diagnostics: list[ReceivedDiagnostics]
    path_lengths: list[int]
    node_rc: int
    play_rc: int
    node_log: str
    play_log: str

    def counters(self) -> dict[str, int]:
        """The node's last /diagnostics counters (frames_received, registrations, registered, ...)."""
        if not self.diagnostics:
            return {}
        return {k: int(v) for k, v in self.diagnostics[-1].values.items() if v.isdigit()}


def run_replay(bag, params: dict, domain_id: int, *, node_script: str | None = None, env: dict | None = None,
               rate: float = 1.0, restamp: bool = False, startup_timeout: float = 180.0,
               play_timeout: float = 120.0, settle_s: float = 1.5, stop_signal: int = signal.SIGINT,
               play_qos: str = "reliable", play_env: dict | None = None) -> ReplayRun:
    """Node + ``egoreg bag play`` in subprocesses, this process collecting like an AR app.

    Waits for the node's ~/pose publisher (``startup_timeout``: generous, a loaded machine took
    over 30 s to start an XFeat node; the wait ends as soon as it is up), plays the bag once all played topics have a
    subscriber, waits after the playback until no pose has arrived for ``settle_s`` and the
    node's diagnostics account for every frame (:func:`worker_idle`), then stops the node
    with ``stop_signal`` (its exit status is returned, 0 on a clean stop).
    """
    collector = PoseCollector(domain_id)
    node = start_node(domain_id, params, node_script=node_script, env=env)
    play = None
    try:
        if not collector.wait_for(lambda c: c.pose_publishers() > 0 or node.poll() is not None, startup_timeout):
            raise AssertionError("node did not come up\n" + node.log())
        if node.poll() is not None:
            raise AssertionError(f"node exited at start-up with {node.poll()}\n" + node.log())
        play = start_bag_play(domain_id, bag, rate=rate, restamp=restamp, qos=play_qos, env=play_env)
        play_rc = play.wait(play_timeout)
        last = [len(collector.poses), time.monotonic()]

        def settled(c):
            if len(c.poses) != last[0]:
                last[:] = [len(c.poses), time.monotonic()]
            return time.monotonic() - last[1] > settle_s and (not c.diagnostics or worker_idle(c.diagnostics[-1]))

        collector.wait_for(settled, timeout=60.0)
        time.sleep(DIAG_WAIT_S)
        node_rc = node.stop(stop_signal)
        with collector.lock:
            return ReplayRun(list(collector.poses), dict(collector.ground_truth), list(collector.diagnostics),
                             list(collector.path_lengths), node_rc, play_rc, node.log(), play.log())
    finally:
        collector.close()
        node.close()
        if play is not None:
            play.close()


def worker_idle(diag: ReceivedDiagnostics) -> bool:
    """True when every frame that reached the front end is pruned, dropped or registered."""
    try:
        v = {k: int(diag.values[k]) for k in ("registrations", "frames_dropped", "frames_front_end", "frames_pruned")}
    except (KeyError, ValueError):
        return True
    return v["registrations"] + v["frames_dropped"] >= v["frames_front_end"] - v["frames_pruned"]


def match_ground_truth(poses: list[ReceivedPose], ground_truth: dict) -> dict:
    """Per published pose with a ground truth of the same stamp: position (m) and rotation (deg) errors."""
    pos, rot, nees, unmatched = [], [], [], 0
    for p in poses:
        gt = ground_truth.get(p.stamp_ns)
        if gt is None:
            unmatched += 1
            continue
        d = p.position - gt[0]
        pos.append(float(np.linalg.norm(d)))
        rot.append(rotation_angle_deg(quat_to_rotmat(p.qvec), quat_to_rotmat(gt[1])))
        try:
            nees.append(float(d @ np.linalg.solve(np.asarray(p.covariance)[:3, :3], d)))
        except np.linalg.LinAlgError:
            pass
    n_gt = len(ground_truth)
    return {"position_m": np.array(pos), "rotation_deg": np.array(rot), "unmatched": unmatched,
            "position_nees": np.array(nees), "registered_fraction": len(pos) / n_gt if n_gt else 0.0}

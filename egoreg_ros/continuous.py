"""Continuous localization: a pose for every camera frame, registrations gated, no false jump.

The node and ``egoreg register --track`` drive the same object, :class:`ContinuousLocalizer`:

* :meth:`~ContinuousLocalizer.on_frame` (camera thread, every frame): the front end (pruning,
  K+1 window), then the :class:`~egoreg_ros.frontend.tracker.PoseTracker` (KLT of the tracked
  2D-3D correspondences + motion-only PnP), then the **motion gate**; returns a
  :class:`FramePose` whose ``source`` is ``registered`` (the first pose after a registration
  re-seeded tracking), ``tracked``, ``gated`` (a pose was computed but held back), ``lost``
  or ``pruned`` (no pose), and, for a frame the front end kept, a :class:`Job` to register.
* :meth:`~ContinuousLocalizer.register` (worker thread, slow): a full registration
  (:meth:`~egoreg_ros.localizer.Localizer.localize`) or, when tracking is healthy but its set
  has thinned below ``replenish_below``, a **replenishment**: guided matching of the map points
  of the last registration's database images around the tracked pose
  (:meth:`~egoreg_ros.localizer.Localizer.localize_guided`).
* :meth:`~ContinuousLocalizer.apply` (worker thread, fast): the **registration gate**, then, for
  an accepted result, its inliers carried forward from their (old) frame to the newest frame
  through the tracker's history and handed to the tracker, which merges them at the next
  frame. The pose stream never steps back in time: a registration's accuracy reaches the
  current frame through the tracks; the raw registration itself goes to ``~/registration``.

The gates (:mod:`egoreg_ros.pose.gating`):

* **Registration vs tracking.** While tracking, a registration must agree with the tracked
  pose of its own frame: squared Mahalanobis distance of the positions on both covariances
  <= ``gate_mahalanobis`` (or closer than ``gate_min_position_m``), and within
  ``gate_max_position_m`` / ``gate_max_rotation_deg``. One that does not is held as a
  *candidate*; a later, independent registration within reach of a candidate (max head
  speed over their time difference) confirms it, and tracking jumps to the new one; one that
  agrees with tracking instead drops the candidates. A registration whose own position sigma
  exceeds ``gate_max_position_m`` is rejected outright (it could be checked against nothing).
  The last ``MAX_CANDIDATES`` (4) registrations held back (here, at cold start, or stale) are
  kept for ``candidate_max_age_s`` (3 s), so one wrong registration in between (a look away, a
  dark frame) does not stop two right ones from confirming each other. A replenishment is never a candidate
  (it depends on the tracked pose): it is applied only when it agrees.
* **Motion.** While tracking, consecutive published poses never differ by more than
  ``max_head_speed_m_s`` / ``max_head_rate_deg_s`` over the frame interval (plus a small
  noise slack, and three sigma of the last published pose's covariance, not of the pose under
  test: a 14-point tracking PnP 2.65 m off with sigma 0.95 m passed a gate widened by its own
  covariance on the 20 s night walk): a tracked pose beyond that is ``gated`` and tracking is
  declared lost. The first pose after a re-seed is held to the same reach from the
  registration it was carried from (a carry through a head turn's blur can keep a few wrong
  tracks whose PnP lands metres away; tested with a forged carry).
* **Cold start and recovery.** With no pose yet, a registration that passed the localizer's
  chance test is *provisional*: it seeds tracking, but its tracked poses are not published
  (``gated``) until a second, independent registration agrees with the tracked pose of its
  own frame (or, when the provisional tracks died in between, lies within reach of the first
  registration); then publishing starts (``cold_start_confirm``; ``egoreg bench continuous``
  reports the first published pose's error against the first registration's, i.e. what
  publishing it alone would have given). After tracking was lost, a registration within reach
  of the last published pose during ``lost_recovery_s`` is accepted alone (recovery after a
  head turn); later, the cold-start rule applies again. Before that registration comes, the
  camera thread tries to **relocalize** each kept frame from the last tracked frames
  (``track_relocalize``, :mod:`egoreg_ros.frontend.relocalizer`: most head turns are out and
  back), gated like a tracked pose against the last published one; a registration of a frame
  lost then, arriving once tracking is back, is judged against the tracked pose nearest in time
  (never a cold start over healthy tracking). A registration whose inliers cannot be
  carried to the current frame (their tracks died) is ``stale``, and still confirms the next one;
  so does the last accepted registration when its tracking died before it published anything
  (a cold start confirmed just as a head turn begins), within ``candidate_max_age_s``.

Covariance: a tracked pose carries the tracking PnP's covariance (``(J^T J)^-1`` for unit
noise, scaled by ``track_noise_px^2``) plus a random-walk drift term growing with the time
since the last accepted registration (``track_drift_m``, ``track_drift_deg`` per sqrt(s)).
The first pose after a registration is the PnP on the registration's own correspondences
carried to the current frame, so its covariance is the registration's at the current frame
(plus the drift of the few frames of the carry).

No ROS and no threads of its own; the node runs ``register`` + ``apply`` in its registration
worker, the offline driver (:func:`egoreg_ros.registration.register_frames_tracked`) runs them
in line with a simulated latency.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .config import LocalizerConfig
from .geometry import CameraPose, quat_to_rotmat, rotmat_to_quat
from .frontend.front_end import FrontEnd
from .frontend.relocalizer import KeyframeRelocalizer
from .frontend.tracker import Correspondences, PoseTracker, TrackerParams, motion_only_pnp, pose_covariance, \
    residual_sigma_px
from .pose.covariance import published_pose_covariance
from .pose.gating import GateParams, WorldPose, agrees, position_sigma_m, within_reach

log = logging.getLogger(__name__)

SOURCES = ("registered", "tracked", "gated", "lost", "pruned")
MAX_CANDIDATES = 4      # registrations kept for a later one to confirm (ContinuousLocalizer._add_candidate)
ACCEPTED = ("accepted", "confirmed", "recovered", "cold_start")
# "provisional": not published, but tracked until a second registration agrees with it


@dataclass
class Job:
    """A frame the front end kept, on its way to registration."""
    seq: int
    stamp: float
    gray: np.ndarray            # the frame as the localizer takes it (8-bit grey, undistorted)
    camera: CameraPose
    window: object = None       # the front end's window snapshot (sp_temp's tracks)
    name: str = ""
    intrinsics_known: bool = True


@dataclass
class JobResult:
    """A finished registration (or replenishment) and what the gate made of it."""
    job: Job
    kind: str                   # "register" or "replenish"
    result: object = None       # the localizer's PoseResult
    seconds: float = 0.0        # wall time
    cpu_seconds: float = 0.0    # this process's CPU time: the wall time with the cores to itself
    verdict: str = ""           # accepted, confirmed, recovered, cold_start; provisional, gated, rejected, failed, stale
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.verdict in ACCEPTED


class Seed(NamedTuple):
    """What travels with a seed's correspondences into the tracker (``PoseTracker.reseed``'s
    origin), so that the frame they join at is judged by that seed's own record."""
    kind: str                   # "register", "replenish" or "relocalize" (the camera thread's, _relocalize)
    pose: WorldPose             # the registration's (or relocalization's) pose: the first tracked pose
                                # from these correspondences must lie within its reach
    provisional: bool           # awaiting its confirmation: tracked, not published


@dataclass
class FramePose:
    """What the continuous localizer says of one frame."""
    seq: int
    stamp: float
    name: str
    source: str                 # one of SOURCES
    reason: str = ""
    qvec: np.ndarray | None = None        # cam_from_world, None without a pose
    tvec: np.ndarray | None = None
    covariance: np.ndarray | None = None  # 6x6 published: map frame, ROS order (position, rotation)
    camera: CameraPose | None = None
    tracked_points: int = 0
    keep: bool = False          # the front end kept the frame (eligible for registration)
    prune_reason: str = ""
    track_time_s: float = 0.0   # tracking + pose + gates of this frame (the camera callback's extra cost)
    job: Job | None = None
    # the covariance's parts (calibration, egoreg bench continuous --calibrate): PnP's for unit
    # pixel noise, and the seconds since the last accepted registration the drift term grew over
    covariance_unit: np.ndarray | None = None
    since_registration_s: float = 0.0
    residual_px: float = float("nan")   # the tracking PnP's a-posteriori pixel noise

    @property
    def has_pose(self) -> bool:
        return self.qvec is not None

    @property
    def state(self) -> str:
        """The diagnostics state: ``registered``, ``tracking`` or ``lost``."""
        return {"registered": "registered", "tracked": "tracking"}.get(self.source, "lost")


def world_pose(stamp: float, qvec, tvec, cov_published: np.ndarray) -> WorldPose:
    R_cw = quat_to_rotmat(qvec)
    return WorldPose(float(stamp), -R_cw.T @ np.asarray(tvec, float), R_cw.T, np.asarray(cov_published)[:3, :3])


def tracker_params(config: LocalizerConfig) -> TrackerParams:
    return TrackerParams(max_points=config.track_max_points, min_points=config.track_min_points,
                         fb_max_error_px=config.klt_fb_max_error_px, max_level=config.track_pyramid_levels)


def gate_params(config: LocalizerConfig) -> GateParams:
    return GateParams(mahalanobis2=config.gate_mahalanobis, min_position_m=config.gate_min_position_m,
                      max_position_m=config.gate_max_position_m, max_rotation_deg=config.gate_max_rotation_deg,
                      max_speed_m_s=config.max_head_speed_m_s, max_rate_deg_s=config.max_head_rate_deg_s)


class ContinuousLocalizer:
    """Front end + tracker + gates over a :class:`~egoreg_ros.localizer.Localizer` (see module doc)."""

    def __init__(self, localizer, config: LocalizerConfig | None = None, frontend=None):
        self.localizer = localizer
        self.config = config or localizer.config
        cfg = self.config
        self.frontend = frontend if frontend is not None else FrontEnd(cfg, prepare_all=bool(cfg.track))
        self.tracker = PoseTracker(tracker_params(cfg))
        # lost tracking recovered from the last tracked frames (track_relocalize), before a registration
        self.relocalizer = KeyframeRelocalizer() if cfg.track_relocalize else None
        self.gate = gate_params(cfg)
        self.counts: Counter = Counter()   # per source, per registration verdict ("reg_<verdict>"), relocalized
        self._lock = threading.Lock()
        self._poses: OrderedDict = OrderedDict()    # seq -> WorldPose of the published poses (recent)
        self._candidates: list = []    # recent registrations not (yet) accepted, oldest first (_add_candidate)
        self._provisional_stamp: float | None = None   # the registration a provisional tracking started from
        self._last_accepted: WorldPose | None = None   # the last registration accepted (seeded or not published)
        self._last_published: WorldPose | None = None
        self._last_tracked: WorldPose | None = None   # published, or tracked provisionally
        self._provisional = False      # tracking a cold-start registration that awaits confirmation
        self._last_lost_stamp: float | None = None
        self._last_registration_stamp: float | None = None
        self._last_db_names: list = []
        self._seq = 0
        self._last_stamp: float | None = None

    # ------------------------------------------------------------ camera thread
    def on_frame(self, gray: np.ndarray, stamp: float, camera: CameraPose, name: str = "",
                 intrinsics_known: bool = True) -> FramePose:
        cfg = self.config
        if self._last_stamp is not None and stamp < self._last_stamp:
            log.warning("frame %s: stamp %.3f s is before the previous frame's (%.3f s): the stream jumped back; "
                        "window and tracking restart", name or self._seq, stamp, self._last_stamp)
            self.reset()
        self._last_stamp = stamp
        seq = self._seq
        self._seq += 1
        state = self.frontend.push(gray, stamp)
        t0 = time.perf_counter()
        out = FramePose(seq, float(stamp), name, "pruned" if not state.keep else "lost", camera=camera,
                        keep=state.keep, prune_reason=state.decision.reason)
        if cfg.track and state.tracking_gray is not None:
            tp = self.tracker.push(seq, state.tracking_gray, camera)
            if tp is not None:
                cov = self._tracked_covariance(tp.covariance, stamp)
                wp = world_pose(stamp, tp.qvec, tp.tvec, cov)
                ok, why = True, ""
                # the seed that joined at this frame comes with its own record (_seed), never a
                # record read beside it: a registration the worker hands over while this thread
                # is in push() cannot skip the carry check or the provisional hold
                seed = tp.origin if tp.reseeded else None
                with self._lock:
                    last = self._last_tracked
                    provisional = seed.provisional if seed is not None else self._provisional
                if seed is not None:
                    # the registration's inliers carried to this frame must still give a pose within
                    # reach of the registration itself (a carry through a head turn's blur can leave
                    # a few wrong tracks whose PnP lands metres away)
                    ok, why = within_reach(seed.pose, wp, self.gate, reference_only=True)
                    why = f"registration carried to this frame: {why}" if not ok else ""
                elif last is not None and not tp.reseeded:
                    ok, why = within_reach(last, wp, self.gate, reference_only=True)
                if ok and provisional:
                    # seeded by a registration that awaits its confirmation: tracked, not published
                    out.source, out.reason = "gated", "tracking a registration that awaits a confirming one"
                    with self._lock:
                        self._remember(seq, wp, published=False)
                elif ok:
                    out.source = "registered" if (seed is not None and seed.kind == "register") else "tracked"
                    out.qvec, out.tvec, out.covariance = tp.qvec, tp.tvec, cov
                    out.covariance_unit = tp.covariance
                    out.residual_px = tp.residual_px
                    out.since_registration_s = max(0.0, float(stamp) - (self._last_registration_stamp or stamp))
                    out.tracked_points = tp.num_inliers
                    with self._lock:
                        self._remember(seq, wp)
                    if self.relocalizer is not None and self.tracker.points is not None:
                        self.relocalizer.observe(seq, stamp, state.tracking_gray, self.tracker.points, tp.qvec, tp.tvec)
                else:
                    self.tracker.lose()
                    out.source, out.reason = "gated", f"tracked pose jumps: {why}; tracking lost"
            if not out.has_pose and state.keep and not self.tracker.tracking:
                self._relocalize(out, state.tracking_gray, camera)
        with self._lock:
            if out.has_pose:
                self._last_lost_stamp = None
            elif self._last_published is not None and self._last_lost_stamp is None:
                self._last_lost_stamp = float(stamp)
                out.reason = out.reason or "tracking lost"
        if state.keep:
            out.job = Job(seq, float(stamp), np.asarray(gray), camera, state.snapshot, name, intrinsics_known)
        out.track_time_s = time.perf_counter() - t0
        self.counts[out.source] += 1
        return out

    def _relocalize(self, out: FramePose, gray: np.ndarray, camera: CameraPose) -> None:
        """Tracking lost on a kept frame soon after the last published pose: recover it from the
        keyframes (:mod:`egoreg_ros.frontend.relocalizer`); the pose is gated like a tracked one
        (within reach of the last published pose) and seeds the tracker."""
        cfg = self.config
        with self._lock:
            last, lost_since, provisional = self._last_published, self._last_lost_stamp, self._provisional
        if self.relocalizer is None or last is None or provisional or \
                (lost_since is not None and out.stamp - lost_since > cfg.lost_recovery_s):
            return
        rel = self.relocalizer.relocalize(out.seq, out.stamp, gray, camera)
        if rel is None:
            return
        unit = pose_covariance(quat_to_rotmat(rel.qvec), rel.tvec, rel.points.points3d, camera.K)
        cov = self._tracked_covariance(unit, out.stamp)
        wp = world_pose(out.stamp, rel.qvec, rel.tvec, cov)
        ok, why = within_reach(last, wp, self.gate, reference_only=True)
        if not ok:
            self.counts["relocalize_gated"] += 1
            out.reason = f"relocalized pose jumps: {why}"
            return
        with self._lock:
            self.tracker.reseed(rel.points, rel.qvec, rel.tvec, replace=True, origin=Seed("relocalize", wp, False))
            self._remember(out.seq, wp)
        self.counts["relocalized"] += 1
        out.source, out.reason = "tracked", f"relocalized against the tracked frame {rel.keyframe_seq}"
        out.qvec, out.tvec, out.covariance, out.covariance_unit = rel.qvec, rel.tvec, cov, unit
        out.residual_px = residual_sigma_px(rel.points.points2d, rel.points.points3d, camera, rel.qvec, rel.tvec)
        out.since_registration_s = max(0.0, out.stamp - (self._last_registration_stamp or out.stamp))
        out.tracked_points = len(rel.points)

    def _tracked_covariance(self, unit_cov: np.ndarray, stamp: float) -> np.ndarray:
        cfg = self.config
        cov = cfg.track_noise_px ** 2 * np.asarray(unit_cov, float)
        if self._last_registration_stamp is not None:
            dt = max(0.0, float(stamp) - self._last_registration_stamp)
            d = np.array([cfg.track_drift_m ** 2] * 3 + [math.radians(cfg.track_drift_deg) ** 2] * 3) * dt
            cov = cov + np.diag(d)
        return cov

    def _remember(self, seq: int, wp: WorldPose, published: bool = True) -> None:
        self._poses[seq] = wp
        while len(self._poses) > self.tracker.params.history_frames:
            self._poses.popitem(last=False)
        self._last_tracked = wp
        if published:
            self._last_published = wp

    def reset(self) -> None:
        """Forget the stream: window, pruner, tracking, candidates (a jump in a bag, ~/reset)."""
        self.frontend.reset()
        self.tracker.reset()
        if self.relocalizer is not None:
            self.relocalizer.reset()
        with self._lock:
            self._poses.clear()
            self._candidates = []
            self._provisional_stamp = None
            self._last_accepted = None
            self._last_published = None
            self._last_tracked = None
            self._provisional = False
            self._last_lost_stamp = None
        self._last_stamp = None

    # ------------------------------------------------------------ worker thread
    def wants_replenishment(self) -> bool:
        cfg = self.config
        pts = self.tracker.points
        return bool(cfg.track and cfg.replenish_below > 0 and self.tracker.tracking and self._last_db_names
                    and pts is not None and len(pts) < cfg.replenish_below * cfg.track_max_points)

    def register(self, job: Job) -> JobResult:
        """Register ``job``'s frame: a full registration, or a replenishment (see module doc)."""
        t0, c0 = time.perf_counter(), time.process_time()
        prior = None
        if self.wants_replenishment():
            with self._lock:
                prior = self._poses.get(job.seq)
        if prior is not None:
            R_cw = prior.R_wc.T
            res = self.localizer.localize_guided(job.gray, job.camera, rotmat_to_quat(R_cw), -R_cw @ prior.center,
                                                 self._last_db_names[:5], self.config.replenish_radius_px,
                                                 name=job.name)
            kind = "replenish"
        else:
            res = self.localizer.localize(job.gray, job.camera, window=job.window, name=job.name,
                                          intrinsics_known=job.intrinsics_known)
            kind = "register"
        return JobResult(job, kind, res, time.perf_counter() - t0, time.process_time() - c0)

    def apply(self, jr: JobResult) -> JobResult:
        """Judge a finished registration; seed tracking with it when accepted. Returns ``jr``
        with its verdict and reason set."""
        res, job, cfg = jr.result, jr.job, self.config
        if res is None or not getattr(res, "success", False):
            jr.verdict, jr.reason = "failed", getattr(res, "reason", "") or "no result"
            self.counts["reg_failed"] += 1
            return jr
        cov = published_pose_covariance(res.qvec, res.tvec, res.covariance, cfg.keypoint_noise_px) \
            if res.covariance is not None and np.all(np.isfinite(res.covariance)) else np.eye(6) * 1e6
        reg = world_pose(job.stamp, res.qvec, res.tvec, cov)
        with self._lock:
            jr.verdict, jr.reason = self._judge(jr.kind, job.seq, reg)
        if (jr.accepted or jr.verdict == "provisional") and cfg.track:
            seeded = self._seed(jr, reg, replace=jr.verdict != "accepted", provisional=jr.verdict == "provisional")
            with self._lock:
                if not seeded and jr.accepted:
                    # not carried to the current frame (its tracks died, e.g. in a head turn): it
                    # still confirms the next registration that lies within reach of it
                    jr.verdict, jr.reason = "stale", "its inliers could not be tracked to the current frame"
                    self._add_candidate(reg)
        if jr.accepted:
            with self._lock:
                self._last_accepted = reg
                self._candidates = []
                self._last_registration_stamp = max(self._last_registration_stamp or -math.inf, job.stamp)
                if jr.kind == "register":
                    self._last_db_names = list(res.retrieved)
        self.counts[f"reg_{jr.verdict}"] += 1
        if jr.verdict == "confirmed" and jr.reason.startswith("two registrations agree against tracking"):
            log.warning("frame %s: %s", job.name or job.seq, jr.reason)    # a jump: worth a warning
        elif jr.verdict in ("confirmed", "provisional", "recovered"):
            log.info("frame %s: registration %s%s", job.name or job.seq, jr.verdict, f" ({jr.reason})" if jr.reason else "")
        return jr

    def _judge(self, kind: str, seq: int, reg: WorldPose) -> tuple[str, str]:
        cfg, gate = self.config, self.gate
        if not cfg.track:
            return "accepted", ""
        sigma = position_sigma_m(reg)
        if sigma > gate.max_position_m:
            # as uncertain as the gate is wide: it could neither be checked against tracking nor
            # confirm or be confirmed (a 34-inlier registration of a frame looking away, 1.0 m off
            # with sigma 1.46 m, was confirmed and published poses 1.7-1.8 m off)
            return "rejected", f"too uncertain to use (position sigma {sigma:.2f} m > gate_max_position_m)"
        tracked = self._poses.get(seq) if self.tracker.tracking else None
        if tracked is None and kind == "register" and self.tracker.tracking and not self._provisional:
            # tracking is healthy but this frame has no tracked pose (lost then, relocalized since):
            # judged against the tracked pose nearest in time, never a cold start that would
            # replace healthy tracking and hold publishing back
            near = min(self._poses.values(), key=lambda p: abs(p.stamp - reg.stamp), default=None)
            if near is not None and abs(near.stamp - reg.stamp) <= cfg.lost_recovery_s:
                ok, why = within_reach(near, reg, gate, slack_m=gate.min_position_m)
                if ok:
                    return "accepted", "agrees with the tracked pose nearest in time (its own frame has none)"
                if self._confirming(reg) is not None:
                    return "confirmed", f"two registrations agree against tracking ({why}): tracking jumps to them"
                self._add_candidate(reg)
                return "gated", f"held back: {why} from the tracked pose nearest in time"
        if kind == "replenish":
            if tracked is None:
                return "rejected", "replenishment: no tracked pose to check it against"
            ok, why = agrees(reg, tracked, gate)
            return ("accepted", "") if ok else ("rejected", f"replenishment disagrees with tracking: {why}")
        if tracked is not None:
            ok, why = agrees(reg, tracked, gate)
            if ok and self._provisional:
                return "confirmed", "agrees with the tracked pose of the registration it confirms"
            if ok:
                return "accepted", ""
            if self._provisional:     # the provisional seed and this one disagree
                if self._confirming(reg, exclude_stamp=self._provisional_stamp) is not None:
                    # ... but an earlier registration agrees with this one (the seed was the odd one out)
                    return "confirmed", f"agrees with an earlier registration, not with the unconfirmed one tracked ({why})"
                self._add_candidate(reg)  # track this one instead
                return "provisional", f"held back: disagrees with the unconfirmed registration ({why})"
            if self._confirming(reg) is not None:
                return "confirmed", f"two registrations agree against tracking ({why}): tracking jumps to them"
            self._add_candidate(reg)
            return "gated", f"held back: {why}"
        # lost, or no pose yet
        if not cfg.cold_start_confirm:
            return "cold_start", ""
        last = self._last_published
        if last is not None and self._last_lost_stamp is not None \
                and reg.stamp - self._last_lost_stamp <= cfg.lost_recovery_s and self._confirms(last, reg):
            return "recovered", ""
        if self._confirming(reg) is not None:
            return "confirmed", ""
        acc = self._last_accepted
        if acc is not None and not self.tracker.tracking and acc.stamp != reg.stamp \
                and (last is None or last.stamp < acc.stamp) \
                and abs(reg.stamp - acc.stamp) <= cfg.candidate_max_age_s and self._confirms(acc, reg):
            # an accepted registration whose tracking died before it published anything (a head turn
            # right after a cold start's confirmation) still vouches for the next one within reach;
            # one that did publish is the recovery rule's (lost_recovery_s, from the last published
            # pose), and none vouches while tracking is healthy
            return "confirmed", "agrees with the last accepted registration"
        # tracked from now on, published once a second registration agrees with the tracked pose
        self._add_candidate(reg)
        return "provisional", "held back until a second registration confirms it (cold start)" if last is None \
            else "held back until a second registration confirms it (tracking was lost)"

    def _add_candidate(self, reg: WorldPose) -> None:
        """Keep ``reg`` as evidence a later registration can confirm: the last
        ``MAX_CANDIDATES`` registrations not accepted, none older than ``candidate_max_age_s``
        (a registration confirms another only within reach at the maximum head speed, a reach
        that grows with their time difference)."""
        age = self.config.candidate_max_age_s
        self._candidates = [c for c in self._candidates + [reg] if abs(reg.stamp - c.stamp) <= age][-MAX_CANDIDATES:]

    def _confirming(self, reg: WorldPose, exclude_stamp: float | None = None) -> WorldPose | None:
        """The newest kept candidate (of another frame, at most ``candidate_max_age_s`` older)
        that ``reg`` confirms, or None. Several are kept so that one wrong registration in between
        (a look away, a dark frame) does not stop two right ones from confirming each other."""
        age = self.config.candidate_max_age_s
        for c in reversed(self._candidates):
            if c.stamp != reg.stamp and c.stamp != exclude_stamp and abs(reg.stamp - c.stamp) <= age \
                    and self._confirms(c, reg):
                return c
        return None

    def _confirms(self, a: WorldPose, b: WorldPose) -> bool:
        """Two poses of independent origin agree: within reach of each other at the maximum head
        speed, with the registration gate's absolute bounds as the slack."""
        return within_reach(a, b, self.gate, slack_m=self.gate.max_position_m,
                            slack_deg=self.gate.max_rotation_deg)[0]

    def _seed(self, jr: JobResult, reg: WorldPose, replace: bool, provisional: bool) -> bool:
        """Carry ``jr``'s inliers to the newest frame and hand them to the tracker (False if
        they do not survive the carry). The provisional state is set in the same step as the
        hand-over, so that no frame is judged with the one and the other's seed."""
        res, job = jr.result, jr.job
        if res.inlier_points2d is None or res.inlier_point_ids is None:
            return False
        ids = np.asarray(res.inlier_point_ids, np.int64)
        corr = Correspondences(job.seq, np.asarray(res.inlier_points2d, np.float32),
                               self.localizer.map.xyz(ids), ids)
        # the tracker keeps max_points of them: carry twice that (some die on the way), not all
        # of a registration's 800-2000 inliers (the carry's cost), and the ones that fit the
        # registration's pose best, not a sample: tracking keeps them for seconds, and an even
        # sample of XFeat's night inliers (2.5 px median error) carried the registration's
        # 3-8 cm to tracked poses 0.1-0.35 m off (docs/BENCHMARKS.md, "xfeat at night")
        corr = corr.best_fitting(2 * self.tracker.params.max_points, res.camera or job.camera, res.qvec, res.tvec)
        carried = self.tracker.carry_forward(corr)
        if carried is None:
            return False
        q, t = res.qvec, res.tvec
        if carried.seq != job.seq:
            cam = res.camera or job.camera
            pnp = motion_only_pnp(carried.points2d, carried.points3d, cam, q, t,
                                  self.tracker.params.max_error_px, self.tracker.params.ransac_iterations,
                                  self.tracker.params.min_points)
            if pnp is None:
                return False
            q, t, mask = pnp
            carried = carried.subset(mask)
        with self._lock:
            self._provisional = provisional
            self._provisional_stamp = reg.stamp if provisional else None
            self.tracker.reseed(carried, q, t, replace=replace, origin=Seed(jr.kind, reg, provisional))
        return True


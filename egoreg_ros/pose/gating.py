"""Consistency tests between poses: the gates of continuous localization.

All poses here are world poses: camera centre ``c`` (map frame, metres), rotation ``R_wc``,
and a 3x3 position covariance (map frame, the published one: scaled to the keypoint noise).

* :func:`mahalanobis2` of the position difference on the sum of both covariances
  (the two estimates are independent: a registration and the tracked pose).
* :func:`agrees`: a registration agrees with the tracked pose of the same frame when the
  position difference passes the Mahalanobis bound (or is below an absolute floor, so an
  over-confident covariance does not reject a good registration a few centimetres off) and
  stays within the absolute bounds in metres and degrees.
* :func:`within_reach`: two poses ``dt`` seconds apart are compatible with a walking head:
  ``|dc| <= v_max dt + slack_m + 3 sigma`` (sigma along the largest axis of the two position
  covariances, at most 1 m; of the earlier pose alone when the later one is under test, as in
  the tracking motion gate) and angle ``<= w_max dt + slack_deg``. Two registrations confirm
  each other with the registration gate's absolute bounds as the slack.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import rotation_angle_deg


@dataclass(frozen=True)
class WorldPose:
    stamp: float                 # seconds
    center: np.ndarray           # (3,)
    R_wc: np.ndarray             # (3, 3)
    cov_position: np.ndarray     # (3, 3), m^2


def mahalanobis2(a: WorldPose, b: WorldPose) -> float:
    d = np.asarray(a.center, float) - np.asarray(b.center, float)
    S = np.asarray(a.cov_position, float) + np.asarray(b.cov_position, float)
    try:
        return float(d @ np.linalg.solve(S, d))
    except np.linalg.LinAlgError:
        return float("inf")


def distance_m(a: WorldPose, b: WorldPose) -> float:
    return float(np.linalg.norm(np.asarray(a.center, float) - np.asarray(b.center, float)))


def angle_deg(a: WorldPose, b: WorldPose) -> float:
    return rotation_angle_deg(a.R_wc, b.R_wc)


@dataclass(frozen=True)
class GateParams:
    mahalanobis2: float = 16.27       # chi^2 with 3 dof at 99.9 %
    min_position_m: float = 0.25      # differences below this always pass the Mahalanobis test
    max_position_m: float = 1.0
    max_rotation_deg: float = 10.0
    max_speed_m_s: float = 3.0        # head of a walking person (walking ~1.4 m/s, plus head motion)
    max_rate_deg_s: float = 400.0     # a fast head turn
    slack_m: float = 0.1              # per-step allowance for pose noise on top of the speed bound
    slack_deg: float = 2.0


def agrees(registration: WorldPose, tracked: WorldPose, p: GateParams) -> tuple[bool, str]:
    """(passes, why not) for a registration against the tracked pose of the same frame."""
    d, ang = distance_m(registration, tracked), angle_deg(registration, tracked)
    m2 = mahalanobis2(registration, tracked)
    if d > p.max_position_m:
        return False, f"{d:.2f} m from the tracked pose (> {p.max_position_m:g} m)"
    if ang > p.max_rotation_deg:
        return False, f"{ang:.1f} deg from the tracked pose (> {p.max_rotation_deg:g} deg)"
    if d > p.min_position_m and m2 > p.mahalanobis2:
        return False, f"Mahalanobis distance^2 {m2:.1f} > {p.mahalanobis2:g} ({d:.2f} m) from the tracked pose"
    return True, ""


def _largest_sigma(S: np.ndarray) -> float:
    """Standard deviation along the least certain axis of a 3x3 covariance (inf if not finite)."""
    S = np.asarray(S, float)
    if not np.all(np.isfinite(S)):
        return float("inf")
    return float(np.sqrt(max(np.linalg.eigvalsh(0.5 * (S + S.T)).max(), 0.0)))


def position_sigma_m(pose: WorldPose) -> float:
    """Standard deviation of the position along its least certain axis (metres; inf if unknown)."""
    return _largest_sigma(pose.cov_position)


def within_reach(a: WorldPose, b: WorldPose, p: GateParams, slack_m: float | None = None,
                 slack_deg: float | None = None, reference_only: bool = False) -> tuple[bool, str]:
    """(compatible, why not) for two poses of the same head ``|b.stamp - a.stamp|`` apart: the
    distance within ``max_speed * dt`` plus the slack plus three sigma of the two position
    covariances (along their largest axis), the angle within ``max_rate * dt`` plus the slack.

    ``reference_only``: the sigma of ``a`` alone, when ``b`` is the pose under test (a tracked
    pose against the last published one): a bad pose is also an uncertain one, and its own
    covariance must not widen its gate (a 14-point tracking PnP 2.7 m off with sigma 0.95 m
    passed the two-sided 3 m reach on the 20 s night walk)."""
    dt = abs(float(b.stamp) - float(a.stamp))
    d, ang = distance_m(a, b), angle_deg(a, b)
    S = np.asarray(a.cov_position, float) + (0.0 if reference_only else np.asarray(b.cov_position, float))
    sigma = _largest_sigma(S)
    sigma = sigma if np.isfinite(sigma) else 0.0
    reach_m = p.max_speed_m_s * dt + (p.slack_m if slack_m is None else slack_m) + 3.0 * min(sigma, 1.0)
    reach_deg = p.max_rate_deg_s * dt + (p.slack_deg if slack_deg is None else slack_deg)
    if d > reach_m:
        return False, f"moved {d:.2f} m in {dt:.3f} s (> {reach_m:.2f} m at {p.max_speed_m_s:g} m/s)"
    if ang > reach_deg:
        return False, f"turned {ang:.1f} deg in {dt:.3f} s (> {reach_deg:.1f} deg at {p.max_rate_deg_s:g} deg/s)"
    return True, ""

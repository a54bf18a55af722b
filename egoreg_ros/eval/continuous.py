"""Scoring a continuous-localization run (poses.csv rows with a ``source``) against ground truth.

* coverage: the fraction of frames with a pose after the first one (what an AR app sees);
* errors of the ``registered`` and the ``tracked`` poses (camera centre, metres), and the
  number of poses more than 1 m and 5 m off (a false jump is one of those);
* NEES: the position error's squared Mahalanobis distance on the published position
  covariance, averaged over every published pose (3 dof: a consistent covariance gives 3);
* the top-view plot of the demo: the ground-truth path, the registered and the tracked poses.

poses.csv stores the covariance in pycolmap's convention for unit keypoint noise; tracked rows
were written so that :func:`~egoreg_ros.pose.covariance.published_pose_covariance` with unit
noise gives back what was published (:func:`~egoreg_ros.registration.register_frames_tracked`).
"""
from __future__ import annotations

import numpy as np

from ..pose.covariance import published_pose_covariance


def continuous_stats(rows, gt: dict, scored: set | None = None) -> dict:
    """Figures of one run. ``rows``: PoseRow in stream order (a tracked run: every row has a
    source); ``gt``: name -> CameraPose; ``scored``: the frames whose errors count (default
    all; e.g. the frames that are not in the map)."""
    first = next((i for i, r in enumerate(rows) if r.registered), None)
    after = rows[first + 1:] if first is not None else []
    by_source: dict = {}
    for r in rows:
        by_source[r.source or "?"] = by_source.get(r.source or "?", 0) + 1
    err = {"registered": [], "tracked": []}
    nees = []
    for r in rows:
        if not r.registered or r.name not in gt or (scored is not None and r.name not in scored):
            continue
        d = r.camera.center - gt[r.name].center
        err.setdefault(r.source, []).append(float(np.linalg.norm(d)))
        if r.covariance is not None:
            cov = published_pose_covariance(r.camera.qvec, r.camera.tvec, r.covariance, 1.0)[:3, :3]
            try:
                nees.append(float(d @ np.linalg.solve(cov, d)))
            except np.linalg.LinAlgError:
                pass
    every = [e for v in err.values() for e in v]
    times = np.array([r.time_s for r in rows if r.time_s > 0])

    def med(v):
        return float(np.median(v)) if len(v) else float("nan")

    return {
        "frames": len(rows),
        "first_pose_frame": first,
        "coverage_after_first": (sum(r.registered for r in after) / len(after)) if after else float("nan"),
        "by_source": by_source,
        "registered_median_m": med(err["registered"]), "registered_max_m": max(err["registered"], default=float("nan")),
        "tracked_median_m": med(err["tracked"]), "tracked_max_m": max(err["tracked"], default=float("nan")),
        "scored_poses": len(every),
        "over_1m": int(sum(e > 1.0 for e in every)), "over_5m": int(sum(e > 5.0 for e in every)),
        "nees_mean": float(np.mean(nees)) if nees else float("nan"),
        "nees_median": med(nees),
        "frame_time_median_ms": float(np.median(times) * 1e3) if times.size else float("nan"),
        "frame_time_p95_ms": float(np.percentile(times, 95) * 1e3) if times.size else float("nan"),
    }


def format_continuous(results: list[tuple[str, dict]]) -> str:
    head = ("run", "pose after 1st", "reg", "trk", "gated", "lost", "pruned", "reg med/max m", "trk med/max m",
            ">1m", ">5m", "NEES", "frame ms med/p95")
    lines = [" | ".join(head), " | ".join("---" for _ in head)]
    for label, s in results:
        b = s["by_source"]
        lines.append(" | ".join([
            label, f"{100 * s['coverage_after_first']:.1f} %", str(b.get("registered", 0)), str(b.get("tracked", 0)),
            str(b.get("gated", 0)), str(b.get("lost", 0)), str(b.get("pruned", 0)),
            f"{s['registered_median_m']:.3f} / {s['registered_max_m']:.3f}",
            f"{s['tracked_median_m']:.3f} / {s['tracked_max_m']:.3f}", str(s["over_1m"]), str(s["over_5m"]),
            f"{s['nees_mean']:.2f}", f"{s['frame_time_median_ms']:.1f} / {s['frame_time_p95_ms']:.1f}"]))
    return "\n".join(lines)


def plot_top_view(gt: dict, runs: dict, path, title: str = "") -> None:
    """Top view (x, z: the ground plane of a y-down camera world) of the ground-truth path and,
    per run (label -> rows), its registered and tracked poses."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(gt)
    g = np.array([gt[n].center for n in names])
    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 5), squeeze=False)
    for ax, (label, rows) in zip(axes[0], runs.items()):
        ax.plot(g[:, 0], g[:, 2], "-", color="0.6", lw=2, label="ground truth")
        for source, style in (("tracked", dict(color="tab:blue", s=6)), ("registered", dict(color="tab:red", s=28,
                                                                                              marker="x"))):
            c = np.array([r.camera.center for r in rows if r.registered and r.source == source]).reshape(-1, 3)
            if len(c):
                ax.scatter(c[:, 0], c[:, 2], label=f"{source} ({len(c)})", **style)
        n_pose = sum(r.registered for r in rows)
        ax.set_title(f"{label}: {n_pose}/{len(rows)} frames with a pose")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

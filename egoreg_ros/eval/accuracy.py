"""Registration accuracy against ground-truth cameras (the data README's protocol).

Per frame: position error = distance between estimated and true camera centres (m);
orientation error = angle of R_true^T R_est (deg). Reported: registered / total, median and
RMS errors over the registered frames, and recall at (0.25 m, 2 deg), (0.5 m, 5 deg),
(5 m, 10 deg) over all frames (an unregistered frame counts as a failure), plus the number
of false registrations (registered but more than 5 m off).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..geometry import CameraPose, rotation_angle_deg

THRESHOLDS = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))
FALSE_REGISTRATION_M = 5.0


@dataclass
class Evaluation:
    names: list
    registered: dict = field(default_factory=dict)  # name -> (position error m, rotation error deg)

    @property
    def total(self) -> int:
        return len(self.names)

    @property
    def num_registered(self) -> int:
        return len(self.registered)

    def _errs(self):
        if not self.registered:
            return np.zeros(0), np.zeros(0)
        e = np.array(list(self.registered.values()))
        return e[:, 0], e[:, 1]

    def stats(self) -> dict:
        p, r = self._errs()
        nan = float("nan")
        out = {"registered": self.num_registered, "total": self.total,
               "median_pos_m": float(np.median(p)) if len(p) else nan,
               "rms_pos_m": float(np.sqrt(np.mean(p ** 2))) if len(p) else nan,
               "median_rot_deg": float(np.median(r)) if len(r) else nan,
               "rms_rot_deg": float(np.sqrt(np.mean(r ** 2))) if len(r) else nan,
               "false_registrations": int((p > FALSE_REGISTRATION_M).sum())}
        for tp, tr in THRESHOLDS:
            out[f"recall_{tp:g}m_{tr:g}deg"] = (float(((p <= tp) & (r <= tr)).sum()) / self.total
                                                if self.total else nan)
        return out


def pose_errors(gt: CameraPose, est: CameraPose) -> tuple[float, float]:
    return float(np.linalg.norm(gt.center - est.center)), rotation_angle_deg(gt.R, est.R)


def evaluate(gt: dict, estimates: dict, names=None) -> Evaluation:
    """gt: name -> CameraPose; estimates: name -> PoseRow (poses_csv) or CameraPose.
    names: the frames to score (default: every estimated frame); frames missing from
    ``estimates`` or not registered count as failures. Names without ground truth are an error."""
    names = list(names) if names is not None else list(estimates)
    no_gt = [n for n in names if n not in gt]
    if no_gt:
        from ..io.cameras import CamerasFileError
        raise CamerasFileError(f"no ground truth for {len(no_gt)} frame(s): {', '.join(no_gt[:5])}")
    ev = Evaluation(names)
    for n in names:
        e = estimates.get(n)
        if e is None:
            continue
        cam = e if isinstance(e, CameraPose) else (e.camera if e.registered else None)
        if cam is not None:
            ev.registered[n] = pose_errors(gt[n], cam)
    return ev


def format_table(rows: list[tuple[str, dict]]) -> str:
    """rows: (label, Evaluation.stats()) -> a fixed-width table."""
    head = ["", "reg", "med pos m", "rms pos m", "med rot deg", "rms rot deg",
            "<0.25m,2deg", "<0.5m,5deg", "<5m,10deg", ">5m off"]
    lines = []
    for label, s in rows:
        lines.append([label, f"{s['registered']}/{s['total']}", _f(s["median_pos_m"], 3), _f(s["rms_pos_m"], 3),
                      _f(s["median_rot_deg"], 2), _f(s["rms_rot_deg"], 2),
                      _f(s["recall_0.25m_2deg"], 2), _f(s["recall_0.5m_5deg"], 2), _f(s["recall_5m_10deg"], 2),
                      str(s["false_registrations"])])
    widths = [max(len(str(r[i])) for r in [head] + lines) for i in range(len(head))]
    fmt = lambda r: "  ".join(str(c).ljust(w) if i == 0 else str(c).rjust(w)  # noqa: E731
                              for i, (c, w) in enumerate(zip(r, widths)))
    return "\n".join([fmt(head)] + [fmt(r) for r in lines])


def _f(v: float, nd: int) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def cumulative_curves(ev: Evaluation, pos_thresholds, rot_thresholds) -> tuple[np.ndarray, np.ndarray]:
    """Registered frames with position error <= each position threshold, and with orientation
    error <= each orientation threshold: the curves :func:`plot_cumulative` draws."""
    p, r = ev._errs()
    return (np.array([int((p <= x).sum()) for x in pos_thresholds]),
            np.array([int((r <= x).sum()) for x in rot_thresholds]))


def plot_cumulative(evals: dict, path, max_pos_m: float = 10.0, max_rot_deg: float = 20.0) -> None:
    """The paper's figure of rejection thresholds: registered frames with error below a
    threshold, as a function of the threshold (position and orientation), per run."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    tp = np.linspace(0, max_pos_m, 400)
    tr = np.linspace(0, max_rot_deg, 400)
    for label, ev in evals.items():
        cp, cr = cumulative_curves(ev, tp, tr)
        a1.plot(tp, cp, label=f"{label} ({ev.num_registered}/{ev.total})")
        a2.plot(tr, cr, label=label)
    total = max((ev.total for ev in evals.values()), default=0)
    for a, xl in ((a1, "position threshold (m)"), (a2, "orientation threshold (deg)")):
        a.set_xlabel(xl)
        a.set_ylabel("registered frames within threshold")
        a.axhline(total, color="grey", lw=0.8, ls="--")
        a.grid(alpha=0.3)
    a1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)

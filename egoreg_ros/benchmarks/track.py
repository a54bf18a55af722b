"""``egoreg bench track``: the camera thread's cost per frame, as the node runs it, without DDS.

Plays an image sequence at its frame rate into a :class:`~egoreg_ros.continuous.ContinuousLocalizer`
on this thread (the node's camera callback: front end, tracker, gates) while registrations run
in a :class:`~egoreg_ros.ros.worker.RegistrationWorker` thread, as in the node (one in flight,
the newest kept frame). Reports per frame: the front end's time, the tracking + pose + gates
time (the issue-9 budget: at most 10 ms median with a registration running), the whole
callback, and the lag behind real time (how late each frame is handled after it was due: a
callback slower than the frame interval on average makes it grow without bound). With
``--compare`` it runs the stream a second time without registrations (no pose, so no
tracking: the front end alone), for the front end's slowdown under a running registration.
Images are decoded before the run; OpenBLAS is limited to one thread as in the node.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np


def register(sub) -> None:
    p = sub.add_parser("track", help="camera-thread time per frame (front end, tracking) with registrations running",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--sequence", required=True,
                   help="sequence folder with images/ (and images_night/) and cameras.csv (egoreg synth)")
    p.add_argument("--map", dest="map_path", required=True, help="map folder")
    p.add_argument("--method", default="sift", help="registration method (default: sift)")
    p.add_argument("--condition", default="day", choices=("day", "night"), help="images/ or images_night/")
    p.add_argument("--config", default=None, help="parameters YAML (e.g. config/localizer_realtime.yaml)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate to play at (default: 30)")
    p.add_argument("--frames", type=int, default=0, help="only the first N frames (default: all)")
    p.add_argument("--compare", action="store_true", help="also run without registrations (front end alone)")
    p.add_argument("--json", dest="json_out", default=None, help="also write the figures to this JSON file")
    p.set_defaults(func=run)


def _ms(values) -> dict:
    a = np.asarray(values, float) * 1000.0
    if a.size == 0:
        return {"median": None, "p95": None, "mean": None, "max": None}
    return {"median": round(float(np.median(a)), 2), "p95": round(float(np.percentile(a, 95)), 2),
            "mean": round(float(a.mean()), 2), "max": round(float(a.max()), 1)}


def play(localizer, config, frames, cameras, fps: float, register: bool = True) -> dict:
    """Play ``frames`` [(name, gray)] at ``fps`` through a continuous localizer on this thread,
    registrations in a worker thread; per-frame timings and counts."""
    from ..continuous import ContinuousLocalizer
    from ..ros.worker import Frame, RegistrationWorker
    cl = ContinuousLocalizer(localizer, config)
    worker = RegistrationWorker(lambda f: cl.apply(cl.register(f.job)), lambda o: None).start() if register else None
    callback, frontend, tracking, lag = [], [], [], []
    t0 = time.monotonic()
    try:
        for i, (name, gray) in enumerate(frames):
            due = t0 + i / fps
            now = time.monotonic()
            if now < due:
                time.sleep(due - now)
            lag.append(max(0.0, time.monotonic() - due))
            a = time.perf_counter()
            out = cl.on_frame(gray, i / fps, cameras[name], name=name)
            dt = time.perf_counter() - a
            callback.append(dt)
            frontend.append(dt - out.track_time_s)
            if out.has_pose:
                tracking.append(out.track_time_s)
            if worker is not None and out.job is not None:
                worker.offer(Frame(i, gray, cameras[name], window=out.job.window, name=name, job=out.job))
    finally:
        if worker is not None:
            worker.stop()
    posed = sum(cl.counts[s] for s in ("registered", "tracked"))
    return {"frames": len(frames), "poses": posed, "registrations": worker.stats.attempted if worker else 0,
            "callback_ms": _ms(callback), "front_end_ms": _ms(frontend), "tracking_ms": _ms(tracking),
            "lag_ms": _ms(lag), "frames_over_interval": int(np.sum(np.asarray(callback) > 1.0 / fps))}


def run(args) -> int:
    import cv2

    from . import machine_description
    from ..blas_threads import limit_blas_threads
    from ..config import LocalizerConfig
    from ..io.cameras import read_cameras_csv
    from ..io.images import list_images
    from ..ros.node import default_localizer_factory
    from ..cli import CliError

    seq = Path(args.sequence)
    folder = seq / ("images" if args.condition == "day" else "images_night")
    if not folder.is_dir() or not (seq / "cameras.csv").is_file():
        raise CliError(f"--sequence {seq}: expected {folder.name}/ and cameras.csv in it")
    base = LocalizerConfig.from_yaml(args.config) if args.config else LocalizerConfig()
    try:
        cfg = LocalizerConfig(**{**base.to_dict(), "map_path": args.map_path, "method": args.method,
                                 "track": True}).validate()
    except ValueError as exc:
        raise CliError(str(exc)) from None
    limit_blas_threads(1)
    cameras = read_cameras_csv(seq / "cameras.csv")
    names = [n for n in list_images(folder) if n in cameras]
    if args.frames:
        names = names[:args.frames]
    frames = [(n, cv2.imread(str(folder / n), cv2.IMREAD_GRAYSCALE)) for n in names]
    frames = [(n, g) for n, g in frames if g is not None]
    if not frames:
        raise CliError(f"no readable image of cameras.csv in {folder}")
    localizer = default_localizer_factory(cfg)
    out = {"sequence": str(seq), "condition": args.condition, "method": args.method, "fps": args.fps,
           "machine": machine_description(), "load_average_before": round(os.getloadavg()[0], 2),
           "with_registrations": play(localizer, cfg, frames, cameras, args.fps, register=True)}
    if args.compare:
        out["front_end_alone"] = play(localizer, cfg, frames, cameras, args.fps, register=False)
    text = json.dumps(out, indent=2)
    print(text)
    if args.json_out:
        from ..io.files import atomic_write_text
        atomic_write_text(args.json_out, text + "\n")
    return 0

"""``egoreg bench xfeat-triangulation``: ``map.triangulation.triangulate_features`` on a real scene.

The map images (every second image) keep their ground-truth cameras as the "reconstruction
with known poses"; their XFeat keypoints are matched between neighbouring map images (each
with its ``--neighbours`` nearest by camera centre, optical axes within 60 deg) and
triangulated with the poses fixed. Reported: keypoints that got a 3D point, track lengths,
reprojection error, time. Then, as a check that the points are usable, every query (the
other images, day and night) is matched against its 3 nearest map images (by retrieval
ground truth: camera centres) and registered by PnP (pycolmap LO-RANSAC + refinement,
12 px, >= 12 inliers): registered count and median position / rotation error against the
ground truth.

    egoreg bench xfeat-triangulation \
        --scene /work/shared/data/registration/castle-P30 --method xfeat_lg --threads 2
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np


from ..io.cameras import read_cameras_csv
from ..geometry import rotation_angle_deg, quat_to_rotmat
from ..features import get_extractor
from ..io.images import read_gray
from ..map.triangulation import triangulate_features
from ..matchers import DbImage, QueryFrame, get_matcher


def nearest(cams, name, candidates, k, max_angle=60.0):
    c = cams[name]
    cand = [(np.linalg.norm(c.center - cams[m].center), m) for m in candidates
            if m != name and np.degrees(np.arccos(np.clip(c.R[2] @ cams[m].R[2], -1, 1))) < max_angle]
    return [m for _, m in sorted(cand)[:k]]


def reconstruction_from_cameras(cams, names):
    import pycolmap
    rec = pycolmap.Reconstruction()
    for i, n in enumerate(names, start=1):
        cam = cams[n].to_pycolmap()
        cam.camera_id = i
        rec.add_camera_with_trivial_rig(cam)
        image = pycolmap.Image(name=n, keypoints=np.zeros((0, 2)), camera_id=i, image_id=i)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(cams[n].R), cams[n].tvec))
    return rec


def add_arguments(ap) -> None:
    ap.add_argument("--scene", type=Path, required=True)
    ap.add_argument("--method", default="xfeat_lg", choices=["xfeat", "xfeat_lg"])
    ap.add_argument("--neighbours", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--size", type=int, default=640)
    ap.add_argument("--min-track-length", type=int, default=2)


def register(sub) -> None:
    p = sub.add_parser("xfeat-triangulation", help=__doc__.split("\n")[0].split(": ", 1)[-1],
                       description=__doc__.split("\n\n")[0])
    add_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import pycolmap
    cams = read_cameras_csv(args.scene / "cameras.csv")
    names = sorted(cams)
    map_names, queries = names[0::2], names[1::2]
    ex = get_extractor("xfeat", max_image_size=args.size, num_threads=args.threads)
    mconf = {"num_threads": args.threads} if args.method == "xfeat_lg" else {}
    matcher = get_matcher(args.method, **mconf)
    feats = {n: ex.extract(read_gray(args.scene / "images" / n)) for n in map_names}
    t0 = time.perf_counter()
    pairs = {tuple(sorted((a, b))) for a in map_names for b in nearest(cams, a, map_names, args.neighbours)}
    matches = {(a, b): matcher.match(QueryFrame(None, feats[a]), DbImage(b, feats[b], np.zeros(0)))
               for a, b in sorted(pairs)}
    t_match = time.perf_counter() - t0
    rec = reconstruction_from_cameras(cams, map_names)
    t0 = time.perf_counter()
    tri = triangulate_features(rec, feats, matches, min_track_length=args.min_track_length)
    t_tri = time.perf_counter() - t0
    n_kp = sum(len(f) for f in feats.values())
    print(f"{args.scene.name}: {len(map_names)} map images, {len(pairs)} pairs, "
          f"{sum(len(m) for m in matches.values())} matches ({args.method}, {t_match:.1f} s), "
          f"{tri.verified_matches} pass the epipolar check")
    print(f"triangulation {t_tri:.2f} s: {len(tri.xyz)} points, {tri.num_observations} of {n_kp} keypoints "
          f"({tri.num_observations / n_kp:.1%}) have a 3D point; track length mean "
          f"{tri.track_lengths.mean():.2f}, >= 3: {np.mean(tri.track_lengths >= 3):.1%}; reprojection "
          f"error median {np.median(tri.reprojection_error):.2f} px")

    print("| condition | registered | median pos err m | median rot err deg | within 0.5 m, 5 deg |")
    print("|---|---|---|---|---|")
    for cond, folder in (("day", "images"), ("night", "images_night")):
        pos, rot, ok = [], [], 0
        for q in queries:
            fq = ex.extract(read_gray(args.scene / folder / q))
            p2, p3 = [], []
            for m in nearest(cams, q, map_names, 3):
                ids = tri.point3D_ids[m]
                mm = matcher.match(QueryFrame(None, fq), DbImage(m, feats[m], ids))
                mm = mm[ids[mm[:, 1]] >= 0]
                p2.append(fq.keypoints[mm[:, 0]])
                p3.append(tri.xyz[ids[mm[:, 1]]])
            p2, p3 = np.concatenate(p2).astype(np.float64), np.concatenate(p3)
            if len(p2) < 12:
                continue
            est = pycolmap.AbsolutePoseEstimationOptions()
            est.ransac.max_error = 12.0
            r = pycolmap.estimate_and_refine_absolute_pose(p2 + 0.5, p3, cams[q].to_pycolmap(), est)
            if r is None or r["num_inliers"] < 12:
                continue
            ok += 1
            R = np.asarray(r["cam_from_world"].rotation.matrix())
            C = -R.T @ np.asarray(r["cam_from_world"].translation)
            pos.append(np.linalg.norm(C - cams[q].center))
            rot.append(rotation_angle_deg(R, quat_to_rotmat(cams[q].qvec)))
        within = sum(1 for p, a in zip(pos, rot) if p < 0.5 and a < 5)
        print(f"| {cond} | {ok}/{len(queries)} | {np.median(pos) if pos else float('nan'):.3f} | "
              f"{np.median(rot) if rot else float('nan'):.2f} | {within}/{len(queries)} |")
    return 0


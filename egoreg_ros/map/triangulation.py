"""3D points for a second feature set (XFeat) of a map, triangulated with the SfM poses held fixed.

The SfM runs on SIFT; XFeat keypoints of the map images get their 3D points afterwards from
pairwise XFeat matches between map images, using the reconstructed cameras and poses as they
are (nothing is re-estimated). pycolmap does the geometry in memory: the map images are copied
into a new reconstruction with the XFeat keypoints as their points2D, the verified matches go
into a ``pycolmap.CorrespondenceGraph``, and ``pycolmap.IncrementalTriangulator`` creates,
continues, completes and merges tracks (multi-view LO-RANSAC triangulation) before
``ObservationManager.filter_all_points3D`` drops points with a large reprojection error or a
small triangulation angle. A bundle adjustment of the points alone (poses fixed) changed the
synthetic test scene's errors by under 1 %, so there is none.

Matches are first checked against the known epipolar geometry of each pair (Sampson
distance from the essential matrix of the two poses, in pixels), which removes most outliers
before they can seed a track. Keypoints use the OpenCV pixel convention (Features); pycolmap
puts the first pixel centre at (0.5, 0.5), so 0.5 is added on the way in.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from ..features.base import Features
from ..geometry import COLMAP_PIXEL_OFFSET, skew


@dataclass
class TriangulatedPoints:
    """The triangulated points of one feature set.

    point3D_ids:        image name -> (N,) int64 per keypoint of that image's Features: the row
                        of ``xyz`` it observes, -1 where the keypoint has no 3D point
    xyz:                (P, 3) float64, world coordinates (the reconstruction's frame)
    track_lengths:      (P,) int64, number of images observing each point
    reprojection_error: (P,) float64, mean reprojection error of each point (pixels)
    verified_matches:   number of pairwise matches that passed the epipolar check
    """
    point3D_ids: dict[str, np.ndarray]
    xyz: np.ndarray
    track_lengths: np.ndarray
    reprojection_error: np.ndarray
    verified_matches: int

    @property
    def num_observations(self) -> int:
        """Keypoints (over all images) that got a 3D point."""
        return int(sum(int(np.count_nonzero(v >= 0)) for v in self.point3D_ids.values()))


def epipolar_errors_px(reconstruction, image_id1: int, image_id2: int,
                       kp1: np.ndarray, kp2: np.ndarray) -> np.ndarray:
    """Sampson distances (pixels) of correspondences kp1[i] <-> kp2[i] (COLMAP pixels) under
    the known poses; NaN when the two cameras share their centre (no epipolar geometry)."""
    im1, im2 = reconstruction.image(image_id1), reconstruction.image(image_id2)
    cam1, cam2 = reconstruction.camera(im1.camera_id), reconstruction.camera(im2.camera_id)
    rel = im2.cam_from_world() * im1.cam_from_world().inverse()
    t = np.asarray(rel.translation, np.float64)
    if np.linalg.norm(t) < 1e-12:
        return np.full(len(kp1), np.nan)
    E = skew(t / np.linalg.norm(t)) @ np.asarray(rel.rotation.matrix(), np.float64)
    x1 = np.c_[cam1.cam_from_img(np.asarray(kp1, np.float64)), np.ones(len(kp1))]
    x2 = np.c_[cam2.cam_from_img(np.asarray(kp2, np.float64)), np.ones(len(kp2))]
    Ex1 = x1 @ E.T
    Etx2 = x2 @ E
    num = np.sum(x2 * Ex1, axis=1) ** 2
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    f = np.sqrt(cam1.mean_focal_length() * cam2.mean_focal_length())
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.sqrt(num / den) * f


def triangulate_features(reconstruction, features: dict[str, Features],
                         matches: dict[tuple[str, str], np.ndarray], *,
                         max_epipolar_error_px: float = 4.0, max_reproj_error_px: float = 4.0,
                         min_tri_angle_deg: float = 1.5, min_track_length: int = 2, seed: int = 0,
                         ) -> TriangulatedPoints:
    """Triangulate the keypoints of ``features`` into ``reconstruction``'s frame, poses fixed.

    reconstruction: pycolmap.Reconstruction with registered map images (cameras and poses;
                    its own points are ignored and it is not modified)
    features:       image name -> Features (e.g. XFeat) of that map image
    matches:        (name_a, name_b) -> (M, 2) int64 keypoint index pairs into features[name_a]
                    and features[name_b] (either order; duplicates are merged)
    min_track_length: 2 keeps two-view points (checked against the poses, so usable for
                    2D-3D matching); 3 keeps only points seen in three or more images
    Images of ``features`` that the reconstruction does not hold, or holds without a pose,
    get all -1.
    seed:           COLMAP's random generator is seeded with it first (the triangulator's
                    RANSAC draws from it); with the pairs in sorted order this makes the points
                    a function of the inputs: two builds of the same photos gave different XFeat
                    points before (and a night registration 0.1 vs 2.4 m off)
    """
    import pycolmap

    pycolmap.set_random_seed(int(seed))

    rec = pycolmap.Reconstruction(reconstruction)
    rec.delete_all_points2D_and_points3D()
    ids: dict[str, int] = {}
    for image in rec.images.values():
        if image.name in features and image.has_pose:
            ids[image.name] = image.image_id
    graph = pycolmap.CorrespondenceGraph()
    for image_id, image in rec.images.items():
        kp = (np.asarray(features[image.name].keypoints, np.float64) + COLMAP_PIXEL_OFFSET
              if image.name in ids else np.zeros((0, 2)))
        image.points2D = pycolmap.Point2DList([pycolmap.Point2D(xy) for xy in kp])
        graph.add_image(image_id, len(kp))

    pair_matches: dict[tuple[str, str], list[np.ndarray]] = {}
    for (a, b), m in matches.items():
        m = np.asarray(m, np.int64).reshape(-1, 2)
        if a not in ids or b not in ids or a == b or len(m) == 0:
            continue
        if a > b:
            a, b, m = b, a, m[:, ::-1]
        pair_matches.setdefault((a, b), []).append(m)
    verified = 0
    for (a, b), ms in sorted(pair_matches.items()):   # sorted: the graph, and so the tracks, do
        # not depend on the order the matches arrived in (the build's executor returns them unordered)
        m = np.unique(np.concatenate(ms), axis=0)
        fa, fb = features[a], features[b]
        if m.min() < 0 or m[:, 0].max() >= len(fa) or m[:, 1].max() >= len(fb):
            raise ValueError(f"matches {a} <-> {b} index keypoints that do not exist")
        kpa = np.asarray(fa.keypoints, np.float64)[m[:, 0]] + COLMAP_PIXEL_OFFSET
        kpb = np.asarray(fb.keypoints, np.float64)[m[:, 1]] + COLMAP_PIXEL_OFFSET
        err = epipolar_errors_px(rec, ids[a], ids[b], kpa, kpb)
        m = m[err < max_epipolar_error_px]
        if len(m) == 0:
            continue
        verified += len(m)
        graph.add_two_view_geometry(ids[a], ids[b], pycolmap.TwoViewGeometry(
            config=pycolmap.TwoViewGeometryConfiguration.CALIBRATED, inlier_matches=m.astype(np.uint32)))
    graph.finalize()

    observations = pycolmap.ObservationManager(rec, graph)
    triangulator = pycolmap.IncrementalTriangulator(graph, rec, observations)
    opts = pycolmap.IncrementalTriangulatorOptions(
        ignore_two_view_tracks=min_track_length <= 2, min_angle=min_tri_angle_deg,
        complete_max_reproj_error=max_reproj_error_px, merge_max_reproj_error=max_reproj_error_px)
    for image_id in sorted(ids.values()):
        triangulator.triangulate_image(opts, image_id)
    triangulator.complete_all_tracks(opts)
    triangulator.merge_all_tracks(opts)
    observations.filter_all_points3D(max_reproj_error_px, min_tri_angle_deg)
    if min_track_length > 2:
        observations.filter_points3D_with_short_tracks(min_track_length)

    names = {v: k for k, v in ids.items()}
    out = {name: np.full(len(f), -1, np.int64) for name, f in features.items()}
    xyz, lengths, errors = [], [], []
    for row, (_, point) in enumerate(sorted(rec.points3D.items())):
        xyz.append(point.xyz)
        lengths.append(point.track.length())
        errors.append(point.error)
        for el in point.track.elements:
            out[names[el.image_id]][el.point2D_idx] = row
    return TriangulatedPoints(out, np.asarray(xyz, np.float64).reshape(-1, 3),
                              np.asarray(lengths, np.int64), np.asarray(errors, np.float64), verified)


def covisible_pairs(reconstruction, min_shared: int = 15, per_image: int = 0) -> list[tuple[str, str, int]]:
    """Map-image pairs that share at least ``min_shared`` 3D points of the SfM (e.g. SIFT),
    most shared first: the pairs worth matching with a second feature set.

    ``per_image`` > 0: only the union of each image's ``per_image`` most covisible partners (ties
    by name), so the pairs grow linearly with the map (1,000 photos of one site: 117,752 pairs
    sharing 15 points, 118 per image, against 35 per image at 300 photos)."""
    counts: Counter = Counter()
    for point in reconstruction.points3D.values():
        images = sorted({el.image_id for el in point.track.elements})
        counts.update(combinations(images, 2))
    name = {i: im.name for i, im in reconstruction.images.items()}
    pairs = sorted(((name[a], name[b], n) for (a, b), n in counts.items() if n >= min_shared),
                   key=lambda p: (-p[2], p[0], p[1]))
    if per_image <= 0:
        return pairs
    taken: Counter = Counter()
    keep = set()
    for k, (a, b, _) in enumerate(pairs):          # most shared first: each image's best partners
        if taken[a] < per_image or taken[b] < per_image:
            keep.add(k)
        taken[a] += 1
        taken[b] += 1
    return [pr for k, pr in enumerate(pairs) if k in keep]

"""The synthetic data set (egoreg_ros.synth) against independent computations: projection of
known 3D points, ray-plane intersections sampled by hand, plane homographies between two
views, GT-derived motion, OpenCV SIFT with the GT epipolar geometry."""
from __future__ import annotations

import csv
import hashlib
import json
import math

import cv2
import numpy as np
import pytest

from egoreg_ros.geometry import CameraPose, rotation_angle_deg, rotmat_to_quat
from egoreg_ros.io.cameras import read_cameras_csv
from egoreg_ros.cli import main as cli_main
from egoreg_ros.synth import generate, params as P
from egoreg_ros.synth.render import Renderer, develop
from egoreg_ros.synth.scene import (Light, Plane, Scene, bake_daylight, bake_lightmap, lightmap_points,
                                   mip_pyramid)
from egoreg_ros.synth.textures import Texture
from egoreg_ros.synth.trajectory import look_rotation, yaw_pitch_towards

TINY = dict(photos=3, frames=8, sequences=1, width=160, height=120, texture_scale=0.25,
            photo_sizes=((256, 192),))


# ---------------------------------------------------------------- helpers
def camera_looking_at(C, target, width=640, height=480, f=500.0, roll_deg=0.0, name="cam"):
    yaw, pitch = yaw_pitch_towards(np.asarray(C, float), np.asarray(target, float))
    R = look_rotation(yaw, pitch, math.radians(roll_deg))
    return CameraPose(name, width, height, f, f, (width - 1) / 2, (height - 1) / 2,
                      rotmat_to_quat(R), -R @ np.asarray(C, float))


def one_plane_scene(bgra, origin, u, v, width_m, height_m):
    """A scene of a single plane with the given texture, lit by the day look only."""
    h, w = bgra.shape[:2]
    pl = Plane("test", "facade", np.asarray(origin, float), np.asarray(u, float), np.asarray(v, float),
               float(width_m), float(height_m), Texture(bgra, w / width_m, h / height_m, []))
    pl.mips = mip_pyramid(bgra)
    pl.lightmap, pl.lightmap_ppm = bake_lightmap(pl, [], np.zeros(3))
    pl.day_lightmap = np.ones_like(pl.lightmap)
    return Renderer(Scene([pl], [], []), P.DAY, P.NIGHT), pl


def smooth_random_texture(rng, h, w):
    g = rng.uniform(30, 225, (h // 8 + 2, w // 8 + 2, 3)).astype(np.float32)
    rgb = cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
    rgb += rng.normal(0, 6, rgb.shape).astype(np.float32)
    rgb = cv2.GaussianBlur(rgb, (0, 0), 1.0)
    return np.dstack([np.clip(rgb, 0, 255).astype(np.uint8), np.zeros((h, w), np.uint8)])


def ray_plane(cam, px, origin, u, v):
    """Independent ray casting: pixel (N,2) -> plane coordinates (a, b) in metres, depth."""
    n = np.cross(u, v)
    d = (np.linalg.inv(cam.K) @ np.column_stack([px, np.ones(len(px))]).T).T @ cam.R   # world dirs
    C = cam.center
    s = ((origin - C) @ n) / (d @ n)
    X = C + s[:, None] * d
    return (X - origin) @ u, (X - origin) @ v, s


def fundamental(c1: CameraPose, c2: CameraPose) -> np.ndarray:
    R = c2.R @ c1.R.T
    t = c2.tvec - R @ c1.tvec
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(c2.K).T @ tx @ R @ np.linalg.inv(c1.K)


def epipolar_distance(F, x1, x2):
    h1 = np.column_stack([x1, np.ones(len(x1))])
    h2 = np.column_stack([x2, np.ones(len(x2))])
    l2 = h1 @ F.T
    l1 = h2 @ F
    d2 = np.abs(np.sum(l2 * h2, 1)) / np.hypot(l2[:, 0], l2[:, 1])
    d1 = np.abs(np.sum(l1 * h1, 1)) / np.hypot(l1[:, 0], l1[:, 1])
    return np.maximum(d1, d2)


def sift_matches(img1, img2, ratio=0.8):
    sift = cv2.SIFT_create()
    k1, d1 = sift.detectAndCompute(img1, None)
    k2, d2 = sift.detectAndCompute(img2, None)
    if d1 is None or d2 is None or len(k1) < 2 or len(k2) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [m for m, n in (p for p in knn if len(p) == 2) if m.distance < ratio * n.distance]
    return (np.array([k1[m.queryIdx].pt for m in good]).reshape(-1, 2),
            np.array([k2[m.trainIdx].pt for m in good]).reshape(-1, 2))


def read_labels(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def tree_digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


# ---------------------------------------------------------------- renderer geometry
def test_marker_on_facade_appears_where_the_camera_projects_it():
    """A white square painted at a known spot of a facade: the centroid of its rendered
    pixels is CameraPose.project of its 3D centre."""
    ppm, W_m, H_m = 64, 10.0, 8.0
    bgra = np.full((int(H_m * ppm), int(W_m * ppm), 4), 20, np.uint8)
    bgra[..., 3] = 0
    a_c, b_c, half = 6.0, 3.0, 10 / ppm             # marker centre (m along u, v), half side: 10 texels
    c0, c1 = round((a_c - half) * ppm), round((a_c + half) * ppm)
    r0, r1 = round((H_m - b_c - half) * ppm), round((H_m - b_c + half) * ppm)
    bgra[r0:r1, c0:c1, :3] = 250
    origin, u, v = np.array([-5.0, 10.0, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    ren, _ = one_plane_scene(bgra, origin, u, v, W_m, H_m)
    cam = camera_looking_at([2.0, -3.0, 1.6], [0.5, 10.0, 3.0], roll_deg=6.0)
    r = ren.render(cam)
    img = r.day.mean(axis=2)
    lo, hi = (20 / 255) ** 2.2, (250 / 255) ** 2.2
    w = np.clip((img - lo) / (hi - lo), 0, 1) * (r.plane_index == 0)      # not the sky
    ys, xs = np.mgrid[:img.shape[0], :img.shape[1]]
    centroid = np.array([(w * xs).sum(), (w * ys).sum()]) / w.sum()
    uv, z = cam.project((origin + a_c * u + b_c * v)[None])
    assert z[0] > 0
    assert np.linalg.norm(centroid - uv[0]) < 0.3


def test_ground_plane_behind_the_camera_leaves_no_ghost():
    """The ground extends behind the camera: a marker in front is drawn at its projection,
    one behind the camera appears nowhere (a whole-plane perspective warp would mirror it in)."""
    ppm, S = 16, 40.0
    bgra = np.full((int(S * ppm), int(S * ppm), 4), 30, np.uint8)
    bgra[..., 3] = 0
    origin, u, v = np.array([-20.0, -20.0, 0.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    for x, y in ((2.0, 5.0), (0.0, -5.0)):        # 0.5 m squares, aligned to texels
        a, b = x + 20.0, y + 20.0
        bgra[round((S - b - 0.25) * ppm):round((S - b + 0.25) * ppm),
             round((a - 0.25) * ppm):round((a + 0.25) * ppm), :3] = 255
    ren, _ = one_plane_scene(bgra, origin, u, v, S, S)
    cam = camera_looking_at([0.0, 0.0, 1.6], [2.0, 5.0, 0.0], f=400.0)
    r = ren.render(cam)
    bright = (r.day.mean(axis=2) > 0.5) & (r.plane_index == 0)
    uv, z = cam.project(np.array([[2.0, 5.0, 0.0], [0.0, -5.0, 0.0]]))
    assert z[0] > 0 and z[1] < 0
    ys, xs = np.nonzero(bright)
    assert len(xs) > 50
    assert np.max(np.hypot(xs - uv[0, 0], ys - uv[0, 1])) < 25      # only the marker in front
    assert np.linalg.norm([xs.mean() - uv[0, 0], ys.mean() - uv[0, 1]]) < 0.5
    # the sky/far ground fills the rays above the horizon, the plane those below
    assert (r.plane_index[: 20] == -1).all() and (r.plane_index[-20:] == 0).all()


def test_rendered_pixels_equal_texture_at_independent_ray_plane_intersection():
    """Close-up (texture magnified, mip level 0): every rendered pixel equals the bilinear
    sample of the texture at the ray-plane intersection computed here in float64."""
    rng = np.random.default_rng(3)
    ppm, W_m, H_m = 64, 8.0, 6.0
    bgra = smooth_random_texture(rng, int(H_m * ppm), int(W_m * ppm))
    origin, u = np.array([-4.0, 10.0, 0.0]), np.array([math.cos(0.3), math.sin(0.3), 0.0])
    v = np.array([0.0, 0.0, 1.0])
    ren, _ = one_plane_scene(bgra, origin, u, v, W_m, H_m)
    cam = camera_looking_at(origin + 4.0 * u + np.array([0.5, -3.5, 3.0]), origin + 4.0 * u + [0, 0, 3.0],
                            f=800.0, roll_deg=-4.0)
    r = ren.render(cam)
    ix, iy = rng.integers(0, cam.width, 3000), rng.integers(0, cam.height, 3000)   # pixel centres
    a, b, depth = ray_plane(cam, np.column_stack([ix, iy]).astype(float), origin, u, v)
    inside = (a > 0.05) & (a < W_m - 0.05) & (b > 0.05) & (b < H_m - 0.05)
    assert inside.mean() > 0.9
    # texel j covers [j, j+1) / ppm: centre of texel (0, 0) is at a = 0.5 / ppm, b = H - 0.5 / ppm
    col, row = a * ppm - 0.5, (H_m - b) * ppm - 0.5
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    fc, fr = (col - c0)[:, None], (row - r0)[:, None]
    t = bgra[..., :3].astype(float)
    c0, r0 = np.clip(c0, 0, t.shape[1] - 2), np.clip(r0, 0, t.shape[0] - 2)
    expected = (t[r0, c0] * (1 - fc) * (1 - fr) + t[r0, c0 + 1] * fc * (1 - fr)
                + t[r0 + 1, c0] * (1 - fc) * fr + t[r0 + 1, c0 + 1] * fc * fr)
    got = 255 * np.clip(r.day[iy, ix], 0, 1) ** (1 / 2.2)
    err = np.abs(got - expected)[inside]
    assert np.percentile(err, 99) < 1.5
    # and the z-buffer depth is the camera depth of the intersection
    assert np.allclose(r.depth[iy, ix][inside], depth[inside], rtol=1e-4)


def test_two_views_agree_through_the_plane_homography():
    """Render a facade from two GT poses; warping view 1 into view 2 with the homography of
    the plane (from the poses, computed here) reproduces view 2; a 0.5 deg pose error does not."""
    rng = np.random.default_rng(5)
    ppm, W_m, H_m = 48, 12.0, 9.0
    bgra = smooth_random_texture(rng, int(H_m * ppm), int(W_m * ppm))
    origin, u, v = np.array([-6.0, 10.0, 0.0]), np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    ren, _ = one_plane_scene(bgra, origin, u, v, W_m, H_m)
    c1 = camera_looking_at([-3.0, -2.0, 1.7], [0.0, 10.0, 4.0])
    c2 = camera_looking_at([4.0, 1.0, 2.2], [-1.0, 10.0, 4.5], f=560.0, roll_deg=3.0)

    def G(cam):      # plane coordinates (a, b, 1) -> pixels
        return cam.K @ np.column_stack([cam.R @ u, cam.R @ v, cam.R @ origin + cam.tvec])

    r1, r2 = ren.render(c1), ren.render(c2)
    H21 = G(c1) @ np.linalg.inv(G(c2))            # view-2 pixels -> view-1 pixels

    def warp_error(H):
        warped = cv2.warpPerspective(r1.day, H, (c2.width, c2.height),
                                     flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderValue=(-1, -1, -1))
        ok = (r2.plane_index == 0) & (warped[..., 0] >= 0)
        ok = cv2.erode(ok.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        return np.abs(warped[ok] - r2.day[ok]).mean() / r2.day[ok].mean(), ok.mean()

    err, overlap = warp_error(H21)
    assert overlap > 0.3
    assert err < 0.03
    R_bad = c2.R @ cv2.Rodrigues(np.array([0.0, math.radians(0.5), 0.0]))[0]
    c2_bad = c2.with_pose(rotmat_to_quat(R_bad), -R_bad @ c2.center)
    err_bad, _ = warp_error(G(c1) @ np.linalg.inv(G(c2_bad)))
    assert err_bad > 3 * err


def test_motion_blur_equals_the_average_of_exact_sub_frame_renders():
    """render_blurred (one padded render re-projected through each sub-pose) against the
    average of exact renders at the sub-poses: a fast yaw with 2 cm of translation in front
    of a facade with a pillar (depth edges), 8 sub-frames over about 25 px of motion."""
    rng = np.random.default_rng(8)
    planes = []
    for origin, u, w, h in (([-8.0, 10.0, 0.0], [1.0, 0, 0], 16.0, 10.0),      # facade
                            ([-0.5, 4.0, 0.0], [1.0, 0, 0], 1.0, 6.0)):       # pillar in front
        bgra = smooth_random_texture(rng, int(h * 48), int(w * 48))
        _, pl = one_plane_scene(bgra, origin, u, [0, 0, 1.0], w, h)
        planes.append(pl)
    ren = Renderer(Scene(planes, [], []), P.DAY, P.NIGHT)
    C0 = np.array([0.3, -4.0, 1.7])
    subs = []
    for k in range(8):
        s_ = (k + 0.5) / 8 - 0.5
        subs.append(camera_looking_at(C0 + [0.02 * s_, 0.0, 0.005 * s_], [0.0 + 6.0 * s_, 10.0, 3.5],
                                      width=320, height=240, f=250.0))
    mid = camera_looking_at(C0, [0.0, 10.0, 3.5], width=320, height=240, f=250.0)
    exact = np.mean([ren.render(c).day for c in subs], axis=0)
    fast = ren.render_blurred(mid, subs, pad_px=20).day
    motion = np.linalg.norm(subs[0].project(np.array([[0.0, 10.0, 3.5]]))[0] - subs[-1].project(np.array([[0.0, 10.0, 3.5]]))[0])
    assert motion > 20
    err = np.abs(fast - exact).mean() / exact.mean()
    sharp = ren.render(mid).day
    assert err < 0.02                                  # resampling a rendered image: ~1 %
    assert np.abs(sharp - exact).mean() / exact.mean() > 10 * err         # the blur is there


def test_cast_shadows_in_the_day_and_night_light_maps():
    """A 2 x 2 x 6 m box on the ground: the ground light map is ambient only where the
    sun ray meets the box (worked out here from the sun direction), sun + ambient elsewhere;
    a spot light behind the box leaves its shadow on the ground, not light through it."""
    tex = Texture(np.zeros((16, 16, 4), np.uint8), 1.0, 1.0, [])
    box = [Plane(f"box{i}", "facade", np.array([*a, 0.0]), np.array([*(np.subtract(b, a) / 2.0), 0.0]),
                 np.array([0, 0, 1.0]), 2.0, 6.0, tex)
           for i, (a, b) in enumerate([((-1, -1), (1, -1)), ((1, -1), (1, 1)), ((1, 1), (-1, 1)), ((-1, 1), (-1, -1))])]
    ground = Plane("ground", "ground", np.array([-20.0, -20.0, 0]), np.array([1.0, 0, 0]),
                   np.array([0, 1.0, 0]), 40.0, 40.0, tex)
    day = P.DAY
    sun = np.asarray(day.sun_towards) / np.linalg.norm(day.sun_towards)
    E = bake_daylight(ground, day, box)
    pts, shape, (pu, pv) = lightmap_points(ground)
    ambient = np.asarray(day.sky_ambient_bgr) * day.ground_ambient_factor
    lit = ambient + np.asarray(day.sun_bgr) * sun[2]

    def at(xy):        # light-map value at the texel whose centre is nearest to a ground point
        col = int((xy[0] + 20.0) * pu)
        row = int((40.0 - (xy[1] + 20.0)) * pv)
        return E[row, col]

    away = -sun[:2] / sun[2]          # ground offset per metre of height, away from the sun
    assert np.allclose(at(away * 3.0), ambient, atol=1e-4)           # shadow of the box's middle
    assert np.allclose(at(away * 9.0), lit, atol=1e-4)               # beyond the tip of the shadow
    assert np.allclose(at(-away * 3.0), lit, atol=1e-4)              # on the sunny side
    assert np.allclose(at(away * 3.0 + np.array([away[1], -away[0]]) * 2.0), lit, atol=1e-4)
    # a floodlight 4 m from the box, 3 m up: its light does not pass through the box
    axis = np.array([8.0, 0.0, -3.0]) / np.linalg.norm([8.0, 0.0, -3.0])
    lamp = Light("lamp", np.array([-5.0, 0.0, 3.0]), axis, 50.0, 80.0, np.full(3, 10.0))
    night, _ = bake_lightmap(ground, [lamp], np.zeros(3), box)
    free, _ = bake_lightmap(ground, [lamp], np.zeros(3), [])
    behind, front = np.array([3.0, 0.0]), np.array([-3.0, 0.0])     # the box shades x in ~(1, 4.6)
    col = lambda xy: (int((40.0 - (xy[1] + 20.0)) * pv), int((xy[0] + 20.0) * pu))
    assert free[col(behind)].max() > 0.01 and night[col(behind)].max() == 0.0
    assert np.allclose(night[col(front)], free[col(front)]) and night[col(front)].max() > 0.01


def test_night_sensor_is_darker_and_noisier_than_day():
    """develop() on the same radiance twice: the frame-to-frame noise relative to the signal
    is far larger at night (fewer electrons, read noise) than by day."""
    radiance = np.full((120, 160, 3), 0.2, np.float32)
    night_radiance = radiance * 0.05                 # the same surface under floodlight spill
    day = [develop(radiance, P.DAY, P.DAY.exposure, np.random.default_rng(i)).astype(float) for i in (1, 2)]
    night = [develop(night_radiance, P.NIGHT, P.NIGHT.exposure, np.random.default_rng(i)).astype(float)
             for i in (1, 2)]
    rel_day = np.std(day[0] - day[1]) / day[0].mean()
    rel_night = np.std(night[0] - night[1]) / night[0].mean()
    assert night[0].mean() < 0.5 * day[0].mean()
    assert rel_night > 4 * rel_day
    assert not np.array_equal(night[0], night[1])
    assert np.array_equal(develop(radiance, P.NIGHT, 1.0, np.random.default_rng(7)),
                          develop(radiance, P.NIGHT, 1.0, np.random.default_rng(7)))


# ---------------------------------------------------------------- the data set
def test_layout_and_ground_truth_files(synthetic_scene):
    root = synthetic_scene
    info = json.loads((root / "scene.json").read_text())
    assert info["generator"] == "egoreg_ros.synth" and info["seed"] == 0 and info["version"]
    assert "blur_px" in info["unstable_rule"] and len(info["planes"]) >= 7 and info["lights"]
    cams = read_cameras_csv(root / "cameras.csv")
    day = sorted(p.name for p in (root / "images").iterdir())
    night = sorted(p.name for p in (root / "images_night").iterdir())
    assert day == night == sorted(cams) and len(day) == 14
    sizes = set()
    for name, cam in cams.items():
        img = cv2.imread(str(root / "images" / name))
        assert img.shape[:2] == (cam.height, cam.width)
        assert cv2.imread(str(root / "images_night" / name)).shape == img.shape
        sizes.add((cam.width, cam.height))
        assert 0.69 * cam.width <= cam.fx <= 1.31 * cam.width
        assert 1.5 <= cam.center[2] <= 2.5
    assert len(sizes) > 1
    seqs = sorted(p.name for p in (root / "sequences").iterdir())
    assert seqs == ["walk_a", "walk_b"]
    for s in seqs:
        d = root / "sequences" / s
        gt = read_cameras_csv(d / "cameras.csv")
        labels = read_labels(d / "labels.csv")
        assert list(labels[0]) == ["name", "unstable", "angular_speed_deg_s", "blur_px", "landmark_fraction"]
        names = sorted(gt)
        assert names == [f"{i:06d}.png" for i in range(45)] == [r["name"] for r in labels]
        assert names == sorted(p.name for p in (d / "images").iterdir()) == \
            sorted(p.name for p in (d / "images_night").iterdir())
        assert cv2.imread(str(d / "images" / names[0])).shape == (240, 320, 3)
        C = np.array([gt[n].center for n in names])
        step = np.linalg.norm(np.diff(C[:, :2], axis=0), axis=1) * 30.0
        assert abs(np.median(step) - 1.3) < 0.1                  # walking speed, m/s
        assert np.all(np.abs(C[:, 2] - 1.65) < 0.06)             # head height with bob
        assert np.ptp(C[:, 2]) > 0.02                            # the bob is there


def test_photo_cameras_see_the_rendered_scene_consistently(synthetic_scene):
    """SIFT between adjacent day photos (overlapping views): most ratio-test matches obey
    the epipolar geometry of the GT poses."""
    root = synthetic_scene
    cams = read_cameras_csv(root / "cameras.csv")
    names = sorted(cams)
    inliers, ratios = [], []
    for n1, n2 in zip(names[:-1], names[1:]):
        x1, x2 = sift_matches(cv2.imread(str(root / "images" / n1), 0), cv2.imread(str(root / "images" / n2), 0))
        if len(x1) == 0:
            inliers.append(0)
            ratios.append(0.0)
            continue
        ok = epipolar_distance(fundamental(cams[n1], cams[n2]), x1, x2) < 2.0
        inliers.append(int(ok.sum()))
        ratios.append(ok.mean())
    assert np.median(inliers) >= 60
    assert max(inliers) >= 200
    assert np.median(ratios) >= 0.6


def test_labels_follow_the_ground_truth_motion(synthetic_scene):
    """Angular speed agrees with central differences of the GT rotations; unstable frames are
    the fast head turns (scene.json) and never the steady walk; blur_px is at least the
    rotational image motion fx * omega * exposure; blurred frames are measurably blurred."""
    root = synthetic_scene
    info = json.loads((root / "scene.json").read_text())
    exposure = info["options"]["motion"]["exposure_time_s"]
    threshold = info["options"]["motion"]["unstable_blur_px"]
    for seq in info["sequences"]:
        d = root / "sequences" / seq["name"]
        gt = read_cameras_csv(d / "cameras.csv")
        labels = read_labels(d / "labels.csv")
        names = [r["name"] for r in labels]
        speed = np.array([float(r["angular_speed_deg_s"]) for r in labels])
        blur = np.array([float(r["blur_px"]) for r in labels])
        unstable = np.array([int(r["unstable"]) for r in labels])
        # central differences of the GT rotations (1/15 s apart) where the speed varies slowly
        cd = np.array([rotation_angle_deg(gt[names[i - 1]].R, gt[names[i + 1]].R) * 15.0
                       for i in range(1, len(names) - 1)])
        c = speed[1:-1]
        slow = np.abs(speed[2:] - speed[:-2]) < 0.3 * c + 5
        assert slow.sum() > len(c) / 2 and c[slow].max() > 150     # the check covers fast turns too
        assert np.all(np.abs(cd - c)[slow] < 0.1 * c[slow] + 4.0)
        assert np.array_equal(unstable, (blur > threshold).astype(int))
        fx = gt[names[0]].fx
        assert np.all(blur >= 0.95 * fx * np.radians(speed) * exposure)
        t = (np.arange(len(names)) + 0.5) / 30.0
        turns = seq["trajectory"]["turns"]
        assert len(turns) == 1 and turns[0]["peak_yaw_speed_deg_s"] > 150
        in_turn = np.zeros(len(t), bool)
        for tr in turns:
            in_turn |= (t >= tr["start_s"]) & (t <= tr["end_s"])
        assert unstable.sum() >= 5
        assert not np.any(unstable & ~in_turn)                   # steady walk: all stable
        assert speed[~in_turn].max() < 60 and speed[in_turn].max() > 150
        sharp = [cv2.Laplacian(cv2.imread(str(d / "images" / n), 0), cv2.CV_64F).var() for n in names]
        sharp = np.array(sharp)
        assert np.median(sharp[unstable == 1]) < 0.5 * np.median(sharp[unstable == 0])


def test_night_frames_are_darker_and_noisier(synthetic_scene):
    root = synthetic_scene
    d = root / "sequences" / "walk_a"
    day = np.stack([cv2.imread(str(d / "images" / f"{i:06d}.png"), 0) for i in (0, 3, 6)]).astype(float)
    night = np.stack([cv2.imread(str(d / "images_night" / f"{i:06d}.png"), 0) for i in (0, 3, 6)]).astype(float)
    assert night.mean() < 0.6 * day.mean()
    assert np.percentile(night, 10) < 20

    def noise_to_signal(img):       # residual after a 3x3 median, relative to brightness
        res = img - cv2.medianBlur(img.astype(np.uint8), 3)
        return np.median(np.abs(res)) / max(img.mean(), 1.0)

    assert np.mean([noise_to_signal(n) for n in night]) > 2 * np.mean([noise_to_signal(x) for x in day])
    for name in ("photo_0000.jpg", "photo_0007.jpg"):
        a = cv2.imread(str(root / "images" / name), 0).astype(float)
        b = cv2.imread(str(root / "images_night" / name), 0).astype(float)
        assert b.mean() < 0.6 * a.mean()


@pytest.mark.slow
def test_deterministic_for_a_seed_and_different_for_another(tmp_path):
    a = generate(tmp_path / "a", seed=11, preset="small", workers=2, **TINY)
    b = generate(tmp_path / "b", seed=11, preset="small", workers=1, **TINY)     # in-process
    c = generate(tmp_path / "c", seed=12, preset="small", **TINY)
    assert tree_digest(a) == tree_digest(b)
    assert (a / "images" / "photo_0000.jpg").read_bytes() != (c / "images" / "photo_0000.jpg").read_bytes()
    assert (a / "sequences/walk_a/cameras.csv").read_text() != (c / "sequences/walk_a/cameras.csv").read_text()
    # --overwrite replaces the folder atomically; without it a non-empty folder is refused
    (a / "stray.txt").write_text("x")
    with pytest.raises(ValueError, match="not empty"):
        generate(a, seed=11, preset="small", **TINY)
    generate(a, seed=11, preset="small", overwrite=True, **TINY)
    assert not (a / "stray.txt").exists() and tree_digest(a) == tree_digest(b)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "c"]    # no temp folders left


def test_failed_generation_leaves_nothing(tmp_path, monkeypatch):
    import egoreg_ros.synth.dataset as ds

    def boom(root, opts, workers):
        (root / "partial.txt").write_text("half-written")
        raise RuntimeError("disk full")

    monkeypatch.setattr(ds, "_build", boom)
    with pytest.raises(RuntimeError):
        generate(tmp_path / "out", seed=0, preset="small", **TINY)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- CLI
def test_cli_help_and_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(["synth", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--out" in out and "--seed" in out and "labels.csv" in out
    bad = tmp_path / "a_file"
    bad.write_text("x")
    assert cli_main(["synth", "--out", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "not a folder" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert cli_main(["synth", "--out", str(tmp_path / "x"), "--photos", "1"]) == 2
    assert "photos" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_cli_writes_a_data_set(tmp_path, capsys):
    out = tmp_path / "ds"
    args = ["synth", "--out", str(out), "--small", "--seed", "4", "--photos", "3", "--frames", "8",
            "--sequences", "1", "--width", "160", "--height", "120"]
    assert cli_main(args) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert len(read_cameras_csv(out / "cameras.csv")) == 3
    assert len(read_cameras_csv(out / "sequences" / "walk_a" / "cameras.csv")) == 8
    assert cv2.imread(str(out / "sequences/walk_a/images_night/000007.png")).shape == (120, 160, 3)
    # the benchmark reads it (smoke: the figures themselves are in docs/BENCHMARKS.md)
    assert cli_main(["bench", "synth", "--data", str(out), "--frames", "1"]) == 0
    printed = capsys.readouterr().out
    assert "day photo vs next day photo" in printed and "walk_a labels" in printed
    assert cli_main(["bench", "synth", "--data", str(tmp_path)]) == 2


def test_landmark_fraction_is_the_projected_facade_coverage(synthetic_scene):
    """landmark_fraction against an independent rasterisation: the union of the facades'
    projected quadrilaterals (scene.json's planes; frames where no facade straddles the
    camera plane)."""
    import json
    planes = []
    for p in json.loads((synthetic_scene / "scene.json").read_text())["planes"]:
        if p["kind"] == "ground":
            continue
        o, u, v = (np.array(p[k], float) for k in ("origin", "u", "v"))
        a, b = u * p["width_m"], v * p["height_m"]
        planes.append(np.array([o, o + a, o + a + b, o + b]))
    checked = []
    for d in sorted((synthetic_scene / "sequences").iterdir()):
        gt = read_cameras_csv(d / "cameras.csv")
        checked += _check_coverage(planes, gt, read_labels(d / "labels.csv"))
    assert len(checked) >= 40 and max(checked) - min(checked) > 0.2  # head turns change the coverage


def _check_coverage(planes, gt, labels):
    fracs = []
    for r in labels:
        cam = gt[r["name"]]
        mask = np.zeros((cam.height, cam.width), np.uint8)
        straddles = False
        for corners in planes:
            uv, z = cam.project(corners)
            if np.all(z <= 0):
                continue                      # behind the camera: not in view
            if np.any(z <= 0.05):
                straddles = True              # a clipped polygon: not rasterised here
                break
            cv2.fillPoly(mask, [np.round(uv).astype(np.int32)], 1)
        if straddles:
            continue
        frac = float(r["landmark_fraction"])
        assert abs(frac - mask.mean()) < 0.05, (r["name"], frac, mask.mean())
        fracs.append(frac)
    return fracs


_PARENT_PID = None


def _job_that_kills_its_worker(j):
    import os
    if os.getpid() != _PARENT_PID and j[1] == 2:
        os._exit(1)                          # the worker dies on job 2
    return j[1] * 10


def test_a_dying_render_worker_does_not_hang_the_generator(monkeypatch, caplog):
    """A forked worker that dies (native threads that do not survive fork can do that) used
    to leave multiprocessing.Pool waiting forever; now the rest runs in-process."""
    import os
    import threading

    from egoreg_ros.synth import dataset
    if threading.active_count() != 1 or "fork" not in dataset.mp.get_all_start_methods():
        pytest.skip("the fork pool is only used from a single-threaded process")
    global _PARENT_PID
    _PARENT_PID = os.getpid()
    monkeypatch.setattr(dataset, "_run_job", _job_that_kills_its_worker)
    jobs = [("photo", k) for k in range(6)]
    with caplog.at_level("WARNING"):
        assert list(dataset._run_all(jobs, workers=2)) == [0, 10, 20, 30, 40, 50]
    assert "died" in caplog.text


@pytest.mark.slow
def test_site_is_deterministic_for_a_seed_and_has_its_buildings_and_times_of_day(tmp_path):
    """``egoreg synth --photos N --facades M``: the same files whatever the worker count;
    M buildings besides the palace, each photo sees a facade and has one of the times of day."""
    site = dict(photos=6, frames=2, sequences=1, width=96, height=72, texture_scale=0.25,
                photo_sizes=((160, 120), (120, 160)))
    a = generate(tmp_path / "a", seed=4, preset="site", workers=2, facades=3, **site)
    b = generate(tmp_path / "b", seed=4, preset="site", workers=1, facades=3, **site)
    assert tree_digest(a) == tree_digest(b)
    info = json.loads((a / "scene.json").read_text())
    assert len(info["buildings"]) == 3
    assert {p["name"] for p in info["planes"]} >= {f"bldg{k}_front" for k in range(3)} | {"front", "ground"}
    assert len(info["photo_time_of_day"]) == 6 and set(info["photo_time_of_day"]) <= {"midday", "morning", "evening"}
    cams = read_cameras_csv(a / "cameras.csv")
    assert len(cams) == 6 and {(c.width, c.height) for c in cams.values()} <= {(160, 120), (120, 160)}
    with pytest.raises(ValueError, match="facades"):
        generate(tmp_path / "c", seed=4, preset="small", facades=3)

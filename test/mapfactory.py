"""A map written straight from known geometry (no SfM): 3D points with a descriptor each,
database cameras observing them. Used to test the map format and the localizer in isolation."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from egoreg_ros.geometry import CameraPose, rotmat_to_quat
from egoreg_ros.features.base import Features
from egoreg_ros.map.format import MapWriter
from egoreg_ros.retrieval.visual_words import RetrievalIndex, Vocabulary

W, H, F = 640, 480, 500.0


def look_at(center, target, up=(0, -1.0, 0)) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) of a camera at ``center`` looking at ``target`` (y down)."""
    z = np.asarray(target, float) - center
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ center


class Scene:
    def __init__(self, seed=0, n_points=3000, n_db=8):
        rng = np.random.default_rng(seed)
        # points on three walls at different depths
        walls = []
        for z0, x0 in ((10.0, 0.0), (13.0, -6.0), (8.0, 6.0)):
            n = n_points // 3
            walls.append(np.column_stack([rng.uniform(x0 - 4, x0 + 4, n), rng.uniform(-3, 3, n), z0 + rng.normal(0, 0.3, n)]))
        self.points = np.concatenate(walls)
        self.ids = np.arange(1, len(self.points) + 1, dtype=np.int64) * 7  # non-contiguous ids
        d = rng.normal(size=(len(self.points), 128)).astype(np.float32)
        self.desc = d / np.linalg.norm(d, axis=1, keepdims=True)
        self.rng = rng
        self.db = []
        for i, cx in enumerate(np.linspace(-6, 6, n_db)):
            R, t = look_at(np.array([cx, 0.2 * np.sin(i), 0.0]), np.array([cx * 0.5, 0, 10.0]))
            self.db.append(CameraPose(f"db_{i:02d}.png", W, H, F, F, (W - 1) / 2, (H - 1) / 2, rotmat_to_quat(R), t))

    def observe(self, cam: CameraPose, noise_desc=0.03, noise_px=0.5, with_ids=True, n_clutter=300):
        uv, z = cam.project(self.points)
        vis = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        idx = np.flatnonzero(vis)
        kp = uv[idx] + self.rng.normal(0, noise_px, (len(idx), 2))
        d = self.desc[idx] + self.rng.normal(0, noise_desc, (len(idx), 128)).astype(np.float32)
        # clutter: keypoints that belong to no 3D point
        kp = np.concatenate([kp, self.rng.uniform([0, 0], [W, H], (n_clutter, 2))])
        d = np.concatenate([d, self.rng.normal(size=(n_clutter, 128)).astype(np.float32)])
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pid = np.concatenate([self.ids[idx], -np.ones(n_clutter, np.int64)])
        n = len(kp)
        f = Features(kp.astype(np.float32), np.full(n, 2.0, np.float32), np.zeros(n, np.float32),
                     d.astype(np.float32), np.ones(n, np.float32), (W, H), "sift")
        return f, pid

    def write_map(self, out, overwrite=False, version=None):
        with MapWriter(out, overwrite=overwrite, **({} if version is None else {"version": version})) as w:
            import pycolmap
            w.write_reconstruction(pycolmap.Reconstruction())
            w.write_cameras(self.db)
            w.save_npz("points3D.npz", {"ids": self.ids, "xyz": self.points, "track_length": np.full(len(self.ids), 2)})
            obs = [self.observe(c) for c in self.db]
            w.write_features("sift", [c.name for c in self.db], [o[0] for o in obs], [o[1] for o in obs])
            descs = [o[0].descriptors for o in obs]
            index = RetrievalIndex.build(Vocabulary.train(np.concatenate(descs), num_words=256), descs)
            w.save_npz("retrieval/sift.npz", index.to_arrays())
            return w.commit(features=["sift"], stats={"registered_images": len(self.db)})

    def query_camera(self, x=1.0, yaw_deg=5.0) -> CameraPose:
        R, t = look_at(np.array([x, 0.1, 0.5]), np.array([x + 10 * np.tan(np.radians(yaw_deg)), 0, 10.0]))
        return CameraPose("query.png", W, H, F, F, (W - 1) / 2, (H - 1) / 2, rotmat_to_quat(R), t)


def random_rotation(seed):
    return Rotation.random(random_state=seed).as_matrix()

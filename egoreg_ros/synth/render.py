"""Ray-casting renderer for the planar scene, and the camera sensor model.

Per pixel, the ray ``d = R^T K^-1 (u, v, 1)`` (OpenCV pixel convention, so ``d`` has unit
camera depth) is intersected with every front-facing plane inside the plane's clipped
screen bounding box; the nearest hit wins (z-buffer on camera depth). Planes partly behind
the camera are handled exactly (their polygon is clipped at the near plane before the
bounding box is taken), unlike a whole-plane perspective warp.

Texture filtering is trilinear mip-mapping: the footprint of a pixel in texels comes from
the analytic Jacobian of the pixel -> texture map (a homography per plane), the mip level
is log2 of its larger axis, and the two nearest levels are sampled bilinearly with
cv2.remap and blended (in sRGB, as 8-bit texture hardware does). Lighting is done in
linear radiance: by day with the plane's baked sun + sky light map, by night with its baked
floodlight map plus glowing windows (both with cast shadows, see scene.py).

The sensor model (:func:`develop`) scales radiance by the exposure, blurs with the optics'
PSF, adds heteroscedastic (Poisson-Gaussian, Gaussian-approximated) noise in electrons,
applies gamma and quantises to 8 bits.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..geometry import CameraPose
from .params import SensorLook

NEAR_M = 0.05
REMAP_ROW = 1024          # cv2.remap needs maps < 32767 on a side: sample lists are folded


@dataclass
class Render:
    """Linear radiance (H, W, 3) BGR by day and by night, camera depth (inf where the ray
    hits nothing) and the index of the visible plane (-1 for sky / far ground)."""
    day: np.ndarray
    night: np.ndarray
    depth: np.ndarray
    plane_index: np.ndarray


def sample(img: np.ndarray, col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` at (N,) float coordinates -> (N, C)."""
    n = col.size
    rows = max(1, -(-n // REMAP_ROW))
    mx = np.zeros(rows * REMAP_ROW, np.float32)
    my = np.zeros(rows * REMAP_ROW, np.float32)
    mx[:n] = col
    my[:n] = row
    out = cv2.remap(img, mx.reshape(rows, REMAP_ROW), my.reshape(rows, REMAP_ROW),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * REMAP_ROW, -1)[:n]


def ray_matrix(cam: CameraPose) -> np.ndarray:
    """M with world ray direction d = M (u, v, 1) of unit camera depth: R^T K^-1."""
    return cam.R.T @ np.linalg.inv(cam.K)


def clipped_bbox(corners_world: np.ndarray, cam: CameraPose, R: np.ndarray) -> tuple | None:
    """Pixel bounding box (x0, y0, x1, y1), end-exclusive, of a planar polygon clipped at
    the near plane; None when nothing of it is in front of the camera or in the image.
    ``R`` is cam.R (passed in: it is used for every plane)."""
    P = corners_world @ R.T + np.asarray(cam.tvec, np.float64)
    clipped = []
    for i in range(len(P)):
        a, b = P[i - 1], P[i]
        ina, inb = a[2] > NEAR_M, b[2] > NEAR_M
        if ina != inb:
            s = (NEAR_M - a[2]) / (b[2] - a[2])
            clipped.append(a + s * (b - a))
        if inb:
            clipped.append(b)
    if not clipped:
        return None
    Q = np.array(clipped)
    u = cam.fx * Q[:, 0] / Q[:, 2] + cam.cx
    v = cam.fy * Q[:, 1] / Q[:, 2] + cam.cy
    x0, x1 = max(0, int(np.floor(u.min())) - 1), min(cam.width, int(np.ceil(u.max())) + 2)
    y0, y1 = max(0, int(np.floor(v.min())) - 1), min(cam.height, int(np.ceil(v.max())) + 2)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, x1, y1


class Renderer:
    """Renders a :class:`~egoreg_ros.synth.scene.Scene` for a camera, by day and night."""

    def __init__(self, scene, day, night, mip_bias: float = 0.0):
        self.scene = scene
        self.day_look = day
        self.night_look = night
        self.mip_bias = mip_bias

    # ------------------------------------------------------------ geometry
    @staticmethod
    def _plane_rows(plane, center: np.ndarray, M: np.ndarray):
        """Per-plane constants: camera height over the plane, its plane coordinates, and
        the pixel-affine rows giving d.n, d.u and d.v for d = M (u, v, 1)."""
        co = center - plane.origin
        f32 = np.float32
        return (f32(co @ plane.normal), f32(co @ plane.u), f32(co @ plane.v),
                (plane.normal @ M).astype(f32), (plane.u @ M).astype(f32), (plane.v @ M).astype(f32))

    def geometry(self, cam: CameraPose):
        """Z-buffered ray casting: (depth, plane_index, a, b) arrays of shape (H, W)."""
        H, W = int(cam.height), int(cam.width)
        M = ray_matrix(cam)
        depth = np.full((H, W), np.inf, np.float32)
        index = np.full((H, W), -1, np.int16)
        A = np.zeros((H, W), np.float32)
        B = np.zeros((H, W), np.float32)
        R, C = cam.R, cam.center
        for k, pl in enumerate(self.scene.planes):
            hgt, a0, b0, rn, ru, rv = self._plane_rows(pl, C, M)
            if hgt <= 1e-9:
                continue            # back face (or the camera is in the plane)
            box = clipped_bbox(pl.corners, cam, R)
            if box is None:
                continue
            x0, y0, x1, y1 = box
            uu = np.arange(x0, x1, dtype=np.float32)[None, :]
            vv = np.arange(y0, y1, dtype=np.float32)[:, None]
            dn = rn[0] * uu + (rn[1] * vv + rn[2])
            with np.errstate(divide="ignore", invalid="ignore"):
                t = -hgt / dn
            a = a0 + t * (ru[0] * uu + (ru[1] * vv + ru[2]))
            b = b0 + t * (rv[0] * uu + (rv[1] * vv + rv[2]))
            dsub = depth[y0:y1, x0:x1]
            ok = (dn < 0) & (a >= 0) & (a <= pl.width) & (b >= 0) & (b <= pl.height) & (t < dsub)
            dsub[ok] = t[ok]
            index[y0:y1, x0:x1][ok] = k
            A[y0:y1, x0:x1][ok] = a[ok]
            B[y0:y1, x0:x1][ok] = b[ok]
        return depth, index, A, B

    def depth(self, cam: CameraPose) -> np.ndarray:
        return self.geometry(cam)[0]

    # ------------------------------------------------------------ shading
    def render(self, cam: CameraPose, day_index: int | None = None) -> Render:
        """Day and night radiance, depth and plane index of one (instantaneous) view.
        ``day_index``: which of the planes' ``day_lightmaps`` (times of day, the site) lights
        the day image; None: ``day_lightmap``."""
        H, W = int(cam.height), int(cam.width)
        depth, index, A, B = self.geometry(cam)
        M = ray_matrix(cam)
        C = cam.center
        flat = index.ravel()
        order = np.argsort(flat, kind="stable")
        bounds = np.searchsorted(flat[order], np.arange(-1, len(self.scene.planes) + 1))
        n_hit = order.size - bounds[1]
        hit = order[bounds[1]:]
        a_all, b_all, t_all = A.ravel()[hit], B.ravel()[hit], depth.ravel()[hit]
        albedo = np.empty((n_hit, 3), np.float32)
        glow = np.empty(n_hit, np.float32)
        light = np.empty((n_hit, 3), np.float32)      # night irradiance
        sun = np.empty((n_hit, 3), np.float32)        # day irradiance
        for k, pl in enumerate(self.scene.planes):
            i0, i1 = bounds[k + 1] - bounds[1], bounds[k + 2] - bounds[1]
            if i0 == i1:
                continue
            a, b = a_all[i0:i1], b_all[i0:i1]
            albedo[i0:i1], glow[i0:i1] = self._albedo(pl, C, M, t_all[i0:i1], a, b)
            lpu, lpv = pl.lightmap_ppm
            lc, lr = a * np.float32(lpu) - np.float32(0.5), (np.float32(pl.height) - b) * np.float32(lpv) - np.float32(0.5)
            light[i0:i1] = sample(pl.lightmap, lc, lr)
            sun[i0:i1] = sample(pl.day_lightmap if day_index is None else pl.day_lightmaps[day_index], lc, lr)
        day = np.empty((H * W, 3), np.float32)
        night = np.empty((H * W, 3), np.float32)
        sky = order[:bounds[1]]
        if sky.size:
            self._background(sky, W, M, day, night)
        win = np.asarray(self.night_look.window_radiance_bgr, np.float32)
        day[hit] = albedo * sun
        glow_rad = (glow[:, None] * win) * (np.float32(0.3) + np.float32(1.4) * albedo)
        light *= albedo
        light += glow_rad
        night[hit] = light
        return Render(day.reshape(H, W, 3), night.reshape(H, W, 3), depth, index)

    def render_blurred(self, cam_mid: CameraPose, cams: list, pad_px: int) -> Render:
        """Average of sub-frame images at the poses ``cams`` (same intrinsics as
        ``cam_mid``): motion blur over an exposure whose middle is ``cam_mid``.

        One render at the mid pose, ``pad_px`` wider on every side, is re-projected into
        each sub-pose through its depth: a sub-frame pixel's ray is mapped into the mid view
        by the rotation homography, the depth seen there is taken as the depth of the ray's
        scene point and the point is projected with the full pose (rotation exact, the few
        centimetres of translation during an exposure exact wherever depth is locally
        smooth). The returned depth and plane index are the mid pose's."""
        p = int(pad_px)
        big = replace(cam_mid, width=cam_mid.width + 2 * p, height=cam_mid.height + 2 * p,
                      cx=cam_mid.cx + p, cy=cam_mid.cy + p)
        mid = self.render(big)
        H, W = int(cam_mid.height), int(cam_mid.width)
        fx, fy, cx, cy = big.fx, big.fy, big.cx, big.cy
        Rm, tm = cam_mid.R, np.asarray(cam_mid.tvec, np.float64)
        xs = np.arange(W, dtype=np.float32)[None, :]
        ys = np.arange(H, dtype=np.float32)[:, None]
        acc_day = np.zeros((H, W, 3), np.float32)
        acc_night = np.zeros((H, W, 3), np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_depth = (1.0 / mid.depth).astype(np.float32)      # 0 for the sky
        for cam in cams:
            # rotation homography: sub-frame pixel -> mid (padded) pixel of the same ray
            G = (big.K @ Rm @ cam.R.T @ np.linalg.inv(cam.K)).astype(np.float32)
            w = G[2, 0] * xs + G[2, 1] * ys + G[2, 2]
            u0 = (G[0, 0] * xs + G[0, 1] * ys + G[0, 2]) / w
            v0 = (G[1, 0] * xs + G[1, 1] * ys + G[1, 2]) / w
            iz = cv2.remap(inv_depth, u0, v0, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
            # the point at mid depth z on the sub-frame ray, projected in the mid view:
            # u = u0 + (fx o_x - o_z (u0 - cx)) / z, with o the sub camera centre in mid axes
            o = (Rm @ cam.center + tm).astype(np.float32)
            mu = u0 + (fx * o[0] - o[2] * (u0 - cx)) * iz
            mv = v0 + (fy * o[1] - o[2] * (v0 - cy)) * iz
            acc_day += cv2.remap(mid.day, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            acc_night += cv2.remap(mid.night, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        n = np.float32(1.0 / len(cams))
        acc_day *= n
        acc_night *= n
        return Render(acc_day, acc_night, mid.depth[p:p + H, p:p + W], mid.plane_index[p:p + H, p:p + W])

    def _albedo(self, pl, C, M, depth, a, b):
        """Trilinear mip-mapped linear albedo (N,3) and window glow (N,) at the pixels whose
        plane coordinates are (a, b) and camera depth is ``depth``."""
        hgt, a0, b0, rn, ru, rv = self._plane_rows(pl, C, M)
        # Jacobian of (a, b) w.r.t. the pixel (x, y): with a = a0 + t du, t = -hgt / dn,
        # da/dx = t (ru_x + rn_x (a - a0) / hgt), and likewise for y and for b.
        al = (a - a0) * (1 / hgt)
        be = (b - b0) * (1 / hgt)
        pu, pv = np.float32(pl.texture.ppm_u), np.float32(pl.texture.ppm_v)
        ax, ay = pu * (ru[0] + rn[0] * al), pu * (ru[1] + rn[1] * al)
        bx, by = pv * (rv[0] + rn[0] * be), pv * (rv[1] + rn[1] * be)
        rho2 = np.maximum(ax * ax + bx * bx, ay * ay + by * by) * (depth * depth)
        nlev = len(pl.mips)
        lam = np.clip(np.float32(0.5) * np.log2(np.maximum(rho2, np.float32(1e-12))) + np.float32(self.mip_bias),
                      0.0, nlev - 1.0)
        col, row = pl.texel(a, b)
        lev = lam.astype(np.int32)
        frac = lam - lev
        texel = np.empty((a.size, 4), np.float32)       # sRGB albedo (0..255) and glow mask
        counts = np.bincount(lev, minlength=nlev)
        for L in np.flatnonzero(counts):
            m = np.flatnonzero(lev == L) if counts[L] < a.size else slice(None)
            c, r = col[m], row[m]
            acc = self._sample_level(pl, int(L), c, r)
            if L + 1 < nlev:
                acc += (self._sample_level(pl, int(L) + 1, c, r) - acc) * frac[m][:, None]
            texel[m] = acc
        # mip levels are blended in sRGB (as 8-bit texture hardware does), then linearised
        albedo = cv2.pow(texel[:, :3] * np.float32(1 / 255.0), 2.2)
        return albedo.reshape(-1, 3), texel[:, 3] * np.float32(1 / 255.0)

    @staticmethod
    def _sample_level(pl, level, col, row):
        s = np.float32(0.5 ** level)   # pyrDown: level-L texel i is centred on level-0 texel 2^L i
        return sample(pl.mips[level], col * s, row * s).astype(np.float32)

    def _background(self, sel, W, M, day, night):
        """Sky above the horizon, far ground below it: functions of the ray direction only."""
        x = (sel % W).astype(np.float32)
        y = (sel // W).astype(np.float32)
        m = M.astype(np.float32)
        dz = m[2, 0] * x + m[2, 1] * y + m[2, 2]
        dx = m[0, 0] * x + m[0, 1] * y + m[0, 2]
        dy = m[1, 0] * x + m[1, 1] * y + m[1, 2]
        elev = dz / np.sqrt(dx * dx + dy * dy + dz * dz)
        up = np.sqrt(np.clip(elev, 0, 1))[:, None]
        below = np.clip(elev * np.float32(-50.0), 0, 1)[:, None]     # soft horizon line
        for look, out in ((self.day_look, day), (self.night_look, night)):
            hor = np.asarray(look.sky_horizon_bgr, np.float32)
            sky = hor + (np.asarray(look.sky_zenith_bgr, np.float32) - hor) * up
            out[sel] = sky + (np.asarray(look.far_ground_bgr, np.float32) - sky) * below


# ---------------------------------------------------------------- sensor
def develop(radiance: np.ndarray, look: SensorLook, exposure: float, rng: np.random.Generator) -> np.ndarray:
    """Linear radiance (H, W, 3) -> 8-bit BGR image as the camera records it.

    Noise is Gaussian with variance ``electrons + read_noise^2`` (the usual Gaussian form of
    the Poisson-Gaussian model). The unit normal draws come from OpenCV's generator
    (cv2.randn, several times faster than numpy's here), seeded from ``rng``: same seed,
    same bytes, whatever OpenCV's thread count."""
    x = radiance * np.float32(exposure * look.full_well)         # electrons
    if look.optics_blur_sigma > 0:
        x = cv2.GaussianBlur(x, (0, 0), look.optics_blur_sigma)
    np.maximum(x, 0, out=x)
    sd = cv2.sqrt(x + np.float32(look.read_noise ** 2))
    noise = np.empty_like(x)
    cv2.setRNGSeed(int(rng.integers(1, 2 ** 31 - 1)))
    cv2.randn(noise, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    x += sd * noise
    x *= np.float32(1.0 / look.full_well)
    np.clip(x, 0, 1, out=x)
    return cv2.convertScaleAbs(cv2.pow(x, 1.0 / look.gamma), alpha=255.0)

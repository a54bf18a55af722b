"""The synthetic landmark: textured planar facades, the ground, and the night lights.

World frame: metres, z up, the main facade faces -y (a viewer in front stands at y < 10
looking towards +y). The landmark is a palace-like building whose footprint is a closed
concave polygon (a main front, two angled wings reaching forward, end faces, outer sides
and a back), a recessed tower rising above it, a free-standing monument (a tall pillar)
and a kiosk in the square for parallax, on a textured ground plane. Every surface is a
rectangle ``origin + a * u + b * v`` (0 <= a <= width, 0 <= b <= height) whose outward
normal is ``u x v``; the closed solids make back faces invisible, so the renderer culls them.

Lighting is baked once per plane into low-resolution light maps indexed by the surface
point (so the lit appearance of a point is the same in every frame), with cast shadows
(a segment test against the walls). Day: sky ambient + a sun from the front left. Night:
floodlights and street lamps at fixed 3D positions (spot cones with a soft edge,
inverse-square falloff, Lambertian) over a dark ambient; some windows glow (texture alpha).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from . import textures
from .params import DayLook, NightLook

log = logging.getLogger(__name__)

WALL_HEIGHT_M = 12.0
# Main building footprint, interior on the left of each edge (so u x z is the outward normal).
BODY_FOOTPRINT = [(-8.0, 10.0), (8.0, 10.0), (15.0, 5.0), (19.0, 7.0), (14.0, 20.0),
                  (-14.0, 20.0), (-19.0, 7.0), (-15.0, 5.0)]
BODY_FACE_NAMES = ["front", "wing_r_inner", "wing_r_end", "side_r", "back", "side_l",
                   "wing_l_end", "wing_l_inner"]
TOWER_BOX = (-3.5, 12.0, 3.5, 18.0)          # x0, y0, x1, y1; rises from the roof
TOWER_TOP_M = 26.0
PILLAR_BOX = (-1.0, 0.0, 1.0, 2.0)
PILLAR_HEIGHT_M = 7.0
KIOSK_BOX = (9.0, -2.0, 12.5, 0.5)
KIOSK_HEIGHT_M = 3.2
GROUND_EXTENT = (-42.0, -32.0, 42.0, 30.0)   # x0, y0, x1, y1
BUILDING_CENTER = np.array([0.0, 12.0])      # photos are placed around this point
FACADE_PPM = 128.0                           # texels per metre at texture_scale 1
GROUND_PPM = 36.0
LIGHTMAP_PPM = {"facade": 8.0, "ground": 4.0}


@dataclass
class Plane:
    name: str
    kind: str                      # facade | ground
    origin: np.ndarray             # (3,) world point of the texture's bottom-left corner
    u: np.ndarray                  # (3,) unit, along the width (left to right seen from outside)
    v: np.ndarray                  # (3,) unit, along the height (texture row 0 is at b = height)
    width: float
    height: float
    texture: textures.Texture
    mips: list = field(default_factory=list)     # BGRA uint8 pyramid, level k = pyrDown^k
    lightmap: np.ndarray | None = None          # (hl, wl, 3) float32 night irradiance (BGR)
    day_lightmap: np.ndarray | None = None      # (hl, wl, 3) float32 day irradiance (sun + sky)
    day_lightmaps: list = field(default_factory=list)  # the site: one day irradiance per time of day
    lightmap_ppm: tuple = (1.0, 1.0)            # light-map texels per metre along u, v
    normal: np.ndarray = field(init=False)      # u x v, outward
    corners: np.ndarray = field(init=False)     # (4, 3) world corners

    def __post_init__(self):
        self.normal = np.cross(self.u, self.v)
        o, a, b = self.origin, self.u * self.width, self.v * self.height
        self.corners = np.array([o, o + a, o + a + b, o + b])

    def points(self, a, b) -> np.ndarray:
        """World points at plane coordinates (a, b) in metres: (..., 3)."""
        a = np.asarray(a, np.float64)[..., None]
        b = np.asarray(b, np.float64)[..., None]
        return self.origin + a * self.u + b * self.v

    def texel(self, a, b) -> tuple[np.ndarray, np.ndarray]:
        """Plane coordinates (m) -> level-0 texture (col, row), OpenCV pixel-centre convention."""
        t = self.texture
        f32 = np.float32
        return np.asarray(a) * f32(t.ppm_u) - f32(0.5), (f32(self.height) - np.asarray(b)) * f32(t.ppm_v) - f32(0.5)

    def describe(self) -> dict:
        return {"name": self.name, "kind": self.kind, "origin": self.origin.tolist(),
                "u": self.u.tolist(), "v": self.v.tolist(), "normal": self.normal.tolist(),
                "width_m": self.width, "height_m": self.height,
                "texture_px": [int(self.texture.bgra.shape[1]), int(self.texture.bgra.shape[0])],
                "texels_per_m": [self.texture.ppm_u, self.texture.ppm_v],
                "windows": len(self.texture.windows)}


@dataclass
class Light:
    """A spot light: intensity / d^2, times a smooth cone factor, times the Lambert term."""
    name: str
    position: np.ndarray
    direction: np.ndarray          # unit, the cone axis
    inner_deg: float
    outer_deg: float
    intensity_bgr: np.ndarray      # irradiance at 1 m on the axis, facing the light

    def irradiance(self, points: np.ndarray, normal: np.ndarray, occluders=()) -> np.ndarray:
        """(N,3) points on a plane with the given normal -> (N,3) BGR irradiance, zero where
        one of ``occluders`` (planes) is between the point and the light."""
        d = self.position - points
        dist2 = np.maximum(np.einsum("ij,ij->i", d, d), 0.25)
        ld = d / np.sqrt(dist2)[:, None]
        cos_axis = -ld @ self.direction
        c_in, c_out = np.cos(np.radians(self.inner_deg)), np.cos(np.radians(self.outer_deg))
        x = np.clip((cos_axis - c_out) / (c_in - c_out), 0.0, 1.0)
        cone = x * x * (3 - 2 * x)
        lambert = np.maximum(ld @ normal, 0.0)
        w = cone * lambert / dist2
        lit = np.flatnonzero(w > 0)
        w[lit[shadowed(points[lit], self.position[None, :] - points[lit], 1.0, occluders)]] = 0.0
        return w[:, None] * self.intensity_bgr[None, :]

    def describe(self) -> dict:
        return {"name": self.name, "position": self.position.tolist(), "direction": self.direction.tolist(),
                "inner_deg": self.inner_deg, "outer_deg": self.outer_deg,
                "intensity_bgr": self.intensity_bgr.tolist()}


def shadowed(points: np.ndarray, rays: np.ndarray, max_s: float, occluders) -> np.ndarray:
    """Does any occluder plane cross the segment ``points + s * rays``, 0 < s < max_s?
    (planes block from both sides: the solids are closed). Occluders that do not separate
    a point from the end of its segment are skipped before the intersection is computed."""
    hit = np.zeros(len(points), bool)
    if len(points) == 0:
        return hit
    end = points + (rays * max_s if np.isfinite(max_s) else rays * 1e4)
    for q in occluders:
        side0 = (points - q.origin) @ q.normal
        side1 = (end - q.origin) @ q.normal
        cand = np.flatnonzero((np.sign(side0) != np.sign(side1)) & (np.abs(side0) > 1e-6) & ~hit)
        if cand.size == 0:
            continue
        s = -side0[cand] / (rays[cand] @ q.normal)
        X = points[cand] + s[:, None] * rays[cand] - q.origin
        a, b = X @ q.u, X @ q.v
        hit[cand] |= (a >= 0) & (a <= q.width) & (b >= 0) & (b <= q.height)
    return hit


def _spot(name, pos, target, inner, outer, intensity, bgr=(0.75, 0.9, 1.0)) -> Light:
    pos = np.asarray(pos, np.float64)
    d = np.asarray(target, np.float64) - pos
    return Light(name, pos, d / np.linalg.norm(d), inner, outer, intensity * np.asarray(bgr, np.float64))


def night_lights(gain: float = 1.0) -> list[Light]:
    """Floodlights on the facades, tower and monument, and street lamps over the square."""
    warm, white, cool = (0.62, 0.85, 1.0), (0.95, 0.97, 1.0), (1.0, 0.95, 0.85)
    lamps = [
        _spot("flood_front_l", (-4.5, 2.5, 0.3), (-4.0, 10.0, 3.5), 6, 34, 26 * gain, warm),
        _spot("flood_front_r", (4.5, 2.5, 0.3), (4.0, 10.0, 3.5), 6, 34, 26 * gain, warm),
        _spot("flood_tower", (3.5, -3.0, 0.4), (0.0, 12.0, 20.0), 5, 12, 260 * gain, white),
        _spot("flood_wing_l", (-7.4, 1.8, 0.3), (-11.5, 7.5, 3.5), 6, 34, 24 * gain, white),
        _spot("flood_wing_r", (7.4, 1.8, 0.3), (11.5, 7.5, 3.5), 6, 34, 24 * gain, warm),
        _spot("flood_pillar", (1.5, -4.0, 0.2), (0.0, 0.0, 3.5), 6, 24, 3 * gain, cool),
    ]
    for i, (x, y) in enumerate([(-12.0, -7.0), (11.0, -11.0), (-2.0, -18.0), (24.0, 2.0), (-25.0, 3.0)]):
        lamps.append(_spot(f"street_lamp_{i}", (x, y, 4.5), (x, y, 0.0), 30, 70, 6 * gain, warm))
    return lamps


def _box_faces(name, box, z0, height):
    """The 4 outward faces of an axis-aligned box footprint: (name, a2d, b2d, z0, height)."""
    x0, y0, x1, y1 = box
    pts = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    sides = ["front", "right", "back", "left"]
    return [(f"{name}_{s}", pts[i], pts[(i + 1) % 4], z0, height) for i, s in enumerate(sides)]


def _wall(name, a2d, b2d, z0, height, tex):
    a = np.array([a2d[0], a2d[1], z0], np.float64)
    d = np.array([b2d[0] - a2d[0], b2d[1] - a2d[1], 0.0])
    width = float(np.linalg.norm(d))
    return Plane(name, "facade", a, d / width, np.array([0.0, 0.0, 1.0]), width, float(height), tex)


@dataclass
class Scene:
    planes: list
    lights: list
    obstacles: list                 # 2D footprints (polygons) cameras must stay out of

    def describe(self) -> dict:
        return {"units": "metres, world z up; cameras.csv: x_cam = R x_world + t (OpenCV)",
                "planes": [p.describe() for p in self.planes],
                "lights": [li.describe() for li in self.lights],
                "obstacles": [np.asarray(o).tolist() for o in self.obstacles],
                "ground_extent": list(getattr(self, "extent", GROUND_EXTENT)),
                "building_center": BUILDING_CENTER.tolist()}


def wall_specs() -> list:
    """(name, a2d, b2d, z0, height, ppm factor) of every vertical plane."""
    specs = []
    n = len(BODY_FOOTPRINT)
    for i, face in enumerate(BODY_FACE_NAMES):
        specs.append((face, BODY_FOOTPRINT[i], BODY_FOOTPRINT[(i + 1) % n], 0.0, WALL_HEIGHT_M,
                      0.4 if face == "back" else 1.0))
    for nm, a, b, z0, hgt in _box_faces("tower", TOWER_BOX, WALL_HEIGHT_M, TOWER_TOP_M - WALL_HEIGHT_M):
        specs.append((nm, a, b, z0, hgt, 0.5 if nm == "tower_back" else 0.8))
    for nm, a, b, z0, hgt in _box_faces("pillar", PILLAR_BOX, 0.0, PILLAR_HEIGHT_M):
        specs.append((nm, a, b, z0, hgt, 1.0))
    for nm, a, b, z0, hgt in _box_faces("kiosk", KIOSK_BOX, 0.0, KIOSK_HEIGHT_M):
        specs.append((nm, a, b, z0, hgt, 1.0))
    return specs


def build_scene(rng: np.random.Generator, texture_scale: float, day: DayLook, night: NightLook) -> Scene:
    """Make every plane's texture, mip pyramid, day irradiance and night light map."""
    planes = []
    for name, a2d, b2d, z0, hgt, ppm_factor in wall_specs():
        width = float(np.hypot(b2d[0] - a2d[0], b2d[1] - a2d[1]))
        ppm = FACADE_PPM * texture_scale * ppm_factor
        is_pillar = name.startswith("pillar")
        tex = textures.facade_texture(rng, width, hgt, ppm, ground_floor_m=z0,
                                      windows=not is_pillar, lit_fraction=night.lit_window_fraction)
        planes.append(_wall(name, a2d, b2d, z0, hgt, tex))
    x0, y0, x1, y1 = GROUND_EXTENT
    gtex = textures.ground_texture(rng, x1 - x0, y1 - y0, GROUND_PPM * texture_scale)
    planes.append(Plane("ground", "ground", np.array([x0, y0, 0.0]), np.array([1.0, 0, 0]),
                        np.array([0, 1.0, 0]), x1 - x0, y1 - y0, gtex))
    lights = night_lights(night.floodlight_gain)
    walls = [p for p in planes if p.kind == "facade"]       # the ground occludes nothing here
    for p in planes:
        p.mips = mip_pyramid(p.texture.bgra)
        others = [q for q in walls if q is not p]
        p.lightmap, p.lightmap_ppm = bake_lightmap(p, lights, np.asarray(night.ambient_bgr), others)
        p.day_lightmap = bake_daylight(p, day, others)
    obstacles = [np.array(BODY_FOOTPRINT)] + [np.array(_box_poly(b)) for b in (PILLAR_BOX, KIOSK_BOX)]
    log.info("scene: %d planes, %.1f M texels, %d lights", len(planes),
             sum(p.texture.bgra.shape[0] * p.texture.bgra.shape[1] for p in planes) / 1e6, len(lights))
    return Scene(planes, lights, obstacles)


def _box_poly(box):
    x0, y0, x1, y1 = box
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def mip_pyramid(bgra: np.ndarray, min_side: int = 8) -> list:
    levels = [bgra]
    while min(levels[-1].shape[:2]) >= 2 * min_side:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def lightmap_points(plane: Plane) -> tuple[np.ndarray, tuple, tuple]:
    """World points at the texel centres of a plane's light map (row 0 at the top, as the
    texture), the map's shape and its texels per metre."""
    ppm = LIGHTMAP_PPM[plane.kind]
    wl = max(2, int(np.ceil(plane.width * ppm)))
    hl = max(2, int(np.ceil(plane.height * ppm)))
    pu, pv = wl / plane.width, hl / plane.height
    A, B = np.meshgrid((np.arange(wl) + 0.5) / pu, plane.height - (np.arange(hl) + 0.5) / pv)
    return plane.points(A.ravel(), B.ravel()), (hl, wl), (pu, pv)


def bake_lightmap(plane: Plane, lights, ambient_bgr, occluders=()) -> tuple[np.ndarray, tuple]:
    """Night irradiance over the plane: ambient + every light, with cast shadows."""
    pts, shape, ppm = lightmap_points(plane)
    E = np.tile(np.asarray(ambient_bgr, np.float64), (pts.shape[0], 1))
    for li in lights:
        E += li.irradiance(pts, plane.normal, occluders)
    return E.reshape(*shape, 3).astype(np.float32), ppm


def bake_daylight(plane: Plane, day: DayLook, occluders=()) -> np.ndarray:
    """Day irradiance over the plane: sky ambient + the sun where it is not in shadow."""
    pts, shape, _ = lightmap_points(plane)
    sun = np.asarray(day.sun_towards, np.float64)
    sun /= np.linalg.norm(sun)
    ambient = np.asarray(day.sky_ambient_bgr) * (day.ground_ambient_factor if plane.kind == "ground" else 1.0)
    cos = max(0.0, float(plane.normal @ sun))
    lit = np.full(len(pts), cos > 0)
    if cos > 0:
        lit &= ~shadowed(pts, np.broadcast_to(sun, pts.shape), np.inf, occluders)
    E = ambient[None, :] + (lit * cos)[:, None] * np.asarray(day.sun_bgr)[None, :]
    return E.reshape(*shape, 3).astype(np.float32)


def point_in_polygon(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule, (N,2) points in a (M,2) polygon."""
    x, y = xy[:, 0], xy[:, 1]
    inside = np.zeros(len(xy), bool)
    px, py = poly[:, 0], poly[:, 1]
    for i in range(len(poly)):
        j = i - 1
        cond = ((py[i] > y) != (py[j] > y)) & (x < (px[j] - px[i]) * (y - py[i]) / (py[j] - py[i] + 1e-300) + px[i])
        inside ^= cond
    return inside


def distance_to_polygon(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(N,2) points -> distance to the polygon's boundary (0 inside is not special-cased)."""
    d = np.full(len(xy), np.inf)
    for i in range(len(poly)):
        a, b = poly[i - 1], poly[i]
        ab = b - a
        t = np.clip(((xy - a) @ ab) / (ab @ ab), 0, 1)
        d = np.minimum(d, np.linalg.norm(xy - (a + t[:, None] * ab), axis=1))
    return d


def free_space_clearance(scene: Scene, xy: np.ndarray) -> np.ndarray:
    """Distance from each 2D point to the nearest obstacle (negative inside one)."""
    xy = np.atleast_2d(np.asarray(xy, np.float64))
    clear = np.full(len(xy), np.inf)
    for poly in scene.obstacles:
        d = distance_to_polygon(xy, poly)
        d[point_in_polygon(xy, poly)] *= -1
        clear = np.minimum(clear, d)
    return clear

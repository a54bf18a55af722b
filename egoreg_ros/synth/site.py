"""The landmark-size site: the palace of scene.py and M more buildings around a square.

``egoreg synth --photos N [--facades M]`` (the "site" preset) places M buildings (default 6)
on an arc around the square in front of the palace, each a box whose front faces the
square's centre, textured like the palace (full texel density on the front, less on the
sides, least at the back); floodlights on every front and street lamps around the square
at night. The palace, its tower, the pillar, the kiosk and the walking area of the
egocentric sequences are those of the single-landmark scene (scene.py), so the query
sequences are the same walks as there (same seeds, same trajectories); they may now see
other buildings when the head turns.

The photo collection (``site_photo_cameras``): photographers anywhere in the free part of the
square, aiming at a random point of a random front (weighted by its width; the palace's
fronts count too), at varied distances, heights, focal lengths (0.5-1.6 x width), landscape
and portrait, and at one of several times of day (morning, midday, evening: a different
sun and sky per time, baked as one day light map per time and plane).

Textures and light maps of the planes are made in parallel (a fork pool, one seed stream per
plane), so the site's scene is deterministic for a seed whatever the worker count.
"""
from __future__ import annotations

import logging
import math
import multiprocessing as mp
import threading
from dataclasses import dataclass, replace

import cv2
import numpy as np

from . import scene as S
from . import textures
from .params import DayLook, NightLook, SiteParams

log = logging.getLogger(__name__)

SQUARE_CENTER = np.array([0.0, -8.0])   # the walking area's middle (trajectory.WALK_AREA)


@dataclass
class Building:
    name: str
    footprint: list          # 4 corners, counter-clockwise (interior on the left of each edge)
    height: float
    front_edge: int          # index of the edge facing the square


def site_buildings(rng: np.random.Generator, params: SiteParams) -> list[Building]:
    """M buildings on an arc around the square (the palace's sector left free)."""
    m = params.facades
    lo, hi = np.radians(params.arc_deg)
    out = []
    spacing = (hi - lo) / m
    for k in range(m):
        theta = lo + (k + 0.5) * spacing + rng.uniform(-0.12, 0.12) * spacing
        dist = params.front_distance_m + rng.uniform(-3.0, 3.0)
        width = min(rng.uniform(*params.width_m), 0.8 * spacing * dist)
        depth = rng.uniform(*params.depth_m)
        height = rng.uniform(*params.height_m)
        d = np.array([math.sin(theta), math.cos(theta)])     # square centre -> building
        t = np.array([d[1], -d[0]])                           # along the front
        c0 = SQUARE_CENTER + dist * d                         # front middle
        # front edge runs so that the interior (away from the square) is on its left
        a, b = c0 + 0.5 * width * t, c0 - 0.5 * width * t
        fp = [a, b, b + depth * d, a + depth * d]
        if not _ccw(fp):
            fp = fp[::-1]
        front = int(np.argmin([np.linalg.norm(0.5 * (fp[i] + fp[(i + 1) % 4]) - c0) for i in range(4)]))
        out.append(Building(f"bldg{k}", [tuple(map(float, p)) for p in fp], float(height), front))
    return out


def _ccw(poly) -> bool:
    p = np.asarray(poly)
    x, y = p[:, 0], p[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) > 0


def site_wall_specs(buildings: list[Building]) -> list:
    """(name, a2d, b2d, z0, height, ppm factor, is_front) of the palace's planes and every building's."""
    specs = [(*s, s[0] in ("front", "wing_r_inner", "wing_l_inner", "wing_r_end", "wing_l_end", "tower_front",
                           "pillar_front", "kiosk_front")) for s in S.wall_specs()]
    for b in buildings:
        fp = b.footprint
        for i in range(4):
            rel = (i - b.front_edge) % 4
            kind = ["front", "side1", "back", "side2"][rel]
            ppm = {"front": 1.0, "back": 0.2}.get(kind, 0.5)
            specs.append((f"{b.name}_{kind}", fp[i], fp[(i + 1) % 4], 0.0, b.height, ppm, kind == "front"))
    return specs


def _plane_job(job):
    """Texture of one plane (its own seed stream)."""
    seed, k, name, a2d, b2d, z0, hgt, ppm_factor, texture_scale, lit, kind = job
    rng = np.random.default_rng([seed, 0, 1000 + k])
    if kind == "ground":
        w, h = b2d
        return textures.ground_texture(rng, w, h, S.GROUND_PPM * texture_scale)
    width = float(np.hypot(b2d[0] - a2d[0], b2d[1] - a2d[1]))
    return textures.facade_texture(rng, width, hgt, S.FACADE_PPM * texture_scale * ppm_factor,
                                   ground_floor_m=z0, windows=not name.startswith("pillar"), lit_fraction=lit)


def site_lights(buildings: list[Building], gain: float) -> list:
    lights = S.night_lights(gain)
    warm, white = (0.62, 0.85, 1.0), (0.95, 0.97, 1.0)
    for k, b in enumerate(buildings):
        fp = np.asarray(b.footprint)
        a, c = fp[b.front_edge], fp[(b.front_edge + 1) % 4]
        mid = 0.5 * (a + c)
        out = mid - SQUARE_CENTER
        out = -out / np.linalg.norm(out)                 # from the front towards the square
        pos = mid + 5.0 * out
        width = float(np.linalg.norm(c - a))
        lights.append(S._spot(f"flood_{b.name}", (pos[0], pos[1], 0.3), (mid[0], mid[1], 0.45 * b.height),
                              8, 40, (14 + 0.9 * width) * gain, warm if k % 2 else white))
    for i in range(8):
        ang = 2 * math.pi * (i + 0.5) / 8
        x, y = SQUARE_CENTER + 21.0 * np.array([math.sin(ang), math.cos(ang)])
        lights.append(S._spot(f"square_lamp_{i}", (x, y, 4.5), (x, y, 0.0), 30, 70, 6 * gain, warm))
    return lights


def ground_extent(buildings: list[Building]) -> tuple:
    pts = np.concatenate([np.asarray(b.footprint) for b in buildings] + [np.asarray(S.BODY_FOOTPRINT)])
    x0, y0 = np.minimum(pts.min(0) - 6.0, [S.GROUND_EXTENT[0], S.GROUND_EXTENT[1]])
    x1, y1 = np.maximum(pts.max(0) + 6.0, [S.GROUND_EXTENT[2], S.GROUND_EXTENT[3]])
    return (float(np.floor(x0)), float(np.floor(y0)), float(np.ceil(x1)), float(np.ceil(y1)))


def _pool_map(fn, jobs, workers: int):
    if workers > 1 and "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
        from concurrent.futures import ProcessPoolExecutor
        threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
                return list(pool.map(fn, jobs, chunksize=1))
        finally:
            cv2.setNumThreads(threads)
    return [fn(j) for j in jobs]


_BAKE = None


def _bake_job(k):
    planes, lights, night, days = _BAKE
    p = planes[k]
    walls = [q for q in planes if q.kind == "facade" and q is not p]
    lm, ppm = S.bake_lightmap(p, lights, np.asarray(night.ambient_bgr), walls)
    return lm, ppm, [S.bake_daylight(p, d, walls) for d in days]


def build_site_scene(seed: int, texture_scale: float, day: DayLook, night: NightLook, params: SiteParams,
                     workers: int = 1) -> S.Scene:
    """The site's planes (textures, mips, one day light map per time of day, the night light
    map), lights and obstacles."""
    global _BAKE
    rng = np.random.default_rng([seed, 0, 999])
    buildings = site_buildings(rng, params)
    specs = site_wall_specs(buildings)
    extent = ground_extent(buildings)
    jobs = [(seed, k, nm, a, b, z0, h, f, texture_scale, night.lit_window_fraction, "facade")
            for k, (nm, a, b, z0, h, f, _) in enumerate(specs)]
    jobs.append((seed, len(specs), "ground", None, (extent[2] - extent[0], extent[3] - extent[1]), 0, 0, 1.0,
                 texture_scale, 0.0, "ground"))
    texs = _pool_map(_plane_job, jobs, workers)
    planes = [S._wall(nm, a, b, z0, h, tex) for (nm, a, b, z0, h, _, _), tex in zip(specs, texs)]
    x0, y0, x1, y1 = extent
    planes.append(S.Plane("ground", "ground", np.array([x0, y0, 0.0]), np.array([1.0, 0, 0]),
                          np.array([0, 1.0, 0]), x1 - x0, y1 - y0, texs[-1]))
    fronts = [nm for nm, *_, is_front in specs if is_front]
    lights = site_lights(buildings, night.floodlight_gain)
    days = [replace(day, sun_towards=t.sun_towards, sun_bgr=t.sun_bgr, sky_ambient_bgr=t.sky_ambient_bgr)
            for t in params.times_of_day]
    for p in planes:
        p.mips = S.mip_pyramid(p.texture.bgra)
    _BAKE = (planes, lights, night, days)
    try:
        baked = _pool_map(_bake_job, list(range(len(planes))), workers)
    finally:
        _BAKE = None
    for p, (lm, ppm, dls) in zip(planes, baked):
        p.lightmap, p.lightmap_ppm = lm, ppm
        p.day_lightmaps = dls
        p.day_lightmap = dls[0]
    obstacles = ([np.array(S.BODY_FOOTPRINT)] + [np.array(S._box_poly(b)) for b in (S.PILLAR_BOX, S.KIOSK_BOX)]
                 + [np.asarray(b.footprint) for b in buildings])
    log.info("site: %d buildings around the square, %d planes, %.1f M texels, %d lights, %d times of day",
             len(buildings), len(planes), sum(p.texture.bgra.shape[0] * p.texture.bgra.shape[1] for p in planes) / 1e6,
             len(lights), len(days))
    sc = S.Scene(planes, lights, obstacles)
    sc.extent = extent
    sc.fronts = fronts
    sc.buildings = buildings
    return sc


# ---------------------------------------------------------------- photo collection
def site_photo_cameras(rng: np.random.Generator, scene, n: int, sizes, params: SiteParams,
                       building_fraction) -> tuple[list, list]:
    """``n`` photos of the site and the time of day (index) of each."""
    from .trajectory import look_rotation, make_camera, yaw_pitch_towards
    fronts = [p for p in scene.planes if p.name in set(scene.fronts)]
    weights = np.array([p.width for p in fronts])
    weights /= weights.sum()
    x0, y0, x1, y1 = scene.extent
    cams, times = [], []
    for i in range(n):
        for attempt in range(400):
            pl = fronts[int(rng.choice(len(fronts), p=weights))]
            a = rng.uniform(0.1, 0.9) * pl.width
            b = rng.uniform(0.15, 0.75) * pl.height
            target = pl.points(a, b)
            # a standpoint in front of the facade, within a cone about its normal
            ang = math.radians(rng.uniform(-params.view_cone_deg, params.view_cone_deg))
            nrm = pl.normal[:2] / np.linalg.norm(pl.normal[:2])
            dirn = np.array([nrm[0] * math.cos(ang) - nrm[1] * math.sin(ang),
                             nrm[0] * math.sin(ang) + nrm[1] * math.cos(ang)])
            dist = rng.uniform(*params.photo_distance_m)
            xy = target[:2] + dist * dirn
            if not (x0 + 2 < xy[0] < x1 - 2 and y0 + 2 < xy[1] < y1 - 2):
                continue
            if S.free_space_clearance(scene, xy)[0] < params.min_clearance_m:
                continue
            C = np.array([xy[0], xy[1], rng.uniform(*params.photo_height_m)])
            yaw, pitch = yaw_pitch_towards(C, target)
            pitch = float(np.clip(pitch, *np.radians((-6.0, 30.0))))
            roll = math.radians(rng.normal(0.0, 1.5))
            w, h = sizes[int(rng.integers(len(sizes)))]
            f = rng.uniform(*params.focal_range) * max(w, h)
            cx = (w - 1) / 2 + rng.uniform(-0.01, 0.01) * w
            cy = (h - 1) / 2 + rng.uniform(-0.01, 0.01) * h
            cam = make_camera(f"photo_{i:04d}.jpg", w, h, f, f, cx, cy, look_rotation(yaw, pitch, roll), C)
            if building_fraction(cam) >= params.min_building_fraction:
                cams.append(cam)
                times.append(int(rng.integers(len(params.times_of_day))))
                break
        else:
            raise RuntimeError(f"could not place photo {i} on the site")
    return cams, times

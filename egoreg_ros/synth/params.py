"""The tunable numbers of the synthetic data set, in one place.

Looks (day, night), the shared sensor model, the head motion of the egocentric sequences,
the photo collection and the size presets. (The landmark's geometry and where its lights
stand are the scene itself: scene.py.) Radiance is linear (an albedo of 1 under an
irradiance of 1 gives 1); the sensor maps ``radiance * exposure`` = 1 to full scale
before gamma. Everything here, and the scene, is recorded in ``scene.json``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace

GENERATOR_VERSION = "1.1"  # 1.1: labels.csv gains landmark_fraction


@dataclass(frozen=True)
class SensorLook:
    """A lighting condition and the camera settings used under it."""
    exposure: float               # radiance -> [0, 1] of full scale (before noise and gamma)
    exposure_jitter: float        # log-normal sigma of a per-photo (per-sequence) exposure factor
    optics_blur_sigma: float      # Gaussian PSF of lens + sensor (pixels)
    full_well: float              # electrons at full scale: shot noise variance = electrons
    read_noise: float             # electrons, Gaussian
    gamma: float                  # output = linear ** (1 / gamma)
    sky_zenith_bgr: tuple         # background radiance for rays that hit nothing
    sky_horizon_bgr: tuple
    far_ground_bgr: tuple         # background radiance below the horizon (beyond the ground)


@dataclass(frozen=True)
class DayLook(SensorLook):
    sun_towards: tuple = (-0.80, -0.35, 0.48)     # towards the sun (world, z up): low, front left
    sun_bgr: tuple = (1.00, 1.12, 1.22)           # sun irradiance on a surface facing it (warm)
    sky_ambient_bgr: tuple = (0.36, 0.31, 0.27)   # sky irradiance on a vertical wall (bluish)
    ground_ambient_factor: float = 1.35           # an up-facing plane sees the whole sky


@dataclass(frozen=True)
class NightLook(SensorLook):
    ambient_bgr: tuple = (0.0040, 0.0032, 0.0028)  # moon/skyglow irradiance on every surface
    floodlight_gain: float = 1.0                  # scales every light's intensity
    lit_window_fraction: float = 0.28             # windows glowing from inside
    window_radiance_bgr: tuple = (0.22, 0.42, 0.62)  # warm interior light (BGR)


DAY = DayLook(exposure=1.15, exposure_jitter=0.12, optics_blur_sigma=0.45, full_well=8000.0,
              read_noise=2.0, gamma=2.2, sky_zenith_bgr=(0.80, 0.55, 0.38),
              sky_horizon_bgr=(0.92, 0.86, 0.80), far_ground_bgr=(0.28, 0.30, 0.31))
# Night: a small sensor at high gain, a dark scene lit by floodlights fixed in 3D.
NIGHT = NightLook(exposure=1.35, exposure_jitter=0.10, optics_blur_sigma=1.1, full_well=400.0,
                  read_noise=1.6, gamma=2.2, sky_zenith_bgr=(0.0025, 0.0012, 0.0008),
                  sky_horizon_bgr=(0.006, 0.0055, 0.0055), far_ground_bgr=(0.0015, 0.0015, 0.0015))


@dataclass(frozen=True)
class MotionParams:
    """Head motion of the egocentric sequences and the rule that labels frames unstable."""
    fps: float = 30.0
    exposure_time_s: float = 1.0 / 60.0   # same shutter by day and by night (labels are shared)
    walk_speed_m_s: float = 1.3
    head_height_m: float = 1.65
    step_hz: float = 2.0                  # vertical bob at the step frequency
    bob_amplitude_m: float = 0.03
    sway_amplitude_m: float = 0.02        # lateral sway at half the step frequency
    jitter_deg: tuple = (2.0, 1.5, 1.0)   # yaw, pitch, roll rotation jitter (amplitude, degrees)
    jitter_hz: tuple = (0.4, 2.2)         # frequency band of the jitter
    turns_per_sequence: tuple = (1, 3)    # fast head turns, inclusive range
    turn_amplitude_deg: tuple = (45.0, 80.0)
    turn_duration_s: tuple = (0.30, 0.50)  # each way (out and back), minimum-jerk profile
    turn_hold_s: tuple = (0.0, 0.35)
    turn_min_gap_s: float = 0.6           # steady walking between turns and at the ends
    # A frame is unstable (unusable for local features) when the image-space motion of the
    # scene during the exposure exceeds this many pixels (max over the image, from GT).
    unstable_blur_px: float = 8.0
    subframe_step_px: float = 2.0         # motion blur: one sub-frame per this much image motion
    max_subframes: int = 24
    focal_factor: float = 0.78            # sequence fx = fy = factor * width (about 65 deg HFOV)


@dataclass(frozen=True)
class PhotoParams:
    """The daytime photo collection used for mapping."""
    focal_range: tuple = (0.70, 1.30)     # fx / width
    height_range_m: tuple = (1.5, 2.5)
    distance_range_m: tuple = (13.0, 36.0)  # from the building's centre
    azimuth_range_deg: tuple = (-80.0, 80.0)  # 0 = in front of the main facade
    pitch_range_deg: tuple = (-4.0, 22.0)
    roll_sigma_deg: float = 1.5
    min_clearance_m: float = 5.0          # photographers stand back from the walls
    min_building_fraction: float = 0.45   # of the image covered by the landmark
    jpeg_quality: int = 92


@dataclass(frozen=True)
class TimeOfDay:
    """A daytime lighting of the site's photos: sun direction and colour, sky light, exposure."""
    name: str
    sun_towards: tuple
    sun_bgr: tuple
    sky_ambient_bgr: tuple
    exposure_factor: float = 1.0


@dataclass(frozen=True)
class SiteParams:
    """The landmark-size site (site.py): buildings around the square and its photo collection."""
    facades: int = 6                          # buildings around the square (besides the palace)
    arc_deg: tuple = (70.0, 290.0)            # azimuths (0 = towards the palace) they stand on
    front_distance_m: float = 30.0            # square centre -> building front
    width_m: tuple = (12.0, 22.0)
    depth_m: tuple = (8.0, 14.0)
    height_m: tuple = (8.0, 18.0)
    photo_distance_m: tuple = (7.0, 34.0)     # photographer -> aimed facade point
    photo_height_m: tuple = (1.4, 3.0)
    view_cone_deg: float = 65.0               # standpoints within this angle of the facade normal
    focal_range: tuple = (0.5, 1.6)           # fx / longer side
    min_clearance_m: float = 2.5
    min_building_fraction: float = 0.4
    times_of_day: tuple = (
        TimeOfDay("midday", (-0.80, -0.35, 0.48), (1.00, 1.12, 1.22), (0.36, 0.31, 0.27), 1.0),
        TimeOfDay("morning", (0.85, -0.30, 0.25), (0.70, 0.95, 1.25), (0.30, 0.27, 0.25), 1.25),
        TimeOfDay("evening", (-0.70, 0.55, 0.18), (0.45, 0.75, 1.20), (0.28, 0.24, 0.22), 1.45),
    )


@dataclass(frozen=True)
class SynthOptions:
    """What to generate. ``preset`` picks defaults; explicit fields override them."""
    seed: int = 0
    photos: int = 36
    frames: int = 120                      # per sequence (4 s at 30 Hz)
    sequences: int = 2
    width: int = 640                       # sequence frames
    height: int = 480
    photo_sizes: tuple = ((800, 600), (960, 720), (1024, 768))
    texture_scale: float = 1.0             # texel density multiplier (tests use less)
    motion: MotionParams = field(default_factory=MotionParams)
    photo: PhotoParams = field(default_factory=PhotoParams)
    site: SiteParams | None = None         # the landmark-size site (preset "site"); None: one landmark

    def validate(self) -> "SynthOptions":
        if self.seed < 0:
            raise ValueError("seed must be >= 0")
        if self.photos < 2:
            raise ValueError("photos must be >= 2")
        if self.sequences < 0:
            raise ValueError("sequences must be >= 0")
        if self.sequences and self.frames < 2:
            raise ValueError("frames must be >= 2")
        if not (64 <= self.width <= 4096 and 48 <= self.height <= 4096):
            raise ValueError("width must be in [64, 4096] and height in [48, 4096]")
        if not (0.1 <= self.texture_scale <= 2.0):
            raise ValueError("texture_scale must be in [0.1, 2]")
        if self.site is not None and not (1 <= self.site.facades <= 40):
            raise ValueError("facades must be in [1, 40]")
        return self

    def to_dict(self) -> dict:
        d = asdict(self)
        if self.site is None:
            del d["site"]          # the single-landmark presets' scene.json stays as it was
        return d


PRESETS = {
    "default": {},
    # For tests: a few seconds. Two short sequences, each with one fast head turn.
    "small": dict(photos=14, frames=45, sequences=2, width=320, height=240,
                  photo_sizes=((512, 384), (640, 480)), texture_scale=0.5,
                  photo=replace(PhotoParams(), azimuth_range_deg=(-70.0, 70.0)),
                  motion=replace(MotionParams(), turns_per_sequence=(1, 1), turn_min_gap_s=0.3,
                                 turn_duration_s=(0.25, 0.3), turn_hold_s=(0.0, 0.1))),
}


PRESETS["site"] = dict(photos=300, photo_sizes=((1024, 768), (1024, 683), (768, 1024)), site=SiteParams())


def make_options(preset: str = "default", facades: int | None = None, **overrides) -> SynthOptions:
    """Options of a preset with some fields overridden (None values are ignored).
    ``facades``: buildings around the square (the site preset only)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    names = {f.name for f in fields(SynthOptions)}
    unknown = set(overrides) - names
    if unknown:
        raise ValueError(f"unknown option(s): {', '.join(sorted(unknown))}")
    kw = dict(PRESETS[preset])
    kw.update({k: v for k, v in overrides.items() if v is not None})
    if facades is not None:
        if kw.get("site") is None:
            raise ValueError("facades applies to the site preset (egoreg synth --photos N --facades M)")
        kw["site"] = replace(kw["site"], facades=int(facades))
    return SynthOptions(**kw).validate()

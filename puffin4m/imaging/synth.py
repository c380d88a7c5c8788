"""Procedural synthetic panoramas: the embedded default dataset and test fixtures.

Scenes are ray-cast per panorama pixel from analytic geometry (a box room seen from inside, or a
ground plane with box buildings and poles), so every straight edge is exactly world-vertical or
world-horizontal (Manhattan / Atlanta structure) and gravity is known. Surface patterns (lines,
rectangles, tiles, noise) are box-filtered over each pixel's footprint on the surface, so there is
detail at many scales without texture aliasing; only object silhouettes are point-sampled.

A tilted panorama with R_align = tilt shades the pixel whose own-frame direction is d_P with the
scene at d_world = tilt @ d_P (docs/conventions.md). Geometry is in metres in the world frame
(y down), the eye at the origin. Internally rays and colours are channel-first, (3, N), which keeps
numpy's inner loops long.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from puffin4m.geometry.camera import (
    camera_to_world,
    equirect_directions,
    equirect_to_direction,
    rot_y,
)

EDGE = 0.05  # width of structural edges (room corners, frames, building corners), metres
SEAM = 0.02  # width of tile joints, panel seams and mullions, metres
NOISE_TABLE = 256  # side of the square table of lattice values (a power of two: the noise period)
DARK = np.array([0.03, 0.03, 0.03], np.float32)  # paint of edges and seams
UP = np.array([0.0, -1.0, 0.0], np.float32)
BLOCK = 1 << 17  # pixels per rendering block


# --- rays ----------------------------------------------------------------------------------------


def _size(width: int) -> tuple[int, int]:
    """(H, W) of a 2:1 panorama `width` pixels wide."""
    if width < 2 or width % 2:
        raise ValueError(f"panorama width must be a positive even number, got {width}")
    return width // 2, width


def _render(radiance, width: int, tilt: np.ndarray | None) -> np.ndarray:
    """(H, W, 3) float32 image of radiance(d, pix) -> (3, N), called on the world directions
    d = tilt @ d_P (3, N) of blocks of panorama rows; pix is the angular pixel pitch. Blocks keep
    the working set in cache and the memory use flat at any resolution."""
    h, w = _size(width)
    tilt = np.eye(3) if tilt is None else np.asarray(tilt, float)
    out = np.empty((h, w, 3), np.float32)
    u, rows = np.arange(w, dtype=float)[None, :], max(1, BLOCK // w)
    for r in range(0, h, rows):
        v = np.arange(r, min(r + rows, h), dtype=float)[:, None]
        d_p = equirect_to_direction(*np.broadcast_arrays(u, v), w, h).reshape(-1, 3)
        d = np.ascontiguousarray(tilt @ d_p.T, np.float32)
        out[r : r + rows] = radiance(d, 2 * np.pi / w).T.reshape(-1, w, 3)
    return out


def _footprint(t, pix: float, along, normal):
    """Extent along a plane axis of a pixel's cone (angle pix) meeting the plane at distance t;
    `along` and `normal` are the ray's components along that axis and the plane normal."""
    return t * pix * np.sqrt(1 + (along / normal) ** 2)


def _slabs(origin: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Per-axis entry and exit distances, each (3, N), of rays origin + t d through lo <= x <= hi
    ((3,) bounds)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin)[:, None] / d, (hi - origin)[:, None] / d
    return np.minimum(t1, t2), np.maximum(t1, t2)


def _pick(x: np.ndarray, index: np.ndarray) -> np.ndarray:
    """x[index[n], n] for (3, N) x: each ray's component along its own axis."""
    return np.take_along_axis(x, index[None], 0)[0]


def _lambert(normal: np.ndarray, ambient: np.ndarray, sun_rgb: np.ndarray, sun: np.ndarray):
    """Irradiance (3, N) of surfaces with unit normals (3, N) or (3,) under sky and sun."""
    cos = np.maximum(np.tensordot(sun, normal, 1), 0)
    return ambient[:, None] + sun_rgb[:, None] * cos


# --- box-filtered patterns -----------------------------------------------------------------------


def _band(x, lo: float, hi: float, fw):
    """Fraction of the footprint [x - fw/2, x + fw/2] that lies in [lo, hi]."""
    return (np.clip(x + fw / 2, lo, hi) - np.clip(x - fw / 2, lo, hi)) / fw


def _lines_cdf(x, period: float, width: float):
    """Length of line in (-inf, x], up to a constant, for lines `width` wide centred on k period."""
    x = x + width / 2
    return np.floor(x / period) * width + np.clip(np.mod(x, period), 0, width)


def _lines(x, period: float, width: float, fw):
    """Box-filtered coverage of periodic lines; tends to width / period where fw >> period."""
    cover = (_lines_cdf(x + fw / 2, period, width) - _lines_cdf(x - fw / 2, period, width)) / fw
    return np.clip(cover, 0, 1)


def _rect(a, b, fw, box):
    """Coverage of the rectangle box = (a0, a1, b0, b1); fw is the (2, N) footprint."""
    return _band(a, box[0], box[1], fw[0]) * _band(b, box[2], box[3], fw[1])


def _shrink(box, w: float) -> tuple:
    return box[0] + w, box[1] - w, box[2] + w, box[3] - w


def _outline(a, b, fw, box, w: float):
    """Coverage of a rectangle's border, `w` wide inside it."""
    return _rect(a, b, fw, box) - _rect(a, b, fw, _shrink(box, w))


def _border(a, b, fw, size):
    """A face's own edge line, EDGE / 2 wide inside a face of size (length, height), so that two
    faces meeting at a corner draw one EDGE-wide line."""
    return 1 - _rect(a, b, fw, _shrink((0.0, size[0], 0.0, size[1]), EDGE / 2))


def _grid(a, b, fw, period: float, width: float):
    """Coverage of a square grid of lines (tile joints) `width` wide every `period` metres."""
    return 1 - (1 - _lines(a, period, width, fw[0])) * (1 - _lines(b, period, width, fw[1]))


def _lattice(i, j, table: np.ndarray):
    """Random value in [0, 1) at integer lattice points (i, j) from a square table (wraps)."""
    n = int(np.sqrt(table.size))
    return np.take(table, (i & (n - 1)) * n + (j & (n - 1)))


def _value_noise(a, b, table: np.ndarray):
    """Smooth value noise in [0, 1) on a unit lattice (smoothstep-weighted bilinear)."""
    n = int(np.sqrt(table.size))
    fa, fb = np.floor(a), np.floor(b)
    i, j = fa.astype(np.int32), fb.astype(np.int32)
    rows, cols = ((i & (n - 1)) * n, ((i + 1) & (n - 1)) * n), (j & (n - 1), (j + 1) & (n - 1))
    (v00, v01), (v10, v11) = [[np.take(table, r + c) for c in cols] for r in rows]
    sa, sb = a - fa, b - fb
    sa, sb = sa * sa * (3 - 2 * sa), sb * sb * (3 - 2 * sb)
    low, high = v00 + sa * (v10 - v00), v01 + sa * (v11 - v01)
    return low + sb * (high - low)


def _fbm(a, b, fw, table: np.ndarray, scale: float, octaves: int):
    """Fractal noise in [-1, 1], octaves from `scale` metres down by halves; an octave fades out as
    the footprint fw nears its wavelength, so the noise is band-limited (alias-free)."""
    total = np.zeros_like(a)
    for k in range(octaves):
        freq = 2.0**k / scale
        gain = 0.6**k * np.clip(1 - fw * freq, 0, 1)
        total += gain * (2 * _value_noise(a * freq + 37.1 * k, b * freq - 11.7 * k, table) - 1)
    return total * (0.4 / (1 - 0.6**octaves))


def _cells(a, b, fw, table: np.ndarray, period: float):
    """Per-tile random value in [-0.5, 0.5), fading to 0 where a pixel covers whole tiles."""
    i, j = np.floor(a / period).astype(np.int32), np.floor(b / period).astype(np.int32)
    return (_lattice(i, j, table) - 0.5) * np.clip(1 - fw / period, 0, 1)


def _mix(base, colour, cover):
    """Paint `colour` ((3,) or (3, N)) over `base` (3, N) with coverage `cover` (N,)."""
    colour = colour[:, None] if colour.ndim == 1 else colour
    return base + cover * (colour - base)


def _tint(rng: np.random.Generator, grey: tuple[float, float], spread: float = 0.1) -> np.ndarray:
    """A seeded colour: a grey level drawn from `grey`, each channel scaled by 1 +- spread."""
    return (rng.uniform(*grey) * (1 + rng.uniform(-spread, spread, 3))).astype(np.float32)


# --- room ----------------------------------------------------------------------------------------

# Faces are numbered 2 * axis + side (side 1: the hi plane): 0, 1 walls x = lo / hi, 2 ceiling
# (y = lo: y points down), 3 floor, 4, 5 walls z = lo / hi. Face coordinates (a, b) in metres:
# along the wall and height above the floor on walls, (x, z) from the room corner otherwise.
WALLS = (0, 1, 4, 5)
FACE_AXES = {0: (2, 1), 1: (2, 1), 2: (0, 2), 3: (0, 2), 4: (0, 1), 5: (0, 1)}
WINDOW = np.array([0.85, 0.92, 1.0], np.float32)  # daylight seen through a window (emissive)
LAMP = np.array([1.0, 0.98, 0.93], np.float32)  # ceiling light panel (emissive)


@dataclass(frozen=True)
class _Room:
    lo: np.ndarray  # (3,) room corner relative to the eye; lo[1] is the ceiling plane
    hi: np.ndarray  # (3,) opposite corner; hi[1] is the floor plane (the eye height)
    gain: np.ndarray  # (6,) light level per face
    lamp: tuple  # light panel (a0, a1, b0, b1) in ceiling coordinates
    openings: dict  # wall face -> list of ("door" | "window", (a0, a1, b0, b1))
    wall: np.ndarray
    wainscot: np.ndarray
    floor: np.ndarray
    ceiling: np.ndarray
    door: np.ndarray
    tile: float  # floor tile size
    panel: float  # wainscot panel width
    rail: float  # wainscot height
    stripe: float  # wallpaper stripe period
    table: np.ndarray  # noise lattice values


def _room_layout(rng: np.random.Generator) -> _Room:
    """A seeded room about 6 x 3 x 8 m, the eye 1.4-1.7 m high away from the centre, a door on
    one wall and a window on two others; colours and pattern sizes vary with the seed."""
    size = np.array([rng.uniform(4.5, 7.0), rng.uniform(2.7, 3.2), rng.uniform(6.0, 9.0)])
    eye = size * [rng.uniform(0.3, 0.7), 1, rng.uniform(0.3, 0.7)] - [0, rng.uniform(1.4, 1.7), 0]
    length = {f: size[FACE_AXES[f][0]] for f in WALLS}
    door_wall, *window_walls = rng.permutation(WALLS)[:3]
    openings = {f: [] for f in WALLS}
    width = rng.uniform(0.85, 1.0)
    a0 = rng.uniform(0.4, length[door_wall] - width - 0.4)
    openings[door_wall].append(("door", (a0, a0 + width, 0.0, rng.uniform(2.0, 2.2))))
    for f in window_walls:
        width = rng.uniform(1.0, 2.0)
        a0 = rng.uniform(0.5, length[f] - width - 0.5)
        sill, top = rng.uniform(0.8, 1.0), size[1] - rng.uniform(0.4, 0.7)
        openings[f].append(("window", (a0, a0 + width, sill, top)))
    centre, half = size[[0, 2]] * rng.uniform(0.35, 0.65, 2), rng.uniform([0.3, 0.25], [0.7, 0.5])
    return _Room(
        lo=(-eye).astype(np.float32),
        hi=(size - eye).astype(np.float32),
        gain=np.r_[rng.uniform(0.8, 1, 2), 0.7, 0.9, rng.uniform(0.8, 1, 2)].astype(np.float32),
        lamp=(centre[0] - half[0], centre[0] + half[0], centre[1] - half[1], centre[1] + half[1]),
        openings=openings,
        wall=_tint(rng, (0.45, 0.75)),
        wainscot=_tint(rng, (0.25, 0.5)),
        floor=_tint(rng, (0.12, 0.35), 0.15),
        ceiling=_tint(rng, (0.7, 0.85), 0.03),
        door=_tint(rng, (0.2, 0.35), 0.3),
        tile=rng.uniform(0.4, 0.8),
        panel=rng.uniform(0.6, 1.2),
        rail=rng.uniform(0.8, 1.1),
        stripe=rng.uniform(0.08, 0.2),
        table=rng.random(NOISE_TABLE**2, np.float32),
    )


def _face_coords(rm: _Room, f: int, p, d, t, pix: float):
    """Face coordinates (a, b), their footprints (2, N) and the face size, for hits on face f."""
    axes = list(FACE_AXES[f])
    a = p[axes[0]] - rm.lo[axes[0]]
    b = rm.hi[1] - p[1] if f in WALLS else p[2] - rm.lo[2]
    return a, b, _footprint(t, pix, d[axes], d[f // 2]), (rm.hi - rm.lo)[axes]


def _door(rm: _Room, colour, a, b, fw, box, shade):
    """A door leaf with a frame and two inset panels."""
    colour = _mix(colour, rm.door[:, None] * shade, _rect(a, b, fw, box))
    mid = (box[2] + box[3]) / 2
    panels = [_shrink(q, 0.12) for q in [(*box[:3], mid), (*box[:2], mid, box[3])]]
    marks = [_outline(a, b, fw, box, EDGE)] + [_outline(a, b, fw, q, SEAM) for q in panels]
    return _mix(colour, DARK, np.maximum.reduce(marks))


def _window(rm: _Room, colour, a, b, fw, box, shade):
    """A bright (emissive) window with a frame and a mullion cross."""
    inside = _rect(a, b, fw, box)
    ma, mb = (box[0] + box[1]) / 2, (box[2] + box[3]) / 2
    cross = np.maximum(_band(a, ma - SEAM, ma + SEAM, fw[0]), _band(b, mb - SEAM, mb + SEAM, fw[1]))
    marks = np.maximum(_outline(a, b, fw, box, EDGE), cross * inside)
    return _mix(_mix(colour, WINDOW, inside), DARK, marks)


OPENINGS = {"door": _door, "window": _window}


def _wall(rm: _Room, f: int, a, b, fw, size, shade):
    """Striped wallpaper over a panelled wainscot with a rail and skirting, plus openings."""
    lower = _band(b, -1.0, rm.rail, fw[1])
    stripes = 1 - 0.08 * _lines(a, rm.stripe, rm.stripe / 2, fw[0])
    grain = 1 + 0.25 * _fbm(a + 97.0 * f, b, fw.max(0), rm.table, 2.0, 6)
    albedo = _mix(rm.wall[:, None] * stripes, rm.wainscot, lower) * grain
    marks = [
        _lines(a, rm.panel, SEAM, fw[0]) * lower,
        _band(b, rm.rail - SEAM, rm.rail + SEAM, fw[1]),
        _band(b, 0.12 - SEAM / 2, 0.12 + SEAM / 2, fw[1]),
        _border(a, b, fw, size),
    ]
    colour = _mix(albedo, DARK, np.maximum.reduce(marks)) * shade
    for kind, box in rm.openings[f]:
        colour = OPENINGS[kind](rm, colour, a, b, fw, box, shade)
    return colour


def _floor(rm: _Room, f: int, a, b, fw, size, shade):
    """Floor tiles with per-tile colour variation and dark joints."""
    fmax = fw.max(0)
    tone = 1 + 0.5 * _cells(a, b, fmax, rm.table, rm.tile)
    tone += 0.3 * _fbm(a, b, fmax, rm.table, 1.0, 6)
    marks = np.maximum(_grid(a, b, fw, rm.tile, SEAM), _border(a, b, fw, size))
    return _mix(rm.floor[:, None] * tone, DARK, marks) * shade


def _ceiling(rm: _Room, f: int, a, b, fw, size, shade):
    """Ceiling boards on a grid of joints, with an emissive light panel."""
    tone = 1 + 0.1 * _fbm(a + 53.0, b, fw.max(0), rm.table, 1.0, 5)
    albedo = _mix(rm.ceiling[:, None] * tone, 0.6 * rm.ceiling, _grid(a, b, fw, 0.6, SEAM))
    colour = _mix(albedo, DARK, _border(a, b, fw, size)) * shade
    colour = _mix(colour, LAMP, _rect(a, b, fw, rm.lamp))
    return _mix(colour, DARK, _outline(a, b, fw, rm.lamp, EDGE))


FACE_SHADERS = {f: _wall for f in WALLS} | {2: _ceiling, 3: _floor}


def _room_radiance(rm: _Room, d: np.ndarray, pix: float) -> np.ndarray:
    """Colour (3, N) seen along world directions d (3, N) from the eye inside the room."""
    _, t_exit = _slabs(np.zeros(3, np.float32), d, rm.lo, rm.hi)
    axis = t_exit.argmin(0)
    t = _pick(t_exit, axis)
    face = 2 * axis + (_pick(d, axis) > 0)
    p = t * d
    lamp = rm.lo + np.array([sum(rm.lamp[:2]) / 2, 0, sum(rm.lamp[2:]) / 2], np.float32)
    shade = rm.gain[face] * (0.7 + 0.3 * np.exp(-np.sum((p - lamp[:, None]) ** 2, 0) / 18))
    out = np.empty_like(d)
    for f, shader in FACE_SHADERS.items():
        idx = np.flatnonzero(face == f)
        a, b, fw, size = _face_coords(rm, f, p[:, idx], d[:, idx], t[idx], pix)
        out[:, idx] = shader(rm, f, a, b, fw, size, shade[idx])
    return np.clip(out, 0, 1)


def room(width: int = 2048, seed: int = 0, tilt: np.ndarray | None = None) -> np.ndarray:
    """An indoor box room seen from inside, (H, W, 3) float32 linear RGB in [0, 1], H = width // 2;
    `tilt` is the panorama's R_align (d_world = tilt @ d_P), None for upright."""
    layout = _room_layout(np.random.default_rng(seed))
    return _render(partial(_room_radiance, layout), width, tilt)


# --- outdoor -------------------------------------------------------------------------------------

SUN_RADIUS = float(np.deg2rad(0.8))  # angular radius of the sun disc (enlarged to span pixels)
CLOUD_HEIGHT = 2000.0  # metres above the eye


@dataclass(frozen=True)
class _Building:
    centre: np.ndarray  # (3,) world position of the footprint centre, at eye level (y = 0)
    half: np.ndarray  # (2,) half extents of the footprint along its own x and z axes
    height: float
    yaw: float  # rotation about the vertical: 0 is aligned with the world axes
    colour: np.ndarray
    bay: float  # window spacing along a facade
    storey: float  # floor-to-floor height


@dataclass(frozen=True)
class _Pole:
    centre: np.ndarray  # (2,) (x, z)
    radius: float
    height: float


@dataclass(frozen=True)
class _Outdoor:
    eye: float  # eye height above the ground plane y = eye
    sun: np.ndarray  # (3,) unit direction towards the sun
    sun_rgb: np.ndarray  # irradiance of the sun on a surface facing it
    ambient: np.ndarray  # irradiance from the sky
    zenith: np.ndarray
    horizon: np.ndarray  # also the colour of haze
    haze: float  # distance at which haze covers 63 % of a surface, metres
    clouds: float  # cloud threshold: higher, fewer clouds
    ground: np.ndarray
    paving: float  # paving slab size
    shift: np.ndarray  # (2,) paving offset, so that no joint runs under the eye
    glass: np.ndarray
    buildings: tuple
    poles: tuple
    table: np.ndarray  # noise lattice values


def _building(rng: np.random.Generator, sun_azimuth: float, yaw: float) -> _Building:
    """A box building placed at least 40 degrees of azimuth away from the sun, so that the sun
    disc stays visible: its centre is at least 2 x its half-diagonal away (angular half-width <=
    30 deg) and at 70-290 deg from the sun's azimuth."""
    half = rng.uniform(3.0, 10.0, 2)
    distance = 2 * np.hypot(*half) + rng.uniform(2.0, 25.0)
    azimuth = sun_azimuth + np.deg2rad(rng.uniform(70.0, 290.0))
    return _Building(
        centre=(distance * np.array([np.sin(azimuth), 0, np.cos(azimuth)])).astype(np.float32),
        half=half.astype(np.float32),
        height=rng.uniform(6.0, 30.0),
        yaw=yaw + (np.deg2rad(rng.uniform(15.0, 75.0)) if rng.random() < 0.3 else 0.0),
        colour=_tint(rng, (0.2, 0.55), 0.2),
        bay=rng.uniform(2.0, 3.5),
        storey=rng.uniform(2.9, 3.6),
    )


def _pole(rng: np.random.Generator, sun_azimuth: float) -> _Pole:
    """A thin vertical pole 3-15 m away, at least 30 degrees of azimuth from the sun."""
    azimuth = sun_azimuth + np.deg2rad(rng.uniform(30.0, 330.0))
    centre = rng.uniform(3.0, 15.0) * np.array([np.sin(azimuth), np.cos(azimuth)])
    radius, height = rng.uniform(0.05, 0.1), rng.uniform(4.0, 8.0)
    return _Pole(centre=centre.astype(np.float32), radius=radius, height=height)


def _outdoor_layout(rng: np.random.Generator) -> _Outdoor:
    """A seeded street: sun 15-50 deg high, 4-6 buildings on a common grid (about a third of
    them turned: Atlanta rather than Manhattan), 3-6 poles, paving of varying size."""
    azimuth, elevation = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(15.0, 50.0))
    sun = np.cos(elevation) * np.array([np.sin(azimuth), 0, np.cos(azimuth)])
    sun += np.sin(elevation) * UP
    grid_yaw, paving = rng.uniform(0, np.pi / 2), rng.uniform(0.6, 1.5)
    return _Outdoor(
        eye=rng.uniform(1.5, 1.8),
        sun=sun.astype(np.float32),
        sun_rgb=np.array([1.0, 0.92, 0.8], np.float32) * rng.uniform(0.7, 0.9),
        ambient=np.array([0.3, 0.34, 0.4], np.float32),
        zenith=_tint(rng, (0.15, 0.25), 0.0) * np.array([0.5, 0.75, 1.4], np.float32),
        horizon=_tint(rng, (0.6, 0.8), 0.05),
        haze=rng.uniform(600.0, 2000.0),
        clouds=rng.uniform(-0.1, 0.25),
        ground=_tint(rng, (0.2, 0.4), 0.15),
        paving=paving,
        shift=(paving * rng.uniform(0.2, 0.8, 2)).astype(np.float32),
        glass=_tint(rng, (0.04, 0.1), 0.3),
        buildings=tuple(_building(rng, azimuth, grid_yaw) for _ in range(rng.integers(4, 7))),
        poles=tuple(_pole(rng, azimuth) for _ in range(rng.integers(3, 7))),
        table=rng.random(NOISE_TABLE**2, np.float32),
    )


def _ground_hit(sc: _Outdoor, d):
    """Distance to the ground plane y = eye, inf for rays that do not go down."""
    with np.errstate(divide="ignore"):
        return np.where(d[1] > 0, sc.eye / d[1], np.inf)


def _ground_shade(sc: _Outdoor, d, t, pix: float):
    """Sunlit paving: slabs with per-slab tone, multi-scale grain and dark joints."""
    a, b = t * d[0] + sc.shift[0], t * d[2] + sc.shift[1]
    fw = _footprint(t, pix, d[[0, 2]], d[1])
    fmax = fw.max(0)
    tone = 1 + 0.4 * _cells(a, b, fmax, sc.table, sc.paving)
    tone += 0.3 * _fbm(a, b, fmax, sc.table, 4.0, 6)
    albedo = _mix(sc.ground[:, None] * tone, DARK, _grid(a, b, fw, sc.paving, 1.5 * SEAM))
    return albedo * _lambert(UP, sc.ambient, sc.sun_rgb, sc.sun)


def _building_frame(sc: _Outdoor, bd: _Building, d):
    """Rays in the building's own frame (origin at its footprint corner on the ground, so that
    coordinates are metres along the facade and height): origin (3,), directions (3, N) and the
    box bounds lo = 0, hi = its size."""
    rot = rot_y(bd.yaw).astype(np.float32)
    size = np.array([2 * bd.half[0], bd.height, 2 * bd.half[1]], np.float32)
    corner = bd.centre - rot @ np.array([bd.half[0], 0, bd.half[1]], np.float32)
    flip = np.array([1, -1, 1], np.float32)  # y up inside the box: height above the ground
    origin = flip * (rot.T @ -corner) + np.array([0, sc.eye, 0], np.float32)
    return origin, flip[:, None] * (rot.T @ d), np.zeros(3, np.float32), size


def _building_hit(sc: _Outdoor, bd: _Building, d):
    """Distance to the building box, inf where the ray misses it."""
    t_in, t_out = _slabs(*_building_frame(sc, bd, d))
    near = t_in.max(0)
    return np.where((near <= t_out.min(0)) & (near > 0), near, np.inf)


def _building_shade(sc: _Outdoor, bd: _Building, d, t, pix: float):
    """A facade: window grid above the ground floor, dark corner and roof lines, grain, lit by
    the sun per face. The eye is between ground and roof, so rays enter through a wall."""
    origin, dl, lo, size = _building_frame(sc, bd, d)
    axis = _slabs(origin, dl, lo, size)[0].argmax(0)  # 0 or 2: the wall's normal axis
    p = origin[:, None] + t * dl
    a, h, length = _pick(p, 2 - axis), p[1], size[2 - axis]
    n = _pick(dl, axis)
    fw = np.stack([_footprint(t, pix, _pick(dl, 2 - axis), n), _footprint(t, pix, dl[1], n)])
    windows = (
        _lines(a - length / 2, bd.bay, 0.5 * bd.bay, fw[0])
        * _lines(h - bd.storey / 2, bd.storey, 0.5 * bd.storey, fw[1])
        * _rect(a, h, fw, (0.6, length - 0.6, bd.storey, bd.height - 0.6))
    )
    grain = 1 + 0.3 * _fbm(np.where(axis == 0, a, a + 71.0), h, fw.max(0), sc.table, 3.0, 6)
    albedo = _mix(bd.colour[:, None] * grain, sc.glass, windows)
    albedo = _mix(albedo, DARK, _border(a, h, fw, (length, bd.height)))
    normal = rot_y(bd.yaw).astype(np.float32)[:, axis] * -np.sign(n)
    return albedo * _lambert(normal, sc.ambient, sc.sun_rgb, sc.sun)


def _pole_hit(sc: _Outdoor, pole: _Pole, d):
    """Distance to a vertical cylinder standing on the ground, inf where the ray misses it."""
    dxz = d[[0, 2]]
    qa, qb = np.sum(dxz**2, 0), pole.centre @ dxz
    disc = qb**2 - qa * (pole.centre @ pole.centre - pole.radius**2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qb - np.sqrt(disc)) / qa
        h = sc.eye - t * d[1]
        return np.where((disc >= 0) & (t > 0) & (h >= 0) & (h <= pole.height), t, np.inf)


def _pole_shade(sc: _Outdoor, pole: _Pole, d, t, pix: float):
    """Grey metal, lit with the cylinder's normal."""
    nxz = (t * d[[0, 2]] - pole.centre[:, None]) / pole.radius
    normal = np.stack([nxz[0], np.zeros_like(t), nxz[1]])
    return np.float32(0.35) * _lambert(normal, sc.ambient, sc.sun_rgb, sc.sun)


def _sky(sc: _Outdoor, d, pix: float):
    """Horizon-to-zenith gradient, band-limited clouds on a plane high above, and an HDR sun disc
    with a glow (the only radiance above 1)."""
    up = np.maximum(-d[1], 1e-3)
    colour = _mix(np.broadcast_to(sc.horizon[:, None], d.shape), sc.zenith, np.sqrt(up))
    t = CLOUD_HEIGHT / up
    a, b = t * d[0], t * d[2]
    fw = _footprint(t, pix, np.abs(d[[0, 2]]).max(0), up)
    cover = np.clip((_fbm(a, b, fw, sc.table, 1500.0, 6) - sc.clouds) / 0.25, 0, 1)
    colour = _mix(colour, 0.9 * sc.horizon / sc.horizon.max(), cover)  # white-ish clouds
    angle = np.arccos(np.clip(sc.sun @ d, -1, 1))
    disc = np.clip((SUN_RADIUS - angle) / pix + 0.5, 0, 1)
    return colour + sc.sun_rgb[:, None] * (0.5 * np.exp(-angle / 0.05) + 60.0 * disc)


def _outdoor_radiance(sc: _Outdoor, d: np.ndarray, pix: float) -> np.ndarray:
    """Radiance (3, N) along world directions d (3, N): the nearest of ground, buildings and poles,
    hazed with distance, else the sky."""
    objects = [(partial(_ground_hit, sc), partial(_ground_shade, sc))]
    objects += [
        (partial(_building_hit, sc, b), partial(_building_shade, sc, b)) for b in sc.buildings
    ]
    objects += [(partial(_pole_hit, sc, p), partial(_pole_shade, sc, p)) for p in sc.poles]
    t, owner = np.full(d.shape[1], np.inf, np.float32), np.full(d.shape[1], -1)
    for k, (hit, _) in enumerate(objects):
        t_k = hit(d)
        closer = t_k < t
        t[closer], owner[closer] = t_k[closer], k
    out = np.empty_like(d)
    sky = np.flatnonzero(owner < 0)
    out[:, sky] = _sky(sc, d[:, sky], pix)
    for k, (_, shade) in enumerate(objects):
        idx = np.flatnonzero(owner == k)
        haze = 1 - np.exp(-t[idx] / sc.haze)
        out[:, idx] = _mix(shade(d[:, idx], t[idx], pix), sc.horizon, haze)
    return out


def outdoor(width: int = 2048, seed: int = 0, tilt: np.ndarray | None = None) -> np.ndarray:
    """A street scene, (H, W, 3) float32 linear RGB, H = width // 2: sky with clouds and a sun disc
    (HDR: values up to about 50 near the sun), paving fading into haze, box buildings with window
    grids, poles. `tilt` is the panorama's R_align (d_world = tilt @ d_P), None for upright."""
    layout = _outdoor_layout(np.random.default_rng(seed))
    return _render(partial(_outdoor_radiance, layout), width, tilt)


# --- fixtures and the demo set -------------------------------------------------------------------


def direction_panorama(width: int) -> np.ndarray:
    """(H, W, 3) float32 panorama whose pixels hold their own unit world direction (the pixel
    centre's, from camera.equirect_directions): renders of it must equal their ray labels."""
    h, w = _size(width)
    return equirect_directions(w, h).astype(np.float32)


def checkerboard(width: int, square: int, dtype=np.uint8) -> np.ndarray:
    """(H, W, 3) checkerboard of `square`-pixel squares in panorama pixel space, values 0 and 255;
    pixel (0, 0) is 0. For anti-aliasing tests."""
    h, w = _size(width)
    parity = (np.arange(h)[:, None] // square + np.arange(w)[None, :] // square) % 2
    return np.repeat((255 * parity).astype(dtype)[..., None], 3, axis=-1)


def _encode(linear: np.ndarray, dtype) -> np.ndarray:
    """Clip to [0, 1], apply the sRGB OETF and quantise to the full range of an unsigned dtype."""
    x = np.clip(np.asarray(linear, np.float32), 0, 1)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return np.round(srgb * np.iinfo(dtype).max).astype(dtype)


def to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear RGB -> 8-bit sRGB (clipped), for writing 8-bit files."""
    return _encode(linear, np.uint8)


def to_srgb16(linear: np.ndarray) -> np.ndarray:
    """Linear RGB -> 16-bit sRGB (clipped), for writing 16-bit files."""
    return _encode(linear, np.uint16)


HOLE = 0.03  # fraction of the panorama missing in the RGBA demo file
TILTED = "synth_room_01_tilted.jpg"


def _nadir_hole(width: int, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool mask of a tripod hole around the nadir: a cap of mean angular radius HOLE * pi
    with three lobes, hence HOLE of the pixels (all rows span equal angles)."""
    h, w = _size(width)
    d = equirect_directions(w, h)
    lobes = 1 + 0.25 * np.cos(3 * (np.arctan2(d[..., 0], d[..., 2]) - rng.uniform(0, 2 * np.pi)))
    return np.arccos(np.clip(d[..., 1], -1, 1)) < HOLE * np.pi * lobes


def demo_tilts(seed: int = 0) -> dict[str, np.ndarray]:
    """R_align (3, 3) of each tilted demo panorama, keyed by file name: a pure roll and pitch of
    5-15 degrees each, either sign (no yaw, which gravity alignment cannot observe)."""
    rng = np.random.default_rng([seed, 1])
    roll, pitch = np.deg2rad(rng.uniform(5.0, 15.0, 2) * rng.choice([-1, 1], 2))
    return {TILTED: camera_to_world(roll, pitch)}


DEMO_SOURCE = "puffin4m synth (procedural scenes)"
DEMO_LICENSE = "Apache-2.0"  # made by puffin4m's own code, under the project's licence
METADATA_COLUMNS = ("file", "source", "license", "scene")


def demo_metadata(names: list[str]) -> list[dict[str, str]]:
    """The metadata CSV rows of the demo panoramas (ingest --meta): source, licence, scene."""
    return [
        {
            "file": name,
            "source": DEMO_SOURCE,
            "license": DEMO_LICENSE,
            "scene": "indoor" if "_room_" in name else "outdoor",
        }
        for name in names
    ]


def demo_set(width: int = 2048, seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """The embedded default dataset: (file name, array) pairs ready for any image writer, RGB(A)
    channel order. 8-bit sRGB JPEG, 16-bit sRGB PNG, float32 linear HDR EXR, a tilted room (its
    R_align in demo_tilts(seed)) and an 8-bit RGBA PNG with a transparent tripod hole."""
    seeds = [int(s) for s in np.random.SeedSequence(seed).generate_state(5)]
    rng = np.random.default_rng([seed, 2])
    hole = _nadir_hole(width, rng)
    missing = np.dstack([to_srgb8(room(width, seeds[4])), np.full(hole.shape, 255, np.uint8)])
    missing[hole] = 0
    return [
        ("synth_room_00.jpg", to_srgb8(room(width, seeds[0]))),
        ("synth_outdoor_00.png", to_srgb16(outdoor(width, seeds[1]))),
        ("synth_outdoor_01.exr", outdoor(width, seeds[2])),
        (TILTED, to_srgb8(room(width, seeds[3], demo_tilts(seed)[TILTED]))),
        ("synth_room_02_missing.png", missing),
    ]

"""Camera conventions: the one place that defines frames, angles, pinhole rays and the
equirectangular mapping (docs/conventions.md). Everything else in puffin4m calls these.

- Camera frame: x right, y down, z forward (OpenCV). World frame: gravity-aligned, same axes at
  yaw 0, world up = (0, -1, 0).
- Angles in radians: roll > 0 rotates the camera clockwise seen from behind, pitch > 0 tilts it
  up, yaw > 0 turns it right (towards increasing panorama column).
- Camera-to-world rotation R = Ry(yaw) @ Rx(pitch) @ Rz(roll).
- Pinhole crop w x h: f = h / (2 tan(vfov / 2)), principal point (w/2, h/2), pixel (x, y) at
  integer coordinates, ray ((x - w/2)/f, (y - h/2)/f, 1).
- Lens distortion (GeoCalib's camera models, LENS_MODELS): the pixel's normalised coordinates
  p_d = ((x - w/2)/f, (y - h/2)/f) are distorted; its ray is (p, 1) with p = undistort(p_d).
- Equirectangular W x H (pixel centres): u = (lon/(2 pi) + 0.5) W - 0.5, v = (0.5 - lat/pi) H - 0.5
  with lon = atan2(d_x, d_z), lat = asin(-d_y/|d|).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

WORLD_UP = np.array([0.0, -1.0, 0.0])


def rot_x(t: float) -> np.ndarray:
    """Rotation about the camera x axis (pitch): positive t tilts the optical axis up."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(t: float) -> np.ndarray:
    """Rotation about the vertical axis (yaw): positive t turns the optical axis right."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(t: float) -> np.ndarray:
    """Rotation about the optical axis (roll): positive t rolls the camera clockwise."""
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera_to_world(roll: float, pitch: float, yaw: float = 0.0) -> np.ndarray:
    """R with d_world = R @ d_camera."""
    return rot_y(yaw) @ rot_x(pitch) @ rot_z(roll)


def relative_rotation(previous: Camera, current: Camera) -> np.ndarray:
    """R_prev^T R: the rotation taking a ray of `current` into the frame of `previous`
    (d_prev = R_rel d_current), the relative pose of two views from one centre."""
    return previous.rotation.T @ current.rotation


def gravity_in_camera(roll, pitch) -> np.ndarray:
    """World up expressed in camera coordinates, (..., 3); equals R.T @ WORLD_UP."""
    roll, pitch = np.asarray(roll, float), np.asarray(pitch, float)
    return np.stack(
        [-np.sin(roll) * np.cos(pitch), -np.cos(roll) * np.cos(pitch), np.sin(pitch)], axis=-1
    )


def roll_pitch_from_gravity(g) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of gravity_in_camera for any (unnormalised) up vector(s)."""
    g = np.asarray(g, float)
    g = g / np.linalg.norm(g, axis=-1, keepdims=True)
    pitch = np.arcsin(np.clip(g[..., 2], -1.0, 1.0))
    roll = np.arctan2(-g[..., 0], -g[..., 1])
    return roll, pitch


def focal_from_vfov(vfov, height) -> np.ndarray:
    """Focal length in pixels of a crop `height` pixels tall with vertical field of view vfov."""
    return np.asarray(height, float) / (2.0 * np.tan(np.asarray(vfov, float) / 2.0))


def vfov_from_focal(focal, height) -> np.ndarray:
    return 2.0 * np.arctan(np.asarray(height, float) / (2.0 * np.asarray(focal, float)))


def normalized_pixel_grid(
    width: int, height: int, focal: float, offset: tuple[float, float] = (0.0, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) = ((x - w/2)/f, (y - h/2)/f) at every integer pixel (moved by `offset`), each
    (h, w) float64."""
    u = (np.arange(width, dtype=float) + offset[0] - width / 2.0) / focal
    v = (np.arange(height, dtype=float) + offset[1] - height / 2.0) / focal
    return np.broadcast_to(u[None, :], (height, width)), np.broadcast_to(
        v[:, None], (height, width)
    )


# Lens distortion: GeoCalib's camera models (cvg/GeoCalib, geocalib/camera.py). A radial map
# between the undistorted normalised coordinates p = (X/Z, Y/Z) of a ray and the distorted ones
# p_d = ((x - w/2)/f, (y - h/2)/f) of its pixel, in the radius r = |p|:
# - pinhole: r_d = r.
# - simple_radial: r_d = r (1 + k1 r^2); pixel -> ray inverts the cubic by Newton's method.
# - simple_divisional: r = r_d / (1 + k1 r_d^2); ray -> pixel is the closed-form root.
# k1 < 0 is barrel distortion in both, k1 > 0 pincushion. k1 is in focal-normalised units, as
# GeoCalib's camera stores it; k1_hat = k1 (h/f)^2 is the same distortion in units of the image
# height, as GeoCalib's dataset generator samples it, and does not change with the focal length.

NEWTON_ITERATIONS = 20
NEWTON_TOLERANCE = 1e-14  # on |r (1 + k1 r^2) - r_d|, relative to max(r_d, 1)
_NEWTON_TABLE = 1024  # knots of the starting guess
# A sampled lens keeps its radial scale dr_d/dr out to the image corners within these bounds:
# one-to-one, neither folding over (barrel) nor running off (pincushion), at most 4x squeezed.
RADIAL_SCALE_LIMITS = (0.25, 4.0)


@dataclass(frozen=True)
class LensModel:
    """A radially symmetric lens, as functions of the radius and k1 (all vectorised).

    distorted_radius(r, k1) -> r_d; undistorted_radius(r_d, k1) -> (r, valid), valid where the
    pixel has a ray on the one-to-one branch; radial_scale(r, r_d, k1) -> dr_d/dr;
    k1_limit(scale) -> k1 r_d^2 at which the radial scale at radius r_d reaches `scale`.
    """

    name: str
    distorted_radius: Callable
    undistorted_radius: Callable
    radial_scale: Callable
    k1_limit: Callable


def _same_radius(r, k1=0.0):
    return np.asarray(r, float)


def _pinhole_undistort(r_d, k1=0.0):
    r_d = np.asarray(r_d, float)
    return r_d, np.ones(r_d.shape, bool)


def _radial_distort(r, k1):
    r = np.asarray(r, float)
    return r * (1.0 + k1 * r * r)


def _radial_undistort(r_d, k1):
    """Newton on r + k1 r^3 = r_d, from a start interpolated in a table of the forward map over
    the branch where 1 + 3 k1 r^2 > 0 (there the map is one-to-one, and a start within it
    converges in one or two steps); a pixel beyond the branch does not converge and is
    marked invalid."""
    r_d = np.asarray(r_d, float)
    tolerance = NEWTON_TOLERANCE * np.maximum(r_d, 1.0)
    reach = 1.5 * float(np.max(r_d, initial=0.0))  # on the branch r_d >= 2 r / 3
    if k1 < 0.0:
        reach = min(reach, float(np.sqrt(-1.0 / (3.0 * k1))))
    knots = np.linspace(0.0, reach, _NEWTON_TABLE)
    r = np.interp(r_d, knots * (1.0 + k1 * knots * knots), knots)
    for _ in range(NEWTON_ITERATIONS):
        residual = r * (1.0 + k1 * r * r) - r_d
        if np.all(np.abs(residual) <= tolerance):
            break
        r = r - residual / np.maximum(1.0 + 3.0 * k1 * r * r, 1e-12)  # slope > 0 on the branch
        r = np.clip(r, 0.0, reach)  # every root lies within [0, reach]
    converged = np.abs(r * (1.0 + k1 * r * r) - r_d) <= tolerance
    return r, converged & (1.0 + 3.0 * k1 * r * r > 0.0)


def _radial_scale(r, r_d, k1):
    return 1.0 + 3.0 * k1 * np.asarray(r, float) ** 2


def _radial_limit(scale):
    # 1 + 3 k1 r^2 = s at r_d = r (1 + k1 r^2) = r (s + 2) / 3
    return (scale - 1.0) * (scale + 2.0) ** 2 / 27.0


def _division_distort(r, k1):
    # r_d = (1 - sqrt(1 - 4 k1 r^2)) / (2 k1 r), rationalised so that k1 = 0 needs no case
    r = np.asarray(r, float)
    return 2.0 * r / (1.0 + np.sqrt(np.maximum(1.0 - 4.0 * k1 * r * r, 0.0)))


def _division_undistort(r_d, k1):
    r_d = np.asarray(r_d, float)
    t = 1.0 + k1 * r_d * r_d
    valid = (t > 0.0) & (k1 * r_d * r_d < 1.0)  # the ray in front; r grows with r_d
    return r_d / np.where(t > 0.0, t, 1.0), valid


def _division_scale(r, r_d, k1):
    x = k1 * np.asarray(r_d, float) ** 2
    return (1.0 + x) ** 2 / (1.0 - x)


def _division_limit(scale):
    # (1 + x)^2 / (1 - x) = s with x = k1 r_d^2
    return (np.sqrt(scale * scale + 8.0 * scale) - (2.0 + scale)) / 2.0


LENS_MODELS = {
    "pinhole": LensModel(
        "pinhole",
        _same_radius,
        _pinhole_undistort,
        lambda r, r_d, k1: np.ones(np.shape(r)),
        lambda scale: 0.0,
    ),
    "simple_radial": LensModel(
        "simple_radial", _radial_distort, _radial_undistort, _radial_scale, _radial_limit
    ),
    "simple_divisional": LensModel(
        "simple_divisional",
        _division_distort,
        _division_undistort,
        _division_scale,
        _division_limit,
    ),
}


def lens_model(name: str) -> LensModel:
    """The lens model of a name in LENS_MODELS."""
    if name not in LENS_MODELS:
        raise ValueError(f"unknown lens model {name!r}; known: {sorted(LENS_MODELS)}")
    return LENS_MODELS[name]


def _radius_ratio(numerator, denominator) -> np.ndarray:
    """numerator / denominator, 1 where the radius is 0 (every lens is the identity there)."""
    numerator = np.asarray(numerator, float)
    return np.divide(numerator, denominator, out=np.ones_like(numerator), where=denominator > 0)


def distort(points, lens: str, k1: float) -> np.ndarray:
    """Undistorted normalised points (..., 2) -> distorted ones (ray -> pixel)."""
    points = np.asarray(points, float)
    r = np.linalg.norm(points, axis=-1)
    return points * _radius_ratio(lens_model(lens).distorted_radius(r, k1), r)[..., None]


def undistort(points, lens: str, k1: float) -> tuple[np.ndarray, np.ndarray]:
    """Distorted normalised points (..., 2) -> (undistorted points, valid) (pixel -> ray);
    valid is False where the pixel has no ray on the lens's one-to-one branch."""
    points = np.asarray(points, float)
    r_d = np.linalg.norm(points, axis=-1)
    r, valid = lens_model(lens).undistorted_radius(r_d, k1)
    return points * _radius_ratio(r, r_d)[..., None], valid


def distortion_jacobian(points, lens: str, k1: float) -> np.ndarray:
    """d distort / d p at undistorted points (..., 2), (..., 2, 2): a radial map scales by
    dr_d/dr along the radius and by r_d/r across it."""
    points = np.asarray(points, float)
    model = lens_model(lens)
    r = np.linalg.norm(points, axis=-1)
    r_d = model.distorted_radius(r, k1)
    across, along = _radius_ratio(r_d, r), model.radial_scale(r, r_d, k1)
    unit = np.divide(points, r[..., None], out=np.zeros_like(points), where=r[..., None] > 0)
    return (
        across[..., None, None] * np.eye(2)
        + (along - across)[..., None, None] * unit[..., :, None] * unit[..., None, :]
    )


def k1_from_hat(k1_hat, focal, height):
    """GeoCalib's k1 (focal-normalised) of a distortion k1_hat in units of the image height."""
    return np.asarray(k1_hat, float) * (np.asarray(focal, float) / np.asarray(height, float)) ** 2


def k1_hat_limits(lens: str, width: int, height: int) -> tuple[float, float]:
    """The k1_hat range in which the lens keeps its radial scale within RADIAL_SCALE_LIMITS
    out to the corners of a width x height image (it depends on the aspect ratio only)."""
    corner = (width**2 + height**2) / (4.0 * height**2)  # squared corner radius / height^2
    model = lens_model(lens)
    low, high = (float(model.k1_limit(scale)) / corner for scale in RADIAL_SCALE_LIMITS)
    return low, high


@functools.lru_cache(maxsize=4)
def pixel_radii(
    width: int,
    height: int,
    focal: float,
    lens: str,
    k1: float,
    offset: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """(r_d, r) of every pixel (moved by `offset`), each (h, w) float64, read-only: the radius
    of its normalised coordinates and that of its ray; an error if a pixel has no ray on the
    lens's one-to-one branch. The maps are radial, so they are solved once per distinct
    |x - w/2|, |y - h/2| (a quarter of the pixels), and cached: a view's render asks for its
    rays and footprints."""
    offsets = [
        np.abs(np.arange(n, dtype=float) + d - n / 2.0) / focal
        for n, d in ((width, offset[0]), (height, offset[1]))
    ]
    (qx, ix), (qy, iy) = (np.unique(o, return_inverse=True) for o in offsets)
    r_d = np.hypot(qx[None, :], qy[:, None])
    r, valid = lens_model(lens).undistorted_radius(r_d, k1)
    if not valid.all():
        raise ValueError(
            f"{lens} lens with k1 = {k1:.6g}: pixels of the {width} x {height} "
            f"image (f = {focal:.6g}) have no ray on its one-to-one branch"
        )
    distorted, undistorted = (a[iy[:, None], ix[None, :]] for a in (r_d, r))
    distorted.flags.writeable = undistorted.flags.writeable = False
    return distorted, undistorted


def undistorted_grid(
    width: int,
    height: int,
    focal: float,
    lens: str = "pinhole",
    k1: float = 0.0,
    offset: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Undistorted normalised coordinates (u, v) of every pixel's ray (moved by `offset`), each
    (h, w) float64; an error if a pixel lies beyond the lens's one-to-one range."""
    u, v = normalized_pixel_grid(width, height, focal, offset)
    if lens == "pinhole":
        return u, v
    r_d, r = pixel_radii(width, height, float(focal), lens, float(k1), tuple(offset))
    ratio = _radius_ratio(r, r_d)
    return u * ratio, v * ratio


def corner_distortion(lens: str, k1: float, width: int, height: int, focal: float) -> float:
    """Radial distortion at the image corner, r_d / r - 1: where the corner pixel's ray would
    land in a pinhole image of the same focal length (< 0 barrel, > 0 pincushion)."""
    r_d = np.hypot(width / 2.0, height / 2.0) / focal
    r, valid = lens_model(lens).undistorted_radius(r_d, k1)
    if not valid:
        raise ValueError(f"{lens} lens with k1 = {k1:.6g}: the image corner has no ray")
    return float(r_d / r - 1.0)


def row_lens(row) -> dict:
    """{"lens": ..., "k1": ...} of a label row or camera dict; a pinhole when it has none."""
    return {"lens": row.get("lens") or "pinhole", "k1": float(row.get("k1") or 0.0)}


def pixel_rays(
    width: int, height: int, focal: float, lens: str = "pinhole", k1: float = 0.0
) -> np.ndarray:
    """Unnormalised camera-frame rays (u, v, 1) of every pixel, (h, w, 3) float64: pixel ->
    undistorted ray through the lens. The one way from pixels to rays."""
    u, v = undistorted_grid(width, height, focal, lens, k1)
    return np.stack([u, v, np.ones_like(u)], axis=-1)


def lonlat_to_equirect(lon, lat, pano_width: int, pano_height: int):
    """Continuous pixel coordinates (u, v) of longitudes/latitudes in a W x H panorama,
    pixel-centre convention: u in [-0.5, W - 0.5), v in [-0.5, H - 0.5]."""
    u = lon * (pano_width / (2.0 * np.pi)) + (pano_width / 2.0 - 0.5)
    v = (pano_height / 2.0 - 0.5) - lat * (pano_height / np.pi)
    return u, v


def direction_to_equirect(d: np.ndarray, pano_width: int, pano_height: int):
    """Continuous panorama coordinates (u, v) of directions d (..., 3), any length."""
    d = np.asarray(d)
    lon = np.arctan2(d[..., 0], d[..., 2])
    lat = np.arcsin(np.clip(-d[..., 1] / np.linalg.norm(d, axis=-1), -1.0, 1.0))
    return lonlat_to_equirect(lon, lat, pano_width, pano_height)


def equirect_to_direction(u, v, pano_width: int, pano_height: int) -> np.ndarray:
    """Unit directions (..., 3) at continuous equirectangular pixel coordinates (u, v)."""
    lon = ((np.asarray(u, float) + 0.5) / pano_width - 0.5) * 2.0 * np.pi
    lat = (0.5 - (np.asarray(v, float) + 0.5) / pano_height) * np.pi
    return np.stack([np.cos(lat) * np.sin(lon), -np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)


def equirect_directions(pano_width: int, pano_height: int) -> np.ndarray:
    """Unit directions of every pixel centre of a W x H panorama, (H, W, 3)."""
    u = np.arange(pano_width, dtype=float)[None, :]
    v = np.arange(pano_height, dtype=float)[:, None]
    u, v = np.broadcast_arrays(u, v)
    return equirect_to_direction(u, v, pano_width, pano_height)


def equirect_row_latitude(row, pano_height: int) -> np.ndarray:
    """Latitude (radians) of the centre of panorama row(s)."""
    return (0.5 - (np.asarray(row, float) + 0.5) / pano_height) * np.pi


@dataclass(frozen=True)
class Camera:
    """A view: angles in radians, size in pixels, and its lens (a model of LENS_MODELS and
    GeoCalib's k1; a pinhole by default). vfov is that of the focal length,
    2 atan(h / (2 f)), also through a lens (as GeoCalib's camera defines it)."""

    roll: float
    pitch: float
    yaw: float
    vfov: float
    width: int
    height: int
    lens: str = "pinhole"
    k1: float = 0.0

    def __post_init__(self) -> None:
        lens_model(self.lens)
        if self.lens == "pinhole" and self.k1 != 0.0:
            raise ValueError(f"a pinhole camera has no distortion, got k1 = {self.k1}")

    @property
    def focal(self) -> float:
        return float(focal_from_vfov(self.vfov, self.height))

    @property
    def rotation(self) -> np.ndarray:
        return camera_to_world(self.roll, self.pitch, self.yaw)

    def camera_rays(self) -> np.ndarray:
        """Unnormalised camera-frame ray of every pixel, through the lens, (h, w, 3)."""
        return pixel_rays(self.width, self.height, self.focal, self.lens, self.k1)

    def world_rays(self) -> np.ndarray:
        """Unnormalised world-frame ray of every pixel, (h, w, 3)."""
        return self.camera_rays() @ self.rotation.T

    def ray_norms_squared(self, offset: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """|(u, v, 1)|^2 of every pixel (moved by `offset`), (h, w) float32."""
        centre_x, centre_y = (
            np.float32(self.width / 2.0 - offset[0]),
            np.float32(self.height / 2.0 - offset[1]),
        )
        u = (np.arange(self.width, dtype=np.float32) - centre_x) / np.float32(self.focal)
        v = (np.arange(self.height, dtype=np.float32) - centre_y) / np.float32(self.focal)
        return u[None, :] ** 2 + v[:, None] ** 2 + np.float32(1.0)

    def equirect_coordinates(
        self,
        pano_width: int,
        pano_height: int,
        align: np.ndarray | None = None,
        offset: tuple[float, float] = (0.0, 0.0),
    ):
        """Panorama coordinates (u, v), each (h, w) float32, where every pixel's ray lands.

        With `align` (R_align, d_world = R_align @ d_pano) the captured panorama is addressed
        directly through d_pano = R_align^T @ R @ d_c, so an aligned crop is resampled once.
        `offset` (dx, dy) moves every pixel to the sub-pixel position (x + dx, y + dy).
        """
        rotation = self.rotation if align is None else np.asarray(align).T @ self.rotation
        rot = (rotation / self.focal).astype(np.float32)  # columns scaled: R @ ((x - cx)/f, ...)
        if self.lens == "pinhole":
            x = np.arange(self.width, dtype=np.float32)[None, :] - np.float32(
                self.width / 2.0 - offset[0]
            )
            y = np.arange(self.height, dtype=np.float32)[:, None] - np.float32(
                self.height / 2.0 - offset[1]
            )
            norms_squared = self.ray_norms_squared(offset)
        else:  # the undistorted rays, in pixels from the principal point
            u, v = undistorted_grid(self.width, self.height, self.focal, self.lens, self.k1, offset)
            x, y = (u * self.focal).astype(np.float32), (v * self.focal).astype(np.float32)
            norms_squared = (u * u + v * v + 1.0).astype(np.float32)
        dx, dy, dz = (
            rot[i, 0] * x + (rot[i, 1] * y + np.float32(rotation[i, 2])) for i in range(3)
        )
        lon = np.arctan2(dx, dz)
        lat = np.arcsin(np.clip(-dy / np.sqrt(norms_squared), -1.0, 1.0))
        return lonlat_to_equirect(lon, lat, pano_width, pano_height)

    def footprint_log2(self) -> np.ndarray:
        """log2 of each pixel's angular footprint over the centre pixel's, (h, w) float32.

        The footprint is the square root of the solid angle the pixel subtends, the geometric
        mean of its extents across and along the radius: for a pinhole ray d = (p, 1) these
        are 1/|d| and 1/|d|^2, so 1/|d|^1.5; a lens scales them by r/r_d and by 1/(dr_d/dr),
        which a strong barrel makes largest at the corners, not at the centre.
        """
        if self.lens == "pinhole":
            return -(np.float32(0.75) * np.log2(self.ray_norms_squared()))
        r_d, r = pixel_radii(self.width, self.height, self.focal, self.lens, self.k1)
        model = lens_model(self.lens)
        norm2 = 1.0 + r * r
        across = _radius_ratio(r, r_d) / np.sqrt(norm2)
        along = 1.0 / (model.radial_scale(r, r_d, self.k1) * norm2)
        return (0.5 * np.log2(across * along)).astype(np.float32)

    def footprint_peak_log2(self) -> float:
        """The largest footprint_log2 of the view: 0 (the centre) for a pinhole."""
        return 0.0 if self.lens == "pinhole" else float(self.footprint_log2().max())

    def upsampling_factor(self, pano_height: int) -> float:
        """Panorama pixels per output pixel at the view centre (< 1: the crop is magnified)."""
        return pano_height / (np.pi * self.focal)

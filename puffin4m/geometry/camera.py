"""Camera conventions: the one place that defines frames, angles, pinhole rays and the
equirectangular mapping (docs/conventions.md). Everything else in puffin4m calls these.

- Camera frame: x right, y down, z forward (OpenCV). World frame: gravity-aligned, same axes at
  yaw 0, world up = (0, -1, 0).
- Angles in radians: roll > 0 rotates the camera clockwise seen from behind, pitch > 0 tilts it
  up, yaw > 0 turns it right (towards increasing panorama column).
- Camera-to-world rotation R = Ry(yaw) @ Rx(pitch) @ Rz(roll).
- Pinhole crop w x h: f = h / (2 tan(vfov / 2)), principal point (w/2, h/2), pixel (x, y) at
  integer coordinates, ray ((x - w/2)/f, (y - h/2)/f, 1).
- Equirectangular W x H (pixel centres): u = (lon/(2 pi) + 0.5) W - 0.5, v = (0.5 - lat/pi) H - 0.5
  with lon = atan2(d_x, d_z), lat = asin(-d_y/|d|).
"""

from __future__ import annotations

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


def normalized_pixel_grid(width: int, height: int, focal: float) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) = ((x - w/2)/f, (y - h/2)/f) at every integer pixel, each (h, w) float64."""
    u = (np.arange(width, dtype=float) - width / 2.0) / focal
    v = (np.arange(height, dtype=float) - height / 2.0) / focal
    return np.broadcast_to(u[None, :], (height, width)), np.broadcast_to(
        v[:, None], (height, width)
    )


def pixel_rays(width: int, height: int, focal: float) -> np.ndarray:
    """Unnormalised camera-frame rays (u, v, 1) of every pixel, (h, w, 3) float64."""
    u, v = normalized_pixel_grid(width, height, focal)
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
    """A pinhole view: angles in radians, size in pixels."""

    roll: float
    pitch: float
    yaw: float
    vfov: float
    width: int
    height: int

    @property
    def focal(self) -> float:
        return float(focal_from_vfov(self.vfov, self.height))

    @property
    def rotation(self) -> np.ndarray:
        return camera_to_world(self.roll, self.pitch, self.yaw)

    def world_rays(self) -> np.ndarray:
        """Unnormalised world-frame ray of every pixel, (h, w, 3)."""
        return pixel_rays(self.width, self.height, self.focal) @ self.rotation.T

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
        x = np.arange(self.width, dtype=np.float32)[None, :] - np.float32(
            self.width / 2.0 - offset[0]
        )
        y = np.arange(self.height, dtype=np.float32)[:, None] - np.float32(
            self.height / 2.0 - offset[1]
        )
        dx, dy, dz = (
            rot[i, 0] * x + (rot[i, 1] * y + np.float32(rotation[i, 2])) for i in range(3)
        )
        lon = np.arctan2(dx, dz)
        lat = np.arcsin(np.clip(-dy / np.sqrt(self.ray_norms_squared(offset)), -1.0, 1.0))
        return lonlat_to_equirect(lon, lat, pano_width, pano_height)

    def upsampling_factor(self, pano_height: int) -> float:
        """Panorama pixels per output pixel at the view centre (< 1: the crop is magnified)."""
        return pano_height / (np.pi * self.focal)

"""Perspective Fields (camera maps): per-pixel up vector and latitude of a pinhole view, the
stored 3-channel map, and the inverse that recovers roll, pitch and vfov from a field.

Up vector: image-plane direction of world up, (g_x - g_z u, g_y - g_z v) normalised, in image
axes (x right, y down). Latitude: asin(d . g) for the unit pixel ray d, positive above the
horizon. Stored map: (up_x, up_y, latitude) / (pi/2), channel first (docs/conventions.md).

Through a lens both are exact: (u, v) is the pixel's undistorted point (its ray), the latitude
that of the ray, and the up vector the undistorted one mapped by the distortion's Jacobian at
(u, v). GeoCalib's `get_up_field` evaluates the same product at the distorted coordinates, and
its simple_radial latitude uses the first-order inverse 1 - k1 r^2 (its divisional latitude is
exact). How far GeoCalib's fields are from these, in degrees, over roll and pitch in
{-45, -20, 0, 20, 45} and vfov in {20, 40, 60, 80, 105} deg at 128 x 128, pixels within 80 deg
of the horizon (the up vector is undefined at the zenith), by k1_hat = k1 (h/f)^2:

| k1_hat | up: median | up: 99th pct | up: max | latitude (simple_radial): max |
|--------|------------|--------------|---------|-------------------------------|
| +-0.05 | 0.03       | 1.0          | 4.0-4.3 | 0.05-0.06                     |
| +-0.1  | 0.06       | 2.0-2.1      | 8.0-8.8 | 0.19-0.25                     |
| +-0.2  | 0.12-0.16  | 3.9-4.5      | 15-19   | 0.7-1.4                       |
| +-0.3  | 0.20-0.28  | 5.6-7.0      | 22-29   | 1.4                           |

(both models, both signs where the k1_hat limits of a square image allow them; at worst about
80 |k1_hat| deg, in the corners of tilted views; `bench/run.py --only lens` prints the table.)
"""

from __future__ import annotations

import numpy as np

from puffin4m.geometry.camera import (
    corner_distortion,
    distort,
    distortion_jacobian,
    focal_from_vfov,
    gravity_in_camera,
    undistorted_grid,
    vfov_from_focal,
)

MAP_SCALE = np.pi / 2.0


def up_field(
    roll: float,
    pitch: float,
    vfov: float,
    width: int,
    height: int,
    lens: str = "pinhole",
    k1: float = 0.0,
) -> np.ndarray:
    """(h, w, 2) unit up vectors in image axes."""
    g = gravity_in_camera(roll, pitch)
    u, v = undistorted_grid(width, height, float(focal_from_vfov(vfov, height)), lens, k1)
    up = np.stack([g[0] - g[2] * u, g[1] - g[2] * v], axis=-1)
    if lens != "pinhole":
        jacobian = distortion_jacobian(np.stack([u, v], axis=-1), lens, k1)
        up = np.einsum("...ij,...j->...i", jacobian, up)
    return up / np.linalg.norm(up, axis=-1, keepdims=True)


def latitude_field(
    roll: float,
    pitch: float,
    vfov: float,
    width: int,
    height: int,
    lens: str = "pinhole",
    k1: float = 0.0,
) -> np.ndarray:
    """(h, w) latitude in radians of every pixel ray."""
    g = gravity_in_camera(roll, pitch)
    u, v = undistorted_grid(width, height, float(focal_from_vfov(vfov, height)), lens, k1)
    sin_lat = (g[0] * u + g[1] * v + g[2]) / np.sqrt(u * u + v * v + 1.0)
    return np.arcsin(np.clip(sin_lat, -1.0, 1.0))


def perspective_field(
    roll: float,
    pitch: float,
    vfov: float,
    width: int,
    height: int,
    lens: str = "pinhole",
    k1: float = 0.0,
) -> np.ndarray:
    """(3, h, w) float64: up_x, up_y, latitude (radians), unscaled (as Puffin's .pt files)."""
    up = up_field(roll, pitch, vfov, width, height, lens, k1)
    lat = latitude_field(roll, pitch, vfov, width, height, lens, k1)
    return np.concatenate([up.transpose(2, 0, 1), lat[None]])


def camera_map(
    roll: float,
    pitch: float,
    vfov: float,
    width: int,
    height: int,
    dtype=np.float16,
    lens: str = "pinhole",
    k1: float = 0.0,
) -> np.ndarray:
    """The stored map (3, h, w): up_x, up_y, latitude, all divided by pi/2."""
    return (perspective_field(roll, pitch, vfov, width, height, lens, k1) / MAP_SCALE).astype(dtype)


def split_camera_map(cmap: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Stored map (3, h, w) -> (up (h, w, 2), latitude (h, w) radians), undoing the scaling."""
    cmap = np.asarray(cmap, np.float64) * MAP_SCALE
    return cmap[:2].transpose(1, 2, 0), cmap[2]


def horizon_segment(
    roll: float, pitch: float, vfov: float, width: int, height: int
) -> np.ndarray | None:
    """((x0, y0), (x1, y1)): the horizon (latitude 0) clipped to the image (pixel edges at -0.5
    and size - 0.5), or None when it lies outside the view. For a pinhole camera it is the
    straight line of pixels whose ray is orthogonal to world up, g . (u, v, 1) = 0."""
    g = gravity_in_camera(roll, pitch)
    normal = g[:2]  # the line is normal . (x, y) + offset = 0 in pixel coordinates
    offset = g[2] * float(focal_from_vfov(vfov, height)) - normal @ (width / 2.0, height / 2.0)
    if normal @ normal < 1e-18:  # looking straight up or down: no horizon in the image plane
        return None
    point = -offset * normal / (normal @ normal)
    direction = np.array([-normal[1], normal[0]])
    low, high = np.full(2, -0.5), np.array([width - 0.5, height - 0.5])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_low, t_high = (low - point) / direction, (high - point) / direction
    parallel = np.abs(direction) < 1e-12
    if np.any(parallel & ((point < low) | (point > high))):
        return None
    enter = np.max(np.minimum(t_low, t_high)[~parallel])
    leave = np.min(np.maximum(t_low, t_high)[~parallel])
    if not enter < leave:
        return None
    return point + np.array([[enter], [leave]]) * direction


def horizon_polylines(
    roll: float,
    pitch: float,
    vfov: float,
    width: int,
    height: int,
    lens: str = "pinhole",
    k1: float = 0.0,
    samples: int = 256,
) -> list[np.ndarray]:
    """The horizon (latitude 0) inside the image as pixel polylines (each (n, 2)): the straight
    segment of a pinhole view; through a lens, the image of the undistorted horizon line,
    sampled out to the corner's ray and distorted, in its runs inside the image."""
    if lens == "pinhole":
        segment = horizon_segment(roll, pitch, vfov, width, height)
        return [] if segment is None else [segment]
    g = gravity_in_camera(roll, pitch)
    focal = float(focal_from_vfov(vfov, height))
    normal = g[:2]
    if normal @ normal < 1e-18:
        return []
    r_d = np.hypot(width / 2.0, height / 2.0) / focal
    reach = r_d / (1.0 + corner_distortion(lens, k1, width, height, focal))  # corner's ray
    closest = -g[2] * normal / (normal @ normal)
    half = reach**2 - closest @ closest
    if half <= 0.0:
        return []
    along = np.array([-normal[1], normal[0]]) / np.linalg.norm(normal)
    points = closest + np.linspace(-np.sqrt(half), np.sqrt(half), samples)[:, None] * along
    pixels = distort(points, lens, k1) * focal + (width / 2.0, height / 2.0)
    inside = np.all((pixels >= -0.5) & (pixels <= (width - 0.5, height - 0.5)), axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(int), [0]])))
    return [pixels[start:stop] for start, stop in zip(edges[::2], edges[1::2]) if stop - start > 1]


def _initial_camera(up: np.ndarray, lat: np.ndarray) -> np.ndarray:
    """Rough (roll, pitch, log f) from the field near the centre and the vertical latitude span."""
    h, w = lat.shape
    cy, cx = h // 2, w // 2
    roll = np.arctan2(-up[cy, cx, 0], -up[cy, cx, 1])
    pitch = lat[cy, cx]
    # The latitude span along the image's vertical axis approximates the vfov for small roll;
    # along its diagonals it does for any roll, so take the largest span seen.
    spans = [abs(lat[0, cx] - lat[-1, cx]), abs(lat[cy, 0] - lat[cy, -1]) * h / w]
    vfov = np.clip(max(spans), np.deg2rad(5.0), np.deg2rad(170.0))
    return np.array([roll, pitch, np.log(focal_from_vfov(vfov, h))])


def _residuals(params: np.ndarray, up, lat, ys, xs, width, height) -> np.ndarray:
    roll, pitch, log_f = params
    g = gravity_in_camera(roll, pitch)
    f = np.exp(log_f)
    u, v = (xs - width / 2.0) / f, (ys - height / 2.0) / f
    pred_up = np.stack([g[0] - g[2] * u, g[1] - g[2] * v], axis=-1)
    pred_up /= np.linalg.norm(pred_up, axis=-1, keepdims=True)
    pred_sin = (g[0] * u + g[1] * v + g[2]) / np.sqrt(u * u + v * v + 1.0)
    return np.concatenate([(pred_up - up).ravel(), (pred_sin - np.sin(lat)).ravel()])


def camera_from_field(
    up: np.ndarray, latitude: np.ndarray, samples: int = 32, iterations: int = 50
) -> tuple[float, float, float]:
    """Recover (roll, pitch, vfov) in radians from an up field (h, w, 2) and latitude (h, w).

    Levenberg-Marquardt on the forward model over a samples x samples grid of pixels; exact
    (to ~1e-9 rad) on noiseless fields, a least-squares fit on estimated ones.
    """
    h, w = latitude.shape
    ys = np.unique(np.linspace(0, h - 1, samples).round().astype(int))
    xs = np.unique(np.linspace(0, w - 1, samples).round().astype(int))
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    obs_up, obs_lat = up[yy, xx], latitude[yy, xx]
    args = (obs_up, obs_lat, yy.astype(float), xx.astype(float), w, h)

    params = _initial_camera(up, latitude)
    damping = 1e-3
    r = _residuals(params, *args)
    cost = r @ r
    for _ in range(iterations):
        eps = 1e-7
        jac = np.stack([(_residuals(params + eps * e, *args) - r) / eps for e in np.eye(3)], axis=1)
        jtj, jtr = jac.T @ jac, jac.T @ r
        step = np.linalg.solve(jtj + damping * np.diag(np.diag(jtj) + 1e-12), -jtr)
        trial = params + step
        r_trial = _residuals(trial, *args)
        if r_trial @ r_trial < cost:
            params, r, cost = trial, r_trial, r_trial @ r_trial
            damping = max(damping / 10.0, 1e-12)
            if np.abs(step).max() < 1e-12:
                break
        else:
            damping *= 10.0
    roll, pitch, log_f = params
    roll = (roll + np.pi) % (2.0 * np.pi) - np.pi
    return float(roll), float(pitch), float(vfov_from_focal(np.exp(log_f), h))


def camera_from_map(cmap: np.ndarray, **kwargs) -> tuple[float, float, float]:
    """Recover (roll, pitch, vfov) from a stored camera map (3, h, w)."""
    up, lat = split_camera_map(cmap)
    return camera_from_field(up, lat, **kwargs)

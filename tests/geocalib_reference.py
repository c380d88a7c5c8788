"""GeoCalib's distortion and Perspective-Field formulas, copied faithfully into numpy (torch ->
numpy, one camera, no batch axis) to test puffin4m against them.

Sources (cvg/GeoCalib):
- geocalib/camera.py at 02ca0d4a822bed90edd4db62564cffcd30d44b65: SimpleRadial and
  SimpleDivisional `distort`, `undistort` and `J_distort(wrt="scale2pts")`, BaseCamera
  `normalize` and `pixel_coordinates`;
- geocalib/perspective_fields.py at 1a8a825d914adf891e4337532287f2e34588f310: `get_up_field`
  and `get_latitude_field`.
"""

import numpy as np


def radial_distort_scale(p2d, k1):
    """SimpleRadial.distort(return_scale=True): 1 + k1 r^2."""
    r2 = np.sum(p2d**2, -1, keepdims=True)
    return 1 + k1 * r2


def radial_scale2pts(p2d, k1):
    """SimpleRadial.J_distort(wrt="scale2pts")."""
    return 2 * k1 * p2d


def radial_undistort(p2d, k1):
    """SimpleRadial.undistort: the first-order inverse 1 - k1 r^2."""
    b1 = -k1
    r2 = np.sum(p2d**2, -1, keepdims=True)
    radial = 1 + b1 * r2
    return p2d * radial


def divisional_distort_scale(p2d, k1):
    """SimpleDivisional.distort(return_scale=True)."""
    r2 = np.sum(p2d**2, -1, keepdims=True)
    radial = 1 - np.sqrt(np.clip(1 - 4 * k1 * r2, 0, None))
    denom = 2 * k1 * r2
    return np.where(denom == 0, 1.0, radial / np.where(denom == 0, 1e6, denom))


def divisional_scale2pts(p2d, k1):
    """SimpleDivisional.J_distort(wrt="scale2pts")."""
    r2 = np.sum(p2d**2, -1, keepdims=True)
    t0 = np.sqrt(np.clip(1 - 4 * k1 * r2, 1e-6, None))
    d1 = t0 * 2 * r2
    d2 = k1 * r2**2
    denom = d1 * d2
    return p2d * (4 * d2 - (1 - t0) * d1) / np.where(denom == 0, 1e6, denom)


def divisional_undistort(p2d, k1):
    """SimpleDivisional.undistort: 1 / (1 + k1 r^2)."""
    r2 = np.sum(p2d**2, -1, keepdims=True)
    denom = 1 + k1 * r2
    radial = 1 / np.where(denom == 0, 1e6, denom)
    return p2d * radial


MODELS = {
    "simple_radial": (radial_distort_scale, radial_scale2pts, radial_undistort),
    "simple_divisional": (divisional_distort_scale, divisional_scale2pts, divisional_undistort),
}


def distort(p2d, lens, k1):
    """BaseCamera subclasses' distort(): p2d * radial."""
    return p2d * MODELS[lens][0](p2d, k1)


def normalized_pixel_coordinates(width, height, focal):
    """BaseCamera.normalize(pixel_coordinates()), (h * w, 2) in row-major pixel order."""
    x, y = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float), indexing="xy")
    xy = np.stack((x, y), axis=-1).reshape(-1, 2)
    return (xy - np.array([width / 2, height / 2])) / focal


def get_up_field(gravity, width, height, focal, lens, k1, uv=None):
    """get_up_field: the projected up (a, b) - c (u, v) at the pixel's normalised coordinates,
    mapped by diag(radial) + offset uv^T. `uv` replaces the coordinates it is evaluated at
    (GeoCalib uses the distorted ones)."""
    uv = normalized_pixel_coordinates(width, height, focal) if uv is None else uv
    projected_up2d = gravity[:2] - gravity[2] * uv
    scale, scale2pts, _ = MODELS[lens]
    d_uv = scale(uv, k1)
    d_uv = d_uv[..., None] * np.eye(2)
    offset = np.einsum("...i,...j->...ij", scale2pts(uv, k1), uv)
    projected_up2d = np.einsum("Nij,Nj->Ni", d_uv + offset, projected_up2d)
    projected_up2d = projected_up2d / np.linalg.norm(projected_up2d, axis=-1, keepdims=True)
    return projected_up2d.reshape(height, width, 2)


def get_latitude_field(gravity, width, height, focal, lens, k1):
    """get_latitude_field: asin of the unit ray of image2world (its undistort) dotted with
    gravity, clamped to 1 - 1e-6."""
    uv = MODELS[lens][2](normalized_pixel_coordinates(width, height, focal), k1)
    uv1 = np.concatenate([uv, np.ones_like(uv[..., :1])], -1)
    rays = uv1 / np.linalg.norm(uv1, axis=-1, keepdims=True)
    lat = rays @ gravity
    eps = 1e-6
    return np.arcsin(np.clip(lat, -1 + eps, 1 - eps)).reshape(height, width)

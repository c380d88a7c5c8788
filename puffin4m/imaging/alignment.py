"""Gravity from line segments: which way is up in a panorama, and the rotation making it upright.

1. Segments: the panorama (a small grey copy at a fixed analysis width) is rendered into the six
   cube-face views of its own frame with the project's renderer; OpenCV's LSD (von Gioi et al.,
   at scale 1: the views are already anti-aliased) finds straight segments in each view; each is
   lifted to the sphere as the great circle through its end rays (unit normal n, angular length
   L). A face keeps only the segments whose midpoint is nearer its axis than any other's (none is
   counted twice where the wider-than-90-degree views overlap).
2. Vanishing points: a direction v is a vanishing point of the segments whose great circles pass
   through it, |n . v| ~ 0. Every direction of a half sphere grid (about 2 degrees apart) is
   scored by the length of the segments passing near it; the best is refined by least squares
   (the smallest eigenvector of sum L^2 n n^T over its inliers, in shrinking bands of
   misalignment), its inliers are removed, and so on: any number of vanishing points anywhere on
   the sphere (Atlanta world: several horizontal directions), no prior on where the vertical is.
3. The vertical: appearance says roughly where it is, lines say exactly. The panorama is most
   stratified about the true vertical (sky above ground, ceiling above floor: each band of
   latitude alike at every azimuth), which tells it from the horizontal directions of a box room
   where line geometry alone cannot at tilts beyond 45 degrees. The vertical is the best-supported
   vanishing point within 45 degrees of the most stratified direction (which strays up to ~30
   degrees from the vertical under a cloudy sky, while horizontal ones lie 90 degrees away); with
   none (open landscapes, whose lines lie along the horizon), the scene is "no_structure". The
   sign (up, not down) is the one within 90 degrees of the panorama's own up, the only use of its
   own frame: tilts of 90 degrees or more are not recovered.
4. R_align (d_world = R_align @ d_pano, docs/conventions.md) is the smallest rotation taking the
   estimated up to world up: yaw is unobservable from gravity and left as captured.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from puffin4m.engine.config import AlignConfig
from puffin4m.geometry.camera import WORLD_UP, Camera, equirect_directions
from puffin4m.imaging.renderer import render_views

METHOD = "lsd-sphere-vp"
VERSION = "1.0"

# (yaw, pitch) / pi of the six cube-face views
CUBE_FACES = ((0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (1.5, 0.0), (0.0, 0.5), (0.0, -0.5))
FACE_VFOV = np.deg2rad(100.0)  # a little over 90 degrees: segments crossing a face edge survive
VIEW_PIXELS_PER_WIDTH = 0.38  # face size / analysis width: face pixels about panorama pixels
MIN_SEGMENT = np.deg2rad(1.5)  # shorter segments say little about direction
GRID_SPACING = np.deg2rad(2.0)  # vanishing-point search grid
VOTE_BAND = np.deg2rad(2.0)  # a segment votes for grid directions this close to its great circle
REFINE_BANDS = np.deg2rad([2.0, 1.5, 1.0, 0.7, 0.5])  # misalignment bands of the refinements
INLIER_BAND = np.deg2rad(1.5)  # segments misaligned less than this are taken by a vanishing point
MAX_VANISHING_POINTS = 8
THUMBNAIL = (64, 32)  # panorama size at which the stratification is measured
STRATA = 18  # latitude bands (10 degrees) of the stratification
APPEARANCE_SPACING = np.deg2rad(5.0)  # directions tried for the most stratified one
AGREEMENT = np.deg2rad(45.0)  # the vertical lies this close to the most stratified direction
MIN_STRATIFICATION = 0.1  # scenes stratified less about every direction have no appearance up
TOLERANCE = np.deg2rad(0.5)  # confidence: probability that the error is below this


@dataclass(frozen=True)
class Segments:
    """Line segments on the sphere, in the panorama's own frame."""

    normals: np.ndarray  # (N, 3) unit normals of the great circles
    lengths: np.ndarray  # (N,) angular lengths, radians
    midpoints: np.ndarray  # (N, 3) unit directions of the segment midpoints

    def __len__(self) -> int:
        return len(self.lengths)

    def subset(self, keep: np.ndarray) -> Segments:
        return Segments(self.normals[keep], self.lengths[keep], self.midpoints[keep])

    @staticmethod
    def concatenate(parts: list[Segments]) -> Segments:
        if not parts:
            return Segments(np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)))
        return Segments(
            *(
                np.concatenate([getattr(p, name) for p in parts])
                for name in ("normals", "lengths", "midpoints")
            )
        )


@dataclass(frozen=True)
class VanishingPoint:
    """A direction the great circles of its inlier segments pass through."""

    direction: np.ndarray  # (3,) unit, sign arbitrary
    inliers: np.ndarray  # (N,) bool over the segments
    support: float  # total angular length of the inliers, radians
    uncertainty: float  # standard deviation of the direction along its least certain axis, radians


@dataclass(frozen=True)
class Gravity:
    """The result for one panorama; rotation, up and tilt are None unless status is "ok"."""

    status: str  # "ok" or "no_structure" (the stage adds "failed": unreadable files)
    reason: str | None
    rotation: np.ndarray | None  # R_align (3, 3): d_world = rotation @ d_pano
    up: np.ndarray | None  # world up in the panorama's frame, (3,) unit
    tilt: float | None  # angle between up and the panorama's own up, radians
    confidence: float  # in [0, 1]
    uncertainty: float | None  # standard deviation of up along its least certain axis, radians
    lines: int  # segments found on the sphere
    vertical_lines: int  # segments through the vertical vanishing point


# --- segments ------------------------------------------------------------------------------------


def face_cameras(analysis_width: int) -> list[Camera]:
    """The six cube-face views of the panorama's own frame, slightly wider than 90 degrees."""
    size = int(round(VIEW_PIXELS_PER_WIDTH * analysis_width))
    return [
        Camera(0.0, pitch * np.pi, yaw * np.pi, FACE_VFOV, size, size) for yaw, pitch in CUBE_FACES
    ]


def pixel_directions(camera: Camera, points: np.ndarray) -> np.ndarray:
    """Unit panorama-frame directions (..., 3) of sub-pixel view coordinates (..., 2), through the
    camera's own rays (rays are affine in pixel coordinates)."""
    rays = camera.world_rays()
    origin, step_x, step_y = rays[0, 0], rays[0, 1] - rays[0, 0], rays[1, 0] - rays[0, 0]
    d = origin + points[..., :1] * step_x + points[..., 1:] * step_y
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def great_circles(endpoints: np.ndarray) -> Segments:
    """Segments from their unit end directions (N, 2, 3)."""
    cross = np.cross(endpoints[:, 0], endpoints[:, 1])
    sine = np.linalg.norm(cross, axis=-1)
    middle = endpoints.sum(axis=1)
    return Segments(
        cross / np.maximum(sine, 1e-12)[:, None],
        np.arctan2(sine, np.einsum("ij,ij->i", endpoints[:, 0], endpoints[:, 1])),
        middle / np.linalg.norm(middle, axis=-1, keepdims=True),
    )


def detect_segments(grey: np.ndarray) -> Segments:
    """LSD segments of a grey (H, W) uint8 panorama, lifted to the sphere."""
    cameras = face_cameras(grey.shape[1])
    axes = np.stack([c.rotation[:, 2] for c in cameras])
    detector = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD, 1.0)  # views are anti-aliased
    found = []
    views = render_views(grey[..., None].copy(), cameras)  # the renderer filters in place
    for face, (camera, view) in enumerate(zip(cameras, views)):
        lines = detector.detect(np.ascontiguousarray(view[..., 0]))[0]
        if lines is None:
            continue
        segments = great_circles(pixel_directions(camera, lines.reshape(-1, 2, 2).astype(float)))
        own = np.argmax(segments.midpoints @ axes.T, axis=1) == face
        found.append(segments.subset(own & (segments.lengths >= MIN_SEGMENT)))
    return Segments.concatenate(found)


# --- vanishing points ----------------------------------------------------------------------------


def half_sphere_grid(spacing: float) -> np.ndarray:
    """Near-uniform unit directions (M, 3) with z >= 0, about `spacing` radians apart (a Fibonacci
    lattice): one per pair of antipodal directions, which are the same vanishing point."""
    count = int(np.ceil(2.0 * np.pi / spacing**2))
    k = np.arange(count) + 0.5
    z = k / count
    azimuth = k * np.pi * (3.0 - np.sqrt(5.0))
    ring = np.sqrt(1.0 - z**2)
    return np.stack([ring * np.cos(azimuth), ring * np.sin(azimuth), z], axis=-1)


def passing_near(normals: np.ndarray, directions: np.ndarray, band: float) -> np.ndarray:
    """(N, M) bool: whether each great circle passes within `band` radians of each direction."""
    return np.abs(normals @ directions.T) < np.sin(band)


def misalignment(segments: Segments, direction: np.ndarray) -> np.ndarray:
    """(N,) sine of the angle, at each segment's midpoint, between the segment and the great circle
    through the midpoint and `direction`. Unlike the distance from the direction to the segment's
    great circle it does not shrink near the direction, where segments that only pass close by
    (floor or ceiling lines under a vertical vanishing point) would otherwise be taken for it."""
    distance = np.abs(segments.normals @ direction)
    return distance / np.maximum(
        np.linalg.norm(np.cross(segments.midpoints, direction), axis=-1), 1e-12
    )


def refine_direction(segments: Segments, direction: np.ndarray, usable: np.ndarray):
    """Least-squares vanishing point near `direction` from the usable segments, in shrinking
    misalignment bands: the smallest eigenvector of sum L^2 n n^T over the inliers (a segment's
    direction error falls as 1 / L). Returns the direction and the (3,) eigenvalues of the last
    fit."""
    eigenvalues = np.zeros(3)
    for band in REFINE_BANDS:
        inliers = usable & (misalignment(segments, direction) < np.sin(band))
        if inliers.sum() < 3:
            break
        n = segments.normals[inliers]
        eigenvalues, vectors = np.linalg.eigh((n * segments.lengths[inliers, None] ** 2).T @ n)
        direction = vectors[:, 0]
    return direction, eigenvalues


def direction_uncertainty(
    segments: Segments, direction: np.ndarray, eigenvalues: np.ndarray, usable: np.ndarray
) -> float:
    """Standard deviation (radians) of a fitted direction along its weakest axis: the spread of
    the L-scaled residuals L |n . v| of every usable segment in the widest band (a robust scale,
    so that a loose family is not made to look tight by the final narrow band) over the square
    root of the fit's curvature in that direction."""
    near = usable & (misalignment(segments, direction) < np.sin(REFINE_BANDS[0]))
    if near.sum() < 3 or eigenvalues[1] <= 0:
        return np.inf
    scaled = np.abs(segments.normals[near] @ direction) * segments.lengths[near]
    return float(1.4826 * np.median(scaled) / np.sqrt(eigenvalues[1]))


def vanishing_points(segments: Segments) -> list[VanishingPoint]:
    """Vanishing points, strongest first: greedy extraction of the best-supported grid direction,
    refined, its inliers removed before the next."""
    grid = half_sphere_grid(GRID_SPACING)
    votes = passing_near(segments.normals, grid, VOTE_BAND)
    score = segments.lengths @ votes
    usable = np.ones(len(segments), bool)
    found: list[VanishingPoint] = []
    while len(found) < MAX_VANISHING_POINTS and usable.sum() >= 3:
        direction, eigenvalues = refine_direction(segments, grid[np.argmax(score)], usable)
        taken = usable & (misalignment(segments, direction) < np.sin(INLIER_BAND))
        if taken.sum() < 3:
            break
        score = score - segments.lengths[taken] @ votes[taken]
        uncertainty = direction_uncertainty(segments, direction, eigenvalues, usable)
        usable &= ~taken
        found.append(
            VanishingPoint(direction, taken, float(segments.lengths[taken].sum()), uncertainty)
        )
    return found


# --- the vertical --------------------------------------------------------------------------------


def stratification(thumbnail: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(K,) how much of the panorama's appearance latitude about each axis (K, 3) explains: per
    channel of an (h, w, C) equirectangular thumbnail, the share of its variance between bands
    of latitude, averaged over channels. Near 1 when every band is uniform across azimuth."""
    h, w = thumbnail.shape[:2]
    values = thumbnail.reshape(h * w, -1).astype(float)
    directions = equirect_directions(w, h).reshape(-1, 3)
    area = np.sqrt(1.0 - directions[:, 1] ** 2)  # solid angle of a pixel ~ cos(latitude)
    latitude = np.arcsin(np.clip(directions @ axes.T, -1.0, 1.0))  # (P, K)
    band = np.minimum(((latitude / np.pi + 0.5) * STRATA).astype(int), STRATA - 1)
    band = (band + STRATA * np.arange(len(axes))).ravel()  # one set of bands per axis
    bins = STRATA * len(axes)
    weight = np.bincount(band, np.repeat(area, len(axes)), bins)
    mean = area @ values / area.sum()
    total = area @ (values - mean) ** 2  # (C,)
    between = np.stack(
        [
            np.bincount(band, np.repeat(area * (v - m), len(axes)), bins) ** 2
            for v, m in zip(values.T, mean)
        ],
        axis=-1,
    )
    between /= np.maximum(weight, 1e-12)[:, None]
    explained = between.reshape(len(axes), STRATA, -1).sum(axis=1) / np.maximum(total, 1e-12)
    return explained.mean(axis=1)


def vertical_candidates(
    points: list[VanishingPoint], thumbnail: np.ndarray
) -> list[VanishingPoint]:
    """The vanishing points within AGREEMENT of the direction about which the panorama is most
    stratified (over a grid), best supported first; none in a scene stratified about no
    direction (noise, a uniform texture)."""
    grid = half_sphere_grid(APPEARANCE_SPACING)
    strata = stratification(thumbnail, grid)
    if not points or strata.max() < MIN_STRATIFICATION:
        return []
    appearance = grid[np.argmax(strata)]
    agreeing = [p for p in points if abs(p.direction @ appearance) > np.cos(AGREEMENT)]
    return sorted(agreeing, key=lambda p: -p.support)


def upright_rotation(up: np.ndarray) -> np.ndarray:
    """R_align: the smallest rotation taking `up` (world up in the panorama's frame) to WORLD_UP."""
    up = up / np.linalg.norm(up)
    axis = np.cross(up, WORLD_UP)
    sine, cosine = np.linalg.norm(axis), float(up @ WORLD_UP)
    if sine < 1e-12:
        return np.eye(3) if cosine > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / sine
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + sine * cross + (1.0 - cosine) * cross @ cross


# --- the whole estimate --------------------------------------------------------------------------


def analysis_grey(rgb: np.ndarray, analysis_width: int) -> np.ndarray:
    """The grey copy lines are found on: at most analysis_width wide (area-averaged)."""
    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    if grey.shape[1] > analysis_width:
        grey = cv2.resize(grey, (analysis_width, analysis_width // 2), interpolation=cv2.INTER_AREA)
    return grey


def appearance_thumbnail(rgb: np.ndarray) -> np.ndarray:
    """The small CIELAB copy whose stratification gives the appearance vertical."""
    small = cv2.resize(np.ascontiguousarray(rgb), THUMBNAIL, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(small, cv2.COLOR_RGB2LAB)


def no_structure(
    reason: str, lines: int, vertical_lines: int = 0, confidence: float = 0.0
) -> Gravity:
    return Gravity(
        "no_structure", reason, None, None, None, confidence, None, lines, vertical_lines
    )


def estimate_gravity(rgb: np.ndarray, settings: AlignConfig = AlignConfig()) -> Gravity:
    """Gravity of one (H, W, 3) uint8 panorama; "no_structure" when the lines do not tell.

    The vertical is the best-supported candidate (vertical_candidates). Its confidence is the
    probability that its error is below TOLERANCE, for a Gaussian error with the standard
    deviation fitted from its segments, times 1 - the support of the runner-up candidate over
    its own: two families of near-vertical lines that disagree make either doubtful.
    """
    segments = detect_segments(analysis_grey(rgb, settings.analysis_width))
    points = [p for p in vanishing_points(segments) if np.isfinite(p.uncertainty)]
    candidates = vertical_candidates(points, appearance_thumbnail(rgb))
    if not candidates:
        found = (
            (
                f"none of {len(points)} vanishing points lies where the scene's appearance puts "
                "the vertical"
            )
            if points
            else "no vanishing point"
        )
        return no_structure(f"{found} ({len(segments)} segments)", len(segments))
    vertical, rivals = candidates[0], candidates[1:]
    precision = 1.0 - np.exp(-0.5 * (TOLERANCE / vertical.uncertainty) ** 2)
    rival_share = rivals[0].support / vertical.support if rivals else 0.0
    confidence = float(precision * (1.0 - rival_share))
    count = int(vertical.inliers.sum())
    if count < settings.min_lines:
        return no_structure(
            f"only {count} segments through the vertical (need {settings.min_lines})",
            len(segments),
            count,
            confidence,
        )
    if confidence < settings.min_confidence:
        return no_structure(
            f"confidence {confidence:.2f} below {settings.min_confidence}",
            len(segments),
            count,
            confidence,
        )
    up = vertical.direction if vertical.direction @ WORLD_UP >= 0 else -vertical.direction
    tilt = float(np.arccos(np.clip(up @ WORLD_UP, -1.0, 1.0)))
    return Gravity(
        "ok",
        None,
        upright_rotation(up),
        up,
        tilt,
        confidence,
        vertical.uncertainty,
        len(segments),
        count,
    )

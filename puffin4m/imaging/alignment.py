"""Gravity of a panorama: which way is up, from its vertical lines or else its horizon, and the
rotation making it upright.

1. Segments: the panorama (a grey copy at most `analysis_width` wide) is rendered into the six
   cube-face views of its own frame with the project's renderer; OpenCV's LSD (von Gioi et al.,
   at scale 1: the views are already anti-aliased) finds straight segments in each view; each is
   lifted to the sphere as the great circle through its end rays (unit normal n, angular length
   L). A face keeps only the segments whose midpoint is nearer its axis than any other's (none is
   counted twice where the wider-than-90-degree views overlap). For the vertical (steps 2-3),
   each great circle is then fitted again to the intensity step along it in the grey panorama,
   to a few hundredths of a pixel (edge_fitted); the horizon (step 4) places its circle on the
   pixels itself.
2. Vanishing points: a direction v is a vanishing point of the segments whose great circles pass
   through it, |n . v| ~ 0. Every direction of a half sphere grid (about 2 degrees apart) is
   scored by the length of the longest segments passing near it; the best is refined by least
   squares, its inliers are removed, and so on: any number of vanishing points anywhere on the
   sphere (Atlanta world: several horizontal directions), no prior on where the vertical is.
3. The vertical: appearance says roughly where it is, lines say exactly. The panorama is most
   stratified about the true vertical (sky above ground, ceiling above floor: each band of
   latitude alike at every azimuth), which tells it from the horizontal directions of a box room
   where line geometry alone cannot at tilts beyond 45 degrees. The vertical is the best-supported
   vanishing point within 45 degrees of the most stratified direction (which strays up to ~30
   degrees from the vertical under a cloudy sky, while horizontal ones lie 90 degrees away). It
   is then fitted again over all segments in shrinking bands around it, each weighted by its
   length over the sine of its distance from the vertical (the error of n . v that a segment's
   direction error makes) and a Cauchy weight of its misalignment: a mode of the near-vertical
   lines, not a mean of several leaning families.
4. The horizon, when no vertical is found (open landscapes, whose lines lie along the horizon):
   a sea horizon or a far shoreline is a circle of constant latitude on the sphere (a great
   circle for the sea, a slightly smaller one for a shore some way off), whose axis is the up
   direction whatever its dip (sought on a bicubic copy at `analysis_width` of a narrower
   panorama, whose faint far horizon spans too few pixels otherwise). A segment along such a
   circle has its normal near the axis, so the candidates are the few directions the long
   segments' normals crowd around; the segments that run along a circle about one vote for it
   (every pair of the longest segments whose normals are near that axis makes a circle: the
   same circle whatever order the segments come in); the winner must lie a little below its
   equator (or barely above: the sea's or flat land's horizon dips, ridges and tree lines
   rise) and span a wide range of azimuth. Segments find the circle, pixels place it: at every
   azimuth about its axis the strongest edge across it (a local maximum of a derivative of
   Gaussian of the full-resolution grey panorama, peak to a sub-sample) within a band of its
   latitude is located, and the plane through the strong edges is fitted by weighted least
   squares (weights: edge strength and a Cauchy weight of the distance from the circle), again
   and again until it settles, in shrinking bands: the circle the edges near it fit, whichever
   start it came from. The fit starts from the segments' circle and from circles of its axis at
   every quarter degree of the dips allowed (segments along a near edge, a beach's waterline,
   can hold it off the sea horizon), and the most certain fit wins, its evidence the longest
   unbroken run of its edge: water is level, while a beach's waves or the tree tops above a
   shore are not, however strong their edge, and a circle leaning through pieces of edges at
   several levels is broken where they meet. Its edge must follow the circle unbroken over a
   quarter of the azimuths. A rival circle with another axis, if it passes the same tests, makes
   it doubtful by its certainty relative to the horizon's, as a rival family of near-vertical
   lines makes the vertical by its support; a circle more than HORIZON_LINE_AGREEMENT from the
   vertical of a few line segments (too few to align by) is refused: an arch or a curved
   railing is a circle too, in a plane that need not be level.
5. The sign (up, not down) is the one within 90 degrees of the panorama's own up, the only use of
   its own frame: tilts of 90 degrees or more are not recovered. R_align (d_world = R_align @
   d_pano, docs/conventions.md) is the smallest rotation taking the estimated up to world up:
   yaw is unobservable from gravity and left as captured.

Each estimate has a confidence: the probability that its error is below TOLERANCE, for a Gaussian
error of the fitted standard deviation (widened by a floor for what the fit cannot see; for lines,
also by how far the near-vertical objects scatter over the root of their count, so that a few posts
that happen to agree are not taken for a building's hundred edges), times 1 - the rivals' share
(the support of all the other vertical candidates over its own; the certainty of the best other
circle over its own).
Estimates below `min_confidence` are "no_structure".
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from puffin4m.engine.config import AlignConfig
from puffin4m.geometry.camera import (
    WORLD_UP,
    Camera,
    direction_to_equirect,
    equirect_directions,
)
from puffin4m.imaging.renderer import bilinear_equirect, render_views

METHOD = "lsd-sphere-vp"  # the vertical from vanishing points of line segments
HORIZON_METHOD = "horizon-circle"  # the axis of a horizon circle of constant latitude
VERSION = "2.6"

# (yaw, pitch) / pi of the six cube-face views
CUBE_FACES = ((0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (1.5, 0.0), (0.0, 0.5), (0.0, -0.5))
FACE_VFOV = np.deg2rad(100.0)  # a little over 90 degrees: segments crossing a face edge survive
VIEW_PIXELS_PER_WIDTH = 0.38  # face size / analysis width: face pixels about panorama pixels
MIN_SEGMENT = np.deg2rad(1.5)  # shorter segments say little about direction
EDGE_STEP = 0.5  # spacing of the samples across an edge (a segment's, a horizon's), panorama pixels
SEGMENT_EDGE_POINTS = 16  # points along a segment at which its edge is located
SEGMENT_EDGE_REACH = 1  # samples on either side of a segment its edge is sought within
SEGMENT_EDGE_SIGMA = 1.0  # scale of the derivative of Gaussian across a segment, samples
SEGMENT_MIN_EDGE = 2.0  # grey levels: a weaker step across a segment is not its edge
SEGMENT_EDGE_SCALE = 0.3  # panorama pixels: Cauchy scale of the edge points' distance from the fit
SEGMENT_REWEIGHTINGS = 2  # fits of a segment's edge points after the first
MAX_REMAP_ROWS = 30000  # rows of one cv2.remap lookup (OpenCV takes fewer than 32768)
GRID_SPACING = np.deg2rad(2.0)  # vanishing-point search grid
VOTE_BAND = np.deg2rad(2.0)  # a segment votes for grid directions this close to its great circle
REFINE_BANDS = np.deg2rad([2.0, 1.5, 1.0, 0.7, 0.5])  # misalignment bands of the refinements
INLIER_BAND = np.deg2rad(1.5)  # segments misaligned less than this are taken by a vanishing point
MAX_VANISHING_POINTS = 8
MAX_VOTERS = 1500  # the longest segments vote (grid search, horizon axes); all take part in fits
VERTICAL_BANDS = np.deg2rad([4.0, 3.0, 2.0, 1.5, 1.0, 0.7, 0.5])  # the vertical's final fit
NEAR_POLE = np.deg2rad(10.0)  # segments nearer the vertical than this count as this far
LEANING = np.deg2rad(10.0)  # a rival vertical family this close leans, farther is another thing
THUMBNAIL = (64, 32)  # panorama size at which the stratification is measured
STRATA = 18  # latitude bands (10 degrees) of the stratification
APPEARANCE_SPACING = np.deg2rad(5.0)  # directions tried for the most stratified one
AGREEMENT = np.deg2rad(45.0)  # the vertical lies this close to the most stratified direction
MIN_STRATIFICATION = 0.1  # scenes stratified less about every direction have no appearance up
TOLERANCE = np.deg2rad(0.5)  # confidence: probability that the error is below this
# added in quadrature to the fitted standard deviation: what the fit cannot see (set so that
# the bench's reliability diagram follows its diagonal)
UNCERTAINTY_FLOOR = {
    METHOD: np.deg2rad(0.05),
    HORIZON_METHOD: np.deg2rad(0.3),  # a shore's dip varies, a far edge is never quite level
}
HORIZON_MIN_SEGMENT = np.deg2rad(2.0)  # segments shorter than this do not vote for a horizon
HORIZON_SPACING = np.deg2rad(0.5)  # points along a horizon's segments: the azimuth they cover
# a point this close to a circle supports it: under half the gap between a lake's far waterline
# and the top of the shore above it, so that one circle does not take both
HORIZON_BAND = np.deg2rad(0.15)
HORIZON_TURN = np.deg2rad(1.0)  # a segment runs along a circle if its normal is this near the axis
HORIZON_MAX_DIP = np.deg2rad(1.5)  # the horizon is at most this far below the equator
# and at most this far above (what the segments' circle may err by): the sea's or flat land's
# horizon dips below the horizontal, what rises above it is a ridge or a tree line
HORIZON_MAX_RISE = np.deg2rad(0.25)
# the normal of a segment along a horizon lies this close to its axis; the circles are sought
# among the segments within HORIZON_AXIS_REACH of the HORIZON_AXES directions such normals crowd
# around most (at least HORIZON_AXIS_SEPARATION apart)
HORIZON_AXIS_BAND = HORIZON_MAX_DIP + HORIZON_TURN
HORIZON_AXIS_REACH = np.deg2rad(4.0)
HORIZON_AXES = 3
HORIZON_AXIS_SEPARATION = np.deg2rad(5.0)
HORIZON_MIN_COVER = np.deg2rad(90.0)  # azimuth range the segments of a horizon must span
HORIZON_COVER_BIN = np.deg2rad(10.0)  # azimuth bins the span is counted in
HORIZON_MIN_RUN = np.deg2rad(90.0)  # azimuth range its edge must follow without a break
HORIZON_RUN_GAP = 6  # columns (2 degrees) a run of the edge bridges
HORIZON_MIN_SEGMENTS = 2  # segments a horizon is made of, at least (its edge says the rest)
HORIZON_LINE_MIN = 8  # line segments whose vertical a horizon must agree with
HORIZON_RIVAL = np.deg2rad(2.0)  # circles whose axes differ by more than this are rivals
HORIZON_PAIR_SEGMENTS = 80  # the longest segments near a candidate axis, every pair a circle tried
CIRCLES_AT_ONCE = 256  # circles scored together (memory: their number x segments x 3)
HORIZON_EDGE_BANDS = np.deg2rad([0.5, 0.35, 0.25, 0.2])  # half-widths of the edge searches
HORIZON_SETTLED = np.deg2rad(0.001)  # an edge fit that moves less than this has settled
HORIZON_ITERATIONS = 100  # edge fits in one band, at most
# the edge profiles reach this far beyond the search; sampled again when the fit moves half as far
HORIZON_DRIFT = np.deg2rad(0.5)
# levels the edge fit starts from besides the segments' circle: from the great circle down to the
# deepest dip allowed, closer together than the fit's first band reaches
HORIZON_START_DIPS = -np.arange(0.0, HORIZON_MAX_DIP + 1e-9, np.deg2rad(0.25))
HORIZON_COLUMNS = 1024  # azimuths about the circle's axis at which its edge is located
HORIZON_EDGE_SIGMA = 2.0  # scale of the derivative of Gaussian across the edge, samples
HORIZON_MIN_EDGE = 0.25  # columns whose edge is weaker than this share of the strong ones are out
HORIZON_CORRELATION = np.deg2rad(1.0)  # edge positions closer than this err alike
HORIZON_LINE_AGREEMENT = np.deg2rad(5.0)  # a horizon this far from the line vertical is refused
MAX_TILT = np.deg2rad(75.0)  # horizon axes tried lie this close to the panorama's own up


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
class LineVertical:
    """The vertical of the vanishing points and what doubts it (line_vertical)."""

    direction: np.ndarray  # (3,) unit, sign arbitrary
    uncertainty: float  # standard deviation along its least certain axis, radians
    count: int  # segments in the last band of its fit
    rival_share: float  # support of the other vertical candidates, over its own
    rival_angles: tuple[float, ...]  # angles between it and each other candidate, radians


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
    vertical_lines: int  # segments through the vertical vanishing point (or along the horizon)
    method: str = METHOD  # METHOD or HORIZON_METHOD: what the estimate (or the attempt) rests on


@dataclass(frozen=True)
class Horizon:
    """A circle of constant latitude found among the segments: {p : axis . p = sin(dip)}."""

    axis: np.ndarray  # (3,) unit, the up direction, sign towards the panorama's own up
    dip: float  # latitude of the circle about its axis, radians (negative: below the equator)
    cover: float  # azimuth range its segments span, radians
    segments: int  # segments running along it
    uncertainty: float  # standard deviation of the axis along its least certain direction
    rival_share: float  # certainty (1 / variance) of the best circle of another axis over its own


# --- edges ---------------------------------------------------------------------------------------


def edge_derivative(profiles: np.ndarray, sigma: float) -> np.ndarray:
    """Derivative of Gaussian (scale `sigma` samples) along the rows of (K, J) profiles."""
    t = np.arange(-int(np.ceil(3 * sigma)), int(np.ceil(3 * sigma)) + 1, dtype=float)
    kernel = -t * np.exp(-0.5 * (t / sigma) ** 2)
    kernel /= np.abs(kernel @ t)  # a unit step gives a unit peak
    return cv2.sepFilter2D(
        profiles.astype(np.float32),
        cv2.CV_32F,
        kernel[::-1].copy(),
        np.ones(1),
        borderType=cv2.BORDER_REPLICATE,
    )


def strongest_summits(slope: np.ndarray, inside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Along the last axis of (..., J) slopes, the strongest local maximum among the samples
    `inside` (bool, broadcast against `slope`), to a sub-sample (a parabola through it and its
    neighbours). Returns its position in samples (...) and its slope there, 0 where none is
    inside."""
    samples = slope.shape[-1]
    summit = np.zeros(slope.shape, bool)
    summit[..., 1:-1] = (slope[..., 1:-1] >= slope[..., :-2]) & (slope[..., 1:-1] >= slope[..., 2:])
    candidate = inside & summit
    peak = np.argmax(np.where(candidate, slope, -np.inf), axis=-1)
    before, at, after = (
        np.take_along_axis(slope, np.clip(peak + k, 0, samples - 1)[..., None], -1)[..., 0]
        for k in (-1, 0, 1)
    )
    curvature = before - 2 * at + after
    shift = np.where(curvature < 0, 0.5 * (before - after) / np.minimum(curvature, -1e-12), 0.0)
    return peak + np.clip(shift, -0.5, 0.5), np.where(candidate.any(axis=-1), at, 0.0)


# --- segments ------------------------------------------------------------------------------------


def face_cameras(analysis_width: int) -> list[Camera]:
    """The six cube-face views of the panorama's own frame, slightly wider than 90 degrees."""
    size = int(round(VIEW_PIXELS_PER_WIDTH * analysis_width))
    return [
        Camera(0.0, pitch * np.pi, yaw * np.pi, FACE_VFOV, size, size) for yaw, pitch in CUBE_FACES
    ]


def pixel_directions(camera: Camera, points: np.ndarray) -> np.ndarray:
    """Unit panorama-frame directions (..., 3) of sub-pixel view coordinates (..., 2), through the
    camera's ray convention (docs/conventions.md): d = R @ ((x - w/2) / f, (y - h/2) / f, 1)."""
    f = camera.focal
    rays = (
        np.concatenate(
            [
                (points[..., :1] - camera.width / 2) / f,
                (points[..., 1:] - camera.height / 2) / f,
                np.ones(points.shape[:-1] + (1,)),
            ],
            axis=-1,
        )
        @ camera.rotation.T
    )
    return rays / np.linalg.norm(rays, axis=-1, keepdims=True)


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


def planes_through_origin(points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Unit normals (N, 3) of the weighted least-squares planes through the origin and each row
    of points (N, K, 3), weights (N, K)."""
    return np.linalg.eigh(np.einsum("nk,nki,nkj->nij", weights, points, points))[1][..., 0]


def edge_fitted(grey: np.ndarray, segments: Segments) -> Segments:
    """The segments with their great circles fitted again to the grey (H, W) panorama's edges.
    At SEGMENT_EDGE_POINTS points along the middle nine tenths of a segment, the strongest edge
    of its polarity (the sign of its derivative across the segment there, summed over the
    points) within SEGMENT_EDGE_REACH samples of it is located to a sub-sample, on a derivative
    of Gaussian across it (a step of SEGMENT_MIN_EDGE grey levels at least); the plane through
    the origin and those edge points is the new great circle, fitted by weighted least squares
    (weights: the edge's strength, then also a Cauchy weight of its distance from the last fit,
    SEGMENT_REWEIGHTINGS times). LSD fits its line to a region of like gradient directions in a
    face view; the intensity step itself stays where it is in a resampled copy, to a fraction of
    a pixel. A segment with an edge at fewer than half its points keeps its LSD circle."""
    if not len(segments):
        return segments
    height, width = grey.shape
    pixel = np.pi / height
    grey = grey.astype(np.float32)[..., None]  # interpolated between grey levels
    normals, midpoints = segments.normals, segments.midpoints
    along = ((np.arange(SEGMENT_EDGE_POINTS) + 0.5) / SEGMENT_EDGE_POINTS - 0.5) * 0.9
    angle = along * segments.lengths[:, None]
    tangents = np.cross(normals, midpoints)
    points = (
        np.cos(angle)[..., None] * midpoints[:, None] + np.sin(angle)[..., None] * tangents[:, None]
    )
    margin = SEGMENT_EDGE_REACH + 1 + int(np.ceil(3 * SEGMENT_EDGE_SIGMA))
    offsets = np.arange(-margin, margin + 1) * (EDGE_STEP * pixel)
    rays = (
        np.cos(offsets)[:, None] * points[..., None, :]
        + np.sin(offsets)[:, None] * normals[:, None, None, :]
    )
    u, v = direction_to_equirect(rays.reshape(-1, offsets.size, 3), width, height)
    profiles = np.concatenate(
        [
            bilinear_equirect(grey, u[rows].astype(np.float32), v[rows].astype(np.float32))
            for rows in np.array_split(np.arange(len(u)), -(-len(u) // MAX_REMAP_ROWS))
        ]
    ).reshape(len(u), offsets.size)
    derivative = edge_derivative(profiles, SEGMENT_EDGE_SIGMA).reshape(*points.shape[:2], -1)
    polarity = np.sign(derivative[..., margin - 1 : margin + 2].sum(axis=(1, 2)))
    inside = np.abs(np.arange(-margin, margin + 1)) <= SEGMENT_EDGE_REACH
    position, strength = strongest_summits(derivative * polarity[:, None, None], inside)
    across = offsets[0] + position * (EDGE_STEP * pixel)
    edges = np.cos(across)[..., None] * points + np.sin(across)[..., None] * normals[:, None]
    weights = np.where(strength >= SEGMENT_MIN_EDGE, strength, 0.0)
    fitted = planes_through_origin(edges, weights)
    for _ in range(SEGMENT_REWEIGHTINGS):
        distance = np.einsum("nki,ni->nk", edges, fitted) / (SEGMENT_EDGE_SCALE * pixel)
        fitted = planes_through_origin(edges, weights / (1.0 + distance**2))
    fitted = fitted * np.sign(np.einsum("ni,ni->n", fitted, normals))[:, None]
    kept = (weights > 0).sum(axis=1) >= SEGMENT_EDGE_POINTS // 2
    return Segments(np.where(kept[:, None], fitted, normals), segments.lengths, midpoints)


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
    """Vanishing points, strongest first: greedy extraction of the grid direction best supported
    by the MAX_VOTERS longest segments, refined over all, its inliers removed before the next."""
    grid = half_sphere_grid(GRID_SPACING).astype(np.float32)
    voters = np.zeros(len(segments), bool)
    voters[np.argsort(-segments.lengths)[:MAX_VOTERS]] = True
    votes = passing_near(segments.normals[voters].astype(np.float32), grid, VOTE_BAND)
    weights = segments.lengths[voters].astype(np.float32)
    score = weights @ votes
    usable = np.ones(len(segments), bool)
    found: list[VanishingPoint] = []
    while len(found) < MAX_VANISHING_POINTS and usable.sum() >= 3:
        direction, eigenvalues = refine_direction(
            segments, grid[np.argmax(score)].astype(float), usable
        )
        taken = usable & (misalignment(segments, direction) < np.sin(INLIER_BAND))
        if taken.sum() < 3:
            break
        score = score - weights[taken[voters]] @ votes[taken[voters]]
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


def appearance_vertical(thumbnail: np.ndarray) -> np.ndarray | None:
    """The direction (over a grid, sign arbitrary) about which the panorama is most stratified;
    None in a scene stratified about no direction (noise, a uniform texture)."""
    grid = half_sphere_grid(APPEARANCE_SPACING)
    strata = stratification(thumbnail, grid)
    return grid[np.argmax(strata)] if strata.max() >= MIN_STRATIFICATION else None


def vertical_candidates(
    points: list[VanishingPoint], appearance: np.ndarray | None
) -> list[VanishingPoint]:
    """The vanishing points within AGREEMENT of the appearance vertical, best supported first."""
    if not points or appearance is None:
        return []
    agreeing = [p for p in points if abs(p.direction @ appearance) > np.cos(AGREEMENT)]
    return sorted(agreeing, key=lambda p: -p.support)


def refine_vertical(segments: Segments, direction: np.ndarray) -> tuple[np.ndarray, float, int]:
    """The vertical fitted over all segments in the shrinking VERTICAL_BANDS of misalignment
    around `direction`: the smallest eigenvector of sum w n n^T with w = (L / sin d)^2 (a segment's
    direction error falls as 1 / L and moves its great circle at the vertical by that times the
    sine of the angle d from its midpoint) times a Cauchy weight of the misalignment at half the
    band. Returns the direction, its standard deviation along its least certain axis, and the
    number of segments in the last band.

    The standard deviation has two parts, added in quadrature: the robust spread of the weighted
    residuals over the square root of the fit's curvature, and the robust spread of the
    misalignments of all the segments within the widest band (how plumb the scene's near-vertical
    objects are) over the square root of the last band's count. The last band keeps the segments
    that agree, so its residuals alone would call a few posts or trunks that happen to agree as
    certain as a building's hundred edges; a mean of that many objects, each leaning as the wide
    band scatters, errs by the second part."""
    eigenvalues, near, weight = np.zeros(3), np.zeros(len(segments), bool), np.zeros(0)
    for band in VERTICAL_BANDS:
        off = misalignment(segments, direction)
        inside = off < np.sin(band)
        if inside.sum() < 3:
            break
        near = inside
        sine = np.linalg.norm(np.cross(segments.midpoints[near], direction), axis=-1)
        weight = (segments.lengths[near] / np.maximum(sine, np.sin(NEAR_POLE))) ** 2 / (
            1.0 + (off[near] / np.sin(band / 2)) ** 2
        )
        n = segments.normals[near]
        eigenvalues, vectors = np.linalg.eigh((n * weight[:, None]).T @ n)
        direction = vectors[:, 0] * np.sign(vectors[:, 0] @ direction)
    if near.sum() < 3 or eigenvalues[1] <= 0:
        return direction, np.inf, int(near.sum())
    residual = np.sqrt(weight) * np.abs(segments.normals[near] @ direction)
    fitted = 1.4826 * np.median(residual) / np.sqrt(eigenvalues[1])
    off = misalignment(segments, direction)
    scatter = 1.4826 * np.median(np.arcsin(off[off < np.sin(VERTICAL_BANDS[0])]))
    return direction, float(np.hypot(fitted, scatter / np.sqrt(near.sum()))), int(near.sum())


# --- the horizon ---------------------------------------------------------------------------------


class Circle:
    """A circle on the unit sphere, {p : axis . p = offset}, fitted to segments given as rows of
    (N, 12): a segment's two ends, its midpoint and its normal (circle_data)."""

    def __init__(self, axis: np.ndarray, offset: float = 0.0):
        self.axis, self.offset = axis, offset

    @classmethod
    def through(cls, data: np.ndarray, weights: np.ndarray) -> Circle | None:
        """The weighted least-squares plane through the segments' points (None if they are
        collinear), its axis towards the panorama's own up."""
        axes, offsets = planes_through(data[None, :, :9].reshape(1, -1, 3), np.repeat(weights, 3))
        return None if np.isnan(offsets[0]) else cls(axes[0], float(offsets[0]))

    def residuals(self, data: np.ndarray) -> np.ndarray:
        """How far each segment's farthest point is off the circle; 1 where the segment does not
        run along it (its normal is not near the axis)."""
        return circle_residuals(self.axis[None], np.array([self.offset]), data)[0]

    def plausible(self, appearance: np.ndarray) -> bool:
        """Whether it could be a horizon (plausible_circles)."""
        return bool(plausible_circles(self.axis[None], np.array([self.offset]), appearance)[0])


def planes_through(points: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The weighted least-squares planes {axis . p = offset} through each of P sets of points
    (P, M, 3), weights (M,): their axes (P, 3) towards the panorama's own up and offsets (P,),
    NaN where the points are collinear."""
    centre = np.einsum("m,pmi->pi", weights, points) / weights.sum()
    centred = points - centre[:, None]
    values, vectors = np.linalg.eigh(np.einsum("pmi,m,pmj->pij", centred, weights, centred))
    axes = vectors[..., 0] * np.where(vectors[..., 0] @ WORLD_UP >= 0, 1.0, -1.0)[:, None]
    offsets = np.einsum("pi,pi->p", centre, axes)
    return axes, np.where(values[:, 1] > 1e-12 * np.maximum(values[:, 2], 1e-300), offsets, np.nan)


def circle_residuals(axes: np.ndarray, offsets: np.ndarray, data: np.ndarray) -> np.ndarray:
    """Circle.residuals of the segments (N, 12) for each of P circles, (P, N)."""
    off = np.abs(
        np.einsum("nki,pi->pnk", data[:, :9].reshape(-1, 3, 3), axes) - offsets[:, None, None]
    )
    turn = np.sqrt(np.maximum(0.0, 1.0 - (axes @ data[:, 9:].T) ** 2))
    return np.where(turn < np.abs(offsets)[:, None] + np.sin(HORIZON_TURN), off.max(axis=2), 1.0)


def circle_support(
    axes: np.ndarray, offsets: np.ndarray, data: np.ndarray, lengths: np.ndarray
) -> np.ndarray:
    """The total length (P,) of the segments (N, 12) within HORIZON_BAND of each of P circles,
    CIRCLES_AT_ONCE circles at a time (their residuals take P x N x 3 numbers)."""
    return np.concatenate(
        [
            (
                circle_residuals(
                    axes[k : k + CIRCLES_AT_ONCE], offsets[k : k + CIRCLES_AT_ONCE], data
                )
                < np.sin(HORIZON_BAND)
            )
            @ lengths
            for k in range(0, len(axes), CIRCLES_AT_ONCE)
        ]
    )


def plausible_circles(axes: np.ndarray, offsets: np.ndarray, appearance: np.ndarray) -> np.ndarray:
    """Which circles (P,) could be a horizon: a little below the equator (or barely above) of an
    axis within MAX_TILT of the panorama's own up and AGREEMENT of the appearance vertical."""
    near = (-np.sin(HORIZON_MAX_DIP) < offsets) & (offsets < np.sin(HORIZON_MAX_RISE))
    return (
        near
        & (axes @ WORLD_UP > np.cos(MAX_TILT))
        & (np.abs(axes @ appearance) > np.cos(AGREEMENT))
    )


def sample_arcs(segments: Segments, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (P, 3) along every segment's arc, about `spacing` apart and both ends included,
    and the index (P,) of the segment each lies on."""
    counts = np.round(segments.lengths / spacing).astype(int) + 1
    owner = np.repeat(np.arange(len(segments)), counts)
    first = np.cumsum(counts) - counts
    fraction = (np.arange(owner.size) - first[owner]) / np.maximum(counts[owner] - 1, 1) - 0.5
    angle = (fraction * segments.lengths[owner])[:, None]
    middle = segments.midpoints[owner]
    tangent = np.cross(segments.normals[owner], middle)
    return middle * np.cos(angle) + tangent * np.sin(angle), owner


def circle_data(segments: Segments) -> np.ndarray:
    """The (N, 12) rows Circle fits: both ends, the midpoint, the normal of every segment."""
    half = (segments.lengths / 2)[:, None]
    tangent = np.cross(segments.normals, segments.midpoints)
    ends = [segments.midpoints * np.cos(half) + sign * tangent * np.sin(half) for sign in (-1, 1)]
    return np.concatenate([ends[0], segments.midpoints, ends[1], segments.normals], axis=1)


def candidate_axes(normals: np.ndarray, lengths: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Up to HORIZON_AXES directions (K, 3) where the normals (N, 3) of long segments crowd: the
    allowed normals with the largest total length of segments within HORIZON_AXIS_BAND of them,
    each at least HORIZON_AXIS_SEPARATION from the ones before. The MAX_VOTERS longest allowed
    segments take part (the cost is their number squared)."""
    voters = np.flatnonzero(allowed)[np.argsort(-lengths[allowed], kind="stable")[:MAX_VOTERS]]
    crowd = normals[voters].astype(np.float32)
    density = (crowd @ crowd.T > np.cos(HORIZON_AXIS_BAND)) @ lengths[voters]
    axes: list[np.ndarray] = []
    while len(axes) < HORIZON_AXES and density.size and density.max() > 0:
        axes.append(normals[voters[np.argmax(density)]])
        density = np.where(crowd @ axes[-1] > np.cos(HORIZON_AXIS_SEPARATION), 0.0, density)
    return np.array(axes).reshape(-1, 3)


def fit_circle(
    data: np.ndarray, lengths: np.ndarray, appearance: np.ndarray
) -> tuple[Circle, np.ndarray] | None:
    """The circle the longest total of the segments (circle_data rows of find_horizon's long
    segments) runs along and its inlier segments (N,) bool; None when no plausible circle is
    found. A segment along a circle near the equator has its normal near the circle's axis, so
    the circles are sought about the candidate_axes of the segments' normals: every pair of the
    HORIZON_PAIR_SEGMENTS longest segments whose normals are within HORIZON_AXIS_REACH of one is
    a circle, scored by the length of those segments within HORIZON_BAND of it; the best is
    fitted again through its inliers, weighted by length. Among the whole sky's clutter of
    texture, random pairs would rarely both lie on the horizon, and trying every pair makes the
    circle the same whatever order the segments come in."""
    normals = data[:, 9:] * np.where(data[:, 9:] @ appearance < 0, -1.0, 1.0)[:, None]
    allowed = normals @ appearance > np.cos(AGREEMENT)
    best: tuple[Circle, np.ndarray] | None = None
    for axis in candidate_axes(normals, lengths, allowed):
        near = np.flatnonzero(normals @ axis > np.cos(HORIZON_AXIS_REACH))
        tried = near[np.argsort(-lengths[near], kind="stable")[:HORIZON_PAIR_SEGMENTS]]
        first, second = np.triu_indices(len(tried), 1)
        pairs = np.concatenate([data[tried[first], :9], data[tried[second], :9]], axis=1)
        axes, offsets = planes_through(pairs.reshape(-1, 6, 3), np.ones(6))
        keep = plausible_circles(axes, np.nan_to_num(offsets, nan=np.inf), appearance)
        if not keep.any():
            continue
        axes, offsets = axes[keep], offsets[keep]
        best_pair = int(np.argmax(circle_support(axes, offsets, data[near], lengths[near])))
        pair = Circle(axes[best_pair], float(offsets[best_pair]))
        inliers = near[pair.residuals(data[near]) < np.sin(HORIZON_BAND)]
        model = Circle.through(data[inliers], lengths[inliers]) if inliers.size > 1 else None
        if model is None or not model.plausible(appearance):
            continue
        taken = model.residuals(data) < np.sin(HORIZON_BAND)
        if best is None or lengths[taken].sum() > lengths[best[1]].sum():
            best = model, taken
    return best


def circle_frame(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing `axis` to a right-handed orthonormal frame."""
    first = np.cross(axis, np.eye(3)[np.argmin(np.abs(axis))])
    first /= np.linalg.norm(first)
    return first, np.cross(axis, first)


@dataclass(frozen=True)
class EdgeProfiles:
    """The grey panorama's derivative across a circle, sampled along the meridians of its axis at
    HORIZON_COLUMNS azimuths: where the edge of a nearby circle lies is read off them."""

    axis: np.ndarray  # (3,) the axis of the meridians
    offset: float  # the circle {axis . p = offset} they cross at the middle of their samples
    ring: np.ndarray  # (K, 3) the meridians' directions on the equator of `axis`
    latitude: np.ndarray  # (J,) latitudes of the samples about `axis`, radians
    slope: np.ndarray  # (K, J) absolute derivative of Gaussian of the grey across the circle
    step: float  # spacing of the samples, radians


def edge_profiles(grey: np.ndarray, axis: np.ndarray, offset: float, half: float) -> EdgeProfiles:
    """The derivative of the grey (H, W) panorama across the circle {axis . p = offset}, within
    `half` of its latitude, at EDGE_STEP panorama pixels."""
    height, width = grey.shape
    step = EDGE_STEP * np.pi / height
    latitude = np.arcsin(offset) + np.arange(-half, half + step / 2, step)
    azimuth = np.arange(HORIZON_COLUMNS) * (2 * np.pi / HORIZON_COLUMNS)
    first, second = circle_frame(axis)
    ring = np.cos(azimuth)[:, None] * first + np.sin(azimuth)[:, None] * second
    rays = np.cos(latitude)[None, :, None] * ring[:, None] + np.sin(latitude)[None, :, None] * axis
    u, v = direction_to_equirect(rays, width, height)
    profiles = bilinear_equirect(
        grey[..., None], u.astype(np.float32), v.astype(np.float32)
    ).reshape(u.shape)
    slope = np.abs(edge_derivative(profiles, HORIZON_EDGE_SIGMA))
    return EdgeProfiles(axis, offset, ring, latitude, slope, step)


def search_samples(band: float, step: float) -> int:
    """Samples on each side of a circle the search for its edge covers: `band`, less the
    derivative's margin of HORIZON_EDGE_SIGMA, but at least 4."""
    margin = int(np.ceil(HORIZON_EDGE_SIGMA))
    return max(int(round(band / step)), 2 * margin + 2) - margin


def locate_edges(
    profiles: EdgeProfiles, axis: np.ndarray, offset: float, band: float
) -> tuple[np.ndarray, np.ndarray]:
    """Where the edge across the circle {axis . p = offset} lies on each of the profiles'
    meridians: the strongest local maximum of the slope strictly inside the search, within
    search_samples(band) of the circle, to a sub-sample (a parabola through it and its
    neighbours). Returns the edge directions (K, 3) and their strengths (K,), 0 where the search
    holds no maximum (the edge, if any, is outside it) or leaves the profiles."""
    # the circle's latitude on each meridian: a cos(l) + b sin(l) = offset, the root near the
    # profiles' own circle
    a, b = profiles.ring @ axis, profiles.axis @ axis
    centre = np.arctan2(b, a) - np.arccos(np.clip(offset / np.hypot(a, b), -1.0, 1.0))
    nearest = np.round((centre - profiles.latitude[0]) / profiles.step).astype(int)
    reach = search_samples(band, profiles.step)
    low, high = nearest - reach, nearest + reach
    samples = profiles.slope.shape[1]
    within = (low >= 0) & (high <= samples - 1)
    index = np.arange(samples)
    interior = (index > low[:, None]) & (index < high[:, None])
    position, strength = strongest_summits(profiles.slope, interior)
    edge = profiles.latitude[0] + position * profiles.step
    points = np.cos(edge)[:, None] * profiles.ring + np.sin(edge)[:, None] * profiles.axis
    return points, np.where(within, strength, 0.0)


def fit_plane(
    points: np.ndarray, weights: np.ndarray, towards: np.ndarray
) -> tuple[np.ndarray, float, float]:
    """The weighted least-squares plane {axis . p = offset} through points (K, 3), its axis
    signed like `towards`, and the curvature of the fit along its weakest direction (the second
    eigenvalue of the weighted scatter, per unit weight)."""
    total = weights.sum()
    centre = weights @ points / total
    centred = points - centre
    values, vectors = np.linalg.eigh((centred * weights[:, None]).T @ centred / total)
    axis = vectors[:, 0] * np.sign(vectors[:, 0] @ towards)
    return axis, float(centre @ axis), float(values[1])


def latitude_change(
    axis: np.ndarray, offset: float, other: np.ndarray, other_offset: float
) -> float:
    """How far apart two circles {axis . p = offset} lie at most in latitude, about: the angle
    between their axes and the difference of their latitudes."""
    turn = np.arccos(min(1.0, float(axis @ other)))
    return float(turn + abs(np.arcsin(offset) - np.arcsin(other_offset)))


def settle_in_band(
    grey: np.ndarray, axis: np.ndarray, offset: float, band: float
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray, float] | None:
    """The circle fitted to the strong edges within `band` of it (refine_horizon), again and
    again until it moves less than HORIZON_SETTLED: a circle the edges near it fit, not one
    that depends on where the fit started. Returns its axis, offset, the edge directions (K, 3),
    their weights (K,) and the fit's curvature (fit_plane), or None where no edge follows it."""
    step = EDGE_STEP * np.pi / grey.shape[0]
    reach = (search_samples(band, step) + np.ceil(3 * HORIZON_EDGE_SIGMA)) * step + HORIZON_DRIFT
    profiles = edge_profiles(grey, axis, offset, reach)
    for _ in range(HORIZON_ITERATIONS):
        if latitude_change(profiles.axis, profiles.offset, axis, offset) > HORIZON_DRIFT / 2:
            profiles = edge_profiles(grey, axis, offset, reach)
        points, strength = locate_edges(profiles, axis, offset, band)
        strong = (strength > 0) & (strength >= HORIZON_MIN_EDGE * np.percentile(strength, 90))
        if strong.sum() < 3:
            return None
        residual = points @ axis - offset
        weights = np.where(strong, strength / (1.0 + (residual / np.sin(band / 2)) ** 2), 0.0)
        fitted, fitted_offset, curvature = fit_plane(points, weights, axis)
        moved = latitude_change(axis, offset, fitted, fitted_offset)
        axis, offset = fitted, fitted_offset
        if moved < HORIZON_SETTLED:
            break
    return axis, offset, points, weights, curvature


def longest_run(inliers: np.ndarray, gap: int) -> int:
    """Columns spanned by the longest run of a circular inlier mask (K,), bridging gaps of up to
    `gap` columns."""
    index = np.flatnonzero(inliers)
    if index.size == 0:
        return 0
    step = np.diff(np.append(index, index[0] + inliers.size))  # to the next inlier, circularly
    breaks = step > gap + 1
    if not breaks.any():
        return inliers.size
    order = np.roll(np.arange(step.size), -(np.argmax(breaks) + 1))  # runs start after a break
    run = np.concatenate([[0], np.cumsum(breaks[order][:-1])])
    return int(np.bincount(run, np.where(breaks[order], 0, step[order])).max()) + 1


def refine_horizon(
    grey: np.ndarray, circle: Circle
) -> tuple[np.ndarray, float, float, np.ndarray, np.ndarray]:
    """The circle fitted again to the edge it follows in the full-resolution panorama, in the
    shrinking HORIZON_EDGE_BANDS about it (settle_in_band): a least-squares plane through the
    edge points of the columns (locate_edges) whose edge is strong, each weighted by its
    strength and a Cauchy weight of its distance from the circle at half the band (segments
    find the circle, the pixels place it). Returns the axis, the offset, the standard deviation
    of the axis along its least certain direction, and the directions (K, 3) and inlier mask
    (K,) of the last fit. The standard deviation counts as evidence the columns of the edge's
    longest unbroken run: pieces of edges at other levels that a leaning circle meets here and
    there add strong columns, but are no level edge."""
    axis, offset = circle.axis, circle.offset
    edges, weights, curvature = np.zeros((HORIZON_COLUMNS, 3)), np.zeros(HORIZON_COLUMNS), 0.0
    for band in HORIZON_EDGE_BANDS:
        settled = settle_in_band(grey, axis, offset, band)
        if settled is None:  # no edge along this circle: the last fit stands
            break
        axis, offset, edges, weights, curvature = settled
    inliers = weights > 0
    residual = np.abs(edges[inliers] @ axis - offset)
    spread = 1.4826 * np.median(residual) if inliers.any() else np.inf
    run = longest_run(inliers, HORIZON_RUN_GAP) * (2 * np.pi / HORIZON_COLUMNS)
    independent = run / HORIZON_CORRELATION
    uncertainty = spread / np.sqrt(max(curvature * independent, 1e-300))
    return axis, offset, float(uncertainty), edges, inliers


def refine_level(
    grey: np.ndarray, circle: Circle, dips: np.ndarray
) -> tuple[np.ndarray, float, float, np.ndarray]:
    """The circle refined (refine_horizon) from several starts, the circle the segments found and
    circles of its axis at `dips`, and the most certain of the fits: the edge that keeps closest
    to one circle over the longest unbroken range of azimuth. Water is level, so that is the
    sea's horizon or a lake's far waterline, not the uneven edge of a beach's waves below it or
    of the tree tops above a shore, however strong. Returns its axis, offset, standard deviation
    and inlier mask (K,)."""
    starts = [circle] + [Circle(circle.axis, float(np.sin(dip))) for dip in dips]
    axis, offset, uncertainty, _, inliers = min(
        (refine_horizon(grey, start) for start in starts), key=lambda fit: fit[2]
    )
    return axis, offset, uncertainty, inliers


def level_edge(
    segments: Segments, circle: Circle, grey: np.ndarray, dips: np.ndarray = HORIZON_START_DIPS
) -> tuple[np.ndarray, float, float, float] | None:
    """The circle found along `segments` (its inliers) as a level edge: its axis, offset and
    standard deviation placed by the pixels (refine_level, from the circle and circles of its
    axis at `dips`) and the azimuth its segments cover; or None if they cover less than
    HORIZON_MIN_COVER or the edge runs unbroken over less than HORIZON_MIN_RUN (edges of several
    levels joined are broken where they meet)."""
    points, _ = sample_arcs(segments, HORIZON_SPACING)
    first, second = circle_frame(circle.axis)
    azimuth = np.arctan2(points @ second, points @ first)
    cover = np.unique(((azimuth + np.pi) // HORIZON_COVER_BIN).astype(int)).size * HORIZON_COVER_BIN
    if cover < HORIZON_MIN_COVER:
        return None
    axis, offset, uncertainty, edge = refine_level(grey, circle, dips)
    if longest_run(edge, HORIZON_RUN_GAP) * (2 * np.pi / HORIZON_COLUMNS) < HORIZON_MIN_RUN:
        return None
    return axis, offset, uncertainty, float(cover)


def find_horizon(
    segments: Segments, grey: np.ndarray, appearance: np.ndarray | None
) -> Horizon | None:
    """The horizon circle of the long segments that could lie along one (see the module
    docstring), or None: no circle near the equator of an axis within MAX_TILT of the panorama's
    up and AGREEMENT of the appearance vertical (a curved rail or an arch is a circle too), or one
    made of fewer than HORIZON_MIN_SEGMENTS segments or not a level_edge. Its rival is the best
    circle of the other segments with an axis over HORIZON_RIVAL away that is a level edge too,
    placed from that circle alone: the starts at other dips seek a horizon that segments along a
    near edge hold the fit off, and from a rival's circle they would find any edge nearby (the
    crest of a beach, sloping along the sea)."""
    if appearance is None:
        return None
    long = segments.subset(
        (segments.lengths >= HORIZON_MIN_SEGMENT)
        & (np.abs(segments.normals @ WORLD_UP) > np.cos(MAX_TILT))
    )
    data = circle_data(long)
    found = fit_circle(data, long.lengths, appearance)
    if found is None or found[1].sum() < HORIZON_MIN_SEGMENTS:
        return None
    circle, inliers = found
    edge = level_edge(long.subset(inliers), circle, grey)
    if edge is None:
        return None
    axis, offset, uncertainty, cover = edge
    others = long.subset(~inliers)
    rival = fit_circle(data[~inliers], others.lengths, appearance)
    rival_share = 0.0
    if rival is not None:
        rival_edge = level_edge(others.subset(rival[1]), rival[0], grey, dips=np.zeros(0))
        if rival_edge is not None and np.arccos(min(1.0, rival_edge[0] @ axis)) > HORIZON_RIVAL:
            rival_share = (uncertainty / rival_edge[2]) ** 2
    return Horizon(
        axis, float(np.arcsin(offset)), cover, int(inliers.sum()), uncertainty, rival_share
    )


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


def horizon_grey(grey: np.ndarray, analysis_width: int) -> np.ndarray:
    """The grey copy a narrower panorama's horizon is sought on: bicubic up to analysis_width.
    The segment detector's thresholds and the edge search's samples are in pixels, and at 1k a
    faint far horizon spans too few of them to hold the edge fit (lines do not gain from it)."""
    size = (analysis_width, analysis_width // 2)
    return cv2.resize(grey, size, interpolation=cv2.INTER_CUBIC)


def appearance_thumbnail(rgb: np.ndarray) -> np.ndarray:
    """The small CIELAB copy whose stratification gives the appearance vertical."""
    small = cv2.resize(np.ascontiguousarray(rgb), THUMBNAIL, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(small, cv2.COLOR_RGB2LAB)


def confidence_of(method: str, uncertainty: float, rival_share: float) -> tuple[float, float]:
    """(confidence, calibrated standard deviation) of an estimate: the fitted standard deviation
    widened by the method's floor, the probability that a 2-D Gaussian error of that deviation
    is below TOLERANCE, times 1 - the rivals' share."""
    sigma = float(np.hypot(uncertainty, UNCERTAINTY_FLOOR[method]))
    precision = 1.0 - np.exp(-0.5 * (TOLERANCE / sigma) ** 2)
    return float(precision * max(0.0, 1.0 - rival_share)), sigma


def no_structure(
    reason: str,
    lines: int,
    vertical_lines: int = 0,
    confidence: float = 0.0,
    method: str = METHOD,
) -> Gravity:
    return Gravity(
        "no_structure", reason, None, None, None, confidence, None, lines, vertical_lines, method
    )


def upright(
    direction: np.ndarray, confidence: float, sigma: float, lines: int, count: int, method: str
) -> Gravity:
    """An "ok" estimate from an up direction of either sign."""
    up = direction if direction @ WORLD_UP >= 0 else -direction
    tilt = float(np.arccos(np.clip(up @ WORLD_UP, -1.0, 1.0)))
    return Gravity(
        "ok", None, upright_rotation(up), up, tilt, confidence, sigma, lines, count, method
    )


def line_vertical(segments: Segments, appearance: np.ndarray | None) -> LineVertical | str:
    """The vertical of the vanishing points (module docstring, steps 2-3), its rivals being every
    other vanishing point within AGREEMENT of the appearance vertical; or why there is none."""
    points = [p for p in vanishing_points(segments) if np.isfinite(p.uncertainty)]
    candidates = vertical_candidates(points, appearance)
    if not candidates:
        found = (
            f"none of {len(points)} vanishing points lies where the scene's appearance puts "
            "the vertical"
            if points
            else "no vanishing point"
        )
        return f"{found} ({len(segments)} segments)"
    vertical, rivals = candidates[0], candidates[1:]
    direction, uncertainty, count = refine_vertical(segments, vertical.direction)
    angles = tuple(float(np.arccos(min(1.0, abs(p.direction @ direction)))) for p in rivals)
    if rivals and angles[0] < LEANING:  # leaning families put the vertical somewhere between
        # them, the more likely away from the stronger one the closer their supports
        share = rivals[0].support / vertical.support
        uncertainty = float(np.hypot(uncertainty, share**2 * angles[0]))
    # every other family where the appearance allows the vertical could be it: together they
    # doubt it, though none might alone (an old room's walls, door and furniture, each leaning)
    rival_share = sum(p.support for p in rivals) / vertical.support
    return LineVertical(direction, uncertainty, count, rival_share, angles)


def doubts(vertical: LineVertical) -> str:
    """What makes the line vertical uncertain, in words: its standard deviation and its
    rivals."""
    said = f"standard deviation {np.degrees(vertical.uncertainty):.2f} degrees"
    if vertical.rival_angles:
        angles = ", ".join(f"{np.degrees(a):.1f}" for a in vertical.rival_angles)
        families = "family" if len(vertical.rival_angles) == 1 else "families"
        said += (
            f"; {len(vertical.rival_angles)} other vertical {families} {angles} degrees from it "
            f"with {vertical.rival_share:.2f} of its support"
        )
    return said


def from_lines(segments: Segments, vertical: LineVertical | str, settings: AlignConfig) -> Gravity:
    """The estimate from the line vertical (line_vertical), if it has enough segments and
    confidence."""
    if isinstance(vertical, str):
        return no_structure(vertical, len(segments))
    count = vertical.count
    confidence, sigma = confidence_of(METHOD, vertical.uncertainty, vertical.rival_share)
    if count < settings.min_lines:
        return no_structure(
            f"only {count} segments through the vertical (need {settings.min_lines})",
            len(segments),
            count,
            confidence,
        )
    if confidence < settings.min_confidence:
        return no_structure(
            f"vertical confidence {confidence:.2f} below {settings.min_confidence} "
            f"({doubts(vertical)})",
            len(segments),
            count,
            confidence,
        )
    return upright(vertical.direction, confidence, sigma, len(segments), count, METHOD)


def from_horizon(
    segments: Segments,
    grey: np.ndarray,
    appearance: np.ndarray | None,
    vertical: LineVertical | str,
    settings: AlignConfig,
) -> Gravity:
    """The up direction as the axis of the horizon circle (module docstring, step 4), unless the
    line vertical, too weak to stand alone but with HORIZON_LINE_MIN segments or more,
    disagrees with it by more than HORIZON_LINE_AGREEMENT: the circle is then something else
    (an arch, a curved railing), whose plane need not be level."""
    horizon = find_horizon(segments, grey, appearance)
    if horizon is None:
        return no_structure("no horizon circle", len(segments), method=HORIZON_METHOD)
    if not isinstance(vertical, str) and vertical.count >= HORIZON_LINE_MIN:
        apart = np.arccos(min(1.0, abs(vertical.direction @ horizon.axis)))
        if apart > HORIZON_LINE_AGREEMENT:
            return no_structure(
                f"the horizon circle is {np.degrees(apart):.1f} degrees from the vertical of "
                f"{vertical.count} segments",
                len(segments),
                horizon.segments,
                method=HORIZON_METHOD,
            )
    confidence, sigma = confidence_of(HORIZON_METHOD, horizon.uncertainty, horizon.rival_share)
    if confidence < settings.min_confidence:
        return no_structure(
            f"horizon confidence {confidence:.2f} below {settings.min_confidence}",
            len(segments),
            horizon.segments,
            confidence,
            HORIZON_METHOD,
        )
    return upright(horizon.axis, confidence, sigma, len(segments), horizon.segments, HORIZON_METHOD)


def estimate_gravity(rgb: np.ndarray, settings: AlignConfig = AlignConfig()) -> Gravity:
    """Gravity of one (H, W, 3) uint8 panorama: from its vertical lines (the segments fitted to
    their edges), else from its horizon (on horizon_grey when the panorama is narrower than
    analysis_width; the pixels place the circle the segments find), else "no_structure" with
    both reasons (the confidence is the better attempt's)."""
    grey = analysis_grey(rgb, settings.analysis_width)
    segments = detect_segments(grey)
    appearance = appearance_vertical(appearance_thumbnail(rgb))
    vertical = line_vertical(edge_fitted(grey, segments), appearance)
    lines = from_lines(segments, vertical, settings)
    if lines.status == "ok":
        return lines
    if grey.shape[1] < settings.analysis_width:
        grey = horizon_grey(grey, settings.analysis_width)
        segments = detect_segments(grey)
    horizon = from_horizon(segments, grey, appearance, vertical, settings)
    if horizon.status == "ok":
        return horizon
    best = max(lines, horizon, key=lambda g: g.confidence)
    return no_structure(
        f"{lines.reason}; {horizon.reason}",
        len(segments),
        best.vertical_lines,
        best.confidence,
        best.method,
    )

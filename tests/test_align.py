"""Gravity alignment: the geometry against the conventions, accuracy on tilted synthetic and real
panoramas, scenes without structure, and the stage (table, policy, resumability, upright copies)."""

import dataclasses
import json
import math
import re
from collections.abc import Callable

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from puffin4m.engine import tables
from puffin4m.engine.config import AlignConfig, PipelineConfig, RunConfig, load_config
from puffin4m.engine.layout import Layout
from puffin4m.engine.stage import Inputs
from puffin4m.geometry.camera import (
    WORLD_UP,
    Camera,
    camera_to_world,
    direction_to_equirect,
    equirect_directions,
    gravity_in_camera,
    rot_x,
    rot_z,
)
from puffin4m.imaging import alignment, synth
from puffin4m.imaging.panorama_io import read_panorama, write_image
from puffin4m.pipeline import run_stage
from puffin4m.stages import align as align_stage

DEG = math.pi / 180.0
CONFIG = PipelineConfig(pipeline=RunConfig(chunk_digits=1))
WRITE_ALIGNED = dataclasses.replace(
    CONFIG, align=dataclasses.replace(CONFIG.align, write_aligned=True)
)


def angle_deg(a, b) -> float:
    cosine = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(np.clip(cosine, -1.0, 1.0)))


def test_upright_rotation_is_the_smallest_rotation_taking_up_to_world_up():
    rng = np.random.default_rng(0)
    for up in rng.normal(size=(20, 3)) * [1, -1, 1] - [0, 1, 0]:
        up /= np.linalg.norm(up)
        rotation = alignment.upright_rotation(up)
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(rotation) == pytest.approx(1.0)
        np.testing.assert_allclose(rotation @ up, WORLD_UP, atol=1e-12)
        # smallest: its angle is the tilt, about the axis perpendicular to both ups
        assert math.degrees(math.acos((np.trace(rotation) - 1) / 2)) == pytest.approx(
            angle_deg(up, WORLD_UP)
        )
        axis = np.cross(up, WORLD_UP)
        np.testing.assert_allclose(rotation @ axis, axis, atol=1e-12)
    np.testing.assert_allclose(alignment.upright_rotation(WORLD_UP), np.eye(3))


def test_view_segments_lift_to_the_great_circles_of_their_rays():
    camera = Camera(0.3, -0.2, 2.0, 80 * DEG, 120, 90)
    rays = camera.world_rays()
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    np.testing.assert_allclose(
        alignment.pixel_directions(camera, np.array([[7.0, 11.0]]))[0], rays[11, 7], atol=1e-12
    )
    # a segment between two pixels lies on the great circle of the rays in between
    ends = alignment.pixel_directions(camera, np.array([[[10.0, 20.0], [100.0, 60.0]]]))
    segments = alignment.great_circles(ends)
    between = alignment.pixel_directions(camera, np.array([[55.0, 40.0]]))
    assert abs(segments.normals[0] @ between[0]) < 1e-12
    assert segments.lengths[0] == pytest.approx(math.acos(ends[0, 0] @ ends[0, 1]))
    assert alignment.misalignment(segments, between[0])[0] < 1e-9


EDGE_NORMAL = np.array([0.8, 0.1, 0.6]) / np.linalg.norm([0.8, 0.1, 0.6])


def step_edge(width: int, normal: np.ndarray) -> np.ndarray:
    """A grey panorama, 60 on one side of the great circle {p : normal . p = 0} and 170 on the
    other, with a ramp one pixel wide across it (an anti-aliased edge)."""
    height = width // 2
    across = np.arcsin(np.clip(equirect_directions(width, height) @ normal, -1.0, 1.0))
    ramp = np.clip(0.5 + across / (np.pi / height), 0.0, 1.0)
    return np.round(60.0 + 110.0 * ramp).astype(np.uint8)


def segment_off_its_edge(normal: np.ndarray, shift: float, turn: float, width: int):
    """A 6-degree segment on the great circle of `normal`, moved `shift` pixels across it and
    turned so that its ends move `turn` pixels more, one each way."""
    pixel = 2 * np.pi / width
    midpoint = np.cross(normal, [0.0, 1.0, 0.0])
    midpoint /= np.linalg.norm(midpoint)
    tangent, length = np.cross(normal, midpoint), 6.0 * DEG
    moved = normal - shift * pixel * midpoint - (turn * pixel / (length / 2)) * tangent
    moved /= np.linalg.norm(moved)
    middle = midpoint + shift * pixel * normal
    return alignment.Segments(
        moved[None], np.array([length]), (middle / np.linalg.norm(middle))[None]
    )


def off_edge_px(segments: alignment.Segments, normal: np.ndarray, width: int) -> float:
    """How far the first segment's great circle lies from the circle of `normal` at its ends,
    at most, in pixels of a panorama `width` wide."""
    n, midpoint, half = segments.normals[0], segments.midpoints[0], segments.lengths[0] / 2
    tangent = np.cross(n, midpoint)
    ends = np.cos(half) * midpoint + np.sin(half) * np.stack([tangent, -tangent])
    ends -= np.outer(ends @ n, n)  # onto the segment's own circle
    ends /= np.linalg.norm(ends, axis=-1, keepdims=True)
    return float(np.abs(np.arcsin(ends @ normal)).max() / (2 * np.pi / width))


def test_a_segment_off_its_edge_is_fitted_onto_it():
    """LSD's line can sit a fraction of a pixel off the intensity step it follows; the fit to the
    step's derivative puts its great circle on the edge to a few hundredths of a pixel."""
    width = 2048
    grey = step_edge(width, EDGE_NORMAL)
    for shift, turn in ((0.4, 0.0), (0.2, 0.0), (0.0, 0.4), (-0.3, 0.3)):
        segment = segment_off_its_edge(EDGE_NORMAL, shift, turn, width)
        fitted = alignment.edge_fitted(grey, segment)
        before, after = (off_edge_px(s, EDGE_NORMAL, width) for s in (segment, fitted))
        assert after < 0.05 and before > 0.15, (shift, turn, before, after)
        assert fitted.lengths[0] == segment.lengths[0]


def test_a_segment_without_an_edge_keeps_its_circle():
    grey = np.full((1024, 2048), 90, np.uint8)
    segment = segment_off_its_edge(EDGE_NORMAL, 0.3, 0.0, 2048)
    np.testing.assert_array_equal(alignment.edge_fitted(grey, segment).normals, segment.normals)


def tilted(scene, seed: int, roll_deg: float, pitch_deg: float, yaw_deg: float):
    """A synthetic panorama (1024 wide, sRGB) whose R_align is camera_to_world(roll, pitch, yaw),
    and the true up in its frame."""
    rotation = camera_to_world(roll_deg * DEG, pitch_deg * DEG, yaw_deg * DEG)
    return (
        synth.to_srgb8(scene(1024, seed, rotation)),
        gravity_in_camera(roll_deg * DEG, pitch_deg * DEG),
    )


# Random tilts up to 60 degrees, and two the panorama's own up cannot settle: pitch 55 (or roll
# 50) about a room axis puts a horizontal room direction nearer the panorama's up than the
# vertical, so choosing the vanishing point nearest the own up would be 90 degrees off.
CASES = [
    (synth.room, 11, 0.0, 55.0, 0.0),
    (synth.room, 12, -50.0, 0.0, 90.0),
    (synth.room, 13, 20.0, -25.0, 40.0),
    (synth.outdoor, 14, 35.0, 30.0, 10.0),
    (synth.outdoor, 15, -8.0, 12.0, 200.0),
    (synth.outdoor, 16, 0.0, -52.0, 300.0),
]


@pytest.mark.parametrize("scene, seed, roll, pitch, yaw", CASES)
def test_gravity_of_tilted_synthetic_scenes(scene, seed, roll, pitch, yaw):
    image, up = tilted(scene, seed, roll, pitch, yaw)
    gravity = alignment.estimate_gravity(image)
    # an outdoor scene's lines running away from the camera lie in vertical planes through it,
    # and some cross 7 degrees from up: a rival family an eighth as strong as the vertical's
    assert gravity.status == "ok" and gravity.confidence > (0.9 if scene is synth.room else 0.85)
    assert angle_deg(gravity.up, up) < (0.15 if scene is synth.room else 0.3)
    assert gravity.tilt == pytest.approx(math.acos(up @ WORLD_UP), abs=0.3 * DEG)
    np.testing.assert_allclose(gravity.rotation @ gravity.up, WORLD_UP, atol=1e-12)
    assert gravity.vertical_lines >= 20 and gravity.lines > gravity.vertical_lines


@pytest.mark.parametrize("name", ["noise", "gradient", "flat"])
def test_scenes_without_structure_say_so(name):
    rng = np.random.default_rng(0)
    images = {
        "noise": rng.integers(0, 256, (256, 512, 3), dtype=np.uint8),
        "gradient": np.repeat(np.linspace(0, 255, 256, dtype=np.uint8)[:, None], 512, 1),
        "flat": np.full((256, 512), 128, np.uint8),
    }
    image = np.ascontiguousarray(
        np.broadcast_to(images[name][..., None], (256, 512, 3))
        if images[name].ndim == 2
        else images[name]
    )
    gravity = alignment.estimate_gravity(image)
    assert gravity.status == "no_structure" and gravity.reason
    assert "vanishing point" in gravity.reason and "no horizon circle" in gravity.reason
    assert gravity.rotation is None and gravity.up is None and gravity.tilt is None
    assert gravity.confidence < AlignConfig().min_confidence


def sky_over_ground(
    width: int,
    up: np.ndarray,
    dip_deg: float | tuple | Callable = 0.0,
    seed: int = 0,
    waterline_deg: float | None = None,
):
    """A (width/2, width, 3) uint8 panorama: bright sky above the circle of latitude `dip_deg`
    about `up` (in the panorama's frame), darker ground or water below, mild noise. A tuple of
    dips gives each of as many equal sectors of azimuth about `up` its own; a function gives the
    dip at each azimuth (radians). With a waterline, a dark shore lies between the sky and
    water below that latitude."""
    directions = equirect_directions(width, width // 2)
    latitude = np.degrees(np.arcsin(np.clip(directions @ up, -1.0, 1.0)))
    first, second = alignment.circle_frame(up)
    azimuth = np.arctan2(directions @ second, directions @ first)
    if callable(dip_deg):
        edge = dip_deg(azimuth)
    else:
        dips = np.atleast_1d(dip_deg)
        sector = (azimuth + np.pi) / (2 * np.pi) * dips.size
        edge = dips[np.minimum(sector.astype(int), dips.size - 1)]
    ground = 90.0 - 0.2 * latitude
    if waterline_deg is not None:
        ground = np.where(latitude > waterline_deg, 50.0, ground)
    grey = np.where(latitude > edge, 190.0 + 0.4 * latitude, ground)
    grey += np.random.default_rng(seed).normal(0.0, 2.0, grey.shape)
    grey = np.clip(grey, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(np.repeat(grey[..., None], 3, axis=2))


def draw_family(image: np.ndarray, vanishing: np.ndarray, count: int, seed: int) -> None:
    """Draw `count` dark segments 8-20 degrees long whose great circles pass through
    `vanishing`, at random places away from it (in place)."""
    rng = np.random.default_rng(seed)
    height, width = image.shape[:2]
    drawn = 0
    while drawn < count:
        middle = rng.normal(size=3)
        middle /= np.linalg.norm(middle)
        if abs(middle @ vanishing) > 0.5:
            continue
        along = vanishing - (vanishing @ middle) * middle
        along /= np.linalg.norm(along)
        angle = np.radians(rng.uniform(8, 20)) * np.linspace(-0.5, 0.5, 200)[:, None]
        u, v = direction_to_equirect(middle * np.cos(angle) + along * np.sin(angle), width, height)
        if np.abs(np.diff(u)).max() > width / 2:  # crosses the seam
            continue
        points = np.round(np.stack([u, v], axis=-1) * 16).astype(np.int32)
        cv2.polylines(image, [points], False, (30, 30, 30), 3, cv2.LINE_AA, shift=4)
        drawn += 1


TILT = camera_to_world(12 * DEG, -20 * DEG, 0.7)  # a tilted panorama's R_align
TRUE_UP = TILT.T @ WORLD_UP  # world up in its frame


def test_one_vertical_family_aligns_to_its_vanishing_point():
    image = sky_over_ground(1024, TRUE_UP, -15.0)
    draw_family(image, TRUE_UP, 60, seed=1)
    gravity = alignment.estimate_gravity(image)
    assert gravity.status == "ok" and gravity.method == alignment.METHOD
    assert angle_deg(gravity.up, TRUE_UP) < 0.1


def test_two_leaning_vertical_families_are_no_structure():
    """Two equal families of near-vertical lines 3 degrees apart: either could be the vertical,
    so the estimate is not trusted (the same image with one family aligns, above)."""
    image = sky_over_ground(1024, TRUE_UP, -15.0)
    draw_family(image, TRUE_UP, 60, seed=1)
    draw_family(image, rot_x(3 * DEG) @ TRUE_UP, 60, seed=2)
    gravity = alignment.estimate_gravity(image)
    assert gravity.status == "no_structure" and gravity.up is None
    assert "vertical confidence" in gravity.reason
    assert gravity.confidence < AlignConfig().min_confidence
    # the reason says what doubts it: the other family, 3 degrees away
    rival = re.search(r"1 other vertical family ([0-9.]+) degrees from it", gravity.reason)
    assert rival, gravity.reason
    assert float(rival[1]) == pytest.approx(3.0, abs=0.2)


def segment_family(direction, count, seed):
    """`count` segments whose great circles pass through `direction`, 3-8 degrees long, with
    midpoints at least 30 degrees from it."""
    rng = np.random.default_rng(seed)
    middle = rng.normal(size=(8 * count, 3))
    middle /= np.linalg.norm(middle, axis=1, keepdims=True)
    middle = middle[np.abs(middle @ direction) < math.cos(30 * DEG)][:count]
    normals = np.cross(middle, direction)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return alignment.Segments(normals, rng.uniform(3, 8, count) * DEG, middle)


def test_rival_families_doubt_the_vertical_together():
    """A vertical family of 60 segments and two other families 15 and 20 degrees away, 25 each:
    neither alone takes half the confidence, together they do."""
    vertical = segment_family(WORLD_UP, 60, seed=1)
    first = segment_family(rot_x(15 * DEG) @ WORLD_UP, 25, seed=2)
    second = segment_family(rot_z(-20 * DEG) @ WORLD_UP, 25, seed=3)
    for rivals, status in (([first], "ok"), ([second], "ok"), ([first, second], "no_structure")):
        segments = alignment.Segments.concatenate([vertical, *rivals])
        found = alignment.line_vertical(segments, WORLD_UP)
        gravity = alignment.from_lines(segments, found, AlignConfig())
        assert gravity.status == status, (len(rivals), gravity.confidence)
        assert math.degrees(math.acos(min(1.0, abs(found.direction @ WORLD_UP)))) < 0.05


def leaning_objects(count: int, lean_deg: float, seed: int) -> alignment.Segments:
    """One segment on each of `count` objects whose axes lean from the vertical by a random
    rotation of `lean_deg` (standard deviation about each horizontal axis): posts, trunks."""
    leans = np.random.default_rng(seed).normal(0.0, lean_deg, (count, 2)) * DEG
    return alignment.Segments.concatenate(
        [
            segment_family(rot_x(a) @ rot_z(b) @ WORLD_UP, 1, seed=100 * seed + index)
            for index, (a, b) in enumerate(leans)
        ]
    )


def few_lines_estimates(lean_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Confidence and error (degrees) of the line vertical of 16 leaning objects, 40 draws,
    with only 3 segments required."""
    settings = AlignConfig(min_lines=3, min_confidence=0.0)
    confidence, error = [], []
    for seed in range(40):
        segments = leaning_objects(16, lean_deg, seed)
        found = alignment.line_vertical(segments, WORLD_UP)
        confidence.append(alignment.from_lines(segments, found, settings).confidence)
        error.append(math.degrees(math.acos(min(1.0, abs(found.direction @ WORLD_UP)))))
    return np.array(confidence), np.array(error)


def test_a_vertical_of_a_few_leaning_objects_is_as_confident_as_it_is_right():
    """16 objects leaning 1.5 degrees: the segments that happen to agree fit tightly, but the
    vertical is within 0.5 degrees in about a quarter of the draws, and the mean confidence says
    so."""
    confidence, error = few_lines_estimates(1.5)
    within = float(np.mean(error < 0.5))
    assert 0.15 < within < 0.35
    assert abs(confidence.mean() - within) < 0.1, (confidence.mean(), within)


def test_a_vertical_of_a_few_plumb_objects_stays_certain():
    confidence, error = few_lines_estimates(0.02)
    assert error.max() < 0.05
    assert confidence.min() > 0.99


def test_too_few_vertical_lines_are_no_structure():
    image = sky_over_ground(1024, TRUE_UP, -15.0)
    draw_family(image, TRUE_UP, 12, seed=1)
    gravity = alignment.estimate_gravity(image)
    assert gravity.status == "no_structure" and gravity.up is None
    assert f"segments through the vertical (need {AlignConfig().min_lines})" in gravity.reason


@pytest.mark.parametrize("dip", [0.0, -1.1])  # a sea horizon; a lake's far shore, a little below
def test_a_horizon_circle_aligns_a_scene_without_lines(dip):
    gravity = alignment.estimate_gravity(sky_over_ground(2048, TRUE_UP, dip, seed=3))
    assert gravity.status == "ok" and gravity.method == alignment.HORIZON_METHOD
    assert angle_deg(gravity.up, TRUE_UP) < 0.1
    assert gravity.confidence >= AlignConfig().min_confidence
    assert gravity.vertical_lines >= alignment.HORIZON_MIN_SEGMENTS


def test_a_lakes_level_waterline_wins_over_the_stronger_uneven_shore_top_above_it():
    """A dark far shore between the sky and a lake: its top rises and falls with the hills (a
    circle fitted to it leans 0.25 degrees), its waterline 1.2 degrees below the horizon is level
    and has the weaker edge. Water is level, so the up is the waterline's axis."""

    def shore_top(azimuth):
        hills = 0.08 * np.sin(5 * azimuth) + 0.05 * np.sin(11 * azimuth + 1.0)
        return -0.45 + 0.25 * np.cos(azimuth - 0.7) + hills

    image = sky_over_ground(2048, TRUE_UP, shore_top, seed=3, waterline_deg=-1.2)
    gravity = alignment.estimate_gravity(image)
    assert gravity.status == "ok" and gravity.method == alignment.HORIZON_METHOD
    assert angle_deg(gravity.up, TRUE_UP) < 0.05


def test_a_wavering_sea_horizon_wins_over_stretches_of_sharper_beach_on_a_leaning_circle():
    """A sea horizon 0.3 degrees below the equator whose edge wavers by 0.08 degrees (haze), and
    below it four 70-degree stretches of wet sand, 100 grey levels darker, whose sharp edge lies
    on a circle leaning 0.8 degrees. Over all its strong columns the sand's circle is the more
    certain fit; but its edge breaks between the stretches, and the sea's runs all round."""
    image = sky_over_ground(2048, TRUE_UP, lambda a: -0.3 + 0.08 * np.sin(9 * a), seed=3)
    directions = equirect_directions(2048, 1024)
    first, second = alignment.circle_frame(TRUE_UP)
    azimuth = np.degrees(np.arctan2(directions @ second, directions @ first)) % 90.0
    stretch = np.clip(np.minimum(azimuth, 70.0 - azimuth) / 10.0, 0.0, 1.0)  # soft ends: no lines
    leaning = np.degrees(np.arcsin(directions @ (rot_x(0.8 * DEG) @ TRUE_UP)))
    sand = 100.0 * stretch * (leaning < -1.0)
    image = np.clip(image - sand[..., None], 0, 255).astype(np.uint8)
    gravity = alignment.estimate_gravity(image)
    assert gravity.status == "ok" and gravity.method == alignment.HORIZON_METHOD
    assert angle_deg(gravity.up, TRUE_UP) < 0.05


def test_a_rival_arc_that_is_no_horizon_does_not_doubt_the_sea():
    """Texture along 40 degrees of a circle 6 degrees from a sea horizon's (rocks, a far island:
    eight segments of 5 degrees) holds half the sea's segment length, but spans too little
    azimuth to be a horizon itself, so it is no rival and the sea's confidence stands."""
    grey = alignment.analysis_grey(sky_over_ground(2048, TRUE_UP, 0.0, seed=3), 2048)
    sea = alignment.detect_segments(grey)
    axis = rot_x(6 * DEG) @ TRUE_UP
    first, second = alignment.circle_frame(axis)
    azimuth = np.radians(np.arange(0.0, 40.0, 5.0))[:, None]
    arc = alignment.Segments(
        np.repeat(axis[None], azimuth.size, axis=0),
        np.full(azimuth.size, 5 * DEG),
        np.cos(azimuth) * first + np.sin(azimuth) * second,
    )
    horizon = alignment.find_horizon(alignment.Segments.concatenate([sea, arc]), grey, TRUE_UP)
    assert horizon is not None and angle_deg(horizon.axis, TRUE_UP) < 0.05
    assert horizon.rival_share == 0.0


def test_a_leaning_shore_below_the_sea_doubts_it_by_its_certainty_not_its_length():
    """Below a sea horizon, a darker shore whose edge lies on a circle leaning 6 degrees, seen
    over half the azimuths: a rival that passes the horizon's tests, with most of its segments'
    length. Its edge runs half as far as the sea's, so its circle is the less certain, and the
    sea's horizon stands, at a lower confidence than alone."""
    sea = sky_over_ground(2048, TRUE_UP, 0.0, seed=3)
    directions = equirect_directions(2048, 1024)
    below_sea = directions @ TRUE_UP < 0
    below_shore = directions @ (rot_x(6 * DEG) @ TRUE_UP) < np.sin(-1 * DEG)
    image = np.clip(sea - 60.0 * (below_sea & below_shore)[..., None], 0, 255).astype(np.uint8)
    grey = alignment.analysis_grey(image, 2048)
    horizon = alignment.find_horizon(alignment.detect_segments(grey), grey, TRUE_UP)
    assert horizon is not None and 0.05 < horizon.rival_share < 0.5
    gravity = alignment.estimate_gravity(image)
    assert gravity.status == "ok" and gravity.method == alignment.HORIZON_METHOD
    assert angle_deg(gravity.up, TRUE_UP) < 0.05
    assert gravity.confidence < alignment.estimate_gravity(sea).confidence


def test_a_circle_20_degrees_from_the_vertical_of_12_lines_is_not_the_horizon():
    """An arch or a curved railing is a circle too: 12 vertical segments, too few to align by,
    are enough to refuse a circle whose axis is 20 degrees from theirs."""
    image = sky_over_ground(2048, rot_x(20 * DEG) @ TRUE_UP, 0.0, seed=3)
    draw_family(image, TRUE_UP, 12, seed=1)
    gravity = alignment.estimate_gravity(image, AlignConfig(min_confidence=0.0))
    assert gravity.status == "no_structure" and gravity.up is None
    apart = re.search(r"the horizon circle is ([0-9.]+) degrees from the vertical", gravity.reason)
    assert apart and float(apart.group(1)) == pytest.approx(20.0, abs=1.0)


def test_the_horizon_edge_brings_a_circle_half_a_degree_off_to_within_0_02_degrees():
    """Segments find the horizon roughly, its edge in the pixels places it: a circle whose axis
    is 0.5 degrees off the up of a lake's far shore (at -1.1 degrees) is refitted to it."""
    grey = alignment.analysis_grey(sky_over_ground(2048, TRUE_UP, -1.1, seed=3), 2048)
    off = rot_x(0.5 * DEG) @ TRUE_UP
    circle = alignment.Circle(off, float(np.sin(-1.1 * DEG)))
    axis, offset, uncertainty, _, inliers = alignment.refine_horizon(grey, circle)
    assert angle_deg(axis, TRUE_UP) < 0.02
    assert math.degrees(math.asin(offset)) == pytest.approx(-1.1, abs=0.02)
    assert inliers.mean() > 0.9 and uncertainty < 0.01 * DEG


def test_the_horizon_edge_fit_settles_on_one_circle_wherever_it_starts():
    """A horizon whose edge waves (0.15 degrees three times around, 0.1 degrees seven times) is
    fitted to one circle from starts 0.3 degrees off in different directions: the fit is repeated
    until it settles, so where it ends does not depend on where it began."""
    waves = lambda azimuth: 0.15 * np.sin(3 * azimuth) + 0.1 * np.sin(7 * azimuth + 1.0)
    grey = alignment.analysis_grey(sky_over_ground(2048, TRUE_UP, waves, seed=3), 2048)
    starts = (rot_x(0.3 * DEG), rot_x(-0.3 * DEG), rot_z(0.3 * DEG))
    ends = [alignment.refine_horizon(grey, alignment.Circle(r @ TRUE_UP, 0.0))[0] for r in starts]
    assert max(angle_deg(a, b) for a in ends for b in ends) < 0.005
    assert max(angle_deg(end, TRUE_UP) for end in ends) < 0.1


def test_min_confidence_selects_by_the_confidence():
    image = sky_over_ground(2048, TRUE_UP, 0.0, seed=3)
    gravity = alignment.estimate_gravity(image)
    stricter = alignment.estimate_gravity(image, AlignConfig(min_confidence=0.99))
    assert gravity.status == "ok" and gravity.confidence < 0.99
    assert stricter.status == "no_structure" and stricter.up is None
    assert stricter.confidence == pytest.approx(gravity.confidence)
    assert f"horizon confidence {gravity.confidence:.2f} below 0.99" in stricter.reason


def test_the_alignments_row_names_the_method_of_its_estimate():
    gravity = alignment.estimate_gravity(sky_over_ground(2048, TRUE_UP, 0.0, seed=3))
    row = align_stage.gravity_row("sea", "sea.jpg", gravity)
    assert row["status"] == "ok" and row["method"] == alignment.HORIZON_METHOD


def test_a_horizon_far_from_the_equator_is_not_taken():
    """A sky/ground edge 10 degrees below the equator is not a horizon (a ridge, a near shore)."""
    gravity = alignment.estimate_gravity(sky_over_ground(2048, TRUE_UP, -10.0, seed=3))
    assert gravity.status == "no_structure" and "no horizon circle" in gravity.reason


def test_an_edge_above_the_equator_is_not_a_horizon():
    """A sky/ground edge a degree above the equator is a ridge or a tree line, not the sea's or
    flat land's horizon, which dips below the horizontal."""
    gravity = alignment.estimate_gravity(sky_over_ground(2048, TRUE_UP, 1.0, seed=3))
    assert gravity.status == "no_structure" and "no horizon circle" in gravity.reason


def test_an_edge_a_little_above_the_equator_is_not_a_horizon():
    """0.4 degrees above the equator is more than a circle found from segments errs by: a tree
    line or a low ridge, which rise above the horizontal where the sea's horizon dips."""
    gravity = alignment.estimate_gravity(sky_over_ground(2048, TRUE_UP, 0.4, seed=3))
    assert gravity.status == "no_structure" and "no horizon circle" in gravity.reason


def test_a_horizon_broken_into_arcs_of_60_degrees_is_not_taken():
    """Three arcs of 60 degrees on one level, between arcs a degree lower (near shores): the
    edge of the circle is broken where the levels meet, short of HORIZON_MIN_RUN."""
    image = sky_over_ground(2048, TRUE_UP, (0.0, -1.0) * 3, seed=3)
    gravity = alignment.estimate_gravity(image, AlignConfig(min_confidence=0.0))
    assert gravity.status == "no_structure" and "no horizon circle" in gravity.reason


def test_upright_panorama_inverts_a_tilt():
    rotation = camera_to_world(0.3, -0.4, 1.0)
    upright = synth.room(512, 5)
    tilted_scene = synth.room(512, 5, rotation)
    # tilting the upright scene by R^T gives the tilted one (but for resampled sharp edges), and
    # R takes the tilted one back
    for made, expected in (
        (align_stage.upright_panorama(upright, rotation.T), tilted_scene),
        (align_stage.upright_panorama(tilted_scene, rotation), upright),
    ):
        difference = np.abs(made - expected)
        assert np.median(difference) < 0.002 and np.quantile(difference, 0.95) < 0.05


@pytest.fixture(scope="module")
def aligned_out(tmp_path_factory):
    """An aligned output folder: a tilted room, an upright outdoor scene, a featureless
    panorama and a file that is not a picture."""
    folder = tmp_path_factory.mktemp("panoramas")
    room, _ = tilted(synth.room, 21, 10.0, -20.0, 0.0)
    write_image(folder / "room.jpg", room)
    write_image(folder / "street.png", synth.to_srgb8(synth.outdoor(1024, 22)))
    write_image(folder / "fog.png", np.full((256, 512, 3), 200, np.uint8))
    (folder / "broken.jpg").write_bytes(b"not a picture")
    out = tmp_path_factory.mktemp("out")
    run_stage("ingest", out, CONFIG, inputs=Inputs(folder))
    summary = run_stage("align", out, CONFIG)
    return out, summary


def rows_by_file(out):
    rows = tables.read_table(Layout(out).alignments_table).to_pylist()
    return rows, {row["path"].rsplit("/", 1)[-1]: row for row in rows}


def test_alignment_table(aligned_out):
    out, summary = aligned_out
    assert summary["panoramas"] == {"failed": 1, "no_structure": 1, "ok": 2}
    rows, by_file = rows_by_file(out)
    assert [r["pano_id"] for r in rows] == sorted(r["pano_id"] for r in rows)
    room, street = by_file["room.jpg"], by_file["street.png"]
    assert angle_deg(room["up"], gravity_in_camera(10 * DEG, -20 * DEG)) < 0.15
    assert math.degrees(street["tilt"]) < 0.3
    np.testing.assert_allclose(
        np.reshape(room["rotation"], (3, 3)) @ room["up"], WORLD_UP, atol=1e-9
    )
    assert by_file["fog.png"]["rotation"] is None and by_file["fog.png"]["reason"]
    assert by_file["broken.jpg"]["status"] == "failed" and by_file["broken.jpg"]["reason"]
    assert {r["method"] for r in rows} == {alignment.METHOD}


def test_rotations_follow_the_policy(aligned_out):
    out, _ = aligned_out
    _, by_file = rows_by_file(out)
    keep, skip = Layout(out).rotations("keep"), Layout(out).rotations("skip")
    assert set(keep) == {r["pano_id"] for r in by_file.values()}
    assert set(skip) == {by_file[name]["pano_id"] for name in ("room.jpg", "street.png")}
    np.testing.assert_array_equal(keep[by_file["fog.png"]["pano_id"]], np.eye(3))
    room_id = by_file["room.jpg"]["pano_id"]
    np.testing.assert_allclose(skip[room_id], np.reshape(by_file["room.jpg"]["rotation"], (3, 3)))
    with pytest.raises(FileNotFoundError):
        Layout(out / "nothing").rotations("keep")


def test_a_second_run_does_nothing_and_a_lost_chunk_is_redone(aligned_out):
    out, _ = aligned_out
    before = tables.read_table(Layout(out).alignments_table)
    assert run_stage("align", out, CONFIG)["chunks_run"] == 0
    chunk = sorted(Layout(out).chunks_dir("align").iterdir())[0]
    (chunk / "manifest.json").unlink()  # as if the run had been killed while writing it
    assert run_stage("align", out, CONFIG)["chunks_run"] == 1
    assert tables.read_table(Layout(out).alignments_table).equals(before)


def test_a_new_estimator_version_redoes_the_alignments(aligned_out, monkeypatch):
    out, _ = aligned_out
    monkeypatch.setattr(alignment, "VERSION", alignment.VERSION + "-next")
    assert run_stage("align", out, CONFIG)["chunks_run"] > 0
    rows, _ = rows_by_file(out)
    assert {row["method_version"] for row in rows} == {alignment.VERSION}


def test_write_aligned_redoes_chunks_without_upright_copies(aligned_out):
    out, _ = aligned_out
    summary = run_stage("align", out, WRITE_ALIGNED)
    assert summary["aligned_files"] == 3  # "keep": the featureless one too, as captured
    _, by_file = rows_by_file(out)
    upright = read_panorama(
        Layout(out).stage_dir("align") / by_file["room.jpg"]["aligned_file"]
    ).rgb
    assert math.degrees(alignment.estimate_gravity(upright).tilt) < 0.2
    assert run_stage("align", out, WRITE_ALIGNED)["chunks_run"] == 0


def test_config_section():
    assert load_config().align == AlignConfig()
    with pytest.raises(ValueError):
        AlignConfig(policy="drop")


def test_align_command_prints_one_panorama(tmp_path):
    from puffin4m.cli import main

    image, up = tilted(synth.room, 31, -12.0, 18.0, 70.0)
    path = tmp_path / "room.jpg"
    write_image(path, image)
    result = CliRunner().invoke(main, ["align", "--pano", str(path)])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["status"] == "ok" and data["method"]["name"] == alignment.METHOD
    rotation = np.array(data["rotation"])
    assert rotation.shape == (3, 3)
    np.testing.assert_allclose(rotation @ up, WORLD_UP, atol=0.003)  # d_world = R @ d_pano
    assert data["tilt_deg"] == pytest.approx(angle_deg(up, WORLD_UP), abs=0.2)
    assert CliRunner().invoke(main, ["align"]).exit_code != 0


def test_horizonnet_demo_comes_out_upright(shared_panoramas):
    """HorizonNet's tilted demo, made upright, matches HorizonNet's own aligned output up to yaw:
    the brightness of every row (a band of latitude, whatever the yaw) agrees."""
    source = read_panorama(shared_panoramas / "horizonnet_demo_tilted_indoor.png").rgb
    reference = read_panorama(shared_panoramas / "horizonnet_demo_aligned_indoor.png").rgb
    gravity = alignment.estimate_gravity(source)
    assert gravity.status == "ok" and 29.0 < math.degrees(gravity.tilt) < 31.5
    rows = lambda image: image.astype(float).mean(axis=(1, 2))
    mismatch = lambda image: np.abs(rows(image) - rows(reference)).mean()
    assert mismatch(align_stage.upright_panorama(source, gravity.rotation)) < 1.0
    assert mismatch(source) > 5.0
    assert math.degrees(alignment.estimate_gravity(reference).tilt) < 0.5


@pytest.mark.parametrize(
    "name, tilt",
    [
        ("lgtnet_demo_bathroom_indoor.png", (30.0, -35.0, 0.0)),
        ("polyhaven_royal_esplanade_1k.hdr", (-40.0, 20.0, 0.0)),
    ],
)
def test_real_indoor_panoramas_tilted_by_known_rotations(shared_panoramas, name, tilt):
    rgb = read_panorama(shared_panoramas / name).rgb
    rotation = camera_to_world(*(np.array(tilt) * DEG))
    upright = alignment.estimate_gravity(rgb)
    tilted_gravity = alignment.estimate_gravity(align_stage.upright_panorama(rgb, rotation.T))
    assert tilted_gravity.status == "ok"
    assert angle_deg(tilted_gravity.up, rotation.T @ WORLD_UP) < 0.6  # "judged upright" by eye
    assert angle_deg(tilted_gravity.up, rotation.T @ upright.up) < 0.4


def test_a_lake_panorama_is_levelled_by_its_far_shore(shared_panoramas):
    """The lake's far waterline (about a degree below the horizon at every heading) is a circle
    of constant latitude: its axis is the up of the panorama, which was captured level."""
    lake = read_panorama(shared_panoramas / "aframe_lake_outdoor.jpg").rgb
    gravity = alignment.estimate_gravity(lake)
    assert gravity.status == "ok" and gravity.method == alignment.HORIZON_METHOD
    assert math.degrees(gravity.tilt) < 0.3


def test_the_beach_captured_at_1k_is_levelled_by_its_sea_horizon(shared_panoramas):
    """The sunrise beach, a 1k file whose sea horizon sits on its labelled horizon within 0.1
    degrees at six headings: its horizon is sought at the analysis width, where its faint edge
    holds the fit, and levels it to within 0.15 degrees."""
    beach = read_panorama(shared_panoramas / "polyhaven_blouberg_sunrise_2_1k.hdr").rgb
    gravity = alignment.estimate_gravity(beach)
    assert beach.shape[1] == 1024
    assert gravity.status == "ok" and gravity.method == alignment.HORIZON_METHOD
    assert math.degrees(gravity.tilt) < 0.15


@pytest.mark.parametrize("tilt", [(25.0, -30.0, 0.0), (-40.0, 25.0, 0.0)])
def test_a_tilted_lake_is_levelled_by_its_waterline(shared_panoramas, tilt):
    """The lake tilted by known rotations (38 and 46 degrees) is levelled by its far waterline as
    its untilted copy is: the same circle, found among the texture of its trees and water."""
    lake = read_panorama(shared_panoramas / "aframe_lake_outdoor.jpg").rgb
    rotation = camera_to_world(*(np.array(tilt) * DEG))
    upright = alignment.estimate_gravity(lake)
    tilted_gravity = alignment.estimate_gravity(align_stage.upright_panorama(lake, rotation.T))
    assert tilted_gravity.status == "ok" and tilted_gravity.method == alignment.HORIZON_METHOD
    assert angle_deg(tilted_gravity.up, rotation.T @ WORLD_UP) < 0.3
    assert angle_deg(tilted_gravity.up, rotation.T @ upright.up) < 0.1


@pytest.mark.parametrize("tilt", [(25.0, -30.0, 0.0), (-40.0, 25.0, 0.0)])
def test_a_tilted_quarry_is_levelled_by_its_flat_horizon_as_its_untilted_copy(
    shared_panoramas, tilt
):
    """The quarry (a 1k panorama whose flat land meets the sky) tilted 38 and 46 degrees: the
    same horizon circle, placed at the same level, within 0.03 degrees of the untilted copy's."""
    quarry = read_panorama(shared_panoramas / "polyhaven_quarry_01_1k.hdr").rgb
    rotation = camera_to_world(*(np.array(tilt) * DEG))
    upright = alignment.estimate_gravity(quarry)
    tilted_gravity = alignment.estimate_gravity(align_stage.upright_panorama(quarry, rotation.T))
    assert upright.method == tilted_gravity.method == alignment.HORIZON_METHOD
    assert math.degrees(upright.tilt) < 0.2
    assert angle_deg(tilted_gravity.up, rotation.T @ upright.up) < 0.03

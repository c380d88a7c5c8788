"""The command line as a user runs it: single views, maps, terms, schemas."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from puffin4m.cli import main
from puffin4m.engine import tables
from puffin4m.geometry.perspective_fields import camera_map
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import PanoramaLimits, read_panorama, write_image

ROOT = Path(__file__).resolve().parents[1]
ANY_IMAGE = PanoramaLimits(min_height=1, aspect_slack=10**6)  # read crops and previews too


@pytest.fixture
def runner():
    return CliRunner()


@pytest.fixture
def panorama(tmp_path):
    path = tmp_path / "room.jpg"
    write_image(path, synth.to_srgb8(synth.room(512, 3)))
    return path


def test_single_view_any_size_and_format(runner, panorama, tmp_path):
    for name, size in (("wide.png", "320x180"), ("tall.jpg", "100x200")):
        result = runner.invoke(
            main,
            [
                "render",
                "--pano",
                str(panorama),
                "--roll",
                "10",
                "--pitch",
                "-20",
                "--yaw",
                "90",
                "--vfov",
                "70",
                "--degrees",
                "--size",
                size,
                "--out",
                str(tmp_path / name),
            ],
        )
        assert result.exit_code == 0, result.output
        width, height = map(int, size.split("x"))
        crop = read_panorama(tmp_path / name, ANY_IMAGE).rgb
        assert crop.shape == (height, width, 3) and crop.std() > 5


def test_single_view_errors_are_clear(runner, tmp_path, panorama):
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not an image")
    result = runner.invoke(
        main,
        [
            "render",
            "--pano",
            str(bad),
            "--roll",
            "0",
            "--pitch",
            "0",
            "--vfov",
            "1",
            "--out",
            str(tmp_path / "x.png"),
        ],
    )
    assert result.exit_code != 0 and "bad.jpg" in result.output
    result = runner.invoke(
        main, ["render", "--pano", str(panorama), "--out", str(tmp_path / "x.png")]
    )
    assert result.exit_code != 0 and "--roll" in result.output


def test_perspective_field_map_and_preview(runner, tmp_path):
    result = runner.invoke(
        main,
        [
            "perspective-field",
            "--roll",
            "10",
            "--pitch",
            "20",
            "--vfov",
            "60",
            "--degrees",
            "--width",
            "64",
            "--height",
            "48",
            "--out",
            str(tmp_path / "map.npy"),
            "--png",
            str(tmp_path / "map.png"),
        ],
    )
    assert result.exit_code == 0, result.output
    stored = np.load(tmp_path / "map.npy")
    assert stored.dtype == np.float16 and stored.shape == (3, 48, 64)
    expected = camera_map(math.radians(10), math.radians(20), math.radians(60), 64, 48)
    np.testing.assert_array_equal(stored, expected)
    preview = read_panorama(tmp_path / "map.png", ANY_IMAGE)
    assert preview.rgb.shape == (48, 64, 3) and preview.rgb.std() > 10


def test_terms_command(runner):
    result = runner.invoke(
        main, ["terms", "--roll", "-30", "--pitch", "3", "--vfov", "95", "--degrees"]
    )
    assert json.loads(result.output) == {
        "roll": "large counterclockwise Dutch angle",
        "pitch": "near straight-on shot",
        "vfov": "ultra wide-angle",
    }
    result = runner.invoke(main, ["terms", "--roll", "nan", "--pitch", "0", "--vfov", "1"])
    assert result.exit_code != 0 and "NaN" in result.output


def test_committed_schema_documents_match_the_code():
    for name, text in tables.schema_documents().items():
        assert (ROOT / "schemas" / name).read_text() == text, f"run `make schemas` ({name})"

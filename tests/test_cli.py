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


def _commands_with_config(group=None, prefix=()):
    """Every command that takes --config, as its argument path."""
    group = group or main
    for name, command in sorted(group.commands.items()):
        if hasattr(command, "commands"):
            yield from _commands_with_config(command, (*prefix, name))
        elif any("--config" in param.opts for param in command.params if hasattr(param, "opts")):
            yield (*prefix, name)


CONFIG_COMMANDS = list(_commands_with_config())
DEST_COMMANDS = {("export",), ("bench", "build-und"), ("bench", "build-gen")}


def test_every_config_option_is_the_one_validating_option():
    assert len(CONFIG_COMMANDS) >= 10


@pytest.mark.parametrize("command", CONFIG_COMMANDS, ids=" ".join)
@pytest.mark.parametrize(
    "text, message",
    [("[render\nwidth = 1", "cannot read the config"), ("[render]\nwidth = -5\n", "render.width")],
    ids=["bad TOML", "bad value"],
)
def test_a_bad_config_is_one_error_line_in_every_command(runner, tmp_path, command, text, message):
    config = tmp_path / "bad.toml"
    config.write_text(text)
    (tmp_path / "out").mkdir()
    arguments = [*command, "--config", str(config), "--out", str(tmp_path / "out")]
    if command in DEST_COMMANDS:
        arguments += ["--dest", str(tmp_path / "dest")]
    result = runner.invoke(main, arguments)
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith("Error: ") and message in lines[0], lines
    assert result.exception is None or isinstance(result.exception, SystemExit)


def test_an_internal_error_keeps_its_traceback_and_a_user_error_does_not(
    runner, tmp_path, monkeypatch
):
    """A ValueError from inside the code is a bug, not a usage error; a missing input is the
    user's to fix and reads as one line."""
    from puffin4m.stages import STAGES

    (tmp_path / "out").mkdir()
    missing = runner.invoke(main, ["split", "--out", str(tmp_path / "out")])
    assert missing.exit_code == 2 and missing.output.startswith("Error: ")

    def broken(ctx):
        raise ValueError("an internal bug")

    monkeypatch.setattr(STAGES["split"], "run", broken)
    crashed = runner.invoke(main, ["split", "--out", str(tmp_path / "out")])
    assert crashed.exit_code == 1 and isinstance(crashed.exception, ValueError)
    assert "Error:" not in crashed.output


def test_the_output_folder_is_out_or_the_first_argument(runner, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    both = runner.invoke(main, ["status", str(out), "--out", str(tmp_path / "other")])
    assert both.exit_code == 2 and "two output folders" in both.output
    as_option = runner.invoke(main, ["status", "--out", str(out)])
    as_argument = runner.invoke(main, ["status", str(out)])
    assert as_option.exit_code == as_argument.exit_code == 0
    assert as_option.output == as_argument.output and "ingest" in as_option.output
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    named_file = runner.invoke(main, ["shards", "--out", str(a_file)])
    assert named_file.exit_code == 2 and "is a file, not a folder" in named_file.output

"""Scorers: GeoCalib's AUC, parameter/field/gravity errors on hand-made predictions with known
errors, answer parsing with failures counted, reports and plots."""

import csv
import json

import numpy as np
import pytest

from puffin4m.benchmarks import evaluate, metrics
from puffin4m.geometry.camera import focal_from_vfov, gravity_in_camera
from puffin4m.geometry.perspective_fields import camera_map, horizon_segment

DEG = np.pi / 180.0


def test_auc_matches_geocalib_clipped_and_unclipped():
    errors = [0.5, 2.0, 4.0, 8.0, 20.0]
    np.testing.assert_allclose(metrics.error_auc(errors), [0.20, 0.42, 0.59], atol=0.005)
    np.testing.assert_allclose(
        metrics.error_auc(errors, min_error=None), [0.15, 0.42, 0.59], atol=0.005
    )


def equal_errors_auc(error: float, count: int, threshold: float, min_error: float = 0.0):
    """GeoCalib's curve for `count` errors all equal to `error`: recall ramps from 0 at
    min_error to 1/count at the error, then steps to 1."""
    return (threshold - error + (error - min_error) / (2 * count)) / threshold


def test_auc_of_equal_errors_follows_the_recall_curve():
    errors = np.full(7, 2.0)
    np.testing.assert_allclose(metrics.error_auc(errors, [5.0]), [equal_errors_auc(2, 7, 5, 1)])
    np.testing.assert_allclose(
        metrics.error_auc(errors, [5.0], min_error=None), [equal_errors_auc(2, 7, 5)]
    )


def test_failed_predictions_count_as_misses_not_zeros():
    aucs = metrics.error_auc([0.5, np.nan])
    np.testing.assert_allclose(aucs, [0.5, 0.5, 0.5])
    summary = metrics.error_summary([1.0, 3.0, np.nan])
    assert summary["mean_deg"] == pytest.approx(2.0)
    assert summary["median_deg"] == pytest.approx(2.0)
    assert summary["auc"]["10"] < metrics.error_summary([1.0, 3.0])["auc"]["10"]


def test_gravity_error_is_the_angle_between_up_directions():
    assert metrics.gravity_errors_deg(0.0, 25 * DEG, 0.0, 20 * DEG) == pytest.approx(5.0)
    assert metrics.gravity_errors_deg(-7 * DEG, 0.0, 3 * DEG, 0.0) == pytest.approx(10.0)
    assert np.isnan(metrics.gravity_errors_deg(np.nan, 0.0, 0.0, 0.0))


def test_field_errors_of_a_pitch_offset():
    """A pure pitch error shifts the latitude at the image centre by that error."""
    truth = metrics.camera_fields(0.0, 10 * DEG, 60 * DEG, 64, 48)
    same = metrics.field_errors_deg(*truth, *truth)
    assert max(same.values()) == pytest.approx(0.0, abs=1e-6)
    shifted = metrics.camera_fields(0.0, 13 * DEG, 60 * DEG, 64, 48)
    latitude = metrics.latitude_errors_deg(shifted[1], truth[1])
    assert latitude[24, 32] == pytest.approx(3.0, abs=1e-9)
    rolled = metrics.camera_fields(4 * DEG, 10 * DEG, 60 * DEG, 64, 48)
    assert metrics.up_errors_deg(rolled[0], truth[0])[24, 32] == pytest.approx(4.0, abs=1e-6)


def test_parse_camera_text_formats():
    parse = evaluate.parse_camera_text
    assert parse("<think>tilted</think><answer>0.1745, -0.3491, 1.0472</answer>") == (
        0.1745,
        -0.3491,
        1.0472,
    )
    assert parse("<answer>1, 2, 3</answer> then <answer>0.1, 0.2, 0.3</answer>") == (0.1, 0.2, 0.3)
    sentence = "The camera parameters (roll, pitch, and field-of-view) are: -0.05, 0.3, 1.2."
    assert parse(sentence) == (-0.05, 0.3, 1.2)
    assert parse("The image is tilted a lot.") is None
    assert parse("<answer>0.1, 0.2</answer>") is None


GT = [
    ("a.jpg", 0.1, -0.2, 1.0),
    ("b.jpg", -0.3, 0.25, 0.6),
    ("c.jpg", 0.0, 0.0, 1.5),
    ("d.jpg", 0.2, 0.1, 0.8),
]


@pytest.fixture
def cameras_csv(tmp_path):
    path = tmp_path / "cameras.csv"
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["fname", "roll", "pitch", "vfov", "width", "height"])
        for row in GT:
            writer.writerow([*row, 64, 48])
    return path


def test_csv_predictions_with_known_errors(tmp_path, cameras_csv):
    """roll +2, pitch -3, vfov +4 degrees on every image."""
    pred = tmp_path / "pred.csv"
    with open(pred, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["fname", "roll", "pitch", "vfov"])
        for name, roll, pitch, vfov in GT:
            writer.writerow(
                [name.replace(".jpg", ".png"), roll + 2 * DEG, pitch - 3 * DEG, vfov + 4 * DEG]
            )
    scores = evaluate.score(evaluate.read_cameras_csv(cameras_csv), evaluate.read_predictions(pred))
    report = evaluate.summarize(scores, "Puffin-Und")
    assert report["scored"] == 4 and report["failed"] == 0
    for name, error in (("roll", 2.0), ("pitch", 3.0), ("vfov", 4.0)):
        row = report["parameters"][name]
        assert row["mean_deg"] == pytest.approx(error)
        assert row["median_deg"] == pytest.approx(error)
        assert row["auc"]["1"] == 0.0
        assert row["auc"]["10"] == pytest.approx(equal_errors_auc(error, 4, 10, 1))
    assert report["auc"]["clipped_below_deg"] == 1.0
    unclipped = evaluate.summarize(scores, "Puffin-Und", clipped=False)
    assert unclipped["auc"]["clipped_below_deg"] is None
    assert unclipped["parameters"]["roll"]["auc"]["5"] == pytest.approx(equal_errors_auc(2, 4, 5))


def test_jsonl_failures_are_counted_with_reasons(tmp_path, cameras_csv):
    lines = [
        json.dumps({"id": "a.jpg", "output_text": "<answer>0.1, -0.2, 1.0</answer>"}),
        json.dumps({"id": "b", "output_text": "I cannot tell the camera."}),
        json.dumps(
            {
                "fname": "c.jpg",
                "output_text": "The camera parameters (roll, pitch, and "
                "field-of-view) are: 0.0, 0.0, 1.5.",
            }
        ),
        json.dumps({"fname": "c.jpg", "output_text": "<answer>0.0, 0.0, 1.5</answer>"}),
        json.dumps({"output_text": "<answer>0.0, 0.0, 1.5</answer>"}),
        json.dumps({"id": "", "output_text": "<answer>0.0, 0.0, 1.5</answer>"}),
        "{not json",
        json.dumps({"id": "zzz.jpg", "output_text": "<answer>0, 0, 1</answer>"}),
    ]
    pred = tmp_path / "pred.jsonl"
    pred.write_text("\n".join(lines) + "\n")
    scores = evaluate.score(evaluate.read_cameras_csv(cameras_csv), evaluate.read_predictions(pred))
    report = evaluate.summarize(scores, "Puffin-Und")
    assert (report["scored"], report["failed"]) == (1, 3)
    reasons = {f["fname"]: f["reason"] for f in report["failures"]}
    assert reasons == {
        "b.jpg": "no camera answer in the model output",
        "c.jpg": "more than one prediction",
        "d.jpg": "no prediction",
    }
    assert report["parameters"]["roll"]["mean_deg"] == pytest.approx(0.0)
    assert report["parameters"]["roll"]["auc"]["10"] == pytest.approx(0.25)  # 1 of 4, not 4 of 4
    assert len(report["unmatched_predictions"]) == 4  # zzz, two lines without id, the bad JSON
    table = evaluate.markdown(report)
    assert "1 of 4 images scored, 3 failed" in table and "| roll | 0.00 | 0.00 |" in table
    assert "Mode: strict: every image of the benchmark counts" in table


def test_gen_scores_fields_from_cameras_and_from_maps(tmp_path, cameras_csv):
    truth = evaluate.read_cameras_csv(cameras_csv)
    maps = tmp_path / "maps"
    maps.mkdir()
    offsets = (1.0, 2.0, 0.0, 0.0)  # pitch error in degrees per image
    for (name, roll, pitch, vfov), offset in zip(GT, offsets):
        np.save(
            maps / name.replace(".jpg", ".npy"),
            camera_map(roll, pitch + offset * DEG, vfov, 64, 48, dtype=np.float32),
        )
    np.save(maps / "d.npy", camera_map(0.2, 0.1, 0.8, 32, 32, dtype=np.float32))  # wrong size
    scores = evaluate.score(truth, evaluate.read_predictions(maps), with_fields=True)
    report = evaluate.summarize(scores, "Puffin-Gen")
    assert report["failures"] == [
        {"fname": "d.jpg", "reason": "camera map is 32 x 32, the image 64 x 48"}
    ]
    np.testing.assert_allclose(scores.fields["gravity"][:3], offsets[:3], atol=1e-4)
    assert report["fields"]["gravity"]["mean_deg"] == pytest.approx(1.0, abs=1e-4)
    assert report["fields"]["gravity"]["median_deg"] == pytest.approx(1.0, abs=1e-4)
    assert report["parameters"]["pitch"]["mean_deg"] == pytest.approx(1.0, abs=1e-4)
    # a pure pitch error moves the latitude of the centre pixel by that much
    assert 0.5 < report["fields"]["latitude"]["mean_deg"] <= 1.0 + 1e-6
    assert report["fields"]["up"]["median_deg"] < report["fields"]["latitude"]["median_deg"]


def test_horizon_segment_lies_at_latitude_zero():
    roll, pitch, vfov, width, height = 10 * DEG, 20 * DEG, 60 * DEG, 512, 384
    segment = horizon_segment(roll, pitch, vfov, width, height)
    g, f = gravity_in_camera(roll, pitch), focal_from_vfov(vfov, height)
    for x, y in [segment[0], segment.mean(axis=0), segment[1]]:
        ray = np.array([(x - width / 2) / f, (y - height / 2) / f, 1.0])
        assert ray @ g == pytest.approx(0.0, abs=1e-12)
    on_border = np.isclose(segment, -0.5) | np.isclose(segment, [width - 0.5, height - 0.5])
    assert on_border.any(axis=1).all()
    assert segment[0, 1] > segment[1, 1]  # roll > 0: content turns counter-clockwise
    assert horizon_segment(0.0, 80 * DEG, 60 * DEG, 512, 512) is None
    assert horizon_segment(0.0, 90 * DEG, 60 * DEG, 512, 512) is None


def test_report_files_and_plots(tmp_path, cameras_csv):
    pred = tmp_path / "pred.jsonl"
    pred.write_text(json.dumps({"id": "a.jpg", "output_text": "<answer>0.1, -0.2, 1.0</answer>"}))
    images = tmp_path / "images"
    images.mkdir()
    from puffin4m.imaging.panorama_io import write_image

    write_image(images / "a.jpg", np.full((48, 64, 3), 128, np.uint8))
    write_image(images / "b.jpg", np.full((48, 64, 3), 90, np.uint8))
    scores = evaluate.score(evaluate.read_cameras_csv(cameras_csv), evaluate.read_predictions(pred))
    report = evaluate.summarize(scores, "Puffin-Und")
    written = evaluate.write_report(tmp_path / "report", report, scores, images, horizons=4)
    names = sorted(p.relative_to(tmp_path / "report").as_posix() for p in written)
    assert names == [
        "errors.png",
        "horizons/a.png",
        "horizons/b.png",
        "scatter.png",
        "scores.json",
        "scores.md",
    ]
    for path in written:
        if path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((tmp_path / "report" / "scores.json").read_text())["failed"] == 3

"""Scoring predictions on Puffin-Und and Puffin-Gen (`puffin4m eval und|gen`).

Ground truth is a benchmark's cameras.csv. Predictions are matched to it by file name without
extension, from any of:
- a CSV with the same columns (fname, roll, pitch, vfov in radians; width, height optional);
- JSONL of model outputs, one {"id" or "fname", "output_text" or "text"} object a line (or a
  JSON list of them, as Puffin's inference script writes), parsed from the last
  `<answer>r, p, f</answer>` or else the camera sentence of docs/conventions.md;
- a folder of predicted camera maps <name>.npy (3, h, w): cameras recovered with
  `camera_from_map`, and for Gen the predicted fields themselves scored pixel by pixel.
A prediction that is missing, unparseable, non-finite, duplicated or of the wrong size is a
failure: counted, listed with its reason, and an error above every AUC threshold, never a zero.
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import cv2
import numpy as np

from puffin4m.benchmarks import metrics, plots
from puffin4m.benchmarks.build import CAMERA_COLUMNS
from puffin4m.engine.atomic import write_bytes
from puffin4m.geometry.perspective_fields import camera_from_map, split_camera_map
from puffin4m.geometry.terms import PARAMETERS
from puffin4m.text import formats

ID_KEYS = ("id", "fname")
TEXT_KEYS = ("output_text", "text")
_NUMBER = r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
# an answer alone, with or without <think> before it (base and thinking understanding modes)
_ANSWER = re.compile(rf"<answer>\s*{_NUMBER}\s*,\s*{_NUMBER}\s*,\s*{_NUMBER}\s*</answer>")


@dataclass(frozen=True)
class TrueCamera:
    """One row of cameras.csv: the image and its camera (radians, pixels)."""

    fname: str
    roll: float
    pitch: float
    vfov: float
    width: int
    height: int


@dataclass(frozen=True)
class Prediction:
    """A predicted camera (radians), with the camera map it was recovered from, if any."""

    roll: float
    pitch: float
    vfov: float
    camera_map: np.ndarray | None = field(default=None, compare=False)


@dataclass
class Scores:
    """Per image of the ground truth, in name order: true and predicted (NaN: failed) angles in
    radians, why predictions failed, and (Gen) per-image field and gravity errors."""

    keys: list[str]
    fnames: list[str]
    truth: np.ndarray  # (n, 3) roll, pitch, vfov
    predicted: np.ndarray  # (n, 3)
    failures: dict[str, str]  # by key
    unmatched: list[str]
    fields: dict[str, np.ndarray] = field(default_factory=dict)

    def errors_deg(self) -> dict[str, np.ndarray]:
        return {
            name: metrics.absolute_errors_deg(self.predicted[:, i], self.truth[:, i])
            for i, name in enumerate(PARAMETERS)
        }


def sample_key(fname: str) -> str:
    """How ground truth and predictions are matched: the relative name without extension."""
    return str(PurePosixPath(fname.strip()).with_suffix(""))


def parse_camera_text(text: str) -> tuple[float, float, float] | None:
    """(roll, pitch, vfov) in radians from a model's last answer, else its camera sentence;
    None if it has neither."""
    answers = _ANSWER.findall(text)
    if answers:
        return tuple(float(v) for v in answers[-1])
    try:
        return tuple(formats.parse_camera_sentence(text))
    except ValueError:
        return None


def _csv_rows(path: str | Path, required) -> list[dict]:
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        missing = set(required) - set(reader.fieldnames or [])
        if missing:
            raise ValueError(f"{path}: missing columns {sorted(missing)}")
        return list(reader)


def read_cameras_csv(path: str | Path) -> dict[str, TrueCamera]:
    """A benchmark's cameras.csv, by sample key."""
    return {
        sample_key(row["fname"]): TrueCamera(
            row["fname"],
            float(row["roll"]),
            float(row["pitch"]),
            float(row["vfov"]),
            int(float(row["width"])),
            int(float(row["height"])),
        )
        for row in _csv_rows(path, CAMERA_COLUMNS)
    }


class Predictions:
    """Predictions by sample key (a Prediction, or why it failed) and the records that could
    not be tied to any image; a second prediction for a key makes it a failure."""

    def __init__(self) -> None:
        self.by_key: dict[str, Prediction | str] = {}
        self.unreadable: list[str] = []

    def add(self, key: str, prediction: Prediction | str) -> None:
        self.by_key[key] = "more than one prediction" if key in self.by_key else prediction


def _csv_predictions(path: Path, found: Predictions) -> None:
    for row in _csv_rows(path, ("fname", *PARAMETERS)):
        try:
            values = [float(row[name]) for name in PARAMETERS]
        except (TypeError, ValueError):
            values = [np.nan]
        found.add(
            sample_key(row["fname"]),
            Prediction(*values)
            if all(np.isfinite(values))
            else f"not three finite numbers: {[row[n] for n in PARAMETERS]}",
        )


def _text_records(path: Path) -> list:
    text = path.read_text()
    if text.lstrip().startswith("["):
        return json.loads(text)
    return [line for line in text.splitlines() if line.strip()]


def _text_predictions(path: Path, found: Predictions) -> None:
    for number, record in enumerate(_text_records(path), 1):
        where = f"{path.name} record {number}"
        if isinstance(record, str):
            try:
                record = json.loads(record)
            except json.JSONDecodeError as error:
                found.unreadable.append(f"{where}: not JSON ({error.msg})")
                continue
        name = next(
            (record.get(k) for k in ID_KEYS if isinstance(record, dict) and k in record), None
        )
        if not isinstance(name, str) or not name.strip():
            found.unreadable.append(f"{where}: no {' or '.join(ID_KEYS)}")
            continue
        answer = next((record[k] for k in TEXT_KEYS if isinstance(record.get(k), str)), None)
        camera = None if answer is None else parse_camera_text(answer)
        if camera is not None:
            found.add(sample_key(name), Prediction(*camera))
        else:
            found.add(
                sample_key(name),
                f"no {' or '.join(TEXT_KEYS)} text"
                if answer is None
                else "no camera answer in the model output",
            )


def _map_predictions(folder: Path, found: Predictions) -> None:
    for path in sorted(folder.rglob("*.npy")):
        cmap = np.load(path)
        key = sample_key(path.relative_to(folder).as_posix())
        if cmap.ndim != 3 or cmap.shape[0] != 3 or not np.isfinite(cmap).all():
            found.add(key, f"not a finite (3, h, w) camera map: shape {cmap.shape}")
            continue
        found.add(key, Prediction(*camera_from_map(cmap), camera_map=cmap))


def read_predictions(path: str | Path) -> Predictions:
    """The predictions in a CSV, JSONL/JSON or camera-map folder (see the module docstring)."""
    path, found = Path(path), Predictions()
    if path.is_dir():
        _map_predictions(path, found)
    elif path.suffix.lower() == ".csv":
        _csv_predictions(path, found)
    elif path.suffix.lower() in (".jsonl", ".json"):
        _text_predictions(path, found)
    else:
        raise ValueError(f"{path}: predictions must be a .csv, a .jsonl/.json or a folder of .npy")
    return found


def _field_errors(truth: TrueCamera, prediction: Prediction) -> dict | str:
    """Per-image up/latitude errors, from the predicted map when there is one."""
    up_true, latitude_true = metrics.camera_fields(
        truth.roll, truth.pitch, truth.vfov, truth.width, truth.height
    )
    if prediction.camera_map is None:
        up, latitude = metrics.camera_fields(
            prediction.roll, prediction.pitch, prediction.vfov, truth.width, truth.height
        )
    elif prediction.camera_map.shape[1:] != (truth.height, truth.width):
        return (
            f"camera map is {prediction.camera_map.shape[2]} x "
            f"{prediction.camera_map.shape[1]}, the image {truth.width} x {truth.height}"
        )
    else:
        up, latitude = split_camera_map(prediction.camera_map)
    return metrics.field_errors_deg(up, latitude, up_true, latitude_true)


FIELD_ERRORS = ("up_mean", "up_median", "latitude_mean", "latitude_median")
STRICT_MODE = (
    "strict: every image of the benchmark counts; a missing, unparseable or duplicated "
    "prediction is a failure, a miss at every AUC threshold"
)


def score(truth: dict[str, TrueCamera], found: Predictions, with_fields: bool = False) -> Scores:
    """Match predictions to the ground truth; Gen (with_fields) adds field and gravity errors."""
    keys = sorted(truth)
    true_angles = np.array(
        [[truth[k].roll, truth[k].pitch, truth[k].vfov] for k in keys], float
    ).reshape(len(keys), 3)
    predicted = np.full_like(true_angles, np.nan)
    fields = {name: np.full(len(keys), np.nan) for name in FIELD_ERRORS} if with_fields else {}
    failures = {}
    for i, key in enumerate(keys):
        prediction = found.by_key.get(key, "no prediction")
        if with_fields and isinstance(prediction, Prediction):
            image_errors = _field_errors(truth[key], prediction)
            if isinstance(image_errors, str):
                prediction = image_errors
            else:
                for name in FIELD_ERRORS:
                    fields[name][i] = image_errors[name]
        if isinstance(prediction, str):
            failures[key] = prediction
        else:
            predicted[i] = (prediction.roll, prediction.pitch, prediction.vfov)
    if with_fields:
        fields["gravity"] = metrics.gravity_errors_deg(
            predicted[:, 0], predicted[:, 1], true_angles[:, 0], true_angles[:, 1]
        )
    unmatched = sorted(set(found.by_key) - set(truth)) + found.unreadable
    return Scores(
        keys, [truth[k].fname for k in keys], true_angles, predicted, failures, unmatched, fields
    )


def _finite_mean(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else None


def _finite_median(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else None


def summarize(
    scores: Scores, benchmark: str, clipped: bool = True, thresholds=metrics.THRESHOLDS_DEG
) -> dict:
    """The report: parameter errors and AUCs, (Gen) field and gravity errors, failures."""
    min_error = metrics.GEOCALIB_MIN_ERROR_DEG if clipped else None
    report = {
        "benchmark": benchmark,
        "mode": STRICT_MODE,
        "images": len(scores.keys),
        "scored": len(scores.keys) - len(scores.failures),
        "failed": len(scores.failures),
        "auc": {
            "thresholds_deg": list(thresholds),
            "clipped_below_deg": min_error,
            "method": (
                "GeoCalib's: errors up to 1 deg count as 0"
                if clipped
                else "unclipped recall curve from 0"
            ),
        },
        "averages": "mean and median over scored images; AUC counts each failure as a miss",
        "parameters": {
            name: metrics.error_summary(errors, thresholds, min_error)
            for name, errors in scores.errors_deg().items()
        },
    }
    if scores.fields:
        report["fields"] = {
            "up": {
                "mean_deg": _finite_mean(scores.fields["up_mean"]),
                "median_deg": _finite_mean(scores.fields["up_median"]),
            },
            "latitude": {
                "mean_deg": _finite_mean(scores.fields["latitude_mean"]),
                "median_deg": _finite_mean(scores.fields["latitude_median"]),
            },
            "gravity": {
                "mean_deg": _finite_mean(scores.fields["gravity"]),
                "median_deg": _finite_median(scores.fields["gravity"]),
            },
            "aggregation": "up and latitude: per-image mean and median over pixels, each "
            "averaged over images; gravity: mean and median over images",
        }
    report["failures"] = [
        {"fname": fname, "reason": scores.failures[key]}
        for key, fname in zip(scores.keys, scores.fnames)
        if key in scores.failures
    ]
    report["unmatched_predictions"] = scores.unmatched
    return report


def _cell(value: float | None, digits: int) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def parameter_table(report: dict, error_digits: int) -> list[str]:
    """The AUC method and the per-parameter table (mean, median, AUC at each threshold) of a
    report, as Markdown lines."""
    thresholds = report["auc"]["thresholds_deg"]
    lines = [
        f"AUC: {report['auc']['method']}.",
        "",
        "| parameter | mean (deg) | median (deg) | "
        + " | ".join(f"AUC@{t:g}" for t in thresholds)
        + " |",
        "|---|---:|---:|" + "---:|" * len(thresholds),
    ]
    for name, row in report["parameters"].items():
        aucs = " | ".join(_cell(row["auc"][f"{t:g}"], 4) for t in thresholds)
        mean, median = (_cell(row[k], error_digits) for k in ("mean_deg", "median_deg"))
        lines.append(f"| {name} | {mean} | {median} | {aucs} |")
    return lines


def markdown(report: dict) -> str:
    """The report as Markdown tables."""
    lines = [
        f"## {report['benchmark']}: {report['scored']} of {report['images']} images scored, "
        f"{report['failed']} failed",
        "",
        f"Mode: {report['mode']}.",
        "",
        *parameter_table(report, 2),
    ]
    if "fields" in report:
        lines += ["", "| error | mean (deg) | median (deg) |", "|---|---:|---:|"]
        for name in ("up", "latitude", "gravity"):
            row = report["fields"][name]
            lines.append(
                f"| {name} | {_cell(row['mean_deg'], 2)} | {_cell(row['median_deg'], 2)} |"
            )
    return "\n".join(lines) + "\n"


def _image(folder: Path, key: str) -> np.ndarray | None:
    """The RGB image named key.<any extension> in folder, if there is a readable one."""
    for path in sorted(folder.glob(f"{key}.*")):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is not None:
            return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return None


def write_report(
    folder: str | Path, report: dict, scores: Scores, images: Path | None = None, horizons: int = 4
) -> list[Path]:
    """scores.json, scores.md, scatter.png (predicted vs true), errors.png (histograms) and,
    with an images folder, horizons/<name>.png for the first `horizons` images found there."""
    folder = Path(folder)
    errors = scores.errors_deg()
    truth = {name: np.degrees(scores.truth[:, i]) for i, name in enumerate(PARAMETERS)}
    predicted = {name: np.degrees(scores.predicted[:, i]) for i, name in enumerate(PARAMETERS)}
    files = {
        folder / "scores.json": (json.dumps(report, indent=2) + "\n").encode(),
        folder / "scores.md": markdown(report).encode(),
        folder / "scatter.png": plots.parameter_scatter(truth, predicted),
        folder / "errors.png": plots.error_histograms(errors),
    }
    drawn = 0
    for i, key in enumerate(scores.keys if images is not None else []):
        if drawn == horizons:
            break
        image = _image(images, key)
        if image is None:
            continue
        guess = None if key in scores.failures else tuple(scores.predicted[i])
        files[folder / "horizons" / f"{key}.png"] = plots.horizon_comparison(
            image, tuple(scores.truth[i]), guess, title=key
        )
        drawn += 1
    for path, data in files.items():
        write_bytes(path, data)
    return sorted(files)

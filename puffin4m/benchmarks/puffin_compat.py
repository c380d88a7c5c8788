"""Scores as Puffin's released understanding evaluation computes them (`eval und --compat puffin`).

Puffin's scorer (`scripts/siclib/eval/eval_understanding.py` of its release) differs from the
strict default of `puffin4m eval`, where every image of the benchmark counts and a failed
answer is a miss. Reproduced here, so that numbers can be set beside the paper's tables:

- an answer is the first three comma-separated decimal numbers anywhere in the model's text;
  an answer without them becomes the default camera (roll 0, pitch 0, vfov 0.9163 rad);
- answers are kept to 6 decimals (the script writes them to a CSV with 6 decimals);
- only images that have a prediction record are scored (an inner join on the file name
  `<id stem>.jpg`): an image without a record is left out, and a name predicted twice is
  scored twice;
- a portrait image (height > width) has its predicted vfov widened by the aspect ratio;
- errors are |predicted - true| / pi * 180 degrees; mean and median over the scored rows;
  AUCs as GeoCalib computes them (clipped below 1 degree), rounded to 4 decimals.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path, PurePosixPath

import numpy as np

from puffin4m.benchmarks import metrics
from puffin4m.benchmarks.evaluate import parameter_table

PARAMETERS = ("roll", "pitch", "vfov")
DEFAULT_CAMERA = (0.0, 0.0, 0.9163)  # what Puffin's scorer puts in for an unparseable answer
SUFFIX = "jpg"  # the file extension the scorer gives every record id (its --suffix default)
_DECIMAL = r"([+-]?\d+\.\d+)"
_ANSWER = re.compile(r"\s*,\s*".join([_DECIMAL] * 3))
MODE = (
    "puffin: Puffin's released scorer (unparseable answers become the default camera "
    "0, 0, 0.9163; images without a record are left out)"
)


def parse_answer(text: str) -> tuple[tuple[float, float, float], bool]:
    """(roll, pitch, vfov) of the first decimal triple in the text, or the default camera;
    and whether the default was used."""
    match = _ANSWER.search(text)
    if match is None:
        return DEFAULT_CAMERA, True
    return tuple(float(v) for v in match.groups()), False


def _six_decimals(value: float) -> float:
    return float(f"{value:.6f}")


def _records(path: Path) -> list:
    """The records of a JSON list (as Puffin's understanding script writes) or of JSONL."""
    text = path.read_text(encoding="utf-8")
    if text.lstrip().startswith("["):
        return json.loads(text)
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def read_answers(path: str | Path) -> tuple[list[tuple[str, tuple[float, float, float]]], int]:
    """([(fname, (roll, pitch, vfov))] in record order, answers replaced by the default camera)
    from model outputs ({"id", "output_text"} records; records without an id are skipped) or
    from a CSV of fname, roll, pitch, vfov (taken as they are)."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        rows = _csv_rows(path, ("fname", *PARAMETERS))
        return [(row["fname"], tuple(float(row[k]) for k in PARAMETERS)) for row in rows], 0
    answers, defaulted = [], 0
    for number, record in enumerate(_records(path), 1):
        if not isinstance(record, dict):
            raise ValueError(f"{path.name} record {number}: not a JSON object")
        if not record.get("id"):
            continue
        text = record.get("output_text", "")
        if not isinstance(text, str):
            raise ValueError(f"{path.name} record {number}: output_text is not a string")
        camera, default = parse_answer(text)
        defaulted += default
        fname = f"{PurePosixPath(str(record['id'])).stem}.{SUFFIX}"
        answers.append((fname, tuple(_six_decimals(v) for v in camera)))
    return answers, defaulted


def _csv_rows(path: Path, columns) -> list[dict]:
    """The rows of a CSV that has these columns (else ValueError naming the missing ones)."""
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        missing = sorted(set(columns) - set(reader.fieldnames or []))
        if missing:
            raise ValueError(f"{path}: missing columns {missing}")
        return list(reader)


def _truth_rows(path: str | Path) -> list[dict]:
    return [
        {
            "fname": row["fname"],
            **{k: float(row[k]) for k in PARAMETERS},
            "width": float(row["width"]),
            "height": float(row["height"]),
        }
        for row in _csv_rows(Path(path), ("fname", *PARAMETERS, "width", "height"))
    ]


def score(
    gt: str | Path, pred: str | Path, benchmark: str, thresholds=metrics.THRESHOLDS_DEG
) -> dict:
    """The report of `eval und --compat puffin`: Puffin's numbers and what went into them."""
    truth = _truth_rows(gt)
    answers, defaulted = read_answers(pred)
    by_name: dict[str, list[tuple[float, float, float]]] = {}
    for fname, camera in answers:
        by_name.setdefault(fname, []).append(camera)
    joined = [(row, camera) for row in truth for camera in by_name.get(row["fname"], [])]
    if not joined:
        raise ValueError(
            f"{pred}: no prediction names an image of {gt} "
            f"(Puffin's scorer names each record <id stem>.{SUFFIX})"
        )
    true = np.array([[row[k] for k in PARAMETERS] for row, _ in joined])
    predicted = np.array([camera for _, camera in joined])
    portrait = np.array([row["height"] > row["width"] for row, _ in joined])
    ratio = np.array([row["height"] / row["width"] for row, _ in joined])
    predicted[portrait, 2] = 2 * np.arctan(np.tan(predicted[portrait, 2] / 2) * ratio[portrait])
    errors = np.abs(predicted - true) / np.pi * 180.0
    parameters = {}
    for i, name in enumerate(PARAMETERS):
        aucs = metrics.error_auc(errors[:, i], thresholds, metrics.GEOCALIB_MIN_ERROR_DEG)
        parameters[name] = {
            "mean_deg": float(errors[:, i].mean()),
            "median_deg": float(np.median(errors[:, i])),
            "auc": {f"{t:g}": float(np.round(a, 4)) for t, a in zip(thresholds, aucs)},
        }
    truth_names = {row["fname"] for row in truth}
    return {
        "benchmark": benchmark,
        "mode": MODE,
        "images": len(truth),
        "records": len(answers),
        "scored": len(joined),
        "defaulted": defaulted,
        "left_out": sorted(truth_names - set(by_name)),
        "unmatched_predictions": sorted(set(by_name) - truth_names),
        "auc": {
            "thresholds_deg": list(thresholds),
            "clipped_below_deg": metrics.GEOCALIB_MIN_ERROR_DEG,
            "method": "GeoCalib's: errors up to 1 deg count as 0; rounded to 4 decimals",
        },
        "parameters": parameters,
    }


def markdown(report: dict) -> str:
    """The report as Markdown: the mode first, then what was left out, then the table."""
    lines = [
        f"## {report['benchmark']}: {report['scored']} rows scored of {report['images']} images",
        "",
        f"Mode: {report['mode']}.",
        "",
        f"{report['records']} prediction records; {report['defaulted']} answers replaced "
        f"by the default camera; {len(report['left_out'])} images without a record left "
        f"out; {len(report['unmatched_predictions'])} records naming no image.",
        "",
        *parameter_table(report, 4),
    ]
    return "\n".join(lines) + "\n"

"""Camera errors and their AUCs, as GeoCalib (and Puffin's evaluation, which calls it) computes
them, so scores are comparable with published tables.

- Parameter errors: |predicted - true| of roll, pitch and vfov, in degrees.
- AUC at threshold t: the area under the recall-vs-error curve from 0 to t, divided by t.
  GeoCalib clips it below 1 degree: errors up to `min_error` count as 0 and the curve is flat
  until `min_error` (errors 0.5, 2, 4, 8, 20 give 0.20, 0.42, 0.59 at 1, 5, 10 degrees; without
  the clip 0.15, 0.42, 0.59). A failed prediction (NaN) is an error above every threshold.
- Perspective Field errors per pixel: the angle between up vectors and the absolute latitude
  difference; per image their mean and median, then the mean of each over images.
- Gravity error: the angle between the up directions in camera coordinates.
"""

from __future__ import annotations

import numpy as np

from puffin4m.geometry.camera import gravity_in_camera
from puffin4m.geometry.perspective_fields import latitude_field, up_field

THRESHOLDS_DEG = (1.0, 5.0, 10.0)
GEOCALIB_MIN_ERROR_DEG = 1.0


def absolute_errors_deg(predicted, truth) -> np.ndarray:
    """|predicted - truth| in degrees for angles in radians (NaN where a prediction failed)."""
    return np.degrees(np.abs(np.asarray(predicted, float) - np.asarray(truth, float)))


def _trapezoid(y: np.ndarray, x: np.ndarray) -> float:
    return float(np.sum((y[1:] + y[:-1]) * np.diff(x)) / 2.0)


def error_auc(
    errors_deg, thresholds=THRESHOLDS_DEG, min_error: float | None = GEOCALIB_MIN_ERROR_DEG
) -> np.ndarray:
    """AUC of the recall curve up to each threshold (degrees); NaN errors never count as
    recalled. min_error=None gives the unclipped AUC."""
    errors = np.sort(np.nan_to_num(np.asarray(errors_deg, float), nan=np.inf))
    count = len(errors)
    if count == 0:
        return np.full(len(thresholds), np.nan)
    recall = np.arange(1, count + 1) / count
    if min_error is None:
        x, y = np.r_[0.0, errors], np.r_[0.0, recall]
    else:
        below = np.searchsorted(errors, min_error, side="right")
        x = np.r_[0.0, min_error, errors[below:]]
        y = np.r_[below / count, below / count, recall[below:]]
    aucs = []
    for t in thresholds:
        inside = np.searchsorted(x, t, side="right")
        aucs.append(_trapezoid(np.r_[y[:inside], y[inside - 1]], np.r_[x[:inside], t]) / t)
    return np.array(aucs)


def error_summary(
    errors_deg, thresholds=THRESHOLDS_DEG, min_error: float | None = GEOCALIB_MIN_ERROR_DEG
) -> dict:
    """Mean and median over the finite errors, AUCs over all of them (failures included)."""
    errors = np.asarray(errors_deg, float)
    scored = errors[np.isfinite(errors)]
    aucs = error_auc(errors, thresholds, min_error)
    return {
        "mean_deg": float(np.mean(scored)) if scored.size else None,
        "median_deg": float(np.median(scored)) if scored.size else None,
        "auc": {f"{t:g}": float(a) for t, a in zip(thresholds, aucs)},
    }


def up_errors_deg(up_predicted: np.ndarray, up_truth: np.ndarray) -> np.ndarray:
    """Per-pixel angle (degrees) between two up fields (..., 2), any lengths."""
    dot = np.sum(up_predicted * up_truth, axis=-1)
    norms = np.linalg.norm(up_predicted, axis=-1) * np.linalg.norm(up_truth, axis=-1)
    return np.degrees(np.arccos(np.clip(dot / norms, -1.0, 1.0)))


def latitude_errors_deg(latitude_predicted: np.ndarray, latitude_truth: np.ndarray) -> np.ndarray:
    return np.degrees(np.abs(latitude_predicted - latitude_truth))


def gravity_errors_deg(roll_predicted, pitch_predicted, roll_truth, pitch_truth) -> np.ndarray:
    """Angle (degrees) between the predicted and true up directions in camera coordinates."""
    cosine = np.sum(
        gravity_in_camera(roll_predicted, pitch_predicted)
        * gravity_in_camera(roll_truth, pitch_truth),
        axis=-1,
    )
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def camera_fields(roll: float, pitch: float, vfov: float, width: int, height: int):
    """(up (h, w, 2), latitude (h, w)) of a pinhole camera."""
    return (
        up_field(roll, pitch, vfov, width, height),
        latitude_field(roll, pitch, vfov, width, height),
    )


def field_errors_deg(up_predicted, latitude_predicted, up_truth, latitude_truth) -> dict:
    """Mean and median over the pixels of one image of its up and latitude errors."""
    up = up_errors_deg(up_predicted, up_truth)
    latitude = latitude_errors_deg(latitude_predicted, latitude_truth)
    return {
        "up_mean": float(up.mean()),
        "up_median": float(np.median(up)),
        "latitude_mean": float(latitude.mean()),
        "latitude_median": float(np.median(latitude)),
    }

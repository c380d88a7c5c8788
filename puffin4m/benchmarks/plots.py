"""Evaluation plots as PNG bytes (matplotlib, no global pyplot state): predicted against true
parameters with the y = x line, error histograms, and horizon lines drawn from cameras.

Horizons come from `perspective_fields.horizon_segment`.
"""

from __future__ import annotations

import io
from typing import TYPE_CHECKING

import numpy as np

from puffin4m.engine.extras import require
from puffin4m.geometry.perspective_fields import horizon_segment
from puffin4m.geometry.terms import PARAMETERS

if TYPE_CHECKING:
    import matplotlib.figure


def Figure(*args, **kwargs) -> matplotlib.figure.Figure:
    """A matplotlib Figure, no pyplot state: matplotlib is imported when a plot is drawn."""
    return require("matplotlib.figure", "plotting").Figure(*args, **kwargs)


def _png(figure: matplotlib.figure.Figure) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100, bbox_inches="tight")
    return buffer.getvalue()


def parameter_scatter(
    truth_deg: dict[str, np.ndarray], predicted_deg: dict[str, np.ndarray]
) -> bytes:
    """Predicted against true roll, pitch and vfov (degrees), one panel each, with y = x."""
    figure = Figure(figsize=(12, 4), layout="constrained")
    for index, name in enumerate(PARAMETERS):
        axes = figure.add_subplot(1, 3, index + 1)
        truth, predicted = truth_deg[name], predicted_deg[name]
        ok = np.isfinite(predicted)
        axes.scatter(truth[ok], predicted[ok], s=6, alpha=0.6)
        values = np.r_[truth, predicted[ok]]
        span = [float(values.min()), float(values.max())] if values.size else [0.0, 1.0]
        axes.plot(span, span, "r--", linewidth=1, label="y = x")
        axes.set_xlabel(f"true {name} (deg)")
        axes.set_ylabel(f"predicted {name} (deg)")
        axes.set_title(f"{name}: {int(ok.sum())} of {ok.size} predicted")
        axes.legend(loc="upper left")
    return _png(figure)


def error_histograms(errors_deg: dict[str, np.ndarray], bins: int = 40) -> bytes:
    """Histogram of the absolute error (degrees) of each parameter; failures left out."""
    figure = Figure(figsize=(12, 3.5), layout="constrained")
    for index, (name, errors) in enumerate(errors_deg.items()):
        axes = figure.add_subplot(1, len(errors_deg), index + 1)
        finite = errors[np.isfinite(errors)]
        axes.hist(finite, bins=bins)
        axes.set_xlabel(f"{name} error (deg)")
        axes.set_ylabel("images")
        axes.set_title(
            f"{name}: median {np.median(finite):.2f} deg"
            if finite.size
            else f"{name}: no predictions"
        )
    return _png(figure)


def horizon_comparison(
    image: np.ndarray,
    truth: tuple[float, float, float],
    predicted: tuple[float, float, float] | None,
    title: str = "",
) -> bytes:
    """The image twice, side by side: with the true horizon and with the predicted one
    (cameras as (roll, pitch, vfov) in radians)."""
    height, width = image.shape[:2]
    figure = Figure(figsize=(8, 4.4), layout="constrained")
    figure.suptitle(title)
    panels = (("ground truth", truth, "lime"), ("prediction", predicted, "red"))
    for index, (label, camera, colour) in enumerate(panels):
        axes = figure.add_subplot(1, 2, index + 1)
        axes.imshow(image)
        segment = None if camera is None else horizon_segment(*camera, width, height)
        if segment is not None:
            axes.plot(segment[:, 0], segment[:, 1], color=colour, linewidth=2)
        degrees = (
            "failed"
            if camera is None
            else "roll {:.1f}, pitch {:.1f}, vfov {:.1f} deg".format(*np.degrees(camera))
        )
        outside = camera is not None and segment is None
        axes.set_title(f"{label}{' (horizon outside)' if outside else ''}\n{degrees}", fontsize=10)
        axes.set_xlim(-0.5, width - 0.5)
        axes.set_ylim(height - 0.5, -0.5)
        axes.set_axis_off()
    return _png(figure)

"""HorizonNet's gravity alignment, the baseline of the align bench's rooms.

HorizonNet's `misc/pano_lsd_align.py` (sunset1995/HorizonNet, after LayoutNet) finds the vertical
most room-layout work aligns its panoramas by. The bench runs it on the same tilted room copies
as ours and scores it the same way: its estimate on a tilted copy against its own estimate on the
untilted copy, rotated.

Their code is not shipped here: the baseline runs when HORIZONNET_DIR names a HorizonNet checkout
and the `pylsd` it imports is installed (`pip install pylsd-nova`), and is skipped otherwise.
Each image goes in as their script's main block gives it, resized to 1024x512 by PIL, through
panoEdgeDetection(qError=0.7, refineIter=3), whose first vanishing point is the vertical.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import math
import os
import time
from pathlib import Path
from types import ModuleType

import numpy as np
from PIL import Image

from puffin4m.stages.align import upright_panorama

ENVIRONMENT = "HORIZONNET_DIR"
SCRIPT = Path("misc") / "pano_lsd_align.py"
INPUT_SIZE = (1024, 512)  # what their script resizes every panorama to


def load_aligner() -> ModuleType | str:
    """HorizonNet's pano_lsd_align module from the checkout HORIZONNET_DIR names, or why not."""
    directory = os.environ.get(ENVIRONMENT)
    if not directory:
        return f"set {ENVIRONMENT} to a HorizonNet checkout (and pip install pylsd-nova) to run it"
    script = Path(directory) / SCRIPT
    if not script.is_file():
        return f"{script} is absent"
    spec = importlib.util.spec_from_file_location("pano_lsd_align", script)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except ImportError as error:
        return f"{script} cannot be imported: {error}"
    return module


def their_up(aligner: ModuleType, rgb: np.ndarray) -> np.ndarray:
    """HorizonNet's up direction for an RGB panorama, in our panorama frame. Theirs is
    (cos v sin u, cos v cos u, sin v) for longitude u and latitude v, ours (cos v sin u, -sin v,
    cos v cos u) (docs/conventions.md): ours = (x, -z, y) of theirs."""
    image = np.array(Image.fromarray(rgb).resize(INPUT_SIZE))
    # where its search finds no orthogonal triple it prints so to stderr and keeps its first
    # estimate; the errors say how that went
    with contextlib.redirect_stderr(io.StringIO()):
        vertical = aligner.panoEdgeDetection(image, qError=0.7, refineIter=3)[1][0]
    up = np.array([vertical[0], -vertical[2], vertical[1]])
    up /= np.linalg.norm(up)
    return up if up[1] < 0 else -up


def their_equivariance(
    aligner: ModuleType, base: np.ndarray, rotations: list[np.ndarray]
) -> tuple[list[float], list[float]]:
    """HorizonNet's equivariance error (degrees) on each copy of the upright `base` tilted to
    R_align = rotation, and its CPU seconds per copy."""
    untilted = their_up(aligner, base)
    errors, seconds = [], []
    for rotation in rotations:
        image = upright_panorama(base, rotation.T)
        start = time.process_time()
        up = their_up(aligner, image)
        seconds.append(time.process_time() - start)
        cosine = float(np.clip(up @ (rotation.T @ untilted), -1.0, 1.0))
        errors.append(math.degrees(math.acos(cosine)))
    return errors, seconds

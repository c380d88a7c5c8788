"""Export to the folder layout that Puffin's released training code reads.

DEST/summary.json lists {"image", "annotation", "camera"} per view; images in local_folder/,
captions in cap_folder/<view>.json as {"caption": caption + camera sentence} (the camera sentence
alone when no model captioned the view), thinking text in cap_folder_cot/<view>.json when the
reasoning pass ran, and camera maps in cam_folder/<view>.pt: Perspective Fields as float32
(3, h, w) torch tensors in radians, unscaled (Puffin's loaders divide by pi/2 themselves), which
is what their `torch.load` reads. Writing them needs torch, the `puffin` extra
(`pip install 'puffin4m[puffin]'`); without it nothing is written.
"""

from __future__ import annotations

import io
import json
import os
import shutil
from pathlib import Path
from types import ModuleType

import numpy as np

from puffin4m.engine.atomic import write_bytes
from puffin4m.engine.config import ShardsConfig
from puffin4m.engine.executor import Executor
from puffin4m.engine.extras import require
from puffin4m.geometry.camera import row_lens
from puffin4m.geometry.perspective_fields import perspective_field
from puffin4m.outputs import samples
from puffin4m.outputs.dataset import Dataset
from puffin4m.text import formats

LAYOUT_FOLDERS = ("local_folder", "cap_folder", "cap_folder_cot", "cam_folder")


def require_torch(what: str) -> ModuleType:
    """torch, for the .pt files Puffin's code reads: called before anything is written, so a
    missing [puffin] extra stops `what` with one line naming it."""
    return require("torch", f"{what} (Puffin's .pt camera maps)")


def tensor_file(field: np.ndarray) -> bytes:
    """A camera map as the bytes of a torch .pt file: a float32 tensor of the same shape."""
    torch = require_torch("a .pt camera map")
    buffer = io.BytesIO()
    torch.save(torch.from_numpy(np.ascontiguousarray(field, np.float32)), buffer)
    return buffer.getvalue()


def _place(source: Path, target: Path) -> None:
    """Hard-link when possible (same file system), else copy."""
    target.unlink(missing_ok=True)
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def caption_texts(row: dict, captions: dict | None) -> tuple[str, str | None]:
    """(caption with camera sentence, thinking text or None) of one view."""
    caption = samples.caption_block(captions)
    sentence = formats.camera_text(row["roll"], row["pitch"], row["vfov"], **row_lens(row))
    described = caption["distill"] or caption["caption"]
    thinking = (
        formats.thinking_answer(caption["reasoning"], row["roll"], row["pitch"], row["vfov"])
        if caption["reasoning"]
        else None
    )
    return (f"{described.strip()} {sentence}" if described else sentence), thinking


def export_puffin(dataset: Dataset, dest: Path) -> dict:
    """Write the Puffin layout of every training single view of the dataset into DEST."""
    require_torch("export --layout puffin")
    for name in LAYOUT_FOLDERS:
        (dest / name).mkdir(parents=True, exist_ok=True)
    records, thinking_count = [], 0
    rows = dataset.rows["single"]
    captions = dataset.layout.captions([row["view_id"] for row in rows])
    for row in rows:
        view = row["view_id"]
        _place(dataset.image(row, "file"), dest / "local_folder" / f"{view}.jpg")
        caption, thinking = caption_texts(row, captions.get(view))
        write_bytes(dest / "cap_folder" / f"{view}.json", json.dumps({"caption": caption}).encode())
        if thinking:
            thinking_count += 1
            write_bytes(
                dest / "cap_folder_cot" / f"{view}.json", json.dumps({"caption": thinking}).encode()
            )
        field = perspective_field(
            row["roll"], row["pitch"], row["vfov"], row["width"], row["height"], **row_lens(row)
        )
        write_bytes(dest / "cam_folder" / f"{view}.pt", tensor_file(field))
        records.append(
            {"image": f"{view}.jpg", "annotation": f"{view}.json", "camera": f"{view}.pt"}
        )
    write_bytes(dest / "summary.json", json.dumps(records, indent=1).encode())
    return {
        "views": len(records),
        "thinking": thinking_count,
        "camera_maps": "float32 .pt, radians, unscaled",
    }


class PuffinWriter:
    """The folders Puffin's released training loaders read."""

    name = "puffin"

    def write(
        self, dataset: Dataset, dest: Path, settings: ShardsConfig, executor: Executor
    ) -> dict:
        return export_puffin(dataset, dest)

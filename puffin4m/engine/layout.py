"""The output folder: where every stage's results live under OUT, and how they are read back.

`Layout` is the only code that knows the folder layout; stages, benchmarks, previews, the
report and the writers ask it for paths and for the published results of earlier stages:

  OUT/ingest/panoramas.parquet          one row per distinct panorama file (engine.tables.PANORAMAS)
  OUT/split/split.parquet               train or held-out per panorama
  OUT/align/chunks/<chunk>/             per-chunk alignments (and upright copies on request)
  OUT/align/alignments.parquet          every chunk merged
  OUT/render/chunks/<chunk>/            crops and per-chunk tables
  OUT/render/{labels,cross_view,photography,status}.parquet   every chunk merged
  OUT/perspective_field/chunks/<chunk>/ stored camera maps (only when asked)
  OUT/caption/{captions.parquet,cache.jsonl}
  OUT/aesthetic/{scores.parquet,labels.parquet,cache.jsonl}
  OUT/shards/                           the WebDataset shards, indexes, stats and dataset card
  OUT/report/                           previews and the HTML report
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from puffin4m.engine import storage, tables
from puffin4m.engine.errors import BadArguments, MissingInput

GUIDANCE_COLUMNS = (
    "group_id",
    "pano_id",
    "file",
    "best_file",
    "roll",
    "pitch",
    "yaw",
    "vfov",
    "width",
    "height",
    "pitch_offset",
    "yaw_offset",
    "best_member",
    "initial_is_best",
    "scorer",
    "answer",
    "prompt",
    "template",
    "template_hash",
)


def file_signature(path: str | Path) -> tuple[int, int, int, int]:
    """(size, mtime_ns, inode, ctime_ns): the cheap check; any change means the bytes may have
    changed, and the file is hashed again. On an object store, `storage.signature`."""
    if storage.is_url(path):
        return storage.signature(str(path))
    stat = Path(path).stat()
    return stat.st_size, stat.st_mtime_ns, stat.st_ino, stat.st_ctime_ns


@dataclass(frozen=True)
class PanoramaFile:
    """A panorama to work on: its id, where it is, the file's signature when ingested (a stage
    checks it before decoding) and the digest of its content and side inputs (the file's and
    its mask's SHA-256), which keys every result made from it."""

    pano_id: str
    path: str
    signature: tuple = ()
    content: str = ""

    def changed(self) -> str | None:
        """Why the file is no longer what ingest saw, None when it is."""
        try:
            now = file_signature(self.path)
        except OSError as error:
            return f"changed since ingest ({error.strerror}); run ingest again"
        if self.signature and now != tuple(self.signature):
            return "changed since ingest; run ingest again"
        return None


def policy_rotation(row: dict, policy: str) -> np.ndarray | None:
    """The R_align to render a panorama with: its own when its alignment is ok, else the
    identity ("keep": as captured) or None ("skip": not rendered)."""
    if row["status"] == "ok":
        return np.reshape(row["rotation"], (3, 3))
    return np.eye(3) if policy == "keep" else None


@dataclass(frozen=True)
class Layout:
    """OUT on disk. Paths are properties; readers return the published results of a stage."""

    root: Path

    def __init__(self, root: str | os.PathLike) -> None:
        if storage.is_url(root):
            raise BadArguments(
                f"{root}: an OUT on an object store is worked on in its staging folder, "
                "`with puffin4m.engine.mirror.opened(URL) as out:`"
            )
        object.__setattr__(self, "root", Path(root))

    def stage_dir(self, stage: str) -> Path:
        return self.root / stage

    def chunks_dir(self, stage: str) -> Path:
        return self.root / stage / "chunks"

    @property
    def panoramas_table(self) -> Path:
        return self.root / "ingest" / "panoramas.parquet"

    @property
    def split_table(self) -> Path:
        return self.root / "split" / "split.parquet"

    @property
    def alignments_table(self) -> Path:
        return self.root / "align" / "alignments.parquet"

    @property
    def render_dir(self) -> Path:
        """The folder render's `file` columns are relative to."""
        return self.root / "render"

    def render_table(self, name: str) -> Path:
        """labels, cross_view, photography, sequences or status."""
        return self.render_dir / f"{name}.parquet"

    @property
    def captions_table(self) -> Path:
        return self.root / "caption" / "captions.parquet"

    @property
    def caption_cache(self) -> Path:
        return self.root / "caption" / "cache.jsonl"

    @property
    def aesthetic_labels(self) -> Path:
        return self.root / "aesthetic" / "labels.parquet"

    @property
    def aesthetic_scores(self) -> Path:
        return self.root / "aesthetic" / "scores.parquet"

    @property
    def aesthetic_cache(self) -> Path:
        return self.root / "aesthetic" / "cache.jsonl"

    @property
    def shards_dir(self) -> Path:
        return self.root / "shards"

    @property
    def report_dir(self) -> Path:
        return self.root / "report"

    # -- published results --------------------------------------------------------------

    def ingest_table(self) -> pa.Table:
        """The whole ingest table (every file, ok or failed, with its columns)."""
        if not self.panoramas_table.is_file():
            raise MissingInput(
                f"no {self.panoramas_table}: run `puffin4m ingest --pano-dir DIR --out "
                f"{self.root}` (or `puffin4m run`) first"
            )
        return tables.read_table(self.panoramas_table)

    def panoramas(self) -> list[PanoramaFile]:
        """The panoramas ingest accepted, in id order."""
        table = self.ingest_table().filter(pc.field("status") == "ok")
        files = [
            PanoramaFile(
                row["pano_id"],
                row["path"],
                (row["bytes"], row["mtime_ns"], row["inode"], row["ctime_ns"]),
                f"{row['sha256']}:{row['mask_sha256']}",
            )
            for row in table.to_pylist()
        ]
        return sorted(files, key=lambda item: item.pano_id)

    def rejected_panoramas(self) -> list[tuple[PanoramaFile, str]]:
        """The panoramas ingest rejected, with the reason."""
        table = self.ingest_table().filter(pc.field("status") != "ok")
        return [
            (PanoramaFile(r["pano_id"], r["path"]), r["reason"])
            for r in table.select(["pano_id", "path", "reason"]).to_pylist()
        ]

    def _split_ids(self, side: str) -> frozenset[str]:
        if not self.split_table.exists():
            raise MissingInput(
                f"{self.split_table}: no held-out split yet; run `puffin4m split {self.root}`"
            )
        table = tables.read_table(self.split_table).filter(pc.field("split") == side)
        return frozenset(table["pano_id"].to_pylist())

    def heldout_ids(self) -> frozenset[str]:
        """Panoramas reserved for the benchmarks."""
        return self._split_ids("heldout")

    def train_ids(self) -> frozenset[str]:
        """Panoramas the training shards may use; one missing from the split table (ingested
        after the split ran) is in neither set, so it is never trained on by accident."""
        return self._split_ids("train")

    def rotations(self, policy: str) -> dict[str, np.ndarray]:
        """The R_align (3, 3) to render each aligned panorama with, d_pano = R_align^T @ R @ d_c,
        by pano_id (`policy_rotation`; a panorama without one is not rendered). Raises
        FileNotFoundError when align has not run."""
        if not self.alignments_table.is_file():
            raise MissingInput(
                f"no {self.alignments_table}: run `puffin4m align --out {self.root}` first"
            )
        rows = (
            tables.read_table(self.alignments_table)
            .select(["pano_id", "status", "rotation"])
            .to_pylist()
        )
        chosen = {row["pano_id"]: policy_rotation(row, policy) for row in rows}
        return {pano_id: rotation for pano_id, rotation in chosen.items() if rotation is not None}

    def render_rows(self, name: str) -> list[dict]:
        """Every row of a merged render table (labels, cross_view, photography, sequences, status)."""
        path = self.render_table(name)
        if not path.is_file():
            raise MissingInput(f"no {path}: run `puffin4m render` first")
        return tables.read_table(path).to_pylist()

    def captionable_views(self) -> list[dict]:
        """The views a vision-language model describes: every single view, and every
        cross-view target (keyed by its pair id, whose description the pair's texts need)."""
        pairs_path = self.render_table("cross_view")
        targets = tables.read_table(pairs_path).to_pylist() if pairs_path.is_file() else []
        return self.render_rows("labels") + [{**row, "view_id": row["pair_id"]} for row in targets]

    def captions(self, keys: list[str] | None = None) -> dict[str, dict[str, str]]:
        """view id -> {pass: text} of the accepted answers (of these views only, when given);
        {} when the caption stage has not run."""
        if not self.captions_table.exists():
            return {}
        filters = [("status", "=", "ok")] + ([("view_id", "in", keys)] if keys is not None else [])
        table = tables.read_table(
            self.captions_table, columns=["view_id", "pass", "text", "status"], filters=filters
        )
        found: dict[str, dict[str, str]] = {}
        for row in table.to_pylist():
            found.setdefault(row["view_id"], {})[row["pass"]] = row["text"]
        return found

    def guidance_rows(self) -> list[dict]:
        """The photographic-guidance samples: one row (GUIDANCE_COLUMNS) per group with a
        label (status ok), in group order; [] before the aesthetic stage has run."""
        if not self.aesthetic_labels.is_file():
            return []
        labels = tables.read_table(self.aesthetic_labels).filter(pc.field("status") == "ok")
        return labels.select(list(GUIDANCE_COLUMNS)).to_pylist()

"""Stage `split`: the held-out split of the ingested panoramas.

OUT/split/split.parquet has one row per usable panorama: pano_id, split (train or heldout),
group (smallest id of its near duplicates) and signature (the near-duplicate signature). The
shards stage trains only on `Layout.train_ids()`; the benchmarks are built only from
`Layout.heldout_ids()`.

A panorama's signature is a function of its content, and its id is its content hash, so a
re-run reuses the signatures already in the table and decodes only new panoramas (and failed
ones).

Which panoramas only the benchmarks may use:

Decided by panorama, never by view, so no crop of a benchmark panorama reaches training:

- Each panorama gets a score in [0, 1) from a seeded hash of its id; it is held out when the
  score is below the held-out fraction. The score depends on nothing else, so adding panoramas
  leaves the others where they were.
- Near duplicates (the same place re-encoded, resized, re-exposed, saved with another heading
  or mirrored) share a side: panoramas whose signatures differ in at most `max_bits` of 64
  bits are joined, and each connected group follows the score of its smallest id.

The signature does not change when a panorama is turned about the vertical axis (a circular
shift of its columns) or mirrored left-right (a reversal), because it is made of the magnitudes
of a Fourier transform along longitude: the grey panorama is shrunk to 64 x 128 (latitude x
longitude), its values replaced by their ranks (so brightness, contrast and gamma changes do
not matter), each row's Fourier magnitudes at longitude frequencies 0..7 taken, and those
smoothed along latitude by the 8 lowest DCT frequencies: 8 x 8 numbers, each bit saying
whether one is above their median (the pHash rule).
"""

from __future__ import annotations

import functools
import hashlib
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from puffin4m.engine import tables
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.layout import PanoramaFile
from puffin4m.engine.stage import Context, Stage
from puffin4m.imaging.panorama_io import PanoramaError, read_panorama

SIGNATURE_ROWS, SIGNATURE_COLUMNS = 64, 128  # the grey thumbnail: latitude x longitude
SIGNATURE_SIZE = 8  # 8 latitude frequencies x 8 longitude frequencies: 64 bits
_ROW_BLOCK = 256  # rows compared at a time: 256 x 200K uint64 XORs are 400 MB
HELDOUT, TRAIN = "heldout", "train"
_LATITUDE_DCT = np.cos(
    np.pi
    * np.arange(SIGNATURE_SIZE)[:, None]
    * (2 * np.arange(SIGNATURE_ROWS)[None, :] + 1)
    / (2 * SIGNATURE_ROWS)
)


def _ranks(values: np.ndarray) -> np.ndarray:
    """Each value's rank among all of them in [0, 1), ties sharing their mean rank."""
    flat = values.ravel()
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    middle = np.cumsum(counts) - (counts + 1) / 2.0
    return (middle[inverse] / flat.size).reshape(values.shape)


def panorama_signature(rgb: np.ndarray) -> int:
    """64-bit near-duplicate signature of an (H, W, 3) uint8 RGB equirectangular panorama, the
    same for any heading and for the mirror image (most significant bit first)."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
    thumbnail = cv2.resize(grey, (SIGNATURE_COLUMNS, SIGNATURE_ROWS), interpolation=cv2.INTER_AREA)
    magnitudes = np.abs(np.fft.rfft(_ranks(thumbnail), axis=1))[:, :SIGNATURE_SIZE]
    low = _LATITUDE_DCT @ magnitudes
    bits = (low > np.median(low)).ravel()
    return int.from_bytes(np.packbits(bits).tobytes(), "big")


def hamming_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) number of differing bits between uint64 signatures."""
    return np.bitwise_count(np.bitwise_xor(a[:, None], b[None, :]))


def near_duplicate_pairs(signatures: np.ndarray, max_bits: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i < j) of signatures at most max_bits apart. Every pair is compared, a
    block of rows against the rows from there on (200K: 2e10 pairs, 1-2 minutes, one core)."""
    signatures = np.asarray(signatures, np.uint64)
    first, second = [], []
    for start in range(0, len(signatures), _ROW_BLOCK):
        block = signatures[start : start + _ROW_BLOCK]
        rows, cols = np.nonzero(hamming_distances(block, signatures[start:]) <= max_bits)
        keep = rows < cols
        first.append(rows[keep] + start)
        second.append(cols[keep] + start)
    if not first:
        return np.zeros(0, int), np.zeros(0, int)
    return np.concatenate(first), np.concatenate(second)


def connected_components(count: int, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """Per node, the smallest node index of its connected component (edges first[k]-second[k])."""
    labels = np.arange(count)
    while True:
        low = np.minimum(labels[first], labels[second])
        merged = labels.copy()
        np.minimum.at(merged, first, low)
        np.minimum.at(merged, second, low)
        merged = merged[merged]  # pointer jumping: follow each label to its own label
        if np.array_equal(merged, labels):
            return labels
        labels = merged


def heldout_score(seed: int, pano_id: str) -> float:
    """Uniform in [0, 1), a fixed function of the seed and the panorama id."""
    digest = hashlib.sha256(f"puffin4m-split/{seed}/{pano_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2.0**64


def assign_split(
    pano_ids: list[str],
    signatures: list[int | None],
    seed: int,
    heldout_fraction: float,
    max_bits: int,
) -> list[tuple[str, str]]:
    """(group, split) per panorama: group is the smallest id among its near duplicates (a
    panorama without a signature is its own group), split is that id's side."""
    order = np.argsort(pano_ids, kind="stable")
    ids = [pano_ids[i] for i in order]
    signed = np.array([signatures[i] is not None for i in order], bool)
    positions = np.flatnonzero(signed)
    values = np.array([signatures[order[i]] for i in positions], np.uint64)
    pair_first, pair_second = near_duplicate_pairs(values, max_bits)
    labels = connected_components(len(ids), positions[pair_first], positions[pair_second])
    result = [("", "")] * len(ids)
    for rank, label in enumerate(labels):
        group = ids[label]
        side = HELDOUT if heldout_score(seed, group) < heldout_fraction else TRAIN
        result[order[rank]] = (group, side)
    return result


def sign_panorama(item: PanoramaFile, config: PipelineConfig) -> dict:
    """{pano_id, signature (16 hex digits or None), reason} of one panorama."""
    changed = item.changed()
    if changed:
        return {"pano_id": item.pano_id, "signature": None, "reason": f"{item.path}: {changed}"}
    try:
        pano = read_panorama(item.path, config.limits, config.tonemap)
    except PanoramaError as error:
        return {"pano_id": item.pano_id, "signature": None, "reason": str(error)}
    signature = f"{panorama_signature(pano.rgb):016x}"
    return {"pano_id": item.pano_id, "signature": signature, "reason": None}


def _previous_signatures(table_path: Path) -> dict[str, dict]:
    """Signatures of an earlier run; none from a table of another signature kind."""
    if not table_path.exists():
        return {}
    table = tables.read_table(table_path)
    if "signature" not in table.schema.names:
        return {}
    rows = table.select(["pano_id", "signature", "reason"]).to_pylist()
    return {row["pano_id"]: row for row in rows if row["signature"] is not None}


def split(ctx: Context) -> dict:
    """Write OUT/split/split.parquet for every ok panorama of OUT/ingest."""
    config, executor = ctx.config, ctx.executor
    previous = _previous_signatures(ctx.layout.split_table)
    items = ctx.layout.panoramas()
    todo = [item for item in items if item.pano_id not in previous]
    signed = {
        row["pano_id"]: row
        for row in executor.map(
            functools.partial(sign_panorama, config=config),
            todo,
            desc="split",
            unit="pano",
            on_failure=lambda item, reason: {
                "pano_id": item.pano_id,
                "signature": None,
                "reason": f"{item.path}: {reason}",
            },
        )
    }
    rows = [previous.get(item.pano_id) or signed[item.pano_id] for item in items]
    sides = assign_split(
        [row["pano_id"] for row in rows],
        [None if row["signature"] is None else int(row["signature"], 16) for row in rows],
        config.seed,
        config.split.heldout_fraction,
        config.split.near_duplicate_bits,
    )
    for row, (group, side) in zip(rows, sides):
        row.update(group=group, split=side)
    tables.write_table(ctx.layout.split_table, rows, tables.SPLIT)
    groups = [row["group"] for row in rows]
    return {
        "panoramas": len(rows),
        "heldout": sum(row["split"] == HELDOUT for row in rows),
        "near_duplicates": len(groups) - len(set(groups)),
        "unsigned": sum(row["signature"] is None for row in rows),
    }


class Split(Stage):
    name = "split"
    reads = ("ingest",)

    def run(self, ctx: Context) -> dict:
        return split(ctx)

    def status(self, ctx: Context) -> dict:
        rows = tables.read_rows(ctx.layout.split_table)
        if not rows:
            return {"state": "pending"}
        sides = Counter(row["split"] for row in rows)
        return {"state": "done", **{side: sides[side] for side in (TRAIN, HELDOUT)}}


STAGE = Split()

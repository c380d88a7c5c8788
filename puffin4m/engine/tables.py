"""The tables the tool writes (Parquet), their schemas, and atomic reading/writing.

Each schema is defined once here, with a description and unit per column; `schemas/*.json`
are generated from these definitions (Frictionless Table Schema form, `puffin4m schemas`)
and a test keeps them in sync.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from puffin4m.engine.atomic import atomic_path


def _field(name: str, kind: pa.DataType, description: str, unit: str | None = None) -> pa.Field:
    metadata = {"description": description}
    if unit:
        metadata["unit"] = unit
    return pa.field(name, kind, nullable=True, metadata=metadata)


PANORAMAS = pa.schema(
    [
        _field("pano_id", pa.string(), "panorama id: first 16 hex digits of the file's SHA-256"),
        _field("sha256", pa.string(), "SHA-256 of the file's bytes (of its path if unreadable)"),
        _field(
            "path", pa.string(), "the panorama file (first path in sorted order with this content)"
        ),
        _field("duplicates", pa.list_(pa.string()), "other paths with exactly the same bytes"),
        _field("bytes", pa.int64(), "file size", "B"),
        _field("mtime_ns", pa.int64(), "modification time when ingested", "ns"),
        _field(
            "inode",
            pa.int64(),
            "inode number when ingested (with size, mtime and ctime: the "
            "cheap check that decides when to hash again)",
        ),
        _field("ctime_ns", pa.int64(), "status change time when ingested", "ns"),
        _field("mask_sha256", pa.string(), "SHA-256 of the <name>.mask.png beside it, if any"),
        _field("limits", pa.string(), "digest of the [ingest] limits the header was checked with"),
        _field("status", pa.string(), "ok, or failed"),
        _field("reason", pa.string(), "why it failed, naming the file and the problem"),
        _field("format", pa.string(), "file format as OpenImageIO names it"),
        _field("width", pa.int32(), "width as stored", "px"),
        _field("height", pa.int32(), "height as stored", "px"),
        _field("channels", pa.int32(), "channels as stored"),
        _field("bit_depth", pa.int32(), "bits per stored sample"),
        _field("is_float", pa.bool_(), "floating-point samples (tone-mapped when read)"),
        _field("has_alpha", pa.bool_(), "has an alpha channel (missing pixels)"),
        _field("source", pa.string(), "where the panorama comes from"),
        _field("license", pa.string(), "licence of the panorama (SPDX identifier where possible)"),
    ]
)

LABELS = pa.schema(
    [
        _field("view_id", pa.string(), "unique view key: <pano_id>_<index>, no dots"),
        _field("pano_id", pa.string(), "panorama id: first 16 hex digits of the file's SHA-256"),
        _field("view_index", pa.int32(), "index of the view within its panorama"),
        _field("file", pa.string(), "crop image, relative to the render folder"),
        _field("roll", pa.float64(), "camera roll, > 0 clockwise seen from behind", "rad"),
        _field("pitch", pa.float64(), "camera pitch, > 0 tilted up", "rad"),
        _field(
            "yaw", pa.float64(), "camera yaw in [0, 2 pi), > 0 towards increasing column", "rad"
        ),
        _field("vfov", pa.float64(), "vertical field of view", "rad"),
        _field("width", pa.int32(), "crop width", "px"),
        _field("height", pa.int32(), "crop height", "px"),
        _field("focal", pa.float64(), "focal length, height / (2 tan(vfov / 2))", "px"),
        _field("roll_term", pa.string(), "photographic term of the roll"),
        _field("pitch_term", pa.string(), "photographic term of the pitch"),
        _field("vfov_term", pa.string(), "photographic term of the vertical field of view"),
        _field("vocabulary", pa.string(), "name of the photographic-term vocabulary"),
        _field(
            "upsampling_factor",
            pa.float64(),
            "panorama pixels per crop pixel at the view centre (< 1: the crop is magnified)",
        ),
        _field("invalid_fraction", pa.float64(), "fraction of crop pixels from missing regions"),
        _field("pano_width", pa.int32(), "width of the panorama as sampled", "px"),
        _field("pano_height", pa.int32(), "height of the panorama as sampled", "px"),
    ]
)


# Labels of a run with lens distortion (render.lens_models set) have these columns too; a
# pinhole run's labels do not, so its output stays as it was.
LENS_FIELDS = [
    _field(
        "lens",
        pa.string(),
        "lens model, as GeoCalib names it: pinhole, simple_radial or simple_divisional",
    ),
    _field(
        "k1",
        pa.float64(),
        "GeoCalib's distortion k1 in focal-normalised coordinates (< 0 barrel, 0 for a pinhole)",
    ),
    _field(
        "corner_distortion",
        pa.float64(),
        "radial distortion at the image corner, r_d / r - 1 against the radius a pinhole would "
        "give its ray (< 0 barrel)",
    ),
    _field("distortion_term", pa.string(), "photographic term of the lens distortion"),
]
LABELS_DISTORTED = pa.schema(list(LABELS) + LENS_FIELDS)


def labels_schema(distorted: bool) -> pa.Schema:
    """The labels table's schema: with the lens columns when views are drawn with distortion."""
    return LABELS_DISTORTED if distorted else LABELS


def _camera_fields(prefix: str = "", what: str = "") -> list[pa.Field]:
    """roll, pitch, yaw, vfov (radians) of a camera, named with a prefix."""
    return [
        _field(f"{prefix}roll", pa.float64(), f"{what}camera roll", "rad"),
        _field(f"{prefix}pitch", pa.float64(), f"{what}camera pitch", "rad"),
        _field(f"{prefix}yaw", pa.float64(), f"{what}camera yaw in [0, 2 pi)", "rad"),
        _field(f"{prefix}vfov", pa.float64(), f"{what}vertical field of view", "rad"),
    ]


CROSS_VIEW = pa.schema(
    [
        _field("pair_id", pa.string(), "sample key of the pair: <pano_id>_x<index>, no dots"),
        _field("pano_id", pa.string(), "panorama both views come from (one decode, one alignment)"),
        _field("pair_index", pa.int32(), "index of the target within its panorama"),
        _field("init_file", pa.string(), "initial view image, relative to the render folder"),
        _field("file", pa.string(), "target view image, relative to the render folder"),
        *_camera_fields("init_", "initial view: "),
        *_camera_fields("", "target view: "),
        _field("width", pa.int32(), "crop width (both views)", "px"),
        _field("height", pa.int32(), "crop height (both views)", "px"),
        _field("focal", pa.float64(), "target focal length", "px"),
        _field(
            "yaw_deviation",
            pa.float64(),
            "target yaw minus initial yaw, wrapped to [0, 2 pi)",
            "rad",
        ),
        _field("roll_term", pa.string(), "photographic term of the target roll"),
        _field("pitch_term", pa.string(), "photographic term of the target pitch"),
        _field("vfov_term", pa.string(), "photographic term of the target field of view"),
        _field("vocabulary", pa.string(), "name of the photographic-term vocabulary"),
    ]
)

PHOTOGRAPHY = pa.schema(
    [
        _field("view_id", pa.string(), "view key: <group_id>_<member>, no dots"),
        _field("group_id", pa.string(), "aesthetic group: <pano_id>_g<index>"),
        _field("pano_id", pa.string(), "panorama the group comes from"),
        _field("member", pa.int32(), "0 for the initial view, 1.. for its neighbours"),
        _field("file", pa.string(), "view image, relative to the render folder"),
        *_camera_fields(),
        _field("width", pa.int32(), "crop width", "px"),
        _field("height", pa.int32(), "crop height", "px"),
        _field("pitch_offset", pa.float64(), "pitch minus the initial view's pitch", "rad"),
        _field(
            "yaw_offset", pa.float64(), "signed turn from the initial view, in [-pi, pi]", "rad"
        ),
        _field("roll_term", pa.string(), "photographic term of the roll"),
        _field("pitch_term", pa.string(), "photographic term of the pitch"),
        _field("vfov_term", pa.string(), "photographic term of the vertical field of view"),
        _field("vocabulary", pa.string(), "name of the photographic-term vocabulary"),
    ]
)

SEQUENCES = pa.schema(
    [
        _field("view_id", pa.string(), "view key: <sequence_id>_<member>, no dots"),
        _field("sequence_id", pa.string(), "camera trajectory: <pano_id>_q<index>"),
        _field("pano_id", pa.string(), "panorama the sequence comes from"),
        _field("member", pa.int32(), "position along the trajectory, from 0"),
        _field("file", pa.string(), "view image, relative to the render folder"),
        *_camera_fields(),
        _field("width", pa.int32(), "crop width (every view of the sequence)", "px"),
        _field("height", pa.int32(), "crop height (every view of the sequence)", "px"),
        _field("focal", pa.float64(), "focal length", "px"),
        _field(
            "yaw_step",
            pa.float64(),
            "signed yaw turn from the previous view, in [-pi, pi], > 0 right (0 for the first)",
            "rad",
        ),
        _field(
            "pitch_step", pa.float64(), "pitch minus the previous view's (0 for the first)", "rad"
        ),
        _field(
            "roll_step", pa.float64(), "roll minus the previous view's (0 for the first)", "rad"
        ),
        _field(
            "relative_rotation",
            pa.list_(pa.float64()),
            "rotation from this camera to the previous one, R_prev^T R, 9 values row-major "
            "(d_prev = R_rel d; the identity for the first view)",
        ),
        _field("roll_term", pa.string(), "photographic term of the roll"),
        _field("pitch_term", pa.string(), "photographic term of the pitch"),
        _field("vfov_term", pa.string(), "photographic term of the vertical field of view"),
        _field("vocabulary", pa.string(), "name of the photographic-term vocabulary"),
    ]
)

RENDER_STATUS = pa.schema(
    [
        _field("pano_id", pa.string(), "panorama id, as in the ingest table"),
        _field("path", pa.string(), "panorama file"),
        _field(
            "status",
            pa.string(),
            "ok; failed (at ingest or while rendering); skipped (alignment policy skip, or too "
            "small for any view within render.max_magnification)",
        ),
        _field("reason", pa.string(), "why it failed, naming the file and the problem"),
        _field("views", pa.int32(), "crops written"),
        _field("views_invalid", pa.int32(), "crops not written: too many missing pixels"),
        _field("pairs", pa.int32(), "cross-view pairs written"),
        _field("groups", pa.int32(), "photography groups written"),
        _field(
            "sets_invalid",
            pa.int32(),
            "pairs and groups not written: a view of theirs had too many missing pixels",
        ),
        _field(
            "vfov_min",
            pa.float64(),
            "lowest vfov sampled (radians): render.vfov_deg's, raised for small panoramas so no "
            "view magnifies more than render.max_magnification at its centre",
        ),
    ]
)

SPLIT = pa.schema(
    [
        _field("pano_id", pa.string(), "panorama id, as in the ingest table"),
        _field(
            "split", pa.string(), "train, or heldout (benchmarks only; never in training shards)"
        ),
        _field(
            "group",
            pa.string(),
            "smallest pano id among its near duplicates (signature); a group shares one side",
        ),
        _field(
            "signature",
            pa.string(),
            "64-bit near-duplicate signature, the same for any heading and for the mirror image "
            "(puffin4m.stages.split.panorama_signature), 16 hex digits; null if the panorama "
            "could not be decoded",
        ),
        _field("reason", pa.string(), "why there is no signature, naming the file and the problem"),
    ]
)

SHARD_INDEX = pa.schema(
    [
        _field("key", pa.string(), "sample key (__key__), no dots"),
        _field("shard", pa.string(), "tar file holding the sample"),
        _field(
            "offset", pa.int64(), "byte offset of the sample's first member header in the tar", "B"
        ),
        _field(
            "size", pa.int64(), "bytes of the sample's members, headers and padding included", "B"
        ),
        _field("pano_id", pa.string(), "panorama the view comes from"),
        _field("roll", pa.float64(), "camera roll", "rad"),
        _field("pitch", pa.float64(), "camera pitch", "rad"),
        _field("yaw", pa.float64(), "camera yaw", "rad"),
        _field("vfov", pa.float64(), "vertical field of view", "rad"),
    ]
)

CAPTIONS = pa.schema(
    [
        _field("view_id", pa.string(), "view key, as in the labels table"),
        _field(
            "pass",
            pa.string(),
            "what the model was asked: caption (scene caption), distill (the "
            "caption in one or two sentences) or reasoning (visual cues for the photographic terms)",
        ),
        _field(
            "status",
            pa.string(),
            "ok; failed (see reason); pending (not answered yet: exported to "
            "a batch file, or its input caption is missing)",
        ),
        _field("reason", pa.string(), "why there is no usable answer"),
        _field(
            "text",
            pa.string(),
            "the answer as the shards use it, stripped; for reasoning the text "
            "inside <think>; null unless ok",
        ),
        _field(
            "raw_answer",
            pa.string(),
            "the last answer exactly as the model gave it, also when rejected",
        ),
        _field("model", pa.string(), "model name the request asked for"),
        _field("served_model", pa.string(), "model name the endpoint answered with"),
        _field("template", pa.string(), "prompt template: prompts/<template>.j2"),
        _field(
            "template_hash",
            pa.string(),
            "version of the template: first 12 hex digits of the SHA-256 of its file",
        ),
        _field(
            "attempts",
            pa.int32(),
            "requests paid for this answer, rejected answers and errors included",
        ),
        _field("finish_reason", pa.string(), "finish_reason of the last answer"),
        _field("request_key", pa.string(), "SHA-256 of the request body: the response cache key"),
        _field("via", pa.string(), "online or batch: how the answer came back"),
    ]
)

ALIGNMENTS = pa.schema(
    [
        _field("pano_id", pa.string(), "panorama id, as in the ingest table"),
        _field("path", pa.string(), "panorama file"),
        _field(
            "status",
            pa.string(),
            "ok; no_structure (the lines do not tell where up is: render "
            "applies the align.policy of the config); failed (the file could not be read)",
        ),
        _field("reason", pa.string(), "why the status is not ok"),
        _field(
            "rotation",
            pa.list_(pa.float64()),
            "R_align, 9 values row-major: d_world = R_align "
            "@ d_pano, the smallest rotation taking up to world up (yaw as captured); null "
            "unless ok",
        ),
        _field(
            "up",
            pa.list_(pa.float64()),
            "world up in the panorama's own frame (x right, y down, "
            "z forward), unit 3-vector; null unless ok",
        ),
        _field(
            "tilt",
            pa.float64(),
            "angle between world up and the panorama's own up; null unless ok",
            "rad",
        ),
        _field(
            "confidence",
            pa.float64(),
            "in [0, 1]: the probability that the gravity error is below 0.5 degrees given the "
            "fit's residuals, times 1 - the support of a rival (line family or horizon circle) "
            "over the estimate's; 0 when nothing was found",
        ),
        _field(
            "uncertainty",
            pa.float64(),
            "standard deviation of up along its least certain axis; null unless ok",
            "rad",
        ),
        _field("lines", pa.int32(), "line segments found on the sphere"),
        _field(
            "vertical_lines",
            pa.int32(),
            "segments through the vertical vanishing point (lsd-sphere-vp) or along the horizon "
            "circle (horizon-circle)",
        ),
        _field(
            "method",
            pa.string(),
            "what the estimate rests on: lsd-sphere-vp (vertical lines) or horizon-circle (a "
            "horizon of constant latitude)",
        ),
        _field("method_version", pa.string(), "estimator version"),
        _field(
            "aligned_file",
            pa.string(),
            "upright panorama (JPEG, with a .mask.png beside it when "
            "pixels are missing) written with --write-aligned, relative to the align folder",
        ),
    ]
)

AESTHETIC = pa.schema(
    [
        _field(
            "group_id",
            pa.string(),
            "photography group, as in the photography table: <pano_id>_g<index>",
        ),
        _field("pano_id", pa.string(), "panorama the group comes from"),
        _field(
            "status",
            pa.string(),
            "ok; failed (too few criteria scored every view, see reason); "
            "pending (scores not answered yet: a batch file not imported)",
        ),
        _field("reason", pa.string(), "why there is no label"),
        _field(
            "scorer",
            pa.string(),
            "who gave the scores: the model asked, or the offline "
            "heuristic's name and version (offline:<name>-v<version>), which is no model's judgement",
        ),
        _field("file", pa.string(), "initial view image, relative to the render folder"),
        *_camera_fields("", "initial view: "),
        _field("width", pa.int32(), "crop width (every view of the group)", "px"),
        _field("height", pa.int32(), "crop height (every view of the group)", "px"),
        _field(
            "best_member",
            pa.int32(),
            "member of the best view (0: the initial view); null unless ok",
        ),
        _field("best_view_id", pa.string(), "view key of the best view; null unless ok"),
        _field(
            "best_file",
            pa.string(),
            "best view image, relative to the render folder; null unless ok",
        ),
        _field(
            "initial_is_best",
            pa.bool_(),
            "the initial view won (the offsets are then 0); null unless ok",
        ),
        _field(
            "pitch_offset",
            pa.float64(),
            "best view's pitch minus the initial view's; null unless ok",
            "rad",
        ),
        _field(
            "yaw_offset",
            pa.float64(),
            "signed yaw turn from the initial view to the best one, "
            "in [-pi, pi], > 0 turns right; null unless ok",
            "rad",
        ),
        _field(
            "votes",
            pa.list_(pa.int32()),
            "votes of each member (list index = member): each "
            "voting criterion votes for the view it scores highest",
        ),
        _field(
            "score_sums",
            pa.list_(pa.int32()),
            "sum of each member's scores over the voting "
            "criteria (list index = member): breaks ties in votes",
        ),
        _field(
            "voting_criteria", pa.list_(pa.string()), "criteria that scored every view and voted"
        ),
        _field(
            "abstentions",
            pa.list_(pa.string()),
            "criteria that did not vote: '<criterion>: no score for members [...]'",
        ),
        _field(
            "answer",
            pa.string(),
            "photographic-guidance answer: the initial camera sentence and "
            "the yaw and pitch turn (puffin4m.text.formats.guidance_answer); null unless ok",
        ),
        _field(
            "prompt",
            pa.string(),
            "photographic-guidance prompt given with the initial view; null unless ok",
        ),
        _field("template", pa.string(), "prompt template: prompts/<template>.j2"),
        _field(
            "template_hash",
            pa.string(),
            "version of the template: first 12 hex digits of the SHA-256 of its file",
        ),
    ]
)

AESTHETIC_SCORES = pa.schema(
    [
        _field("view_id", pa.string(), "view key, as in the photography table"),
        _field("group_id", pa.string(), "photography group of the view"),
        _field("member", pa.int32(), "0 for the initial view, 1.. for its neighbours"),
        _field(
            "criterion",
            pa.string(),
            "viewpoint_creativity, subject_emphasis, "
            "compositional_balance or spatial_harmonisation",
        ),
        _field(
            "status",
            pa.string(),
            "ok; failed (see reason); pending (exported to a batch file, not imported yet)",
        ),
        _field("reason", pa.string(), "why there is no score"),
        _field("score", pa.int32(), "aesthetic score from 1 (worst) to 10 (best); null unless ok"),
        _field(
            "statistic",
            pa.float64(),
            "offline scorer only: the image or camera statistic the "
            "score is mapped from (puffin4m.stages.aesthetic)",
        ),
        _field(
            "scorer", pa.string(), "the model asked, or the offline heuristic's name and version"
        ),
        _field("raw_answer", pa.string(), "the model's last answer as given, also when rejected"),
        _field("served_model", pa.string(), "model name the endpoint answered with"),
        _field("template", pa.string(), "prompt template: prompts/<template>.j2 (model scores)"),
        _field(
            "template_hash",
            pa.string(),
            "version of the template: first 12 hex digits of the SHA-256 of its file",
        ),
        _field(
            "attempts",
            pa.int32(),
            "requests paid for this score, rejected answers and errors included (0 offline)",
        ),
        _field("request_key", pa.string(), "SHA-256 of the request body: the response cache key"),
        _field("via", pa.string(), "online, batch or offline: how the score came"),
    ]
)

SCHEMAS = {
    "panoramas": PANORAMAS,
    "split": SPLIT,
    "labels": LABELS,
    "labels_distorted": LABELS_DISTORTED,
    "cross_view": CROSS_VIEW,
    "photography": PHOTOGRAPHY,
    "sequences": SEQUENCES,
    "render_status": RENDER_STATUS,
    "captions": CAPTIONS,
    "shard_index": SHARD_INDEX,
    "alignments": ALIGNMENTS,
    "aesthetic": AESTHETIC,
    "aesthetic_scores": AESTHETIC_SCORES,
}


def write_table(path: str | Path, rows: list[dict], schema: pa.Schema) -> None:
    """Write rows (dicts keyed by column) as a Parquet file that appears atomically."""
    write_arrow(path, pa.Table.from_pylist(rows, schema=schema))


def write_arrow(path: str | Path, table: pa.Table) -> None:
    """Write a table as a Parquet file that appears atomically."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def read_table(path: str | Path, columns: list[str] | None = None, filters=None) -> pa.Table:
    """A table, or only some of its columns and rows (pyarrow's column and row filters)."""
    return pq.read_table(path, columns=columns, filters=filters)


def read_rows(path: str | Path) -> list[dict]:
    """The rows of a table; none when it has not been written (an optional stage's output)."""
    return pq.read_table(path).to_pylist() if Path(path).exists() else []


def concat_tables(paths: list[Path], schema: pa.Schema, sort_by: list[str]) -> pa.Table:
    """Concatenate per-panorama parts into one table in a fixed order (worker-independent)."""
    tables = [pq.read_table(p, schema=schema) for p in paths]
    table = pa.concat_tables(tables) if tables else schema.empty_table()
    return table.sort_by([(column, "ascending") for column in sort_by])


_FRICTIONLESS_TYPES = {
    pa.string(): "string",
    pa.float64(): "number",
    pa.float32(): "number",
    pa.int32(): "integer",
    pa.int64(): "integer",
    pa.bool_(): "boolean",
    pa.list_(pa.string()): "array",
    pa.list_(pa.float64()): "array",
    pa.list_(pa.int32()): "array",
}


def table_schema_json(name: str, schema: pa.Schema) -> dict:
    """A Frictionless Table Schema document describing a table."""
    fields = []
    for f in schema:
        meta = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
        entry = {
            "name": f.name,
            "type": _FRICTIONLESS_TYPES[f.type],
            "parquet_type": str(f.type),
            "description": meta["description"],
        }
        if "unit" in meta:
            entry["unit"] = meta["unit"]
        fields.append(entry)
    return {
        "$schema": "https://specs.frictionlessdata.io/schemas/table-schema.json",
        "name": name,
        "format": "parquet",
        "fields": fields,
    }


def schema_documents() -> dict[str, str]:
    """File name -> JSON text of every schema the tool writes."""
    return {
        f"{name}.table.json": json.dumps(table_schema_json(name, schema), indent=2) + "\n"
        for name, schema in SCHEMAS.items()
    }

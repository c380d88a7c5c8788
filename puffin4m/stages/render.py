"""Stage `render`: panoramas -> perspective crops with exact camera labels and terms.

Layout of OUT/render/:
  chunks/<chunk>/views/<view_id>.jpg   the crops of a chunk of panoramas
  chunks/<chunk>/labels.parquet        their labels (with the lens columns when lenses are on)
  chunks/<chunk>/cross_view.parquet, photography.parquet, and sequences.parquet when camera
                                       trajectories are on: the multi-view sets
  chunks/<chunk>/status.parquet        one row per panorama: ok, or failed with the reason
  chunks/<chunk>/manifest.json         (each chunk folder appears atomically, manifest included)
  labels.parquet, status.parquet       every chunk merged and sorted, when no --shard is given

A panorama is decoded once, its pyramid built once, and all its views sampled from it; its
cameras are seeded from the global seed and its content hash, so the output is the same for
any number of workers, any executor and any order. A chunk is keyed by the content of its
panoramas and their masks, their alignments, the config sections rendering reads and VERSION,
so a change to any of them renders exactly the chunks it affects again; a file changed since
ingest is not rendered under its old id, and a chunk whose worker died (or whose alignment
did) is recorded as failed with the reason and done again by --retry-failed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow.compute as pc

from puffin4m.engine import chunks, tables
from puffin4m.engine.config import PipelineConfig
from puffin4m.engine.errors import MissingInput
from puffin4m.engine.layout import Layout, PanoramaFile, policy_rotation
from puffin4m.engine.stage import Context, Stage, chunk_status
from puffin4m.geometry.camera import Camera, corner_distortion, relative_rotation, row_lens
from puffin4m.geometry.sampling import (
    check_lenses,
    panorama_settings,
    sample_cameras,
    sample_cross_view,
    sample_photography,
    sample_sequences,
)
from puffin4m.geometry.terms import load_vocabulary
from puffin4m.imaging.panorama_io import Panorama, PanoramaError, encode_jpeg, read_panorama
from puffin4m.imaging.renderer import render_views
from puffin4m.text import formats

VERSION = 1  # of what a chunk's outputs are, given its inputs: raised when the code changes them


def view_id(pano_id: str, index: int) -> str:
    return f"{pano_id}_{index:03d}"


def panorama_image(pano: Panorama) -> np.ndarray:
    """The array to render: RGB, plus a validity alpha channel when pixels are missing."""
    if pano.valid is None:
        return pano.rgb
    return np.dstack([pano.rgb, pano.valid.astype(np.uint8) * 255])


def invalid_fraction(view: np.ndarray) -> float:
    """Fraction of a rendered view's pixels from missing panorama regions (alpha < 128)."""
    return float(np.mean(view[..., 3] < 128)) if view.shape[2] == 4 else 0.0


def label_row(
    camera: Camera,
    pano_id: str,
    index: int,
    pano_width: int,
    pano_height: int,
    vocabulary: str,
    invalid_fraction: float,
    chunk_id: str,
) -> dict:
    """One row of the labels table."""
    vid = view_id(pano_id, index)
    return {
        "view_id": vid,
        "pano_id": pano_id,
        "view_index": index,
        "file": f"chunks/{chunk_id}/views/{vid}.jpg",
        "roll": camera.roll,
        "pitch": camera.pitch,
        "yaw": camera.yaw,
        "vfov": camera.vfov,
        "width": camera.width,
        "height": camera.height,
        "focal": camera.focal,
        **_term_columns(load_vocabulary(vocabulary), camera),
        "upsampling_factor": camera.upsampling_factor(pano_height),
        "invalid_fraction": invalid_fraction,
        "pano_width": pano_width,
        "pano_height": pano_height,
    }


def lens_columns(camera: Camera, vocabulary: str) -> dict:
    """The lens columns of a label row (tables.LENS_FIELDS)."""
    corner = corner_distortion(camera.lens, camera.k1, camera.width, camera.height, camera.focal)
    return {
        "lens": camera.lens,
        "k1": camera.k1,
        "corner_distortion": corner,
        "distortion_term": load_vocabulary(vocabulary).distortion_term(corner),
    }


def camera_from_label(row: dict) -> Camera:
    return Camera(
        row["roll"],
        row["pitch"],
        row["yaw"],
        row["vfov"],
        row["width"],
        row["height"],
        **row_lens(row),
    )


def _status(pano_id: str, path: str, status: str, reason: str | None = None, **facts) -> dict:
    row = {name: None for name in tables.RENDER_STATUS.names}
    row.update(
        pano_id=pano_id,
        path=path,
        status=status,
        reason=reason,
        views=0,
        views_invalid=0,
        pairs=0,
        groups=0,
        sets_invalid=0,
    )
    row.update(facts)
    return row


@dataclass
class PanoramaViews:
    """What one panorama gives: its status row and the rows of each of its tables."""

    status: dict
    labels: list[dict] = field(default_factory=list)
    cross_view: list[dict] = field(default_factory=list)
    photography: list[dict] = field(default_factory=list)
    sequences: list[dict] = field(default_factory=list)


def render_panorama(
    item: RenderItem, folder: Path, chunk_id: str, config: PipelineConfig
) -> PanoramaViews:
    """Render every view of one panorama (single views, cross-view pairs, photography groups)
    from one decode and one pyramid into folder/views, through its R_align when it has one."""
    if item.skip:
        return PanoramaViews(_status(item.pano_id, item.path, "skipped", item.skip))
    changed = item.source.changed()
    if changed:
        return PanoramaViews(_status(item.pano_id, item.path, "failed", f"{item.path}: {changed}"))
    try:
        pano = read_panorama(item.path, config.limits, config.tonemap)
    except PanoramaError as error:
        return PanoramaViews(_status(item.pano_id, item.path, "failed", str(error)))
    info, settings = pano.info, panorama_settings(pano.info.height, config.render)
    if settings is None:
        reason = (
            f"{item.path}: not rendered, every view up to vfov {config.render.vfov_deg[1]:g} deg "
            f"would magnify the {info.width}x{info.height} panorama more than "
            f"{config.render.max_magnification:g}x (render.max_magnification)"
        )
        return PanoramaViews(_status(item.pano_id, item.path, "skipped", reason))
    single = sample_cameras(config.seed, item.pano_id, info.width, settings)
    pair = sample_cross_view(config.seed, item.pano_id, settings)
    groups = sample_photography(config.seed, item.pano_id, settings)
    trajectories = sample_sequences(config.seed, item.pano_id, settings)
    cameras = single + pair + [camera for group in groups + trajectories for camera in group]
    rotation = None if item.rotation is None else np.reshape(item.rotation, (3, 3))
    views = iter(render_views(panorama_image(pano), cameras, rotation))
    writer = functools.partial(_write_view, folder=folder, chunk_id=chunk_id, settings=settings)
    complete = lambda vs: all(invalid_fraction(v) <= settings.max_invalid_fraction for v in vs)
    labels = []
    for index, (camera, view) in enumerate(zip(single, views)):
        invalid = invalid_fraction(view)
        if invalid <= settings.max_invalid_fraction:
            row = label_row(
                camera,
                item.pano_id,
                index,
                info.width,
                info.height,
                settings.vocabulary,
                invalid,
                chunk_id,
            )
            if settings.distorted:
                row.update(lens_columns(camera, settings.vocabulary))
            writer(row["view_id"], view)
            labels.append(row)
    pair_views = [next(views) for _ in pair]
    group_views = [[next(views) for _ in group] for group in groups]
    trajectory_views = [[next(views) for _ in path] for path in trajectories]
    sequences = [
        row
        for q, (path, views_q) in enumerate(zip(trajectories, trajectory_views))
        if complete(views_q)
        for row in sequence_rows(item.pano_id, q, path, views_q, writer, settings)
    ]
    pairs = (
        cross_view_rows(item.pano_id, pair, pair_views, writer, settings)
        if pair and complete(pair_views)
        else []
    )
    members = [
        row
        for g, (group, views_g) in enumerate(zip(groups, group_views))
        if complete(views_g)
        for row in photography_rows(item.pano_id, g, group, views_g, writer, settings)
    ]
    incomplete = (bool(pair) and not pairs) + sum(
        not complete(v) for v in group_views + trajectory_views
    )
    status = _status(
        item.pano_id,
        item.path,
        "ok",
        views=len(labels),
        vfov_min=settings.ranges["vfov"][0],
        views_invalid=len(single) - len(labels),
        pairs=len(pairs),
        groups=len({r["group_id"] for r in members}),
        sets_invalid=incomplete,
    )
    return PanoramaViews(status, labels, pairs, members, sequences)


def _write_view(key: str, view: np.ndarray, folder: Path, chunk_id: str, settings) -> str:
    """Encode a view as JPEG under folder/views; its path relative to the render folder."""
    crop = encode_jpeg(np.ascontiguousarray(view[..., :3]), settings.jpeg_quality)
    (folder / "views" / f"{key}.jpg").write_bytes(crop)
    return f"chunks/{chunk_id}/views/{key}.jpg"


def _term_columns(vocabulary, camera: Camera) -> dict:
    terms = vocabulary.terms(camera.roll, camera.pitch, camera.vfov)
    return {
        "roll_term": terms["roll"],
        "pitch_term": terms["pitch"],
        "vfov_term": terms["vfov"],
        "vocabulary": vocabulary.name,
    }


def cross_view_rows(
    pano_id: str, cameras: list[Camera], views: list[np.ndarray], writer, settings
) -> list[dict]:
    """One row per target: the initial view (written once) and the target, yaw deviation."""
    initial, targets = cameras[0], cameras[1:]
    init_file = writer(f"{pano_id}_x_init", views[0])
    vocabulary = load_vocabulary(settings.vocabulary)
    rows = []
    for index, (target, view) in enumerate(zip(targets, views[1:])):
        pair_id = f"{pano_id}_x{index:02d}"
        rows.append(
            {
                "pair_id": pair_id,
                "pano_id": pano_id,
                "pair_index": index,
                "init_file": init_file,
                "file": writer(pair_id, view),
                **{f"init_{k}": getattr(initial, k) for k in ("roll", "pitch", "yaw", "vfov")},
                **{k: getattr(target, k) for k in ("roll", "pitch", "yaw", "vfov")},
                "width": target.width,
                "height": target.height,
                "focal": target.focal,
                "yaw_deviation": formats.yaw_deviation(initial.yaw, target.yaw),
                **_term_columns(vocabulary, target),
            }
        )
    return rows


def sequence_rows(
    pano_id: str, index: int, cameras: list[Camera], views: list[np.ndarray], writer, settings
) -> list[dict]:
    """One row per view of a camera trajectory: its camera and its pose relative to the view
    before it (yaw, pitch and roll steps, and the relative rotation)."""
    sequence_id = f"{pano_id}_q{index}"
    vocabulary = load_vocabulary(settings.vocabulary)
    rows = []
    for member, (camera, view) in enumerate(zip(cameras, views)):
        previous = cameras[max(member - 1, 0)]
        view_key = f"{sequence_id}_{member:02d}"
        rows.append(
            {
                "view_id": view_key,
                "sequence_id": sequence_id,
                "pano_id": pano_id,
                "member": member,
                "file": writer(view_key, view),
                **{k: getattr(camera, k) for k in ("roll", "pitch", "yaw", "vfov")},
                "width": camera.width,
                "height": camera.height,
                "focal": camera.focal,
                "yaw_step": formats.yaw_offset(previous.yaw, camera.yaw),
                "pitch_step": camera.pitch - previous.pitch,
                "roll_step": camera.roll - previous.roll,
                "relative_rotation": relative_rotation(previous, camera).ravel().tolist(),
                **_term_columns(vocabulary, camera),
            }
        )
    return rows


def photography_rows(
    pano_id: str, index: int, cameras: list[Camera], views: list[np.ndarray], writer, settings
) -> list[dict]:
    """One row per member of an aesthetic group, with its offsets from the initial view."""
    group_id, initial = f"{pano_id}_g{index}", cameras[0]
    vocabulary = load_vocabulary(settings.vocabulary)
    rows = []
    for member, (camera, view) in enumerate(zip(cameras, views)):
        view_key = f"{group_id}_{member:02d}"
        rows.append(
            {
                "view_id": view_key,
                "group_id": group_id,
                "pano_id": pano_id,
                "member": member,
                "file": writer(view_key, view),
                **{k: getattr(camera, k) for k in ("roll", "pitch", "yaw", "vfov")},
                "width": camera.width,
                "height": camera.height,
                "pitch_offset": camera.pitch - initial.pitch,
                "yaw_offset": formats.yaw_offset(initial.yaw, camera.yaw),
                **_term_columns(vocabulary, camera),
            }
        )
    return rows


def _guarded(
    item: RenderItem, folder: Path, chunk_id: str, config: PipelineConfig
) -> PanoramaViews:
    """render_panorama, with running out of memory recorded as the panorama's failure."""
    try:
        return render_panorama(item, folder, chunk_id, config)
    except MemoryError:
        reason = f"{item.path}: out of memory rendering"
        return PanoramaViews(_status(item.pano_id, item.path, "failed", reason))


def render_chunk(chunk: chunks.Chunk, layout: Layout, config: PipelineConfig) -> None:
    """Render a chunk of panoramas into its own folder, which appears whole."""

    def fill(folder: Path) -> None:
        (folder / "views").mkdir()
        results = [_guarded(item, folder, chunk.chunk_id, config) for item in chunk.items]
        for name, schema in output_tables(config).items():
            rows = [row for result in results for row in getattr(result, name)]
            tables.write_table(folder / f"{name}.parquet", rows, schema)
        tables.write_table(
            folder / "status.parquet", [r.status for r in results], tables.RENDER_STATUS
        )

    chunks.write_chunk(layout.chunks_dir("render"), chunk, fill)


def output_tables(config: PipelineConfig) -> dict:
    """Table name -> schema of what a render chunk writes."""
    return {
        "labels": tables.labels_schema(config.render.distorted),
        "cross_view": tables.CROSS_VIEW,
        "photography": tables.PHOTOGRAPHY,
        **({"sequences": tables.SEQUENCES} if config.render.sequences else {}),
    }


SORT_KEYS = {
    "labels": ["pano_id", "view_index"],
    "cross_view": ["pair_id"],
    "photography": ["view_id"],
    "sequences": ["view_id"],
}


@dataclass(frozen=True)
class RenderItem:
    """A panorama to render: where it is, the R_align to sample it through (None: as captured),
    or why it is skipped (alignment found no structure and the policy is "skip")."""

    source: PanoramaFile
    rotation: tuple | None = None
    skip: str | None = None

    @property
    def pano_id(self) -> str:
        return self.source.pano_id

    @property
    def path(self) -> str:
        return self.source.path


def _fingerprint(chunk: chunks.Chunk, config: PipelineConfig, alignments: Path | None) -> str:
    """What a chunk's outputs depend on."""
    return chunks.fingerprint(
        VERSION,
        config.seed,
        config.render,
        config.limits,
        config.tonemap,
        config.align.policy,
        [item.content for item in chunk.items],
        alignments,
    )


def aligned_plan(ctx: Context, shard: tuple[int, int] | None = None) -> list[chunks.Chunk]:
    """The chunks of a shard (all with None) with each panorama's R_align, once the align
    stage has run (else as captured), fingerprinted by their inputs. A chunk whose alignment
    failed as a whole (its worker died) renders nothing and says why."""
    layout, config = ctx.layout, ctx.config
    planned = chunks.select_shard(chunks.panorama_chunks(layout, config), shard)
    align_dir = layout.chunks_dir("align")
    if not align_dir.is_dir():
        return [
            chunks.Chunk(
                c.chunk_id,
                c.pano_ids,
                tuple(RenderItem(i) for i in c.items),
                _fingerprint(c, config, None),
            )
            for c in planned
        ]
    result = []
    for chunk in planned:
        failed = chunks.recorded_failure(align_dir, chunk.chunk_id)
        if failed:
            skip = f"not rendered, alignment failed: {failed}"
            items = tuple(RenderItem(i, skip=f"{i.path}: {skip}") for i in chunk.items)
            fingerprint = _fingerprint(chunk, config, None) + f":{failed}"
            result.append(chunks.Chunk(chunk.chunk_id, chunk.pano_ids, items, fingerprint))
            continue
        table = align_dir / chunk.chunk_id / "alignments.parquet"
        if not table.is_file():
            raise MissingInput(f"align chunk {chunk.chunk_id} is not done: run align first")
        rows = {row["pano_id"]: row for row in tables.read_rows(table)}
        items = []
        for item in chunk.items:
            rotation = policy_rotation(rows[item.pano_id], config.align.policy)
            skip = (
                None
                if rotation is not None
                else (
                    f"{item.path}: not rendered, alignment {rows[item.pano_id]['status']} "
                    f"(policy skip): {rows[item.pano_id]['reason']}"
                )
            )
            items.append(
                RenderItem(item, None if rotation is None else tuple(rotation.ravel()), skip)
            )
        result.append(
            chunks.Chunk(
                chunk.chunk_id, chunk.pano_ids, tuple(items), _fingerprint(chunk, config, table)
            )
        )
    return result


def has_failures(folder: Path) -> bool:
    if not (folder / "status.parquet").is_file():
        return True  # its worker died: nothing but the manifest was written
    status = tables.read_table(folder / "status.parquet")
    return bool(pc.any(pc.not_equal(status["status"], "ok")).as_py())


def render(ctx: Context) -> dict:
    """Render every chunk not done yet (of this --shard only, if given); merge without --shard."""
    check_lenses(ctx.config.render)
    todo = aligned_plan(ctx, ctx.shard)
    work = functools.partial(render_chunk, layout=ctx.layout, config=ctx.config)
    ran = chunks.run_chunks(
        ctx.layout.chunks_dir("render"),
        todo,
        work,
        ctx.executor,
        "render",
        redo=has_failures if ctx.retry_failed else lambda folder: False,
        retry_failed=ctx.retry_failed,
    )
    summary = {"chunks": len(chunks.panorama_chunks(ctx.layout, ctx.config)), "chunks_run": ran}
    if ctx.shard is None:
        summary.update(merge(ctx.layout, todo, ctx.config))
    return summary


def failed_rows(chunk: chunks.Chunk, reason: str) -> list[dict]:
    """Status rows of a chunk whose worker died: each of its panoramas failed with the reason."""
    return [
        _status(item.pano_id, item.path, "failed", f"{item.path}: {reason}") for item in chunk.items
    ]


def merge(layout: Layout, planned: list[chunks.Chunk], config: PipelineConfig) -> dict:
    """labels.parquet and status.parquet from the planned chunks, plus ingest's rejections."""
    rejected = [
        _status(item.pano_id, item.path, "failed", reason)
        for item, reason in layout.rejected_panoramas()
    ]
    merged = {
        "status": chunks.merged_table(
            layout.chunks_dir("render"),
            planned,
            "status.parquet",
            tables.RENDER_STATUS,
            ["path"],
            rejected,
            failed_rows,
        )
    }
    for name, schema in output_tables(config).items():
        merged[name] = chunks.merged_table(
            layout.chunks_dir("render"), planned, f"{name}.parquet", schema, SORT_KEYS[name]
        )
    for name, table in merged.items():
        tables.write_arrow(layout.render_table(name), table)
    status = merged["status"]
    labels = merged["labels"]
    counts = status.group_by("status").aggregate([("pano_id", "count")]).to_pylist()
    return {
        "panoramas": {c["status"]: c["pano_id_count"] for c in counts},
        "views": labels.num_rows,
        "pairs": merged["cross_view"].num_rows,
        "groups": len(set(merged["photography"]["group_id"].to_pylist())),
        **(
            {"sequences": len(set(merged["sequences"]["sequence_id"].to_pylist()))}
            if "sequences" in merged
            else {}
        ),
        "views_invalid": int(pc.sum(status["views_invalid"]).as_py() or 0),
    }


class Render(Stage):
    name = "render"
    reads = ("ingest", "align")
    chunked = True

    def run(self, ctx: Context) -> dict:
        return render(ctx)

    def status(self, ctx: Context) -> dict:
        try:
            planned = aligned_plan(ctx)
        except MissingInput:  # align not finished: nothing of render can be done yet
            planned = chunks.panorama_chunks(ctx.layout, ctx.config)
        return chunk_status(ctx.layout.chunks_dir("render"), planned, "status.parquet")


STAGE = Render()

"""Commands that run stages on an output folder: `run`, `status`, one command per stage, and
`export` (the dataset in another format). Each builds one `Context` and calls the registry."""

from __future__ import annotations

import math
from pathlib import Path

import click
import numpy as np

from puffin4m import pipeline
from puffin4m.cli.app import echo_json, main
from puffin4m.cli.options import (
    angle_options,
    answer_options,
    apply,
    config_option,
    executor_options,
    out_and_dest,
    out_folder,
    pano_dir_option,
    resolve_out,
    retry_failed_option,
    shard_option,
    staged,
    with_section,
    work_dir_option,
)
from puffin4m.engine.errors import BadArguments, MissingInput, UserError
from puffin4m.engine.stage import Inputs, format_status
from puffin4m.geometry.camera import Camera
from puffin4m.geometry.perspective_fields import camera_map
from puffin4m.imaging.panorama_io import PanoramaError, read_panorama, write_image
from puffin4m.imaging.renderer import render_views
from puffin4m.outputs import WRITERS
from puffin4m.stages import render as render_stage
from puffin4m.stages import shards as shards_stage

dataset_options = apply(config_option(), executor_options)


def _ingest_if_asked(ctx: pipeline.Context) -> None:
    """Ingest --pano-dir into OUT first, or insist that an ingest table is already there."""
    if ctx.inputs.pano_dir is not None:
        echo_json(pipeline.run_one("ingest", ctx))
    elif not ctx.layout.panoramas_table.exists():
        raise MissingInput(
            f"no {ctx.layout.panoramas_table}: give --pano-dir (or run `puffin4m ingest` "
            "first), or --pano for one panorama"
        )


@main.command()
@pano_dir_option
@out_folder()
@dataset_options
@click.option("--source", help="Where the panoramas come from (stored per panorama).")
@click.option("--license", "license_", help="Their licence, e.g. an SPDX identifier.")
@click.option(
    "--meta",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="CSV of per-panorama columns, keyed by a 'path' or 'file' column.",
)
def ingest(pano_dir, out, config, executor, source, license_, meta):
    """Find, hash and validate panoramas into OUT/ingest/panoramas.parquet."""
    if pano_dir is None:
        raise BadArguments("ingest needs the folder of panoramas: --pano-dir DIR")
    inputs = Inputs(pano_dir, source, license_, meta)
    ctx = pipeline.context(out, config, executor=executor, inputs=inputs)
    echo_json(pipeline.run_one("ingest", ctx))


@main.command()
@pano_dir_option
@out_folder()
@dataset_options
@shard_option
@retry_failed_option
@answer_options(batch=False)
@click.option("--source", help="Where the panoramas come from (stored per panorama).")
@click.option("--license", "license_", help="Their licence, e.g. an SPDX identifier.")
@click.option(
    "--meta",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="CSV of per-panorama columns (source, license, scene, ...), keyed by a 'path' or "
    "'file' column.",
)
def run(pano_dir, out, config, executor, shard, retry_failed, answers, source, license_, meta):
    """Every stage in order, from panoramas to shards (resumable: re-run to finish).

    With --endpoint and models, the caption stage runs too and the aesthetic stage asks the
    caption model; without, samples carry the camera texts and prompts with captions marked
    absent, and the photography groups are labelled (by the offline heuristic, which measures
    image statistics) only when the config asks for it with [aesthetic] offline = true.
    """
    if pano_dir is None:
        raise BadArguments("run needs the folder of panoramas: --pano-dir DIR")
    ctx = pipeline.context(
        out,
        config,
        executor=executor,
        shard=shard,
        retry_failed=retry_failed,
        inputs=Inputs(pano_dir, source, license_, meta),
        answers=answers if answers.given else None,
    )
    echo_json(pipeline.run(ctx))


@main.command()
@out_folder(exists=True, writes=False)
@config_option()
def status(out, config):
    """Per stage: done, failed (reasons counted) and pending."""
    click.echo(format_status(pipeline.status(pipeline.context(out, config))))


@main.command("split")
@out_folder(exists=True)
@dataset_options
def split_command(out, config, executor):
    """Hold out panoramas for the benchmarks (seeded hash of the id; near duplicates together)."""
    echo_json(pipeline.run_one("split", pipeline.context(out, config, executor=executor)))


def _alignment_json(path: Path, row: dict) -> dict:
    """An alignments row as `align --pano` prints it: rotation 3x3 row-major, angles in degrees."""
    degrees = lambda radians: None if radians is None else math.degrees(radians)
    rotation = row["rotation"]
    return {
        "file": str(path),
        "pano_id": row["pano_id"],
        "status": row["status"],
        "reason": row["reason"],
        "rotation": None if rotation is None else np.reshape(rotation, (3, 3)).tolist(),
        "up": row["up"],
        "tilt_deg": degrees(row["tilt"]),
        "confidence": row["confidence"],
        "uncertainty_deg": degrees(row["uncertainty"]),
        "lines": row["lines"],
        "vertical_lines": row["vertical_lines"],
        "method": {"name": row["method"], "version": row["method_version"]},
    }


@main.command()
@click.option(
    "--pano",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Print the alignment of this one panorama as JSON.",
)
@pano_dir_option
@out_folder(required=False)
@dataset_options
@shard_option
@click.option(
    "--write-aligned",
    is_flag=True,
    default=None,
    help="Also write the upright panoramas (OUT/align/chunks/<chunk>/aligned/).",
)
def align(pano, pano_dir, out, config, executor, shard, write_aligned):
    """Gravity from line segments and vanishing points: R_align per panorama.

    Either one --pano, printed as JSON (rotation with d_world = rotation @ d_pano, up in the
    panorama's frame, tilt_deg, confidence, lines, status ok / no_structure / failed, method),
    or every panorama of --pano-dir (or of an existing OUT/ingest table) into
    OUT/align/alignments.parquet, which render reads.
    """
    from puffin4m.engine.storage import file_sha256
    from puffin4m.stages import align as align_stage
    from puffin4m.stages.ingest import PANO_ID_HEX

    if pano is not None:
        if pano_dir is not None or out is not None:
            raise BadArguments("--pano prints one panorama's alignment: no --pano-dir or --out")
        pano_id = file_sha256(pano)[:PANO_ID_HEX]
        echo_json(_alignment_json(pano, align_stage.measure(pano_id, str(pano), config)[1]))
        return
    if out is None:
        raise BadArguments(
            "give --pano FILE, or --out OUT (with --pano-dir, or after `puffin4m ingest`)"
        )
    config = with_section(config, "align", write_aligned=write_aligned)
    ctx = pipeline.context(out, config, executor=executor, shard=shard, inputs=Inputs(pano_dir))
    _ingest_if_asked(ctx)
    echo_json(pipeline.run_one("align", ctx))


@main.command()
@pano_dir_option
@click.option(
    "--out", help="Output folder (a path or a URL), or with --pano the image file (a path)."
)
@work_dir_option
@dataset_options
@shard_option
@retry_failed_option
@click.option(
    "--pano",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Render a single view of this panorama into the image file --out.",
)
@angle_options("roll", "pitch", "vfov", "yaw")
@click.option("--size", default="512x512", show_default=True, help="Single view size WxH.")
def render(
    pano_dir,
    out,
    work_dir,
    config,
    executor,
    shard,
    retry_failed,
    pano,
    roll,
    pitch,
    vfov,
    yaw,
    size,
):
    """Render perspective crops with exact camera labels.

    Either every panorama of --pano-dir (or of an existing OUT/ingest table) into OUT/render
    (labels.parquet, status.parquet, chunks/), or one view of --pano into the image file --out
    (format from its extension).
    """
    if pano is None:
        with staged(resolve_out(out, None, required=True, exists=False), work_dir, True) as folder:
            ctx = pipeline.context(
                folder,
                config,
                executor=executor,
                shard=shard,
                retry_failed=retry_failed,
                inputs=Inputs(pano_dir),
            )
            _ingest_if_asked(ctx)
            echo_json(pipeline.run_one("render", ctx))
        return
    if pano_dir is not None:
        raise BadArguments("give --pano-dir (a dataset) or --pano (one view), not both")
    if None in (roll, pitch, vfov) or out is None:
        raise BadArguments("a single view needs --roll, --pitch, --vfov and --out FILE")
    width, height = _size(size)
    out = Path(out)
    try:
        panorama = read_panorama(pano, config.limits, config.tonemap)
    except PanoramaError as error:
        raise UserError(str(error)) from error
    camera = Camera(roll, pitch, yaw, vfov, width, height)
    (view,) = render_views(render_stage.panorama_image(panorama), [camera])
    write_image(out, view, quality=config.render.jpeg_quality)


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 512x512, got {text!r}")
    if width < 1 or height < 1:
        raise click.BadParameter(f"size must be positive, got {text!r}")
    return width, height


@main.command("perspective-field")
@angle_options("roll", "pitch", "vfov")
@click.option("--width", type=int, default=512, show_default=True)
@click.option("--height", type=int, default=512, show_default=True)
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    help="With --roll/--pitch/--vfov the map file (.npy) of one camera, else the output folder "
    "whose rendered views get maps.",
)
@click.option("--png", type=click.Path(path_type=Path), help="Also write a preview image.")
@click.option("--float32", "as_float32", is_flag=True, help="Store float32 instead of float16.")
@click.option(
    "--views",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="The output folder whose rendered views get maps (the same as --out OUT).",
)
@dataset_options
@shard_option
def perspective_field(
    roll, pitch, vfov, width, height, out, png, as_float32, views, config, executor, shard
):
    """Camera maps (Perspective Fields): up_x, up_y, latitude, divided by pi/2, channel first."""
    from puffin4m.inspect.visualize import camera_map_preview

    dtype = "float32" if as_float32 else "float16"
    single = roll is not None or pitch is not None or vfov is not None
    if not single:
        out = resolve_out(out, views, required=True, exists=True)
        config = with_section(config, "perspective_field", dtype=dtype)
        ctx = pipeline.context(out, config, executor=executor, shard=shard)
        echo_json(pipeline.run_one("perspective_field", ctx))
        return
    if None in (roll, pitch, vfov) or (out is None and png is None):
        raise BadArguments("give --roll, --pitch, --vfov and --out/--png, or --out OUT")
    cmap = camera_map(roll, pitch, vfov, width, height, dtype=np.dtype(dtype))
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        np.save(out, cmap)
    if png is not None:
        write_image(png, camera_map_preview(cmap))


@main.command()
@out_folder(exists=True)
@answer_options()
@click.option(
    "--passes", help="Comma-separated passes to run (default: the config's [caption] passes)."
)
@click.option(
    "--concurrency",
    type=click.IntRange(min=1),
    help="Requests in flight (default: the config's [caption] concurrency, 16).",
)
@retry_failed_option
@config_option("Pipeline config (TOML) with a [caption] section.")
def caption(out, answers, passes, concurrency, retry_failed, config):
    """Captions, distilled captions and spatial reasoning of every view into OUT/caption.

    Answers come from --endpoint, or go through batch files (--export-batch, then
    --import-batch). A rerun sends nothing that is already answered in OUT/caption/cache.jsonl.
    """
    chosen = tuple(p.strip() for p in passes.split(",")) if passes else None
    config = with_section(config, "caption", passes=chosen, concurrency=concurrency)
    ctx = pipeline.context(out, config, retry_failed=retry_failed, answers=answers)
    echo_json(pipeline.run_one("caption", ctx))


@main.command()
@out_folder(exists=True)
@answer_options()
@click.option(
    "--offline",
    is_flag=True,
    help="Score with the offline heuristic (image statistics, named in every label) "
    "instead of a model.",
)
@retry_failed_option
@config_option("Pipeline config (TOML): [aesthetic], and [caption] for the client settings.")
@executor_options
def aesthetic(out, answers, offline, retry_failed, config, executor):
    """Score every photography view on the four aesthetic criteria, vote for the best view of
    each group, and write the photographic-guidance labels into OUT/aesthetic.

    Scores come from --endpoint, or through batch files (--export-batch, then --import-batch),
    from the model named by --model; or from --offline. A rerun sends nothing that is already
    answered in OUT/aesthetic/cache.jsonl.
    """
    if offline and answers.given:
        raise BadArguments("--offline scores without a model: no --endpoint or batch files")
    if not offline and not answers.given:
        raise BadArguments(
            "give --endpoint (or --export-batch / --import-batch) with --model, or --offline"
        )
    config = with_section(config, "aesthetic", offline=offline or None)
    ctx = pipeline.context(
        out,
        config,
        executor=executor,
        retry_failed=retry_failed,
        answers=answers if answers.given else None,
    )
    echo_json(pipeline.run_one("aesthetic", ctx))


@main.command("shards")
@out_folder()
@dataset_options
@click.option(
    "--with-camera-maps/--without-camera-maps",
    default=None,
    help="Put camera.npy in every sample (default: the config's shards section).",
)
def shards_command(out, config, executor, with_camera_maps):
    """Join rendered views (and captions) into WebDataset shards under OUT/shards."""
    config = with_section(config, "shards", with_camera_maps=with_camera_maps)
    echo_json(pipeline.run_one("shards", pipeline.context(out, config, executor=executor)))


@main.command()
@click.option(
    "--layout",
    type=click.Choice(sorted(WRITERS)),
    default="puffin",
    show_default=True,
    help="Target format: puffin (the folders Puffin's released training code reads) or "
    "webdataset (tar shards).",
)
@out_and_dest
@dataset_options
def export(layout, out, dest, config, executor):
    """Export the training samples of OUT into DEST in another tool's format
    (`export --out OUT --dest DEST`, or `export OUT DEST`)."""
    ctx = pipeline.context(out, config, executor=executor)
    echo_json(WRITERS[layout].write(shards_stage.dataset(ctx), dest, config.shards, executor))

"""The `puffin4m` command line: one subcommand per stage plus single-view tools."""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from pathlib import Path

import click
import numpy as np

from puffin4m import pipeline
from puffin4m.benchmarks import build, evaluate
from puffin4m.engine import tables
from puffin4m.engine.chunks import parse_shard
from puffin4m.engine.config import load_config
from puffin4m.engine.executor import KINDS, Executor
from puffin4m.geometry.camera import Camera
from puffin4m.geometry.perspective_fields import camera_map
from puffin4m.geometry.terms import photographic_terms
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import PanoramaError, read_panorama, write_image
from puffin4m.imaging.renderer import render_views
from puffin4m.inspect.visualize import camera_map_preview
from puffin4m.outputs.puffin import export_puffin
from puffin4m.stages import ingest as ingest_stage
from puffin4m.stages import perspective_field as perspective_field_stage
from puffin4m.stages import render as render_stage
from puffin4m.stages import shards as shards_stage
from puffin4m.stages import split as split_stage


def _angles(degrees: bool, **values: float) -> dict[str, float]:
    """Angles from the command line in radians (given in degrees with --degrees)."""
    return {k: math.radians(v) if degrees else v for k, v in values.items()}


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 512x512, got {text!r}")
    if width < 1 or height < 1:
        raise click.BadParameter(f"size must be positive, got {text!r}")
    return width, height


def _echo_json(data: dict) -> None:
    click.echo(json.dumps(data, indent=2))


def _ingest_if_asked(pano_dir, out, config, executor) -> None:
    """Ingest --pano-dir into OUT first, or insist that an ingest table is already there."""
    if pano_dir is not None:
        _echo_json(ingest_stage.run(pano_dir, out, config, executor))
    elif not ingest_stage.table_path(out).exists():
        raise click.UsageError(
            f"no {ingest_stage.table_path(out)}: give --pano-dir (or run "
            "`puffin4m ingest` first), or --pano for one panorama"
        )


def _echo_model_stage(run) -> None:
    """Run a stage that asks a model; bad arguments are usage errors, an unreachable or refusing
    endpoint and missing inputs are plain errors."""
    from puffin4m.vlm.client import EndpointError

    try:
        stats = run()
    except ValueError as error:
        raise click.UsageError(str(error))
    except (EndpointError, FileNotFoundError) as error:
        raise click.ClickException(str(error))
    _echo_json(stats)


@click.group()
@click.version_option(package_name="puffin4m")
def main() -> None:
    """Turn 360-degree panoramas into camera-centric vision-language-camera datasets."""


angle_options = [
    click.option("--roll", type=float, help="Roll (radians; degrees with --degrees)."),
    click.option("--pitch", type=float, help="Pitch (radians; degrees with --degrees)."),
    click.option(
        "--vfov", type=float, help="Vertical field of view (radians; degrees with --degrees)."
    ),
    click.option("--degrees", is_flag=True, help="Angles on the command line are in degrees."),
]


def _with(options: list):
    """A decorator applying a list of click options in order."""

    def decorate(command):
        for option in reversed(options):
            command = option(command)
        return command

    return decorate


with_angles = _with(angle_options)


run_options = [
    click.option("--out", required=True, type=click.Path(path_type=Path), help="Output folder."),
    click.option(
        "--config",
        "config_path",
        type=click.Path(exists=True, dir_okay=False),
        help="Pipeline config (TOML), e.g. pipelines/puffin4m.toml.",
    ),
    click.option(
        "--workers",
        type=int,
        default=1,
        show_default=True,
        help="Worker processes (local) or CPUs of a local Ray cluster.",
    ),
    click.option(
        "--executor",
        "executor_kind",
        type=click.Choice(KINDS),
        default="local",
        show_default=True,
        help="Where work runs.",
    ),
    click.option("--ray-address", help="Address of a running Ray cluster (with --executor ray)."),
]


def with_run_options(command):
    """--out, --config and where work runs; passes `out`, `config` and `executor` instead."""

    @functools.wraps(command)
    def wrapper(*args, config_path, workers, executor_kind, ray_address, **kwargs):
        try:
            executor = Executor(executor_kind, workers, ray_address)
            config = load_config(config_path)
        except ValueError as error:
            raise click.UsageError(str(error))
        return command(*args, config=config, executor=executor, **kwargs)

    return _with(run_options)(wrapper)


model_options = [
    click.option(
        "--endpoint",
        help="Base URL of an OpenAI-compatible API (vLLM, SGLang or a "
        "hosted one), e.g. http://localhost:8000/v1.",
    ),
    click.option(
        "--model", help="Model of every pass, unless a --model-<pass> option names another."
    ),
    click.option("--model-caption", help="Model of the caption pass (a vision-language model)."),
    click.option("--model-distill", help="Model of the distill pass (text only)."),
    click.option(
        "--model-reasoning", help="Model of the reasoning pass (a vision-language model)."
    ),
    click.option(
        "--api-key-env",
        help="Environment variable holding the API key (default: OPENAI_API_KEY, when it is set).",
    ),
]


def with_model_options(command):
    """The endpoint and models options; passes `endpoint`, `models` (pass -> model) and
    `api_key` instead."""

    @functools.wraps(command)
    def wrapper(*args, model, model_caption, model_distill, model_reasoning, api_key_env, **kwargs):
        api_key = os.environ.get(api_key_env or "OPENAI_API_KEY")
        if api_key_env and not api_key:
            raise click.UsageError(f"the environment variable {api_key_env} is not set")
        per_pass = {
            "caption": model_caption,
            "distill": model_distill,
            "reasoning": model_reasoning,
        }
        models = {name: chosen or model for name, chosen in per_pass.items() if chosen or model}
        return command(*args, models=models, api_key=api_key, **kwargs)

    return _with(model_options)(wrapper)


batch_options = [
    click.option(
        "--export-batch",
        type=click.Path(dir_okay=False, path_type=Path),
        help="Write the requests not answered yet to this OpenAI Batch JSONL file "
        "instead of asking an endpoint.",
    ),
    click.option(
        "--import-batch",
        type=click.Path(exists=True, dir_okay=False, path_type=Path),
        help="Record the answers of this batch output file (OpenAI Batch or vLLM run_batch).",
    ),
    click.option(
        "--retry-failed", is_flag=True, help="Ask again the requests whose answers were rejected."
    ),
]


with_batch_options = _with(batch_options)


shard_option = click.option(
    "--shard",
    callback=lambda ctx, param, value: _shard(value),
    help="Do only chunk slice I of N (a job array); merge later by running without --shard.",
)


def _shard(value):
    try:
        return parse_shard(value)
    except ValueError as error:
        raise click.BadParameter(str(error))


@main.command()
@click.option(
    "--pano-dir",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Folder of panoramas (searched recursively).",
)
@with_run_options
@click.option("--source", help="Where the panoramas come from (stored per panorama).")
@click.option("--license", "license_", help="Their licence, e.g. an SPDX identifier.")
@click.option(
    "--meta",
    type=click.Path(exists=True, dir_okay=False),
    help="CSV of per-panorama columns, keyed by a 'path' or 'file' column.",
)
def ingest(pano_dir, out, config, executor, source, license_, meta):
    """Find, hash and validate panoramas into OUT/ingest/panoramas.parquet."""
    _echo_json(ingest_stage.run(pano_dir, out, config, executor, source, license_, meta))


@main.command()
@click.option(
    "--pano-dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    required=True,
    help="Folder of panoramas (searched recursively).",
)
@with_run_options
@shard_option
@click.option("--retry-failed", is_flag=True, help="Redo the chunks of panoramas that failed.")
@with_model_options
def run(pano_dir, out, config, executor, shard, retry_failed, endpoint, models, api_key):
    """Every stage in order, from panoramas to shards (resumable: re-run to finish).

    With --endpoint and models, the caption stage runs too; without, samples carry the camera
    texts and prompts with captions marked absent.
    """
    model = pipeline.ModelEndpoint(endpoint, models, api_key) if endpoint else None
    _echo_json(pipeline.run(pano_dir, out, config, executor, shard, retry_failed, model))


@main.command("shards")
@with_run_options
@click.option(
    "--with-camera-maps/--without-camera-maps",
    default=None,
    help="Put camera.npy in every sample (default: the config's shards section).",
)
def shards_command(out, config, executor, with_camera_maps):
    """Join rendered views (and captions) into WebDataset shards under OUT/shards."""
    _echo_json(shards_stage.run(out, config, executor, with_camera_maps))


@main.command()
@click.option(
    "--layout",
    type=click.Choice(["puffin"]),
    default="puffin",
    show_default=True,
    help="Target layout: the folders Puffin's released training code reads.",
)
@click.argument("out", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("dest", type=click.Path(file_okay=False, path_type=Path))
def export(layout, out, dest):
    """Export the training views of OUT into DEST in another tool's layout."""
    _echo_json(export_puffin(out, dest))


@main.command()
@click.argument("out", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--config", "config_path", type=click.Path(exists=True, dir_okay=False))
def status(out, config_path):
    """Per stage: done, failed (reasons counted) and pending."""
    click.echo(pipeline.format_status(pipeline.status(out, load_config(config_path))))


@main.command()
@click.option(
    "--pano-dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Ingest and render every panorama in this folder (recursively).",
)
@with_run_options
@shard_option
@click.option("--retry-failed", is_flag=True, help="Redo the chunks of panoramas that failed.")
@click.option(
    "--pano",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Render a single view of this panorama into the image file --out.",
)
@with_angles
@click.option("--yaw", type=float, default=0.0, help="Yaw (radians; degrees with --degrees).")
@click.option("--size", default="512x512", show_default=True, help="Single view size WxH.")
def render(
    pano_dir,
    out,
    config,
    executor,
    shard,
    retry_failed,
    pano,
    roll,
    pitch,
    vfov,
    degrees,
    yaw,
    size,
):
    """Render perspective crops with exact camera labels.

    Either every panorama of --pano-dir (or of an existing OUT/ingest table) into OUT/render
    (labels.parquet, status.parquet, chunks/), or one view of --pano into the image file --out
    (format from its extension).
    """
    if pano is None:
        _ingest_if_asked(pano_dir, out, config, executor)
        _echo_json(render_stage.run(out, config, executor, shard, retry_failed))
        return
    if pano_dir is not None:
        raise click.UsageError("give --pano-dir (a dataset) or --pano (one view), not both")
    if None in (roll, pitch, vfov):
        raise click.UsageError("a single view needs --roll, --pitch and --vfov")
    angles = _angles(degrees, roll=roll, pitch=pitch, yaw=yaw, vfov=vfov)
    width, height = _size(size)
    try:
        panorama = read_panorama(pano, config.limits, config.tonemap)
    except PanoramaError as error:
        raise click.ClickException(str(error))
    camera = Camera(angles["roll"], angles["pitch"], angles["yaw"], angles["vfov"], width, height)
    (view,) = render_views(render_stage.panorama_image(panorama), [camera])
    write_image(out, view, quality=config.render.jpeg_quality)


@main.command("perspective-field")
@with_angles
@click.option("--width", type=int, default=512, show_default=True)
@click.option("--height", type=int, default=512, show_default=True)
@click.option("--out", type=click.Path(path_type=Path), help="Map file (.npy) of one camera.")
@click.option("--png", type=click.Path(path_type=Path), help="Also write a preview image.")
@click.option("--float32", "as_float32", is_flag=True, help="Store float32 instead of float16.")
@click.option(
    "--views",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Write the map of every view rendered into this output folder.",
)
@click.option("--config", "config_path", type=click.Path(exists=True, dir_okay=False))
@click.option("--workers", type=int, default=1, show_default=True)
@shard_option
def perspective_field(
    roll,
    pitch,
    vfov,
    degrees,
    width,
    height,
    out,
    png,
    as_float32,
    views,
    config_path,
    workers,
    shard,
):
    """Camera maps (Perspective Fields): up_x, up_y, latitude, divided by pi/2, channel first."""
    dtype = "float32" if as_float32 else "float16"
    if views is not None:
        _echo_json(
            perspective_field_stage.run(
                views, load_config(config_path), Executor("local", workers), shard, dtype
            )
        )
        return
    if None in (roll, pitch, vfov) or (out is None and png is None):
        raise click.UsageError("give --roll, --pitch, --vfov and --out/--png, or --views OUT")
    angles = _angles(degrees, roll=roll, pitch=pitch, vfov=vfov)
    cmap = camera_map(
        angles["roll"], angles["pitch"], angles["vfov"], width, height, dtype=np.dtype(dtype)
    )
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        np.save(out, cmap)
    if png is not None:
        write_image(png, camera_map_preview(cmap))


@main.command()
@with_angles
@click.option(
    "--vocabulary",
    default="paper",
    show_default=True,
    help="Term vocabulary: 'paper', 'content' or a TOML file.",
)
def terms(roll, pitch, vfov, degrees, vocabulary):
    """The photographic terms of a camera (the paper's Table A1)."""
    if None in (roll, pitch, vfov):
        raise click.UsageError("give --roll, --pitch and --vfov")
    angles = _angles(degrees, roll=roll, pitch=pitch, vfov=vfov)
    try:
        _echo_json(photographic_terms(**angles, vocabulary=vocabulary))
    except ValueError as error:
        raise click.ClickException(str(error))


@main.command("synth")
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Folder to fill.")
@click.option("--width", type=int, default=2048, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
def synth_command(out, width, seed):
    """Write the embedded demo panoramas (procedural rooms and outdoor scenes)."""
    panoramas = synth.demo_set(width, seed)
    for name, image in panoramas:
        write_image(out / name, image)
    click.echo(f"{len(panoramas)} panoramas in {out}")


@main.command()
@click.option(
    "--write",
    "folder",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write the schema documents into this folder (default: print them).",
)
def schemas(folder):
    """JSON documents describing every table the tool writes."""
    for name, text in tables.schema_documents().items():
        if folder is None:
            click.echo(f"# {name}\n{text}")
        else:
            folder.mkdir(parents=True, exist_ok=True)
            (folder / name).write_text(text)


# ---- held-out split, benchmarks and their scorers ------------------------------------------


@main.command("split")
@with_run_options
def split_command(out, config, executor):
    """Hold out panoramas for the benchmarks (seeded hash of the id; near duplicates together)."""
    _echo_json(split_stage.run(out, config, executor))


@main.group()
def bench():
    """Build the Puffin-Und and Puffin-Gen benchmarks from held-out panoramas."""


def _bench_build_command(kind: str):
    @bench.command(
        f"build-{kind}",
        help=f"Build {build.TITLES[kind]} from the held-out "
        "panoramas of OUT into DEST, stratified over the term cells.",
    )
    @click.argument("out", type=click.Path(exists=True, file_okay=False, path_type=Path))
    @click.argument("dest", type=click.Path(file_okay=False, path_type=Path))
    @click.option(
        "--n",
        "count",
        type=click.IntRange(min=1),
        default=build.DEFAULT_COUNTS[kind],
        show_default=True,
        help="Samples, spread evenly over the term cells.",
    )
    @click.option(
        "--config",
        "config_path",
        type=click.Path(exists=True, dir_okay=False),
        help="Pipeline config (TOML): sampling ranges, crop size, vocabulary, seed.",
    )
    @click.option("--seed", type=int, help="Seed of the cameras (default: the config's).")
    def command(out, dest, count, config_path, seed):
        config = load_config(config_path)
        if seed is not None:
            config = dataclasses.replace(config, seed=seed)
        try:
            summary = build.build(out, dest, kind, count, config)
        except FileNotFoundError as error:
            raise click.ClickException(str(error))
        if summary["shortfall"]:
            click.echo(
                f"warning: {summary['shortfall']} of {count} samples missing in "
                f"{summary['cells_short']} cells; see {dest / 'benchmark.json'}",
                err=True,
            )
        _echo_json(summary)

    return command


for _kind in build.DEFAULT_COUNTS:
    _bench_build_command(_kind)


@main.group("eval")
def eval_group():
    """Score predictions on Puffin-Und and Puffin-Gen."""


def _eval_command(kind: str, images_help: str):
    @eval_group.command(
        kind,
        help=f"Score predictions on {build.TITLES[kind]}: a CSV of "
        "cameras.csv's columns, JSONL of model outputs, or a folder of camera "
        "maps (.npy).",
    )
    @click.option(
        "--gt",
        required=True,
        type=click.Path(exists=True, dir_okay=False, path_type=Path),
        help="The benchmark's cameras.csv.",
    )
    @click.option(
        "--pred",
        required=True,
        type=click.Path(exists=True, path_type=Path),
        help="Predictions: .csv, .jsonl/.json, or a folder of .npy camera maps.",
    )
    @click.option(
        "--unclipped", is_flag=True, help="AUC without GeoCalib's clip of errors below 1 degree."
    )
    @click.option("--json", "as_json", is_flag=True, help="Print JSON instead of Markdown.")
    @click.option(
        "--out",
        type=click.Path(file_okay=False, path_type=Path),
        help="Write scores.json, scores.md and PNG plots into this folder.",
    )
    @click.option(
        "--images", type=click.Path(exists=True, file_okay=False, path_type=Path), help=images_help
    )
    @click.option(
        "--horizons",
        type=click.IntRange(min=0),
        default=4,
        show_default=True,
        help="Images drawn with their true and predicted horizons (with --out).",
    )
    def command(gt, pred, unclipped, as_json, out, images, horizons):
        try:
            truth = evaluate.read_cameras_csv(gt)
            found = evaluate.read_predictions(pred)
        except (ValueError, json.JSONDecodeError) as error:
            raise click.ClickException(str(error))
        scores = evaluate.score(truth, found, with_fields=kind == "gen")
        report = evaluate.summarize(scores, build.TITLES[kind], clipped=not unclipped)
        if out is not None:
            if images is None and kind == "und" and (gt.parent / "images").is_dir():
                images = gt.parent / "images"
            evaluate.write_report(out, report, scores, images, horizons)
        click.echo(json.dumps(report, indent=2) if as_json else evaluate.markdown(report))

    return command


_eval_command("und", "Images to draw horizons on (default: images/ beside --gt).")
_eval_command("gen", "The generated images, to draw horizons on.")


@main.command()
@click.argument("out", type=click.Path(exists=True, file_okay=False, path_type=Path))
@with_model_options
@click.option(
    "--passes", help="Comma-separated passes to run (default: caption,distill,reasoning)."
)
@click.option(
    "--concurrency",
    type=click.IntRange(min=1),
    help="Requests in flight (default: the config's [caption] concurrency, 16).",
)
@with_batch_options
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Pipeline config (TOML) with a [caption] section.",
)
@click.option(
    "--prompts",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Prompt templates folder (default: $PUFFIN4M_PROMPTS, else prompts/ of the checkout).",
)
def caption(
    out,
    endpoint,
    models,
    api_key,
    passes,
    concurrency,
    export_batch,
    import_batch,
    retry_failed,
    config_path,
    prompts,
):
    """Captions, distilled captions and spatial reasoning of every view into OUT/caption.

    Answers come from --endpoint, or go through batch files (--export-batch, then
    --import-batch). A rerun sends nothing that is already answered in OUT/caption/cache.jsonl.
    """
    from puffin4m.stages import caption as caption_stage
    from puffin4m.text.passes import PASS_ORDER

    config = load_config(config_path)
    if concurrency is not None:
        config = dataclasses.replace(
            config, caption=dataclasses.replace(config.caption, concurrency=concurrency)
        )
    _echo_model_stage(
        lambda: caption_stage.run(
            out,
            config,
            models,
            [p.strip() for p in passes.split(",")] if passes else PASS_ORDER,
            endpoint=endpoint,
            api_key=api_key,
            export_batch=export_batch,
            import_batch=import_batch,
            retry_failed=retry_failed,
            prompts=prompts,
        )
    )


# ---- pictures of a dataset: contact sheets and the HTML report -----------------------------

sheet_count_option = click.option(
    "--n",
    "count",
    type=click.IntRange(min=1),
    default=64,
    show_default=True,
    help="Views per sheet (pairs and groups fill a sheet of about as many views).",
)
sheet_seed_option = click.option(
    "--seed", type=int, default=0, show_default=True, help="Seed of the draw of views."
)


@main.command()
@click.argument("out", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--out",
    "dest",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Sheet image (default OUT/report/sheet.jpg); the cross-view and photography "
    "sheets go beside it as <name>-cross_view.jpg and <name>-photography.jpg.",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Pipeline config (TOML) the run used: its term vocabulary names the pairs' "
    "and groups' cameras.",
)
@sheet_count_option
@sheet_seed_option
def preview(out, dest, config_path, count, seed):
    """Contact sheets of random views, each with its horizon, vertical vanishing point, terms
    and camera map drawn from its labels; cross-view pairs and photography groups too."""
    # imported here: matplotlib loads only for the picture commands
    from puffin4m.inspect.preview import write_sheets

    written = write_sheets(
        out,
        dest or out / "report" / "sheet.jpg",
        count,
        seed,
        load_config(config_path).render.vocabulary,
    )
    if not written:
        raise click.ClickException(f"nothing to preview in {out}: no rendered views yet")
    for path in written:
        click.echo(path)


@main.command()
@click.argument("out", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--out",
    "dest",
    type=click.Path(dir_okay=False, path_type=Path),
    help="HTML file (default OUT/report/report.html).",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Pipeline config (TOML) the run used: its sampling ranges are drawn.",
)
@sheet_count_option
@sheet_seed_option
def report(out, dest, config_path, count, seed):
    """One self-contained HTML page: stages, failures, camera distributions, term cells,
    upsampling, alignment, captions and contact sheets (loads with no network access)."""
    from puffin4m.inspect.report import write_report

    try:
        click.echo(
            write_report(
                out, dest or out / "report" / "report.html", load_config(config_path), count, seed
            )
        )
    except ValueError as error:
        raise click.ClickException(str(error))


# ---- gravity alignment ------------------------------------------------------------------------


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


def _with_options(options):
    def decorate(command):
        for option in reversed(options):
            command = option(command)
        return command

    return decorate


@main.command()
@click.option(
    "--pano",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Print the alignment of this one panorama as JSON.",
)
@click.option(
    "--pano-dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Ingest, then align every panorama in this folder (recursively).",
)
@click.option("--out", type=click.Path(path_type=Path), help="Output folder (not with --pano).")
@_with_options(run_options[1:])
@shard_option
@click.option(
    "--write-aligned",
    is_flag=True,
    help="Also write the upright panoramas (OUT/align/chunks/<chunk>/aligned/).",
)
def align(
    pano, pano_dir, out, config_path, workers, executor_kind, ray_address, shard, write_aligned
):
    """Gravity from line segments and vanishing points: R_align per panorama.

    Either one --pano, printed as JSON (rotation with d_world = rotation @ d_pano, up in the
    panorama's frame, tilt_deg, confidence, lines, status ok / no_structure / failed, method),
    or every panorama of --pano-dir (or of an existing OUT/ingest table) into
    OUT/align/alignments.parquet, which render reads.
    """
    from puffin4m.imaging.panorama_io import file_sha256
    from puffin4m.stages import align as align_stage

    try:
        config, executor = load_config(config_path), Executor(executor_kind, workers, ray_address)
    except ValueError as error:
        raise click.UsageError(str(error))
    if pano is not None:
        if pano_dir is not None or out is not None:
            raise click.UsageError("--pano prints one panorama's alignment: no --pano-dir or --out")
        pano_id = file_sha256(pano)[: ingest_stage.PANO_ID_HEX]
        _echo_json(_alignment_json(pano, align_stage.measure(pano_id, str(pano), config)[1]))
        return
    if out is None:
        raise click.UsageError(
            "give --pano FILE, or --out OUT (with --pano-dir, or after `puffin4m ingest`)"
        )
    _ingest_if_asked(pano_dir, out, config, executor)
    _echo_json(align_stage.run(out, config, executor, shard, write_aligned))


# ---- aesthetic scores and photographic-guidance labels ---------------------------------------


@main.command()
@click.argument("out", type=click.Path(exists=True, file_okay=False, path_type=Path))
@with_model_options
@click.option(
    "--offline",
    is_flag=True,
    help="Score with the offline heuristic (image statistics, named in every label) "
    "instead of a model.",
)
@with_batch_options
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Pipeline config (TOML): [aesthetic], and [caption] for the client settings.",
)
@click.option(
    "--workers", type=int, default=1, show_default=True, help="Processes of the offline scorer."
)
@click.option(
    "--prompts",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Prompt templates folder (default: $PUFFIN4M_PROMPTS, else prompts/ of the checkout).",
)
def aesthetic(
    out,
    endpoint,
    models,
    api_key,
    offline,
    export_batch,
    import_batch,
    retry_failed,
    config_path,
    workers,
    prompts,
):
    """Score every photography view on the four aesthetic criteria, vote for the best view of
    each group, and write the photographic-guidance labels into OUT/aesthetic.

    Scores come from --endpoint, or through batch files (--export-batch, then --import-batch),
    from the model named by --model; or from --offline. A rerun sends nothing that is already
    answered in OUT/aesthetic/cache.jsonl.
    """
    from puffin4m.stages import aesthetic as aesthetic_stage

    from_model = any(s is not None for s in (endpoint, export_batch, import_batch))
    if offline and from_model:
        raise click.UsageError("--offline scores without a model: no --endpoint or batch files")
    if not offline and not from_model:
        raise click.UsageError(
            "give --endpoint (or --export-batch / --import-batch) with --model, or --offline"
        )
    _echo_model_stage(
        lambda: aesthetic_stage.run(
            out,
            load_config(config_path),
            Executor("local", workers),
            endpoint=endpoint,
            model=aesthetic_stage.scoring_model(models),
            api_key=api_key,
            export_batch=export_batch,
            import_batch=import_batch,
            retry_failed=retry_failed,
            prompts=prompts,
        )
    )

"""Commands of the benchmarks: build Puffin-Und and Puffin-Gen, score predictions on them."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click

from puffin4m.benchmarks import build, evaluate, puffin_compat
from puffin4m.cli.app import echo_json, main
from puffin4m.cli.options import config_option, out_and_dest
from puffin4m.engine.errors import BadArguments


@main.group()
def bench():
    """Build the Puffin-Und and Puffin-Gen benchmarks from held-out panoramas."""


def _bench_build_command(kind: str):
    @bench.command(
        f"build-{kind}",
        help=f"Build {build.TITLES[kind]} from the held-out panoramas of OUT into DEST, "
        "stratified over the term cells (`build-{kind} OUT DEST` or --out OUT --dest DEST).",
    )
    @out_and_dest
    @click.option(
        "--n",
        "count",
        type=click.IntRange(min=1),
        default=build.DEFAULT_COUNTS[kind],
        show_default=True,
        help="Samples, spread evenly over the term cells.",
    )
    @config_option("Pipeline config (TOML): sampling ranges, crop size, vocabulary, seed.")
    @click.option("--seed", type=int, help="Seed of the cameras (default: the config's).")
    def command(out, dest, count, config, seed):
        if seed is not None:
            config = dataclasses.replace(config, seed=seed)
        summary = build.build(out, dest, kind, count, config)
        if summary["shortfall"]:
            click.echo(
                f"warning: {summary['shortfall']} of {count} samples missing in "
                f"{summary['cells_short']} cells; see {dest / 'benchmark.json'}",
                err=True,
            )
        echo_json(summary)

    return command


for _kind in build.DEFAULT_COUNTS:
    _bench_build_command(_kind)


@main.group("eval")
def eval_group():
    """Score predictions on Puffin-Und and Puffin-Gen."""


def _eval_command(kind: str, images_help: str):
    @eval_group.command(
        kind,
        help=f"Score predictions on {build.TITLES[kind]}: a CSV of cameras.csv's columns, "
        "JSONL of model outputs, or a folder of camera maps (.npy).",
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
    def command(gt, pred, unclipped, as_json, out, images, horizons, compat="strict"):
        if compat == "puffin":
            if unclipped or out is not None or images is not None:
                raise BadArguments(
                    "--compat puffin scores as Puffin's scorer does: "
                    "without --unclipped, --out or --images"
                )
            try:
                report = puffin_compat.score(gt, pred, build.TITLES[kind])
            except (ValueError, json.JSONDecodeError) as error:
                raise BadArguments(str(error)) from error
            click.echo(json.dumps(report, indent=2) if as_json else puffin_compat.markdown(report))
            return
        try:
            truth = evaluate.read_cameras_csv(gt)
            found = evaluate.read_predictions(pred)
        except (ValueError, json.JSONDecodeError) as error:
            raise BadArguments(str(error)) from error
        scores = evaluate.score(truth, found, with_fields=kind == "gen")
        report = evaluate.summarize(scores, build.TITLES[kind], clipped=not unclipped)
        if out is not None:
            if images is None and kind == "und" and (gt.parent / "images").is_dir():
                images = gt.parent / "images"
            evaluate.write_report(out, report, scores, images, horizons)
        click.echo(json.dumps(report, indent=2) if as_json else evaluate.markdown(report))

    if kind == "und":
        command = click.option(
            "--compat",
            type=click.Choice(["strict", "puffin"]),
            default="strict",
            show_default=True,
            help="strict: every image counts, failed answers are misses; puffin: as Puffin's "
            "released scorer (unparseable answers become its default camera, images without a "
            "record are left out), for numbers comparable with its tables.",
        )(command)
    return command


_eval_command("und", "Images to draw horizons on (default: images/ beside --gt).")
_eval_command("gen", "The generated images, to draw horizons on.")

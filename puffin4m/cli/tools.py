"""Commands that need no output folder: photographic terms, the demo panoramas, the schemas."""

from __future__ import annotations

import csv
from pathlib import Path

import click

from puffin4m.cli.app import echo_json, main
from puffin4m.cli.options import angle_options
from puffin4m.engine import tables
from puffin4m.engine.errors import BadArguments
from puffin4m.geometry.terms import photographic_terms
from puffin4m.imaging import synth
from puffin4m.imaging.panorama_io import write_image


@main.command()
@angle_options("roll", "pitch", "vfov")
@click.option(
    "--vocabulary",
    default="paper",
    show_default=True,
    help="Term vocabulary: 'paper', 'content' or a TOML file.",
)
def terms(roll, pitch, vfov, vocabulary):
    """The photographic terms of a camera (the paper's Table A1)."""
    if None in (roll, pitch, vfov):
        raise BadArguments("give --roll, --pitch and --vfov")
    try:
        echo_json(photographic_terms(roll=roll, pitch=pitch, vfov=vfov, vocabulary=vocabulary))
    except ValueError as error:
        raise BadArguments(str(error)) from error


@main.command("synth")
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Folder to fill.")
@click.option("--width", type=click.IntRange(min=64), default=2048, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
def synth_command(out, width, seed):
    """Write the embedded demo panoramas (procedural rooms and outdoor scenes) and their
    metadata.csv (source, licence, scene; for --meta)."""
    panoramas = synth.demo_set(width, seed)
    for name, image in panoramas:
        write_image(out / name, image)
    with open(out / "metadata.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, synth.METADATA_COLUMNS)
        writer.writeheader()
        writer.writerows(synth.demo_metadata([name for name, _ in panoramas]))
    click.echo(f"{len(panoramas)} panoramas in {out}, with metadata.csv")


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

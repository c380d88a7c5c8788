"""Commands that make pictures of an output folder: contact sheets and the HTML report.

matplotlib loads only when one of them runs.
"""

from __future__ import annotations

from pathlib import Path

import click

from puffin4m.cli.app import main
from puffin4m.cli.options import (
    config_option,
    file_destination,
    resolve_out,
    staged,
    work_dir_option,
)
from puffin4m.engine import storage
from puffin4m.engine.errors import MissingInput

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


def _out_and_file(
    argument: str | None, out: str | None, file: str | None
) -> tuple[str | Path | None, str | None]:
    """The output folder (a path or a URL) and the file to write. `OUT --out FILE` (OUT as the
    argument) names the file with --out; otherwise --out is the output folder."""
    if argument is not None and out is not None and file is None and out != argument:
        out, file = argument, out
    return resolve_out(out, argument, required=True, exists=True), file


@main.command()
@click.argument("out_argument", required=False)
@click.option("--out", help="Output folder (OUT): a path or a URL (s3://...).")
@work_dir_option
@click.option(
    "--sheet",
    help="Sheet image, a path or a URL (default OUT/report/sheet.jpg); the cross-view and photography "
    "sheets go beside it as <name>-cross_view.jpg and <name>-photography.jpg.",
)
@config_option(
    "Pipeline config (TOML) the run used: its term vocabulary names the pairs' and groups' cameras."
)
@sheet_count_option
@sheet_seed_option
def preview(out_argument, out, work_dir, sheet, config, count, seed):
    """Contact sheets of random views, each with its horizon, vertical vanishing point, terms
    and camera map drawn from its labels; cross-view pairs and photography groups too."""
    from puffin4m.inspect.preview import write_sheets

    given, sheet = _out_and_file(out_argument, out, sheet)
    with staged(given, work_dir, write=True) as out, file_destination(sheet) as local:
        written = write_sheets(
            out, local or out / "report" / "sheet.jpg", count, seed, config.render.vocabulary
        )
    if not written:
        raise MissingInput(f"nothing to preview in {out}: no rendered views yet")
    for path in written:
        click.echo(storage.sibling(sheet, path.name) if storage.is_url(sheet or "") else path)


@main.command()
@click.argument("out_argument", required=False)
@click.option("--out", help="Output folder (OUT): a path or a URL (s3://...).")
@work_dir_option
@click.option(
    "--html",
    help="HTML file, a path or a URL (default OUT/report/report.html).",
)
@config_option("Pipeline config (TOML) the run used: its sampling ranges are drawn.")
@sheet_count_option
@sheet_seed_option
def report(out_argument, out, work_dir, html, config, count, seed):
    """One self-contained HTML page: stages, failures, camera distributions, term cells,
    upsampling, alignment, captions and contact sheets (loads with no network access)."""
    from puffin4m.inspect.report import write_report

    given, html = _out_and_file(out_argument, out, html)
    with staged(given, work_dir, write=True) as out, file_destination(html) as local:
        page = write_report(out, local or out / "report" / "report.html", config, count, seed)
    click.echo(html or page)

"""``legmocap info``: summarise legmocap files."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("info")
@click.argument("files", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.pass_context
def info(ctx: click.Context, files: tuple[Path, ...]) -> None:
    """Summarise FILES: sessions, models, results, PLY scans, landmarks, recordings."""
    from legmocap.cli.main import _fail
    from legmocap.errors import LegmocapError
    from legmocap.pipeline.info import describe_file

    for i, path in enumerate(files):
        if i:
            click.echo("")
        try:
            click.echo(describe_file(path))
        except LegmocapError as exc:
            if ctx.obj.get("debug"):
                raise
            raise click.exceptions.Exit(_fail(exc)) from None

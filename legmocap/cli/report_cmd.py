"""``legmocap report``: one self-contained HTML page about a result file."""

from __future__ import annotations

import click

from legmocap.cli.compare_cmd import cycle_option
from legmocap.cli.main import _fail
from legmocap.errors import LegmocapError


@click.command()
@click.argument("result", type=click.Path(dir_okay=False))
@click.option(
    "--reference",
    "-r",
    type=click.Path(dir_okay=False),
    help="Reference kinematics (.mot/.sto, .trc, .c3d, AnyMoCap, angle .csv, truth .npz).",
)
@click.option(
    "-o",
    "--out",
    "out_html",
    required=True,
    type=click.Path(dir_okay=False),
    help="The HTML page to write (its PNG figures are written beside it).",
)
@click.option("--trial", help="Report only this trial (default: all, or the reference's).")
@click.option(
    "--cycle", default="knee10", show_default=True, callback=cycle_option,
    help="Cycle of the comparison: knee10 (kneeN) or whole.",
)  # fmt: skip
@click.option(
    "--offset", "offset_s", type=float, metavar="S", help="Add S seconds to the reference's times."
)
@click.option(
    "--align", type=click.Choice(["timestamps", "xcorr"]), default="timestamps",
    show_default=True, help="xcorr: find the clock offset from knee flexion.",
)  # fmt: skip
@click.option("--mapping", type=click.Path(dir_okay=False), help="Marker / column mapping file.")
@click.pass_context
def report(
    ctx: click.Context,
    result: str,
    reference: str | None,
    out_html: str,
    trial: str | None,
    cycle: str,
    offset_s: float | None,
    align: str,
    mapping: str | None,
) -> None:
    """Write an HTML report of RESULT.h5: angle curves (against a reference), fit quality
    per frame, the model over the point cloud, configuration and provenance."""
    from legmocap.pipeline.report import make_report

    try:
        path = make_report(
            result, out_html, reference, trial=trial, mapping=mapping, cycle=cycle,
            offset_s=offset_s, align=align,
        )  # fmt: skip
    except LegmocapError as exc:
        if ctx.obj and ctx.obj.get("debug"):
            raise
        raise click.exceptions.Exit(_fail(exc)) from None
    if not (ctx.obj and ctx.obj.get("quiet")):
        click.echo(f"wrote {path} (figures beside it: {path.stem}_*.png)")

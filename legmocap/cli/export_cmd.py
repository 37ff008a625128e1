"""``legmocap export``: a tracking result as OpenSim and AnyBody files."""

from __future__ import annotations

import click


@click.command("export")
@click.argument("result", type=click.Path(exists=True, dir_okay=False))
@click.option(
    "-o", "--out", "out_dir", required=True, type=click.Path(file_okay=False),
    help="Output folder (created if needed).",
)  # fmt: skip
@click.option(
    "--only",
    help="Comma-separated subset of trc,angles,osim,mot,ik,gait2392,anybody (default: all).",
)
@click.option(
    "--body-mass", "body_mass_kg", type=click.FloatRange(min=0, min_open=True, max=500),
    help="Body mass in kg for model.osim (default: the session's, else [export] body_mass_kg).",
)  # fmt: skip
@click.pass_context
def export(
    ctx: click.Context, result: str, out_dir: str, only: str | None, body_mass_kg: float | None
) -> None:
    """Export RESULT.h5 to OpenSim (TRC, MOT, model.osim, IK setup) and AnyBody files."""
    from legmocap.errors import LegmocapError
    from legmocap.pipeline.export import export_result_summary, select_kinds

    obj = ctx.obj or {}
    try:
        select_kinds(only)  # fail before reading the result
        summary = export_result_summary(
            result, out_dir, obj.get("config"), only=only, body_mass_kg=body_mass_kg
        )
    except LegmocapError as exc:
        if obj.get("debug"):
            raise
        from legmocap.cli.main import _fail

        raise click.exceptions.Exit(_fail(exc)) from None
    quiet = obj.get("quiet", False)
    if not quiet:
        for p in summary.paths:
            click.echo(f"  {p}")
    for t in summary.trials:
        left = f", {t.n_left_out} not tracked and left out" if t.n_left_out else ""
        click.echo(f"trial {t.name}: {t.n_exported} of {t.n_frames} frames exported{left}")
    click.echo(
        f"wrote {len(summary.paths)} files to {summary.out_dir} "
        f"(body mass {summary.body_mass_kg:g} kg, {summary.body_mass_source})"
    )

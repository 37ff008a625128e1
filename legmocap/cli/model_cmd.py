"""``legmocap model``: build the subject's articulated model from scans; picture it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from legmocap.errors import LegmocapError


def run_or_fail(ctx: click.Context, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Call ``fn``; a LegmocapError becomes ``legmocap: error: ...`` and exit code 1."""
    try:
        return fn(*args, **kwargs)
    except LegmocapError as exc:
        if (ctx.obj or {}).get("debug"):
            raise
        from legmocap.cli.main import _fail

        raise click.exceptions.Exit(_fail(exc)) from None


@click.group()
def model() -> None:
    """Build the subject-specific leg model from a scan, or picture one.

    \b
    legmocap model build SCAN.ply [SCAN2.ply ...] -l LANDMARKS [-l ...] -o MODEL.h5
    legmocap model calibrate-knee SESSION.h5 RESULT.h5 -o MODEL_KNEE.h5 [--trial NAME]
    legmocap model show MODEL.h5 -o model.png
    """


@model.command("build")
@click.argument("scans", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "-l",
    "--landmarks",
    "landmarks",
    multiple=True,
    required=True,
    type=click.Path(dir_okay=False),
    help="Landmark file (.pp or CSV) of each scan, in the order of the scans.",
)
@click.option(
    "-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Model .h5."
)
@click.option("--subject-id", default="", help="Subject identifier stored in the model.")
@click.option(
    "--navel-height",
    type=float,
    default=None,
    help="Pelvis cut height above mid-ASIS in metres (when there is no NAVEL landmark).",
)
@click.pass_context
def build(
    ctx: click.Context,
    scans: tuple[str, ...],
    landmarks: tuple[str, ...],
    out_path: str,
    subject_id: str,
    navel_height: float | None,
) -> None:
    """Build MODEL.h5 from SCANS (merged by shared landmarks when several)."""
    from legmocap.formats.model_file import describe, read_model
    from legmocap.models.symmetry import symmetry_warning
    from legmocap.pipeline.model_build import build_model_file

    path = run_or_fail(
        ctx,
        build_model_file,
        list(scans),
        list(landmarks),
        out_path,
        ctx.obj["config"],
        subject_id=subject_id,
        navel_height=navel_height,
    )
    if ctx.obj.get("quiet"):
        click.echo(f"wrote {path}")
    else:
        click.echo(run_or_fail(ctx, describe, path))
    warning = symmetry_warning(run_or_fail(ctx, read_model, path).provenance)
    if warning:
        click.echo(f"warning: {warning}", err=True)


@model.command("calibrate-knee")
@click.argument("session_path", metavar="SESSION.h5", type=click.Path(dir_okay=False))
@click.argument("result_path", metavar="RESULT.h5", type=click.Path(dir_okay=False))
@click.option(
    "-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False), help="Model .h5."
)
@click.option(
    "--trial",
    default=None,
    help="Trial to calibrate from (default: the one with the widest knee range).",
)
@click.option("--frames", "n_frames", type=click.IntRange(3, 200), default=20, show_default=True,
              help="Frames of the trial to use, spread over its knee range.")  # fmt: skip
@click.pass_context
def calibrate_knee(
    ctx: click.Context,
    session_path: str,
    result_path: str,
    out_path: str,
    trial: str | None,
    n_frames: int,
) -> None:
    """Write the model of RESULT.h5 with the functional knee axis of a trial that flexes
    the knee (30 deg or more; a slow flexion-extension is best): its epicondyles and
    hinge turned to the axis the depth data show. Track again with the new model."""
    from legmocap.pipeline.knee_axis import calibrate_knee_model

    out = run_or_fail(ctx, calibrate_knee_model, session_path, result_path, out_path,
                      ctx.obj["config"], trial=trial, n_frames=n_frames)  # fmt: skip
    c = out.calibration
    click.echo(
        f"trial {out.trial}: knee axis turned {c.turned_deg:.2f} deg from the epicondyles' "
        f"({c.n_frames} frames, knee {c.knee_range_deg[0]:.0f} to {c.knee_range_deg[1]:.0f} "
        f"deg; fit RMS {1e3 * c.rmse_before_m:.2f} -> {1e3 * c.rmse_after_m:.2f} mm)"
    )
    click.echo(f"wrote {out.path}")


@model.command("show")
@click.argument("model_path", metavar="MODEL.h5", type=click.Path(dir_okay=False))
@click.option(
    "-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False), help="PNG file."
)
@click.pass_context
def show(ctx: click.Context, model_path: str, out_path: str) -> None:
    """Render the segmented model with joint centres, hinge axes and frames (front, side)."""
    from legmocap.analysis.model_plot import plot_model
    from legmocap.formats.model_file import read_model

    m = run_or_fail(ctx, read_model, model_path)
    path = run_or_fail(ctx, plot_model, m, out_path)
    click.echo(f"wrote {path}")

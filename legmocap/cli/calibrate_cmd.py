"""``legmocap calibrate-depth``: the sensor's systematic depth offset from a wall."""

from __future__ import annotations

import click


@click.command("calibrate-depth")
@click.argument("session", type=click.Path(dir_okay=False))
@click.option(
    "--wall-distance-m", required=True, type=float,
    help="Measured perpendicular distance from the sensor to the wall straight ahead (m).",
)  # fmt: skip
@click.option(
    "-o", "--out", "config_out", type=click.Path(dir_okay=False),
    help="Configuration file to write depth_offset_m into (other values of an existing file "
    "are kept); use it with `legmocap --config FILE track ...`.",
)  # fmt: skip
@click.option(
    "--window-px", type=click.IntRange(5, 401), default=61, show_default=True,
    help="Side of the central window fitted as the wall (pixels).",
)  # fmt: skip
def calibrate_depth_cmd(
    session: str, wall_distance_m: float, config_out: str | None, window_px: int
) -> None:
    """Measure the depth offset of SESSION.h5's sensor from its background recording."""
    from legmocap.pipeline.calibrate import calibrate_depth

    cal, _ = calibrate_depth(session, wall_distance_m, config_out, window_px=window_px)
    click.echo(
        f"wall fitted at {cal.fitted_distance_m:.4f} m ({cal.n_pixels} pixels, plane RMS "
        f"{cal.plane_rms_m * 1e3:.1f} mm, tilt {cal.wall_tilt_deg:.1f} deg)\n"
        f"depth offset: {cal.offset_m * 1e3:+.1f} mm (readings too far when positive)"
    )
    if config_out:
        click.echo(f"written: {config_out} ([preprocess] depth_offset_m)")
    else:
        click.echo(f"use it: [preprocess] depth_offset_m = {cal.offset_m:.5f}")

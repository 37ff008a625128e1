"""``legmocap devices``: connected Kinect v2 sensors and what stops them from streaming.

With ``--record-raw DIR`` it records a few seconds of raw frames (first contact), and with
``--check-wall DIR`` it fits a plane to a raw recording of a flat wall with both x/z-table
orientations (``docs/kinect2-first-contact.md``).
"""

from __future__ import annotations

import click


@click.command("devices")
@click.option(
    "--no-probe", is_flag=True, help="Do not open the sensors to read serial and firmware."
)
@click.option(
    "--record-raw",
    "record_dir",
    type=click.Path(file_okay=False),
    help="Record raw frames of the first usable sensor into this folder.",
)
@click.option(
    "--seconds",
    type=click.FloatRange(min=0.1),
    default=5.0,
    show_default=True,
    help="Length of the --record-raw recording.",
)
@click.option("--serial", default=None, help="Sensor to record (default: the first).")
@click.option(
    "--check-wall",
    "wall_dir",
    type=click.Path(exists=True, file_okay=False),
    help="Fit a plane to a raw recording of a flat wall and report.",
)
@click.pass_context
def devices(
    ctx: click.Context,
    no_probe: bool,
    record_dir: str | None,
    seconds: float,
    serial: str | None,
    wall_dir: str | None,
) -> None:
    """List connected Kinect v2 sensors (serial, firmware, USB speed) and explain problems."""
    quiet = ctx.obj.get("quiet", False)
    if wall_dir:
        _check_wall(ctx, wall_dir)
        return
    if record_dir:
        _record(record_dir, seconds, serial, quiet)
        return
    _list(not no_probe)


def _list(probe: bool) -> None:
    from legmocap.capture.kinect2.iso import ring_size
    from legmocap.capture.kinect2.transport import ISO_PACKET_BYTES, list_sensors, usbfs_memory_mb

    n_t, n_p = ring_size()
    ring = n_t * n_p * ISO_PACKET_BYTES
    sensors = list_sensors(probe=probe, ring_bytes=ring)
    limit = usbfs_memory_mb()
    limit_text = "unknown" if limit is None else ("unlimited" if limit == 0 else f"{limit} MB")
    if not sensors:
        click.echo("No Kinect v2 found (USB id 045e:02d8 or 045e:02c4).")
        click.echo("  - Is the Kinect adapter powered (its LED lit) and plugged into a USB 3 port?")
        click.echo("  - `lsusb | grep 045e` should list 'Xbox NUI Sensor'.")
        click.echo(f"usbfs memory limit: {limit_text}.")
        return
    click.echo(
        f"{'bus:addr':9}  {'product':7}  {'speed':16}  {'serial':14}  {'firmware':12}  status"
    )
    for s in sensors:
        click.echo(
            f"{s.bus:03d}:{s.address:03d}    0x{s.product_id:04x}   {s.speed_name:16}  "
            f"{s.serial or '?':14}  {s.firmware or '?':12}  "
            f"{'ok' if s.usable else 'PROBLEM'}"
        )
        for problem in s.problems:
            click.echo(f"    - {problem}")
    click.echo(
        f"usbfs memory limit: {limit_text}; the depth stream uses {n_t} transfers x "
        f"{n_p} packets ({ring / 2**20:.1f} MB, {n_t * n_p / 8:.0f} ms in flight)."
    )
    if limit is not None and 0 < limit < 64:
        click.echo(
            "  For more headroom against dropped frames: "
            "echo 256 | sudo tee /sys/module/usbcore/parameters/usbfs_memory_mb"
        )


def _record(folder: str, seconds: float, serial: str | None, quiet: bool) -> None:
    from legmocap.capture.kinect2.first_contact import record_raw

    def progress(n: int) -> None:
        if not quiet and n % 30 == 0:
            click.echo(f"\r{n} frames", nl=False, err=True)

    summary = record_raw(folder, seconds=seconds, serial=serial, progress=progress)
    if not quiet:
        click.echo("", err=True)
    click.echo(
        f"Recorded {summary.frames} raw frames in {summary.seconds:.1f} s "
        f"({summary.dropped_frames} dropped) from {summary.serial} "
        f"(firmware {summary.firmware}) into {summary.folder}"
    )


def _check_wall(ctx: click.Context, folder: str) -> None:
    from legmocap.capture.kinect2.first_contact import check_flat_wall

    report = check_flat_wall(folder, ctx.obj["config"])
    click.echo(
        f"{report.folder}: {report.frames} frames, temporal noise "
        f"{report.temporal_std_mm:.2f} mm (median per-pixel std)"
    )
    click.echo(
        f"{'table rows':11}  {'distance_mm':>11}  {'rms_mm':>7}  {'p95_mm':>7}  "
        f"{'pitch_deg':>9}  {'yaw_deg':>8}  {'valid':>5}"
    )
    for f in report.fits:
        click.echo(
            f"{f.table_rows:11}  {f.distance_mm:11.1f}  {f.rms_mm:7.2f}  {f.p95_mm:7.2f}  "
            f"{f.pitch_deg:9.3f}  {f.yaw_deg:8.3f}  {f.valid_fraction:5.2f}"
        )
    click.echo(
        f"Flatter wall with table_rows = {report.flattest.table_rows!r}; "
        f"level wall (sensor levelled, plumb wall) with table_rows = "
        f"{report.most_level.table_rows!r}."
    )

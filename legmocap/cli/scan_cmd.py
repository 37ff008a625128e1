"""``legmocap scan``: fuse a scan recording of a session into a PLY surface."""

from __future__ import annotations

import click

from legmocap.cli.model_cmd import run_or_fail


@click.command("scan")
@click.argument("session", type=click.Path(dir_okay=False))
@click.option(
    "--trial",
    "recording",
    default=None,
    help="The scan recording to fuse (default: the session's only scan recording).",
)
@click.option(
    "-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False), help="PLY file."
)
@click.pass_context
def scan(ctx: click.Context, session: str, recording: str | None, out_path: str) -> None:
    """Fuse the depth frames of a scan recording (TSDF, frame-to-model ICP) into SCAN.ply.

    Floor and background are cut; the PLY holds points and outward normals in metres, in
    the camera frame of the first frame. Mark the landmarks on it (MeshLab PickedPoints),
    then run ``legmocap model build``.
    """
    from legmocap.pipeline.model_build import fuse_scan_file

    quiet = ctx.obj.get("quiet")
    bar = None

    def progress(done: int, total: int) -> None:
        nonlocal bar
        if quiet:
            return
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=total, desc="fusing", unit="frame", leave=False)
        bar.update(done - bar.n)

    try:
        path = run_or_fail(
            ctx, fuse_scan_file, session, recording, out_path, ctx.obj["config"],
            progress=progress,
        )  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
    from legmocap.formats.ply import read_scan

    n = len(read_scan(path).points_m)
    click.echo(f"wrote {path} ({n} points with normals)")

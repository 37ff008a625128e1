"""``legmocap capture``: record a trial, background or scan from a depth source."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("capture")
@click.option(
    "-o",
    "--out",
    "session",
    required=True,
    type=click.Path(path_type=Path),
    help="Session file (created when missing, otherwise the recording is added).",
)
@click.option("--trial", "name", help="Recording name (default: background / scan / trial).")
@click.option("--seconds", type=click.FloatRange(min=0, min_open=True), help="Record this long.")
@click.option("--frames", type=click.IntRange(min=1), help="Record this many frames.")
@click.option(
    "--source",
    default="sim",
    show_default=True,
    help="sim[:MOTION], kinect2[:SERIAL] or kinect2-raw:DIR.",
)
@click.option("--background", is_flag=True, help="Record the background (subject out of view).")
@click.option("--scan", is_flag=True, help="Record a scan (sensor moved around the subject).")
@click.option(
    "--preview",
    type=click.Path(path_type=Path),
    help="Preview PNG refreshed every second (default: SESSION.preview.png).",
)
@click.option(
    "--level",
    type=click.Choice(("ideal", "clean", "realistic")),
    help="Simulated source only: error level (default realistic).",
)
@click.option(
    "--body",
    type=click.Choice(("small", "medium", "large")),
    help="Simulated source only: subject size.",
)
@click.option("--seed", type=int, help="Simulated source only: random seed.")
@click.option(
    "--raw", is_flag=True,
    help="Kinect v2 sources: also keep the undecoded frames (re-decodable later).",
)  # fmt: skip
@click.pass_context
def capture(
    ctx: click.Context,
    session: Path,
    name: str | None,
    seconds: float | None,
    frames: int | None,
    source: str,
    background: bool,
    scan: bool,
    preview: Path | None,
    level: str | None,
    body: str | None,
    seed: int | None,
    raw: bool,
) -> None:
    """Stream depth frames from a source into SESSION (Ctrl-C stops cleanly)."""
    from legmocap.cli.main import _fail
    from legmocap.errors import LegmocapError
    from legmocap.pipeline.capture import capture_recording

    if (seconds is None) == (frames is None):
        raise click.UsageError("give exactly one of --seconds or --frames")
    if background and scan:
        raise click.UsageError("--background and --scan exclude each other")
    kind = "background" if background else "scan" if scan else "trial"
    name = name or ("background" if background else "scan" if scan else None)
    if name is None:
        raise click.UsageError("--trial NAME is required for a trial")
    options = {}
    if source.split(":", 1)[0] == "sim":
        options = {
            k: v for k, v in (("level", level), ("body", body), ("seed", seed)) if v is not None
        }
    elif level or body or seed is not None:
        raise click.UsageError("--level, --body and --seed apply to the simulated source only")
    if raw:
        if not source.startswith("kinect2"):
            raise click.UsageError("--raw applies to the kinect2 and kinect2-raw sources only")
        options["raw"] = True
    quiet = ctx.obj.get("quiet", False)
    preview = preview or session.with_name(session.name + ".preview.png")

    def status(st) -> None:
        if quiet:
            return
        target = f"/{st.target_frames}" if st.target_frames else ""
        near = f"{st.nearest_m:.2f} m" if st.nearest_m is not None else "-"
        click.echo(
            f"\r{st.frames}{target} frames  {st.elapsed_s:6.1f} s  {st.fps:5.1f} fps  "
            f"dropped {st.dropped_frames}  valid {100 * st.valid_fraction:5.1f} %  "
            f"nearest {near}   ",
            nl=False,
            err=True,
        )

    if not quiet and source.startswith("sim"):

        def prerender(done: int, total: int) -> None:
            click.echo(
                f"\rpre-rendering the simulated sensor: {done}/{total} frames", nl=False, err=True
            )
            if done == total:
                click.echo("", err=True)

        options["progress"] = prerender
    try:
        summary = capture_recording(
            session, name, ctx.obj["config"], source=source, kind=kind, seconds=seconds,
            frames=frames, preview_path=preview, status=status, source_options=options,
        )  # fmt: skip
    except LegmocapError as exc:
        if not quiet:
            click.echo("", err=True)
        if ctx.obj.get("debug"):
            raise
        raise click.exceptions.Exit(_fail(exc)) from None
    if not quiet:
        click.echo("", err=True)
    how = " (stopped by Ctrl-C)" if summary.interrupted else ""
    verb = "created" if summary.created_session else "added to"
    click.echo(
        f"{summary.kind} {summary.recording!r}: {summary.frames} frames in "
        f"{summary.duration_s:.1f} s, {summary.dropped_frames} dropped{how}; "
        f"{verb} {summary.session}"
    )
    if summary.preview is not None:
        click.echo(f"preview: {summary.preview}")

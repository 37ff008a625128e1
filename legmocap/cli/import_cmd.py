"""``legmocap import``: depth recordings (folders, .mat files) into a session file."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("import")
@click.argument("recording", type=click.Path(path_type=Path))
@click.option(
    "-o", "--output", "session_path", required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Session file (.h5) to create, or to add the trial to.",
)  # fmt: skip
@click.option(
    "--background", type=click.Path(path_type=Path),
    help="Recording folder or .mat file of the empty scene.",
)  # fmt: skip
@click.option("--trial", help="Trial name (default: the folder or file name).")
@click.option("--subject", "subject_id", help="Subject id (new sessions).")
@click.option("--body-mass", "body_mass_kg", type=float, help="Body mass in kg (new sessions).")
@click.option("--notes", help="Free-text notes (new sessions).")
@click.option(
    "--intrinsics", "intrinsics_path", type=click.Path(dir_okay=False, path_type=Path),
    help="Open3D intrinsics JSON for .mat files that lack intrinsics.",
)  # fmt: skip
@click.option("--fps", type=float, help="Frame rate for .mat files without timestamps.")
@click.pass_context
def import_(
    ctx: click.Context,
    recording: Path,
    session_path: Path,
    background: Path | None,
    trial: str | None,
    subject_id: str | None,
    body_mass_kg: float | None,
    notes: str | None,
    intrinsics_path: Path | None,
    fps: float | None,
) -> None:
    """Import RECORDING (a depth recording folder or a MATLAB .mat file) into a session.

    Creates the session file, or adds the trial to an existing one (its recordings are
    never modified).
    """
    from tqdm import tqdm

    from legmocap.cli.main import _fail
    from legmocap.errors import LegmocapError
    from legmocap.formats.recording_folder import read_intrinsics_json
    from legmocap.pipeline.importing import import_recordings

    quiet = ctx.obj.get("quiet", False)
    bars: dict[str, tqdm] = {}

    def progress(name: str, done: int, total: int) -> None:
        if quiet:
            return
        bar = bars.get(name)
        if bar is None:
            bar = bars[name] = tqdm(total=total, desc=name, unit="frame", leave=False, disable=None)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()

    try:
        intrinsics = read_intrinsics_json(intrinsics_path) if intrinsics_path else None
        summary = import_recordings(
            recording,
            session_path,
            background=background,
            trial=trial,
            subject_id=subject_id,
            body_mass_kg=body_mass_kg,
            notes=notes,
            intrinsics=intrinsics,
            fps=fps,
            config=ctx.obj["config"],
            progress=progress,
        )
    except LegmocapError as exc:
        for bar in bars.values():
            bar.close()
        if ctx.obj.get("debug"):
            raise
        raise click.exceptions.Exit(_fail(exc)) from None
    finally:
        for bar in bars.values():
            bar.close()
    verb = "created" if summary.created else "added to"
    click.echo(f"{verb} {summary.session_path}:")
    for rec in summary.recordings:
        click.echo(f"  {rec.kind} {rec.name}: {rec.n_frames} frames at {rec.fps:g} Hz")

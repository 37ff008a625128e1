"""``legmocap simulate``: a simulated Kinect v2 session with scan and ground truth."""

from __future__ import annotations

from pathlib import Path

import click

_MOTIONS = ("flex90", "abduction", "rotation", "kick", "gait", "stand", "still")


@click.command("simulate")
@click.option(
    "-o",
    "--out",
    "out_dir",
    required=True,
    type=click.Path(path_type=Path),
    help="Output folder (created; must be empty).",
)
@click.option(
    "--motion",
    "motions",
    multiple=True,
    type=click.Choice(_MOTIONS),
    help="Motion of a trial (repeat for several trials; default flex90).",
)
@click.option(
    "--body",
    default="medium",
    show_default=True,
    type=click.Choice(("small", "medium", "large")),
    help="Subject size.",
)
@click.option(
    "--level",
    default="realistic",
    show_default=True,
    type=click.Choice(("ideal", "clean", "realistic")),
    help="ideal: no errors; clean: Kinect noise only; realistic: every effect.",
)
@click.option(
    "--fps", default="30", show_default=True, type=click.Choice(("30", "15")), help="Frame rate."
)
@click.option(
    "--seconds",
    type=click.FloatRange(min=0.1, max=600),
    help="Trial length (default: the motion's length).",
)
@click.option(
    "--folders",
    is_flag=True,
    help="Write recording folders (PNG + depth.txt) instead of session.h5.",
)
@click.option(
    "--scan-recording",
    "scan_frames",
    type=click.IntRange(0, 2000),
    default=0,
    help="Also record a scan: N frames of a camera circling the subject.",
)
@click.option("--no-scan", is_flag=True, help="Do not simulate the static scan.")
@click.option(
    "--camera", type=click.Tuple([float, float, float, float]), default=None,
    metavar="RIGHT HEIGHT FORWARD TILT",
    help="The sensor's place: metres to the right of the subject's midline, height above "
    "the floor, forward of the subject (negative: behind), downward tilt in deg "
    "(default 1.6 0.75 0.15 5: the protocol's 1.5 m to the right).",
)  # fmt: skip
@click.option("--seed", default=0, show_default=True, type=int, help="Random seed.")
@click.pass_context
def simulate(
    ctx: click.Context,
    out_dir: Path,
    motions: tuple[str, ...],
    body: str,
    level: str,
    fps: str,
    seconds: float | None,
    folders: bool,
    scan_frames: int,
    no_scan: bool,
    camera: tuple[float, float, float, float] | None,
    seed: int,
) -> None:
    """Simulate a session (background + one trial per --motion), the static scan
    (scan.ply + scan.pp) and the ground truth (truth/*.npz) into OUT."""
    from legmocap.cli.main import _fail
    from legmocap.errors import LegmocapError
    from legmocap.pipeline.simulate import SimulationRequest, simulate_session

    request = SimulationRequest(
        motions=motions or ("flex90",),
        body=body,
        level=level,
        fps=float(fps),
        seconds=seconds,
        seed=seed,
        folders=folders,
        scan_recording_frames=scan_frames,
        scan=not no_scan,
        camera=camera,
    )
    quiet = ctx.obj.get("quiet", False)
    bar = {"stage": None, "bar": None}

    def progress(stage: str, done: int, total: int) -> None:
        if quiet:
            return
        if bar["stage"] != stage:
            if bar["bar"] is not None:
                bar["bar"].close()
            from tqdm import tqdm

            bar["bar"] = tqdm(total=total, desc=stage, unit="frame", leave=False)
            bar["stage"] = stage
        bar["bar"].n = done
        bar["bar"].refresh()

    try:
        result = simulate_session(out_dir, request, ctx.obj["config"], progress=progress)
    except LegmocapError as exc:
        if ctx.obj.get("debug"):
            raise
        raise click.exceptions.Exit(_fail(exc)) from None
    finally:
        if bar["bar"] is not None:
            bar["bar"].close()
    click.echo(f"simulated {', '.join(result.trials)} ({body}, {level}, {fps} Hz) into {out_dir}")
    for p in result.paths():
        click.echo(f"  {p}")

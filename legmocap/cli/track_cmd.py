"""``legmocap track``: a session and a model in, a result file out."""

from __future__ import annotations

import click


@click.command("track")
@click.argument("session", type=click.Path(dir_okay=False))
@click.option(
    "--model", "model_path", required=True, type=click.Path(dir_okay=False),
    help="Model file from `legmocap model build`.",
)  # fmt: skip
@click.option(
    "-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False),
    help="Result file to write (.h5).",
)  # fmt: skip
@click.option(
    "--trial", "trials", multiple=True,
    help="Trial to track (repeatable; default: every trial of the session).",
)  # fmt: skip
@click.option(
    "--initial-pose", type=click.Path(dir_okay=False),
    help="First-frame pose q (.npy, .json or text with 11 numbers; radians, metres).",
)  # fmt: skip
@click.option(
    "--solver", type=click.Choice(["lm", "complex"]),
    help="Solver (default: [track] solver of the config, lm).",
)  # fmt: skip
@click.option(
    "--workers", type=click.IntRange(1), default=1, show_default=True,
    help="Track the trials in parallel on a local Dask cluster of N worker processes.",
)  # fmt: skip
@click.pass_context
def track(
    ctx: click.Context,
    session: str,
    model_path: str,
    out_path: str,
    trials: tuple[str, ...],
    initial_pose: str | None,
    solver: str | None,
    workers: int,
) -> None:
    """Track the trials of SESSION.h5 with the model; resumes an interrupted run."""
    import dataclasses

    from legmocap.config import Config
    from legmocap.pipeline.track import TrialSummary, track_session

    obj = ctx.obj or {}
    config: Config = obj.get("config") or Config()
    if solver:
        config = dataclasses.replace(config, track=dataclasses.replace(config.track, solver=solver))
    quiet = obj.get("quiet", False)
    bars: dict[str, object] = {}

    def progress(name: str, done: int, total: int) -> None:
        if quiet:
            return
        import sys

        from tqdm import tqdm

        bar = bars.get(name)
        if bar is None:
            bar = bars[name] = tqdm(
                total=total, initial=done, desc=name, unit="frame", leave=True,
                dynamic_ncols=True, file=sys.stderr,
            )  # fmt: skip
        bar.update(done - bar.n)  # type: ignore[attr-defined]
        if done >= total:
            bar.close()  # type: ignore[attr-defined]

    summaries: list[TrialSummary] = []
    if workers > 1:
        from legmocap.formats.session import open_session
        from legmocap.pipeline.track_parallel import track_session_parallel

        with open_session(session) as s:
            names = list(trials) or list(s.trials)
        if len(names) > 1:
            with click.progressbar(
                length=len(names),
                label="trials",
                show_pos=True,
                hidden=quiet,
            ) as bar:
                out = track_session_parallel(
                    session, model_path, out_path, config, names, workers,
                    initial_pose=initial_pose, summaries=summaries,
                    on_trial=lambda _n, _s: bar.update(1),
                )  # fmt: skip
            _print_summaries(summaries)
            click.echo(f"wrote {out} (solver {config.track.solver}, {workers} workers)")
            return
    try:  # a LegmocapError becomes one line and exit code 1 in the command group
        out = track_session(
            session, model_path, out_path, config, trials=list(trials) or None,
            progress=progress, initial_pose=initial_pose, summaries=summaries,
        )  # fmt: skip
    finally:
        for bar in bars.values():
            bar.close()  # type: ignore[attr-defined]
    _print_summaries(summaries)
    click.echo(f"wrote {out} (solver {config.track.solver})")


def _print_summaries(summaries: list) -> None:
    from legmocap.models.articulated import SEGMENTS
    from legmocap.pipeline.filter_check import advice_text
    from legmocap.pipeline.model_fit import advice

    for text in dict.fromkeys(w for s in summaries for w in s.model_warnings):
        click.echo(f"warning: model: {text}", err=True)
    for s in summaries:
        ankle = f" (ankle not measured in {s.no_ankle}: foot not seen)" if s.no_ankle else ""
        if s.no_shank:
            ankle += (f" (hip rotation and knee not measured in {s.no_shank}: "
                      "shank not seen)")  # fmt: skip
        if s.no_pelvis:
            ankle += f" (pelvis not seen in {s.no_pelvis}: its orientation held there)"
        click.echo(
            f"trial {s.name}: {s.n_frames} frames, tracked {s.tracked}, re-initialised "
            f"{s.reinitialised}, failed {s.failed}, no data {s.no_data}{ankle} "
            f"({s.fps:.1f} frames/s)"
        )
        for seg in s.poor_fit:
            k = SEGMENTS.index(seg)
            rest = ", ".join(f"{SEGMENTS[j]} {1e3 * s.segment_fit_m[j]:.1f}" for j in (1, 2, 3)
                             if j != k)  # fmt: skip
            click.echo(
                f"warning: trial {s.name}: the {seg} fits at {1e3 * s.segment_fit_m[k]:.1f} mm"
                f" RMS ({rest} mm): {advice(seg)}",
                err=True,
            )
        if s.cutoff_advice:
            click.echo(f"warning: trial {s.name}: {advice_text(s.cutoff_advice, s.cutoff_hz)}",
                       err=True)  # fmt: skip
        for text in s.placement_warnings:
            click.echo(f"warning: trial {s.name}: {text}", err=True)

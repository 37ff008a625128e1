"""``legmocap refilter``: a result low-passed again at another cut-off (no tracking)."""

from __future__ import annotations

import click


@click.command("refilter")
@click.argument("result", type=click.Path(dir_okay=False))
@click.option(
    "--cutoff", "cutoff_hz", required=True, type=click.FloatRange(min=0, min_open=True),
    help="Cut-off of the zero-lag Butterworth low-pass (Hz; -3 dB point).",
)  # fmt: skip
@click.option(
    "--order", type=click.IntRange(1, 8),
    help="Butterworth order per pass (default: the one the result was tracked with).",
)  # fmt: skip
@click.option(
    "-o", "--out", "out_path", required=True, type=click.Path(dir_okay=False),
    help="Result file to write (.h5); RESULT is left as it is.",
)  # fmt: skip
def refilter(result: str, cutoff_hz: float, order: int | None, out_path: str) -> None:
    """Low-pass the trials of RESULT.h5 again at --cutoff, without tracking again: the
    filtered coordinates, poses, markers, angles and lab frame follow from the raw ones."""
    from pathlib import Path

    from legmocap.errors import TrackingError
    from legmocap.pipeline.filter_check import advice_text, trial_cutoff_advice
    from legmocap.pipeline.refilter import refilter_result

    if Path(out_path).resolve() == Path(result).resolve():
        raise TrackingError(f"{out_path}: the output must not replace RESULT")
    written = refilter_result(result, out_path, cutoff_hz, order)
    order_used = int(written.config["track"]["filter_order"])
    for name, trial in written.trials.items():
        note = written.provenance["refiltered"]["notes"][name].get("filter")
        click.echo(f"trial {name}: {note or f'low-passed at {cutoff_hz:g} Hz'}")
        found = trial_cutoff_advice(trial, cutoff_hz, order_used)
        if found:
            click.echo(f"warning: trial {name}: {advice_text(found, cutoff_hz)}", err=True)
    click.echo(f"wrote {out_path}")

"""``legmocap compare``: joint angles against reference kinematics (marker-based mocap)."""

from __future__ import annotations

import math

import click

from legmocap.cli.main import _fail
from legmocap.errors import LegmocapError

_STATS = ("rms", "mean_diff", "sd_diff", "peak_diff", "r", "mae", "rom_error")
_HEAD = ("RMS", "mean", "SD", "peak", "r", "MAE", "ROM err")


def _cell(x: float, stat: str) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    digits = 3 if stat == "r" else 2
    if abs(x) < 0.5 * 10**-digits:
        x = 0.0  # no "-0.00"
    return f"{x:.{digits}f}"


def format_table(comparison) -> str:
    """The statistics of one comparison as a fixed-width table (degrees)."""
    lines = [f"{'angle (deg)':<24}" + "".join(f"{h:>9}" for h in _HEAD)]
    for a in comparison.angles:
        s = comparison.stats[a]
        lines.append(f"{a:<24}" + "".join(f"{_cell(getattr(s, k), k):>9}" for k in _STATS))
    return "\n".join(lines)


def format_summary(summary) -> str:
    """Mean ± SD across trials."""
    lines = [f"{'angle (deg), mean ± SD':<26}" + "".join(f"{h:>15}" for h in _HEAD)]
    for a in summary.angles:
        cells = []
        for k in _STATS:
            m, sd = summary.mean[a][k], summary.sd[a][k]
            text = _cell(m, k) if not math.isfinite(sd) else f"{_cell(m, k)} ± {_cell(sd, k)}"
            cells.append(f"{text:>15}")
        lines.append(f"{a:<26}" + "".join(cells))
    return "\n".join(lines)


def cycle_option(ctx: click.Context, param: click.Parameter, value: str) -> str:
    from legmocap.analysis.compare import parse_cycle

    try:
        parse_cycle(value)
    except LegmocapError as exc:
        raise click.BadParameter(str(exc)) from None
    return value


@click.command()
@click.argument("results", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "--reference",
    "-r",
    "references",
    multiple=True,
    required=True,
    type=click.Path(dir_okay=False),
    help="Reference file (.mot/.sto, .trc, .c3d, AnyMoCap .txt/.csv, angle .csv, "
    "simulation truth .npz); "
    "one per RESULT, in the same order.",
)
@click.option(
    "-o", "--out", "out_dir", type=click.Path(file_okay=False), help="Write CSV + JSON here."
)
@click.option(
    "--cycle",
    default="knee10",
    show_default=True,
    callback=cycle_option,
    help="knee10: from knee flexion rising above 10 deg to falling below (kneeN: N deg); "
    "whole: the whole common span.",
)
@click.option(
    "--offset", "offset_s", type=float, metavar="S", help="Add S seconds to the reference's times."
)
@click.option(
    "--align",
    type=click.Choice(["timestamps", "xcorr"]),
    default="timestamps",
    show_default=True,
    help="xcorr: find the clock offset by cross-correlating knee flexion.",
)
@click.option("--trial", help="Trial of the result file (default: the only one, or by name).")
@click.option(
    "--mapping",
    type=click.Path(dir_okay=False),
    help="TOML or CSV that renames the reference's markers or columns to legmocap's names.",
)
@click.pass_context
def compare(
    ctx: click.Context,
    results: tuple[str, ...],
    references: tuple[str, ...],
    out_dir: str | None,
    cycle: str,
    offset_s: float | None,
    align: str,
    trial: str | None,
    mapping: str | None,
) -> None:
    """Compare the joint angles of RESULT.h5 files with reference kinematics.

    Prints RMS, mean and SD of the difference, peak difference, Pearson r, MAE and
    range-of-motion error per angle (degrees; legmocap minus reference); with several
    RESULT/--reference pairs also their mean ± SD across trials.
    """
    from legmocap.pipeline.compare import compare_results

    if len(references) != len(results):
        raise click.UsageError(
            f"give one --reference per result: {len(results)} result(s), "
            f"{len(references)} reference(s)"
        )
    quiet = bool(ctx.obj and ctx.obj.get("quiet"))
    try:
        batch = compare_results(
            list(zip(results, references, strict=True)),
            out_dir,
            trial=trial,
            cycle=cycle,
            offset_s=offset_s,
            align=align,
            mapping=mapping,
        )
    except LegmocapError as exc:
        if ctx.obj and ctx.obj.get("debug"):
            raise
        raise click.exceptions.Exit(_fail(exc)) from None
    for run in batch.trials:
        c = run.comparison
        if not quiet or batch.summary is None:
            click.echo(
                f"{run.result_path.name} [{run.trial}] vs {run.reference.description}\n"
                f"cycle {c.cycle_s[0]:.3f}-{c.cycle_s[1]:.3f} s ({c.cycle}), "
                f"{c.samples} samples, offset {c.offset_s:+.3f} s ({c.align})"
            )
            click.echo(format_table(c))
            click.echo("")
    if batch.summary is not None:
        click.echo(f"summary across {len(batch.trials)} trials")
        click.echo(format_summary(batch.summary))
    if out_dir and not quiet:
        click.echo(f"wrote {', '.join(str(p) for p in batch.files)}")

"""``legmocap demo``: run the pipeline on simulated data and print what was written."""

from __future__ import annotations

import datetime
from pathlib import Path

import click


@click.command("demo")
@click.option(
    "-o",
    "--out",
    "out_dir",
    type=click.Path(path_type=Path),
    help="Fresh output folder (default: ./legmocap-demo-<UTC time>).",
)
@click.option("--seed", default=0, show_default=True, type=int, help="Random seed.")
@click.pass_context
def demo(ctx: click.Context, out_dir: Path | None, seed: int) -> None:
    """Simulate a session with scan and truth (later: model, tracking, exports) into OUT."""
    from legmocap.cli.main import _fail
    from legmocap.errors import LegmocapError
    from legmocap.pipeline.demo import run_demo

    if out_dir is None:
        stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%d-%H%M%S")
        out_dir = Path(f"legmocap-demo-{stamp}")
    quiet = ctx.obj.get("quiet", False)

    def on_step(k: int, n: int, step) -> None:
        if not quiet:
            click.echo(f"[{k}/{n}] {step.title} ...", err=True)

    try:
        state = run_demo(out_dir, ctx.obj["config"], seed=seed, on_step=on_step)
    except LegmocapError as exc:
        if ctx.obj.get("debug"):
            raise
        raise click.exceptions.Exit(_fail(exc)) from None
    click.echo(f"demo written to {out_dir}:")
    seen = set()
    for p in state.files.values():
        if p is not None and p not in seen:
            seen.add(p)
            click.echo(f"  {p}")
    for note in state.notes:
        click.echo(f"- {note}")

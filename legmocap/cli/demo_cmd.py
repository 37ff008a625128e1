"""``legmocap demo``: run the whole pipeline on simulated data and say what was written."""

from __future__ import annotations

import datetime
import sys
import time
from pathlib import Path

import click


class _Bars:
    """progress(stage, done, total) as one tqdm bar per stage on stderr (terminals only)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.stage: str | None = None
        self.bar = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled or total <= 1:
            return
        from tqdm import tqdm

        if stage != self.stage or self.bar is None:
            self.close()
            self.stage = stage
            self.bar = tqdm(total=total, desc=f"      {stage}", unit="frame", leave=False)
        self.bar.update(done - self.bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.bar, self.stage = None, None


@click.command("demo")
@click.option(
    "-o",
    "--out",
    "out_dir",
    type=click.Path(path_type=Path, file_okay=False),
    help="Fresh output folder (default: ./legmocap-demo-<UTC time>).",
)
@click.option("--seed", default=0, show_default=True, type=int, help="Random seed.")
@click.option(
    "--fps",
    type=click.Choice(["15", "30"]),
    default="30",
    show_default=True,
    help="Frame rate of the simulated Kinect v2 (15 is faster).",
)
@click.pass_context
def demo(ctx: click.Context, out_dir: Path | None, seed: int, fps: str) -> None:
    """Run legmocap end to end on a simulated subject, in about a minute.

    Simulates a Kinect v2 session of the thesis movement (hip and knee flexed to 90 deg
    and back) with its scan and ground truth, builds the subject's model (model.png),
    tracks the trial, prints its accuracy against the simulator's truth, exports it for
    OpenSim and AnyBody, compares it with the truth and writes report.html.
    """
    from legmocap.pipeline.demo import run_demo

    if out_dir is None:
        stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%d-%H%M%S")
        out_dir = Path(f"legmocap-demo-{stamp}")
    quiet = ctx.obj.get("quiet", False)
    bars = _Bars(enabled=not quiet and sys.stderr.isatty())

    def say(text: str = "") -> None:
        if not quiet:
            click.echo(text)

    def on_step(k: int, n: int, step) -> None:
        say(f"[{k}/{n}] {step.title}")

    def on_done(k: int, n: int, record) -> None:
        bars.close()
        for p in record.written:
            say(f"      -> {_shown(p, out_dir)}")
        for line in record.lines:
            say(f"      {line}")
        say(f"      ({record.wall_s:.1f} s, CPU {record.cpu_s:.1f} s)")

    say(f"legmocap demo into {out_dir}/: simulate, build the model, track, export, report")
    wall0, cpu0 = time.perf_counter(), time.process_time()
    try:
        state = run_demo(
            out_dir,
            ctx.obj["config"],
            seed=seed,
            fps=float(fps),
            on_step=on_step,
            on_done=on_done,
            progress=bars,
        )
    finally:
        bars.close()
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    if quiet:  # the final summary only: the accuracy and where the report is
        for rec in state.records:
            if rec.title.startswith("accuracy"):
                for line in rec.lines:
                    click.echo(line)
    say(f"done in {wall:.0f} s (CPU {cpu:.0f} s); every output is in {out_dir}/")
    click.echo(f"open the report: {state.files['report'].resolve()}")


def _shown(path: Path, out_dir: Path) -> str:
    try:
        text = str(Path(path).relative_to(out_dir))
    except ValueError:
        text = str(path)
    return text + "/" if Path(path).is_dir() else text

"""``legmocap batch``: run a study over Dask; ``legmocap batch init DIR`` writes a manifest."""

from __future__ import annotations

import click


class _DefaultRun(click.Group):
    """``legmocap batch study.toml ...`` means ``legmocap batch run study.toml ...``."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("-h", "--help"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


@click.group(cls=_DefaultRun)
def batch() -> None:
    """Run a study (study.toml) of many subjects and trials on a Dask cluster.

    \b
    legmocap batch study.toml -o OUTDIR [--workers N | --scheduler ADDR | --cluster slurm]
    legmocap batch study.toml -o OUTDIR --dry-run     (check, list what would be done)
    legmocap batch init DIR                           (write DIR/study.toml)

    Rerunning skips what is up to date. See docs/cluster.md.
    """


@batch.command("init")
@click.argument("folder", type=click.Path(file_okay=False))
@click.option("--force", is_flag=True, help="Overwrite an existing study.toml.")
def init(folder: str, force: bool) -> None:
    """Write FOLDER/study.toml for the session files found in FOLDER."""
    from legmocap.pipeline.batch_init import write_manifest

    path = write_manifest(folder, overwrite=force)
    click.echo(f"wrote {path}: check the scans, landmarks and body masses before running")


@batch.command("run")
@click.argument("manifest", type=click.Path(dir_okay=False))
@click.option(
    "-o",
    "--out",
    "out_dir",
    required=True,
    type=click.Path(file_okay=False),
    help="Output folder (created; rerunning skips what is up to date).",
)
@click.option("--workers", type=click.IntRange(1), help="Local worker processes (default: cores).")
@click.option("--scheduler", help="Address of a running Dask scheduler to join.")
@click.option(
    "--cluster",
    type=click.Choice(["slurm", "pbs", "sge"]),
    help="Start workers through dask-jobqueue with the manifest's [cluster] resources.",
)
@click.option("--serial", is_flag=True, help="Run in this process, without Dask.")
@click.option(
    "--dry-run", is_flag=True, help="Check the manifest and list what would be done; run nothing."
)
@click.pass_context
def run(
    ctx: click.Context,
    manifest: str,
    out_dir: str,
    workers: int | None,
    scheduler: str | None,
    cluster: str | None,
    serial: bool,
    dry_run: bool,
) -> None:
    """Build each subject's model once, then track, export and compare every trial.

    Rerunning with the same OUTDIR skips every trial whose inputs and configuration are
    unchanged and redoes the rest. Exit code 1 when a trial failed (see the table).
    """
    import os

    # single-threaded numerics in this process (--serial) and in the workers it starts
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from pathlib import Path

    from legmocap.pipeline.batch import (
        close_client,
        make_client,
        plan_study,
        run_study,
        summary_table,
    )
    from legmocap.pipeline.manifest import read_manifest

    if sum(bool(x) for x in (workers, scheduler, cluster, serial)) > 1:
        raise click.UsageError("give at most one of --workers, --scheduler, --cluster, --serial")
    study = read_manifest(manifest, base_config=ctx.obj.get("config"))
    n = len(study.trials)
    quiet = bool(ctx.obj.get("quiet"))
    if not quiet:
        click.echo(f"study {study.name}: {len(study.subjects)} subjects, {n} trials")
    if dry_run:
        plan = plan_study(study, out_dir)
        width = max((len(k) for k, _ in plan), default=0)
        for key, state in plan:
            click.echo(f"{key.ljust(width)}  {state}")
        todo = sum(state == "to do" for _, state in plan)
        click.echo(f"{todo} of {n} trials to do")
        return
    client = (
        None
        if serial
        else make_client(
            workers=workers, scheduler=scheduler, cluster=cluster, resources=study.cluster
        )
    )
    if client is not None and not quiet:
        click.echo(f"Dask dashboard: {client.dashboard_link}")
    try:
        with click.progressbar(length=n, label="trials", show_pos=True, hidden=quiet) as bar:
            outcomes = run_study(study, out_dir, client=client, progress=lambda _o: bar.update(1))
    finally:
        if client is not None:
            close_client(client)
    click.echo(summary_table(outcomes))
    failed = sum(o.status == "failed" for o in outcomes)
    skipped = sum(o.status == "skipped" for o in outcomes)
    click.echo(
        f"{n - failed} of {n} trials ok ({skipped} up to date); "
        f"summary: {Path(out_dir) / 'summary.csv'}"
    )
    if failed:
        ctx.exit(1)

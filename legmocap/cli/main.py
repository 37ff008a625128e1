"""The ``legmocap`` command group: global options, lazy subcommands, one-line errors.

Each subcommand lives in its own module of ``legmocap.cli`` and is imported only when it
runs, so ``legmocap --help`` stays fast. Add a command by adding one line to ``COMMANDS``.
"""

from __future__ import annotations

import importlib
import logging
import sys
from typing import Any

import click

from legmocap import __version__
from legmocap.errors import LegmocapError

#: command name -> "module:attribute" of its click command
COMMANDS: dict[str, str] = {
    "calibrate-depth": "legmocap.cli.calibrate_cmd:calibrate_depth_cmd",
    "config": "legmocap.cli.config_cmd:config",
    "simulate": "legmocap.cli.simulate_cmd:simulate",
    "capture": "legmocap.cli.capture_cmd:capture",
    "demo": "legmocap.cli.demo_cmd:demo",
    "devices": "legmocap.cli.devices_cmd:devices",
    "export": "legmocap.cli.export_cmd:export",
    "import": "legmocap.cli.import_cmd:import_",
    "info": "legmocap.cli.info_cmd:info",
    "compare": "legmocap.cli.compare_cmd:compare",
    "report": "legmocap.cli.report_cmd:report",
    "batch": "legmocap.cli.batch_cmd:batch",
    "model": "legmocap.cli.model_cmd:model",
    "refilter": "legmocap.cli.refilter_cmd:refilter",
    "scan": "legmocap.cli.scan_cmd:scan",
    "track": "legmocap.cli.track_cmd:track",
}


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMANDS:
            return None
        module, attr = COMMANDS[name].split(":")
        return getattr(importlib.import_module(module), attr)

    def invoke(self, ctx: click.Context) -> Any:
        """Run the subcommand; a LegmocapError becomes one line on stderr and exit code 1
        (here, so that click's CliRunner sees exactly what a user sees)."""
        try:
            return super().invoke(ctx)
        except LegmocapError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            raise click.exceptions.Exit(_fail(exc)) from None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="legmocap")
@click.option(
    "--config",
    "config_path",
    type=click.Path(dir_okay=False),
    help="TOML file with [capture], [model], [preprocess], [track], [export] tables.",
)
@click.option("--debug", is_flag=True, help="Show tracebacks and debug logging.")
@click.option("-q", "--quiet", is_flag=True, help="Only print errors and the final summary.")
@click.pass_context
def cli(ctx: click.Context, config_path: str | None, debug: bool, quiet: bool) -> None:
    """legmocap: marker-less lower-limb motion capture with a Kinect v2."""
    from legmocap.config import load_config

    logging.basicConfig(
        level=logging.DEBUG if debug else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
    ctx.obj["quiet"] = quiet
    try:
        ctx.obj["config"] = load_config(config_path)
    except LegmocapError as exc:
        if debug:
            raise
        raise click.exceptions.Exit(_fail(exc)) from None


def _fail(exc: BaseException) -> int:
    msg = str(exc).strip().splitlines()
    click.echo(f"legmocap: error: {msg[0] if msg else type(exc).__name__}", err=True)
    return 1


def main(argv: list[str] | None = None) -> Any:
    """Entry point: runs the group, turns LegmocapError into one line and exit code 1."""
    debug = "--debug" in (sys.argv[1:] if argv is None else argv)
    try:
        rv = cli.main(args=argv, prog_name="legmocap", standalone_mode=False)
        # without standalone mode click returns the code of a ctx.exit()/Exit
        if isinstance(rv, int) and rv != 0:
            sys.exit(rv)
        return rv
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    except click.Abort:
        click.echo("legmocap: aborted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except LegmocapError as exc:
        if debug:
            raise
        sys.exit(_fail(exc))
    except KeyboardInterrupt:
        click.echo("legmocap: interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()

"""``legmocap config``: show the configuration."""

from __future__ import annotations

import click


@click.group()
def config() -> None:
    """Show the configuration (defaults, or as resolved with --config)."""


@config.command("dump")
@click.option("--defaults", is_flag=True, help="Ignore --config and print the defaults.")
@click.pass_context
def dump(ctx: click.Context, defaults: bool) -> None:
    """Print the configuration as TOML."""
    from legmocap.config import Config, dump_toml

    cfg = Config() if defaults else ctx.obj["config"]
    click.echo(dump_toml(cfg), nl=False)

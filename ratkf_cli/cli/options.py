"""Option helpers shared by commands (config files, parameter types)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import click

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["POSITIVE", "load_config_file", "on_corrupt_option"]

#: A strictly positive float.
POSITIVE = click.FloatRange(min=0.0, min_open=True)

#: ``--on-corrupt stop|skip``, for every command that reads a log (``run``, ``convert``,
#: ``info``): the parameter ``on_corrupt``, given to ``open_log``.
on_corrupt_option = click.option(
    "--on-corrupt",
    type=click.Choice(["stop", "skip"]),
    default="stop",
    show_default=True,
    help="A damaged log: stop with an error, or (a bare MCAP, or a rosbag2 bag's MCAP "
    "storage file) read what is readable and report the lost bytes and chunks in the "
    "summary.",
)


def load_config_file(ctx: click.Context, param: click.Parameter, value: str | None) -> None:
    """Eager ``--config FILE`` callback: a TOML table of option defaults.

    Keys are flag names without the leading dashes (``init-depth = 10``,
    ``method = ["ekf", "rational"]``; underscores work too), at the top level or in a
    table named after the command (``[run]``); flags on the command line win over the file.
    """
    if value is None:
        return
    path = Path(value)
    try:
        data: dict[str, Any] = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise click.BadParameter(f"{path}: no such file", ctx=ctx, param=param) from err
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise click.BadParameter(f"{path}: {err}", ctx=ctx, param=param) from err
    table = data.get(ctx.command.name or "", data)
    # a key is a flag name (``method``, ``init-depth``) or the parameter's own name
    by_key: dict[str, click.Parameter] = {}
    for p in ctx.command.params:
        if isinstance(p, click.Option) and p.name and p.name != "config":
            by_key[p.name] = p
            for opt in p.opts:
                by_key[opt.lstrip("-").replace("-", "_")] = p
    defaults: dict[str, Any] = {}
    for key, val in table.items():
        option = by_key.get(key.replace("-", "_"))
        if option is None or option.name is None:
            raise click.BadParameter(f"{path}: unknown option {key!r}", ctx=ctx, param=param)
        if option.multiple and not isinstance(val, list):
            val = [val]
        defaults[option.name] = val
    ctx.default_map = {**(ctx.default_map or {}), **defaults}

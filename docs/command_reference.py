"""The README's "Commands" block, generated from the click commands themselves.

The README holds a cog block calling :func:`command_reference`; regenerate it with::

    python -m cogapp -r -I docs README.md

``tests/test_readme_commands.py`` fails when the README's block is not what this writes.
"""

from __future__ import annotations

import click

from ratkf_cli.cli import COMMANDS, main

#: the command that rewrites the README's generated blocks (the tests print it)
REGENERATE = "python -m cogapp -r -I docs README.md"


def usage_line(name: str) -> str:
    """``ratkf NAME ARGS -o METAVAR [OPTIONS]``: the command's arguments and required
    options as its own ``--help`` names them, the optional ones as ``[OPTIONS]``."""
    group = click.Context(main, info_name="ratkf")
    command = main.get_command(group, name)
    if command is None:
        raise KeyError(f"no command {name!r} in ratkf_cli.cli.COMMANDS")
    ctx = click.Context(command, info_name=name, parent=group)
    words = [f"ratkf {name}"]
    words += [_metavar(p, ctx) for p in command.params if isinstance(p, click.Argument)]
    for param in command.params:
        if isinstance(param, click.Option) and param.required:
            words.append(f"{param.opts[0]} {_metavar(param, ctx)}")
    words.append("[OPTIONS]")
    return " ".join(words)


def _metavar(param: click.Parameter, ctx: click.Context) -> str:
    try:
        return param.make_metavar(ctx)
    except TypeError:  # click < 8.2: make_metavar() takes no context
        return param.make_metavar()  # type: ignore[call-arg]


def command_reference() -> str:
    """A fenced block: per command (sorted) its usage line and, indented below it, the
    one-line help that ``ratkf --help`` lists for it."""
    lines = ["```"]
    for name in sorted(COMMANDS):
        lines += [usage_line(name), f"    {COMMANDS[name][1]}"]
    lines.append("```")
    return "\n".join(lines) + "\n"

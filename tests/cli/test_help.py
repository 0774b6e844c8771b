"""Every command has help text with examples, and every flag is documented."""

from __future__ import annotations

import click
import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main


@pytest.mark.parametrize("name", sorted(main.commands))
def test_command_help_documents_every_flag(name: str) -> None:
    command = main.commands[name]
    result = CliRunner().invoke(main, [name, "--help"])
    assert result.exit_code == 0
    assert "Example" in result.output
    for param in command.params:
        if isinstance(param, click.Option):
            assert param.help, f"{name} {param.opts} has no help text"
            assert param.opts[-1] in result.output


def test_version() -> None:
    result = CliRunner().invoke(main, ["--version"])
    assert result.exit_code == 0 and "ratkf" in result.output


def test_module_entry_point() -> None:
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "ratkf_cli", "--help"], capture_output=True, text=True, check=True
    )
    assert "rational" in out.stdout

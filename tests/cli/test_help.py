"""Every command has help text with examples, and every flag is documented."""

from __future__ import annotations

import click
import pytest
from click.testing import CliRunner

from ratkf_cli.cli import COMMANDS, main


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_command_help_documents_every_flag(name: str) -> None:
    command = main.get_command(click.Context(main), name)
    assert command is not None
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


def test_group_help_lists_every_command() -> None:
    result = CliRunner().invoke(main, ["--help"])
    assert result.exit_code == 0
    for name in COMMANDS:
        assert f"  {name} " in result.output


def test_run_imports_neither_the_other_commands_nor_scipy_stats() -> None:
    """Start-up: ``ratkf run`` loads its own command only (scipy.stats alone takes ~0.5 s)."""
    import json
    import subprocess
    import sys

    code = """
import json, sys, click
from ratkf_cli.cli import main
main.get_command(click.Context(main), "run")
prefixes = ("scipy.stats", "ratkf_cli.cli.", "ratkf_cli.evaluation", "ratkf_cli.paper",
            "ratkf_cli.simulate", "ratkf_cli.batch", "matplotlib", "dask")
print(json.dumps(sorted(m for m in sys.modules if m.startswith(prefixes))))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == [
        "ratkf_cli.cli.options",
        "ratkf_cli.cli.run",
        "ratkf_cli.cli.table",
    ]

"""The README's command list is what the click commands generate (issue 19, docs at home)."""

from __future__ import annotations

import io
import re
import shutil
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from ratkf_cli.cli import COMMANDS, main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
cogapp = pytest.importorskip(
    "cogapp", reason="cogapp is not installed (it comes with the test extra)"
)
sys.path.insert(0, str(DOCS))
try:
    from command_reference import REGENERATE, command_reference
finally:
    sys.path.remove(str(DOCS))


def _cog_check(path: Path) -> tuple[int, str]:
    """``cog --check`` of ``path`` as :data:`REGENERATE` runs it: exit status and output."""
    cog = cogapp.Cog()
    out = io.StringIO()
    cog.set_output(stdout=out, stderr=out)
    status = cog.main(["cog", "--check", "--diff", "-I", str(DOCS), str(path)])
    return status, out.getvalue()


def test_readme_command_list_is_current() -> None:
    status, output = _cog_check(README)
    assert status == 0, f"README.md's command list is stale: run `{REGENERATE}`\n{output}"


def test_a_stale_command_list_fails_the_check(tmp_path: Path) -> None:
    stale = tmp_path / "README.md"
    shutil.copy(README, stale)
    text = stale.read_text(encoding="utf-8")
    line = next(row for row in text.splitlines() if row.startswith("ratkf run "))
    stale.write_text(text.replace(line, "ratkf run LOG [OPTIONS]"), encoding="utf-8")
    assert _cog_check(stale)[0] != 0


def test_each_usage_line_has_what_the_commands_help_requires() -> None:
    block = command_reference()
    assert block in README.read_text(encoding="utf-8")
    usages = re.findall(r"^ratkf ([a-z]+) (.*)$", block, re.M)
    assert [name for name, _ in usages] == sorted(COMMANDS)
    for name, usage in usages:
        result = CliRunner().invoke(main, [name, "--help"])
        assert result.exit_code == 0, result.output
        # "Usage: ratkf run [OPTIONS] LOG": every argument of the command's own usage
        own = re.search(r"Usage: .*? \[OPTIONS\] ?(.*)", result.output)
        assert own is not None, result.output
        for argument in own.group(1).split():
            assert argument in usage.split(), (name, argument, usage)
        command = main.get_command(click.Context(main), name)
        assert command is not None
        for param in command.params:
            if isinstance(param, click.Option) and param.required:
                assert f" {param.opts[0]} " in f" {usage} ", (name, param.opts)

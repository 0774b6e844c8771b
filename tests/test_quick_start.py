"""The README's quick start leaves a user able to run what it shows (issue 23, item 10)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from ratkf_cli.cli import COMMANDS, main

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
QUICK = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]


def _pyproject_extras() -> dict[str, list[str]]:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return dict(doc["project"]["optional-dependencies"])


def test_first_command_installs_what_paper_and_eval_plot_need() -> None:
    first = re.findall(r"```sh\n(.*?)\n```", QUICK, re.S)[0]
    install = re.search(r"pip install (\S+)", first)
    assert install is not None, first
    spec = install.group(1).strip("'\"")
    extras = re.search(r"\[(.*)\]", spec)
    assert extras is not None and "plot" in extras.group(1).split(","), spec
    assert any(dep.startswith("matplotlib") for dep in _pyproject_extras()["plot"])


def test_quick_start_says_virtualenv_and_how_long_the_tests_take() -> None:
    assert "python -m venv" in QUICK
    assert QUICK.index("venv") < QUICK.index("```sh")
    assert re.search(r"about \d+ minutes", QUICK)


def test_every_command_the_readme_shows_exists() -> None:
    # fenced blocks, opening and closing fences paired (a toml block is one too)
    blocks = "\n".join(re.findall(r"^```[a-z]*\n(.*?)^```", README, re.S | re.M))
    shown = set(re.findall(r"^ratkf ([a-z]+) ", blocks, re.M))
    shown |= set(re.findall(r"`ratkf ([a-z]+)[ `]", README))
    assert shown and shown <= set(COMMANDS), shown - set(COMMANDS)


def test_the_missing_matplotlib_hint_works_from_a_clone(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from ratkf_cli.errors import PLOT_INSTALL_HINT

    assert "python -m pip install '.[plot]'" in PLOT_INSTALL_HINT
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    result = CliRunner().invoke(main, ["paper", str(tmp_path / "p"), "--quick"])
    assert result.exit_code == 1
    assert "python -m pip install '.[plot]'" in result.output and "--no-figures" in result.output

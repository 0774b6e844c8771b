"""docs/architecture.md and the package tree say the same (issue 19, Done-when 5)."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")

# `ratkf_cli.<package>` | `<entry point>` rows of the doc's tables
ROWS = re.findall(r"\| `(ratkf_cli\.[a-z_]+)` \| ([^|]+) \|", DOC)


def test_every_package_is_on_the_page() -> None:
    packages = {
        f"ratkf_cli.{p.name}"
        for p in (ROOT / "ratkf_cli").iterdir()
        if (p / "__init__.py").is_file()
    }
    named = {package for package, _ in ROWS}
    assert packages <= named | {"ratkf_cli.formats"}, sorted(packages - named)
    assert named <= packages | {"ratkf_cli.pipeline"}, sorted(named - packages)


def test_every_entry_point_imports() -> None:
    assert len(ROWS) >= 15
    for package, entries in ROWS:
        module = importlib.import_module(package)
        for entry in re.findall(r"`([A-Za-z_]+)(?:[(.][^`]*)?`", entries):
            assert hasattr(module, entry), f"{package}.{entry} named in docs/architecture.md"


def test_every_output_module_is_on_the_page() -> None:
    modules = {f"output/{p.name}" for p in (ROOT / "ratkf_cli" / "output").glob("*.py")} - {
        "output/__init__.py"
    }
    named = set(re.findall(r"`(output/[a-z_]+\.py)`", DOC))
    assert modules == named, (sorted(modules - named), sorted(named - modules))


def test_no_module_is_over_500_lines() -> None:
    """Issue 19's bound on module size, kept by every later change."""
    package = ROOT / "ratkf_cli"
    long = {
        str(p.relative_to(package)): n
        for p in package.rglob("*.py")
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > 500
    }
    assert not long, f"modules over 500 lines: {long}"

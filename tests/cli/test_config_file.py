"""``--config FILE``: TOML defaults by flag name; the command line wins."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner
from mcap.reader import make_reader

from ratkf_cli.cli import main


def _config_of(out: Path) -> dict[str, object]:
    with out.open("rb") as f:
        (record,) = [m for m in make_reader(f).iter_metadata() if m.name == "ratkf"]
    return json.loads(record.metadata["config"])


def test_config_file_sets_defaults_and_flags_win(sample_log: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "ratkf.toml"
    cfg.write_text('init-depth = 10\nmethod = ["ekf", "rational"]\nmax_features = 40\n')
    out = tmp_path / "o.mcap"
    args = [
        "run",
        str(sample_log),
        "-o",
        str(out),
        "--config",
        str(cfg),
        "--no-copy-input",
        "--max-features",
        "50",
        "-q",
    ]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    config = _config_of(out)
    assert config["methods"] == ["ekf", "rational"]
    assert config["filter"]["init_depth_m"] == 10.0  # type: ignore[index]
    assert config["tracker"]["max_features"] == 50  # type: ignore[index]


def test_a_run_table_and_a_single_method(sample_log: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "ratkf.toml"
    cfg.write_text('[run]\nmethod = "ekf"\nmax-features = 30\n')
    out = tmp_path / "o.mcap"
    result = CliRunner().invoke(
        main,
        ["run", str(sample_log), "-o", str(out), "--config", str(cfg), "-q", "--no-copy-input"],
    )
    assert result.exit_code == 0, result.output
    assert _config_of(out)["methods"] == ["ekf"]


def test_unknown_keys_and_bad_files_are_usage_errors(sample_log: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("bogus = 1\n")
    broken = tmp_path / "broken.toml"
    broken.write_text("init-depth = \n")
    for cfg, message in (
        (bad, "unknown option 'bogus'"),
        (broken, str(broken)),
        (tmp_path / "missing.toml", "no such file"),
    ):
        result = CliRunner().invoke(
            main, ["run", str(sample_log), "-o", str(tmp_path / "o.mcap"), "--config", str(cfg)]
        )
        assert result.exit_code == 2
        errors = [line for line in result.output.splitlines() if line.startswith("Error:")]
        assert len(errors) == 1 and message in errors[0]

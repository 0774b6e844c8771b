"""``ratkf batch --manifest``: per-log options, and one error line for a bad manifest."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from ratkf_cli.cli import main

MOUNTS = {
    "north": "0.1 0 0.2 -0.5 0.5 -0.5 0.5",
    "south": "0.2 0.05 0.3 -0.5 0.5 -0.5 0.5",
    "west": "0 -0.05 0.25 -0.5 0.5 -0.5 0.5",
}


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [
            (channel.topic, message.log_time, message.data)
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False)
        ]


def _config(path: Path) -> dict[str, object]:
    with path.open("rb") as f:
        record = next(m for m in make_reader(f).iter_metadata() if m.name == "ratkf")
    result: dict[str, object] = json.loads(record.metadata["config"])
    return result


@pytest.fixture(scope="module")
def robots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("robots")
    for seed, name in enumerate(MOUNTS, start=7):
        out = root / name / f"{name}.mcap"
        out.parent.mkdir()
        result = CliRunner().invoke(
            main, ["simulate", str(out), "--seconds", "1.5", "--seed", str(seed)]
        )
        assert result.exit_code == 0, result.output
    return root


def test_three_mounts_give_the_outputs_of_three_runs(robots: Path, tmp_path: Path) -> None:
    manifest = tmp_path / "fleet.toml"
    # inputs relative to the manifest's directory; a glob; defaults under the entries
    text = '[defaults]\nmethod = ["ekf", "rational"]\ninit-depth = 4\n'
    for name, mount in MOUNTS.items():
        where = os.path.relpath(robots / name, tmp_path)
        text += f'\n[[log]]\ninput = "{where}/*.mcap"\nextrinsics = "{mount}"\n'
    text += "init-depth = 6\n"  # the last entry's own
    manifest.write_text(text)
    out = tmp_path / "out"
    result = CliRunner().invoke(
        main, ["batch", "--manifest", str(manifest), "-o", str(out), "-q", "--max-features", "40"]
    )
    assert result.exit_code == 0, result.output
    for name, mount in MOUNTS.items():
        depth = "6" if name == "west" else "4"
        single = tmp_path / f"{name}.mcap"
        flags = ["--method", "ekf", "--method", "rational", "--init-depth", depth]
        run = CliRunner().invoke(
            main,
            ["run", str(robots / name / f"{name}.mcap"), "-o", str(single), "-q",
             "--max-features", "40", "--extrinsics", mount, *flags],
        )  # fmt: skip
        assert run.exit_code == 0, run.output
        assert _messages(out / f"{name}.mcap") == _messages(single)
        assert _config(out / f"{name}.mcap")["extrinsics"] == [float(v) for v in mount.split()]
    report = json.loads((out / "summary.json").read_text())
    assert report["counts"] == {"ok": 3, "skipped": 0, "failed": 0}


A = '[[log]]\ninput = "{a}"\n'

BAD_MANIFESTS = [
    (A + 'pose-topc = "/odom"\n', "[[log]] 1 ({a}): unknown option 'pose-topc'"),
    (A + '[[log]]\ninput = "{b}"\ninit-depth = -1\n', "[[log]] 2 ({b}): init-depth:"),
    (A + 'extrinsics = "1 2 3"\n', "[[log]] 1 ({a}): --extrinsics must be 7"),
    (A + '[[log]]\ninput = "{dir}/*/*.mcap"\n', "is also an input of {manifest} [[log]] 1"),
    ('[[log]]\nextrinsics = "0 0 0 0 0 0 1"\n', "[[log]] 1: 'input' must be a path"),
    ('[defaults]\nmethod = "kalman"\n' + A, "[defaults]: method:"),
    ('[log]\ninput = "{a}"\n', "no [[log]] entry"),
    (A + "force = true\n", "unknown option 'force'"),
    ("[[log]\n", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "expected"), BAD_MANIFESTS)
def test_a_bad_manifest_is_one_error_line_before_any_job(
    robots: Path, tmp_path: Path, text: str, expected: str
) -> None:
    a, b = robots / "north" / "north.mcap", robots / "south" / "south.mcap"
    manifest = tmp_path / "fleet.toml"
    manifest.write_text(text.format(a=a, b=b, dir=robots))
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["batch", "--manifest", str(manifest), "-o", str(out)])
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"Error: {manifest}"), lines
    assert expected.format(a=a, b=b, manifest=manifest) in lines[0]
    assert not out.exists()


def test_missing_manifest_and_no_input_are_errors(tmp_path: Path) -> None:
    runner = CliRunner()
    missing = runner.invoke(main, ["batch", "--manifest", str(tmp_path / "x.toml"), "-o", "o"])
    assert missing.exit_code == 1 and "x.toml: no such manifest file" in missing.output
    nothing = runner.invoke(main, ["batch", "-o", str(tmp_path / "o")])
    assert nothing.exit_code == 1 and "at least one INPUT or --manifest" in nothing.output


def test_command_line_inputs_join_the_manifest_with_the_command_line_options(
    robots: Path, tmp_path: Path
) -> None:
    manifest = tmp_path / "m.toml"
    manifest.write_text(
        f'[[log]]\ninput = "{robots}/north/north.mcap"\nextrinsics = "{MOUNTS["north"]}"\n'
    )
    out = tmp_path / "out"
    south = robots / "south" / "south.mcap"
    result = CliRunner().invoke(
        main,
        ["batch", "--manifest", str(manifest), str(south), "-o", str(out), "-q",
         "--max-features", "30", "--no-copy-input"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert _config(out / "north.mcap")["extrinsics"] is not None
    assert _config(out / "south.mcap")["extrinsics"] is None
    assert _config(out / "south.mcap")["tracker"] == _config(out / "north.mcap")["tracker"]
    twice = CliRunner().invoke(
        main, ["batch", "--manifest", str(manifest), f"{robots}/*/*.mcap", "-o", str(out)]
    )
    assert twice.exit_code == 1
    assert twice.output.strip() == (
        f"Error: {manifest} [[log]] 1 ({robots}/north/north.mcap): "
        f"{robots}/north/north.mcap is also an input of the command line"
    )

"""``ratkf batch --scheduler tls://``: a TLS Dask cluster on 127.0.0.1 with a throw-away CA."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from ratkf_cli.batch.security import plain_tcp_warning
from ratkf_cli.cli import main

pytest.importorskip("distributed", reason="Dask distributed is not installed")
pytest.importorskip("cryptography", reason="the test CA is made with the cryptography package")

from tls_certs import ThrowawayCA, TlsFiles  # noqa: E402

FAST = ["--max-features", "40", "--method", "ekf", "--method", "rational"]


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    with path.open("rb") as f:
        return [
            (channel.topic, message.log_time, message.data)
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False)
        ]


def _flags(files: TlsFiles) -> list[str]:
    return ["--tls-ca-file", str(files.ca_file), "--tls-cert", str(files.cert),
            "--tls-key", str(files.key)]  # fmt: skip


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("pki")
    ca = ThrowawayCA(root / "cluster", "cluster")
    other = ThrowawayCA(root / "other", "other")
    return {
        "ca": ca,
        "scheduler": ca.issue("scheduler"),
        "client": ca.issue("client"),
        "expired": ca.issue("expired-client", expired=True),
        "stranger": other.issue("client"),
    }


@pytest.fixture(scope="module")
def tls_scheduler(pki: dict[str, Any]) -> Iterator[str]:
    """The address of a TLS LocalCluster (one worker process) on 127.0.0.1."""
    from distributed import LocalCluster
    from distributed.security import Security

    server: TlsFiles = pki["scheduler"]
    security = Security(
        tls_ca_file=str(server.ca_file),
        tls_scheduler_cert=str(server.cert),
        tls_scheduler_key=str(server.key),
        tls_worker_cert=str(server.cert),
        tls_worker_key=str(server.key),
        tls_client_cert=str(server.cert),
        tls_client_key=str(server.key),
        require_encryption=True,
    )
    cluster = LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=True,
        protocol="tls://",
        host="127.0.0.1",
        security=security,
        dashboard_address=None,
    )
    try:
        assert cluster.scheduler_address.startswith("tls://127.0.0.1:")
        yield cluster.scheduler_address
    finally:
        cluster.close()


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("tls_logs")
    made = []
    for name, seed in (("dock", 11), ("yard", 12)):
        out = root / f"{name}.mcap"
        result = CliRunner().invoke(
            main, ["simulate", str(out), "--seconds", "1.5", "--seed", str(seed)]
        )
        assert result.exit_code == 0, result.output
        made.append(out)
    return made


def _one_error(output: str) -> str:
    lines = [line for line in output.strip().splitlines() if line.strip()]
    assert len(lines) == 1, output
    assert lines[0].startswith("Error: ") and "Traceback" not in output
    return lines[0]


def test_tls_batch_outputs_equal_the_process_pool_outputs(
    logs: list[Path],
    pki: dict[str, Any],
    tls_scheduler: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    pool, tls = tmp_path / "pool", tmp_path / "tls"
    inputs = [str(p) for p in logs]
    first = CliRunner().invoke(main, ["batch", *inputs, "-o", str(pool), "-q", "--workers", "1",
                                      *FAST])  # fmt: skip
    assert first.exit_code == 0, first.output
    # relative inputs: the workers (started elsewhere) get absolute paths
    monkeypatch.chdir(logs[0].parent)
    inputs = [p.name for p in logs]
    result = CliRunner().invoke(
        main,
        ["batch", *inputs, "-o", str(tls), "--scheduler", tls_scheduler, *_flags(pki["client"]),
         *FAST],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "Warning" not in result.output
    report = json.loads((tls / "summary.json").read_text())
    assert [j["input"] for j in report["jobs"]] == inputs
    assert report["executor"] == f"dask {tls_scheduler}"
    assert report["counts"] == {"ok": 2, "skipped": 0, "failed": 0}
    for log in logs:
        assert _messages(tls / f"{log.stem}.mcap") == _messages(pool / f"{log.stem}.mcap")


def test_certificates_from_the_dask_configuration(
    logs: list[Path], pki: dict[str, Any], tls_scheduler: str, tmp_path: Path
) -> None:
    import dask

    client: TlsFiles = pki["client"]
    settings = {
        "distributed.comm.tls.ca-file": str(client.ca_file),
        "distributed.comm.tls.client.cert": str(client.cert),
        "distributed.comm.tls.client.key": str(client.key),
    }
    out = tmp_path / "out"
    with dask.config.set(settings):
        result = CliRunner().invoke(
            main, ["batch", str(logs[0]), "-o", str(out), "--scheduler", tls_scheduler, *FAST]
        )
    assert result.exit_code == 0, result.output
    missing = {**settings, "distributed.comm.tls.client.key": str(tmp_path / "gone.pem")}
    with dask.config.set(missing):
        result = CliRunner().invoke(
            main, ["batch", str(logs[0]), "-o", str(out), "--scheduler", tls_scheduler]
        )
    line = _one_error(result.output)
    assert line == f"Error: distributed.comm.tls.client.key {tmp_path / 'gone.pem'}: no such file"


@pytest.mark.parametrize(
    ("who", "expected"),
    [
        ("stranger", "self-signed certificate in certificate chain"),  # another CA
        ("expired", "TLS handshake with Dask scheduler"),  # the scheduler refuses it
    ],
)
def test_a_failed_handshake_is_one_error_line_and_only_a_summary(
    logs: list[Path], pki: dict[str, Any], tls_scheduler: str, tmp_path: Path, who: str,
    expected: str,
) -> None:  # fmt: skip
    out = tmp_path / "out"
    result = CliRunner().invoke(
        main,
        ["batch", str(logs[0]), "-o", str(out), "--scheduler", tls_scheduler, *_flags(pki[who])],
    )
    assert result.exit_code == 1
    line = _one_error(result.output)
    assert line.startswith(f"Error: TLS handshake with Dask scheduler {tls_scheduler} failed")
    assert expected in line
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    report = json.loads((out / "summary.json").read_text())
    assert report["complete"] is False and report["error"] == line.removeprefix("Error: ")
    assert report["counts"]["pending"] == 1


def test_a_plain_tcp_scheduler_asked_for_tls_is_one_error_line(
    logs: list[Path], pki: dict[str, Any], tmp_path: Path
) -> None:
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1", dashboard_address=":0"
    ) as cluster:
        address = cluster.scheduler_address.replace("tcp://", "tls://")
        result = CliRunner().invoke(
            main,
            ["batch", str(logs[0]), "-o", str(tmp_path), "--scheduler", address,
             *_flags(pki["client"])],
        )  # fmt: skip
    assert result.exit_code == 1
    line = _one_error(result.output)
    assert (
        line == f"Error: TLS handshake with Dask scheduler {address} failed: it does not speak TLS"
    )


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        (["--tls-ca-file", "{ca}", "--tls-cert", "{cert}", "--tls-key", "{missing}"],
         "Error: --tls-key {missing}: no such file"),
        (["--tls-ca-file", "{ca}", "--tls-cert", "{cert}"],
         "Error: --tls-key missing: --tls-ca-file, --tls-cert and --tls-key go together"),
        (["--tls-ca-file", "{dir}", "--tls-cert", "{cert}", "--tls-key", "{key}"],
         "Error: --tls-ca-file {dir}: is a directory, not a PEM file"),
        ([], "Error: tls://127.0.0.1:9: TLS needs certificates"),
    ],
)  # fmt: skip
def test_tls_files_are_checked_before_connecting(
    logs: list[Path], pki: dict[str, Any], tmp_path: Path, flags: list[str], expected: str
) -> None:
    client: TlsFiles = pki["client"]
    names = {"ca": client.ca_file, "cert": client.cert, "key": client.key,
             "missing": tmp_path / "nope-key.pem", "dir": tmp_path}  # fmt: skip
    out = tmp_path / "out"
    # nothing listens on port 9: an attempt to connect would be a different error
    result = CliRunner().invoke(
        main,
        ["batch", str(logs[0]), "-o", str(out), "--scheduler", "tls://127.0.0.1:9",
         *(f.format(**names) for f in flags)],
    )  # fmt: skip
    assert result.exit_code == 1
    assert _one_error(result.output).startswith(expected.format(**names))
    assert not out.exists()


def test_tls_files_need_a_tls_scheduler(
    pki: dict[str, Any], logs: list[Path], tmp_path: Path
) -> None:
    for scheduler in (["--scheduler", "tcp://127.0.0.1:9"], ["--scheduler", "local"], []):
        result = CliRunner().invoke(
            main, ["batch", str(logs[0]), "-o", str(tmp_path), *scheduler, *_flags(pki["client"])]
        )
        assert result.exit_code == 1
        assert "need a tls:// " in _one_error(result.output)


def test_a_remote_plain_tcp_scheduler_is_warned_about(tmp_path: Path) -> None:
    # the pattern matches no log, so the batch never connects: no remote host needed
    result = CliRunner().invoke(
        main,
        ["batch", str(tmp_path / "none*.mcap"), "-o", str(tmp_path / "out"),
         "--scheduler", "tcp://192.0.2.1:8786"],
    )  # fmt: skip
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert lines[0].startswith("Warning: tcp://192.0.2.1:8786 is plain TCP: unencrypted and")
    assert "use a tls:// scheduler" in lines[0]
    assert lines[-1] == "Error: 1 of 1 inputs failed"


@pytest.mark.parametrize(
    ("address", "warned"),
    [
        ("tcp://10.0.0.5:8786", True),
        ("sched-host:8786", True),
        ("tcp://[2001:db8::1]:8786", True),
        ("tcp://127.0.0.1:8786", False),
        ("tcp://127.0.0.2:8786", False),
        ("tcp://localhost:8786", False),
        ("tcp://[::1]:8786", False),
        ("tls://10.0.0.5:8786", False),
        ("local", False),
    ],
)
def test_which_addresses_are_warned_about(address: str, warned: bool) -> None:
    assert (plain_tcp_warning(address) is not None) == warned

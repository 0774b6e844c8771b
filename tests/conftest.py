"""Shared fixtures: paths to the bundled sample and to the external logs; the ``slow``
marker (run with ``RATKF_SLOW_TESTS=1``)."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import IndexType, Writer

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_logs" / "corridor.mcap"
EXTERNAL = ROOT.parent / "shared" / "external_logs"
#: the real TUM RGB-D frames (``../shared/external_datasets``; a worktree looks one level up)
TUM_FOLDER = next(
    (
        base / "shared" / "external_datasets" / "tum_fr3_long_office_household_1hz"
        for base in (ROOT.parent, ROOT.parent.parent)
        if (base / "shared" / "external_datasets").is_dir()
    ),
    ROOT.parent / "shared" / "external_datasets" / "tum_fr3_long_office_household_1hz",
)

#: ``RATKF_SLOW_TESTS=1`` runs the tests marked ``slow`` (the long variants of quick ones)
RUN_SLOW = os.environ.get("RATKF_SLOW_TESTS") == "1"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip the tests marked ``slow``, with the reason, unless ``RATKF_SLOW_TESTS=1``."""
    if RUN_SLOW:
        return
    skip = pytest.mark.skip(reason="slow (the long variant of a quick test): RATKF_SLOW_TESTS=1")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def external_logs() -> Path:
    """The folder of real logs written by other tools (skips when absent)."""
    if not EXTERNAL.is_dir():
        pytest.skip(f"external logs folder {EXTERNAL} is absent")
    return EXTERNAL


@pytest.fixture(scope="session")
def tum_folder() -> Path:
    """The real TUM RGB-D sequence (16 frames at 1 Hz, mocap poses; skips when absent)."""
    if not (TUM_FOLDER / "rgb.txt").is_file():
        pytest.skip(f"TUM RGB-D folder {TUM_FOLDER} is absent")
    return TUM_FOLDER


@pytest.fixture(scope="session")
def sample_log() -> Path:
    """The bundled corridor sample."""
    if not SAMPLE.exists():
        pytest.fail(f"bundled sample {SAMPLE} is missing: run sample_logs/make_samples.py")
    return SAMPLE


@pytest.fixture(scope="session")
def short_sample_log(sample_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The first 3 s of the bundled sample (30 of its 100 images, copied by ``ratkf
    convert``), with the sample's truth file beside it (it covers these images): for
    tests that run the pipeline several times and need a real log, not a long one."""
    import shutil

    from click.testing import CliRunner

    from ratkf_cli.cli import main

    out = tmp_path_factory.mktemp("short_sample") / "corridor_3s.mcap"
    result = CliRunner().invoke(main, ["convert", str(sample_log), str(out), "--end", "3"])
    assert result.exit_code == 0, result.output
    shutil.copyfile(f"{sample_log}.truth.json", f"{out}.truth.json")
    return out


@pytest.fixture(scope="session")
def corridor_ekf_rational(sample_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``ratkf run`` of the bundled sample with ``ekf`` and ``rational`` at
    ``--init-depth 10`` (every output, input copied), made once: read-only for the tests."""
    from click.testing import CliRunner

    from ratkf_cli.cli import main

    out = tmp_path_factory.mktemp("corridor_run") / "corridor_out.mcap"
    args = ["run", str(sample_log), "-o", str(out), "--init-depth", "10"]
    args += ["--method", "ekf", "--method", "rational", "--quiet"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    return out


#: ``(name, metadata)`` of an MCAP metadata record to add
MetadataSpec = tuple[str, dict[str, str]]
#: ``(name, media_type, log_time_ns, create_time_ns, data)`` of an MCAP attachment to add
AttachmentSpec = tuple[str, str, int, int, bytes]


def _copy_with_extras(
    src: Path,
    dst: Path,
    metadata: Sequence[MetadataSpec],
    attachments: Sequence[AttachmentSpec],
    index_types: IndexType = IndexType.ALL,
) -> Path:
    """Copy the bare MCAP ``src`` to ``dst`` record for record (profile, schemas, channels,
    messages and metadata records as stored) with the mcap Writer, adding ``metadata``
    records and ``attachments``: the first of each before the messages, the rest after."""
    with src.open("rb") as fin, dst.open("wb") as fout:
        reader = make_reader(fin)
        writer = Writer(fout, index_types=index_types)
        writer.start(profile=reader.get_header().profile, library="ratkf-tests")
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, dict(record.metadata))
        cut_m, cut_a = min(1, len(metadata)), min(1, len(attachments))

        def add(meta: Sequence[MetadataSpec], atts: Sequence[AttachmentSpec]) -> None:
            for name, mapping in meta:
                writer.add_metadata(name, dict(mapping))
            for name, media_type, log_time, create_time, data in atts:
                writer.add_attachment(create_time, log_time, name, media_type, data)

        add(metadata[:cut_m], attachments[:cut_a])
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic,
                    channel.message_encoding,
                    schemas[schema.id] if schema is not None else 0,
                    dict(channel.metadata),
                )
            writer.add_message(
                channels[channel.id],
                message.log_time,
                message.data,
                message.publish_time,
                message.sequence,
            )
        add(metadata[cut_m:], attachments[cut_a:])
        writer.finish()
    return dst


@pytest.fixture(scope="session")
def mcap_with_extras() -> Callable[..., Path]:
    """``mcap_with_extras(src, dst, metadata, attachments, index_types=IndexType.ALL)``:
    copy a bare MCAP adding metadata records and attachments (see :func:`_copy_with_extras`)."""
    return _copy_with_extras


def mcap_records(path: Path) -> tuple[list[MetadataSpec], list[AttachmentSpec]]:
    """The metadata records and attachments of an MCAP file, read with the mcap reader."""
    with path.open("rb") as f:
        reader = make_reader(f)
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        attachments = [
            (a.name, a.media_type, a.log_time, a.create_time, bytes(a.data))
            for a in reader.iter_attachments()
        ]
    return metadata, attachments


@pytest.fixture(scope="session")
def read_mcap_records() -> Callable[[Path], tuple[list[MetadataSpec], list[AttachmentSpec]]]:
    """``read_mcap_records(path)``: metadata records and attachments read with the mcap
    reader, as ``(name, mapping)`` and ``(name, media_type, log_time, create_time, data)``."""
    return mcap_records

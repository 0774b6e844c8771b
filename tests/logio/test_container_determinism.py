"""The same corridor in every container gives bit-identical landmark estimates (issue 3,
Done-when 3): ROS 1 bag, rosbag2 sqlite3, rosbag2 MCAP, bare MCAP (CDR), the ROS 1 bag
converted to a ros1-profile MCAP; bare MCAP with Foxglove protobuf schemas and the same
data as Foxglove JSON match the ROS variant when every run has the same ``--pose-sigma``.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from ratkf_cli.config import RunConfig
from ratkf_cli.logio import open_log
from ratkf_cli.logio.convert import ConvertConfig, convert
from ratkf_cli.pipeline import run
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate

FORMATS = {
    "mcap": "corridor.mcap",
    "db3": "corridor_db3",
    "rosbag2-mcap": "corridor_rosbag2",
    "bag": "corridor.bag",
    "mcap-protobuf": "corridor_pb.mcap",
}
SIGMA = (0.005, 0.1)


def _json_value(msg: Any) -> dict[str, Any]:
    """A protobuf message as Foxglove JSON: times ``{sec, nsec}``, bytes base64."""
    out: dict[str, Any] = {}
    for fd in msg.DESCRIPTOR.fields:  # every field, as Foxglove JSON writers do
        value = getattr(msg, fd.name)
        if fd.message_type is not None and fd.message_type.full_name == "google.protobuf.Timestamp":
            out[fd.name] = {"sec": value.seconds, "nsec": value.nanos}
        elif fd.message_type is not None:
            out[fd.name] = [_json_value(v) for v in value] if fd.is_repeated else _json_value(value)
        elif isinstance(value, bytes):
            out[fd.name] = base64.b64encode(value).decode("ascii")
        elif fd.is_repeated:
            out[fd.name] = list(value)
        else:
            out[fd.name] = value
    return out


def _protobuf_to_json(src: Path, dst: Path) -> None:
    """Rewrite a protobuf MCAP as JSON-encoded Foxglove messages (jsonschema schemas)."""
    with src.open("rb") as f, dst.open("wb") as g:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory()])
        writer = Writer(g, compression=CompressionType.ZSTD)
        writer.start(profile="", library="test")
        channels: dict[str, int] = {}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            if channel.topic not in channels:
                sid = writer.register_schema(schema.name, "jsonschema", b"{}")
                channels[channel.topic] = writer.register_channel(channel.topic, "json", sid)
            data = json.dumps(_json_value(decoded)).encode()
            writer.add_message(channels[channel.topic], message.log_time, data, message.log_time)
        writer.finish()


@pytest.fixture(scope="module")
def variants(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("containers")
    scenario = CorridorScenario(seconds=2.0, fps=10.0)
    logs = {}
    for fmt, name in FORMATS.items():
        logs[fmt] = root / name
        simulate(SimulateConfig(out=logs[fmt], scenario=scenario, format=fmt))
    logs["ros1-mcap"] = root / "corridor_ros1.mcap"
    convert(ConvertConfig(logs["bag"], logs["ros1-mcap"]))
    logs["mcap-json"] = root / "corridor_json.mcap"
    _protobuf_to_json(logs["mcap-protobuf"], logs["mcap-json"])
    return logs


def _final_map(log: Path, out: Path, sigma: tuple[float, float] | None) -> tuple[Any, Any]:
    from test_camera_models import final_map

    run(RunConfig(input_path=log, output_path=out, copy_input=False, pose_sigma=sigma))
    m = final_map(out)
    return m["pos"], m["cov"]


def test_containers_and_profiles_are_what_they_claim(variants: dict[str, Path]) -> None:
    expected = {
        "mcap": ("mcap", ("cdr",)),
        "db3": ("rosbag2", ("cdr",)),
        "rosbag2-mcap": ("rosbag2", ("cdr",)),
        "bag": ("rosbag1", ("ros1",)),
        "ros1-mcap": ("mcap", ("ros1",)),
        "mcap-protobuf": ("mcap", ("protobuf",)),
        "mcap-json": ("mcap", ("json",)),
    }
    for fmt, (container, encodings) in expected.items():
        with open_log(variants[fmt]) as log:
            assert (log.container, log.encodings) == (container, encodings), fmt
            assert log.message_count == 141


def test_ros_containers_give_bit_identical_maps(variants: dict[str, Path], tmp_path: Path) -> None:
    ref_pos, ref_cov = _final_map(variants["mcap"], tmp_path / "ref.mcap", None)
    assert len(ref_pos) > 200
    for fmt in ("db3", "rosbag2-mcap", "bag", "ros1-mcap"):
        pos, cov = _final_map(variants[fmt], tmp_path / f"{fmt}.mcap", None)
        assert np.array_equal(pos, ref_pos) and np.array_equal(cov, ref_cov), fmt


def test_foxglove_protobuf_and_json_match_ros_with_the_same_pose_sigma(
    variants: dict[str, Path], tmp_path: Path
) -> None:
    ref_pos, ref_cov = _final_map(variants["bag"], tmp_path / "ref.mcap", SIGMA)
    for fmt in ("mcap-protobuf", "mcap-json"):
        pos, cov = _final_map(variants[fmt], tmp_path / f"{fmt}.mcap", SIGMA)
        assert np.array_equal(pos, ref_pos) and np.array_equal(cov, ref_cov), fmt

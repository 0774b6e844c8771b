"""KLT re-identification (``--reidentify``): an occluded feature comes back with its id."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap.writer import Writer
from scipy.spatial.transform import Rotation

from ratkf_cli.cli import main
from ratkf_cli.config import RunConfig
from ratkf_cli.errors import ConfigError
from ratkf_cli.evaluation.output_log import read_run_output
from ratkf_cli.geometry.camera import CameraModel
from ratkf_cli.geometry.pose import CameraPose
from ratkf_cli.pipeline import run
from ratkf_cli.simulate import CorridorScenario, SimulateConfig, simulate
from ratkf_cli.simulate.messages import TYPESTORE
from ratkf_cli.tracking import FeatureTracker, TrackerParams, TrackFrame

F_PX, W, H = 300.0, 320, 240
K = np.array([[F_PX, 0, W / 2], [0, F_PX, H / 2], [0, 0, 1.0]])
CAMERA = CameraModel(W, H, K, np.zeros(5))
#: the occluder: a grey square over the image centre (rows, columns)
BOX = (slice(70, 170), slice(110, 210))


def _frames(n: int, shift_px: int = 4) -> list[tuple[np.ndarray, CameraPose]]:
    """A textured fronto-parallel plane 3 m ahead; the camera moves right ``shift_px``
    per image (odometry-like covariance growing 1 mm per image)."""
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (H + 40, 4 * W), dtype=np.uint8), (5, 5), 1.5)
    out = []
    for k in range(n):
        x0 = 20 + shift_px * k
        gray = np.ascontiguousarray(tex[20 : 20 + H, x0 : x0 + W])
        c = np.array([x0 * 3.0 / F_PX, 0.0, 0.0])
        cov = np.eye(6) * (1e-3 * (k + 1)) ** 2
        out.append((gray, CameraPose(k, Rotation.identity().as_matrix(), c, cov, c.copy())))
    return out


def _occluded(frames: list, images: range) -> list:
    out = []
    for k, (gray, pose) in enumerate(frames):
        if k in images:
            gray = gray.copy()
            gray[BOX] = 128
        out.append((gray, pose))
    return out


def _under_box(f: TrackFrame) -> set[int]:
    rows, cols = BOX
    u, v = f.raw_px[:, 0], f.raw_px[:, 1]
    m = 16  # more than half the KLT window inside: nothing of the texture is left
    inside = (u > cols.start + m) & (u < cols.stop - m) & (v > rows.start + m)
    return set(f.ids[inside & (v < rows.stop - m)].tolist())


def _run(tracker: FeatureTracker, frames: list) -> list[TrackFrame]:
    return [tracker.track(gray, pose) for gray, pose in frames]


def test_an_occluded_feature_comes_back_with_its_id() -> None:
    frames = _occluded(_frames(8), range(3, 5))  # two images with the centre covered
    out = _run(FeatureTracker(CAMERA, TrackerParams(kind="klt", reidentify_images=3)), frames)
    hidden = _under_box(out[2])
    assert len(hidden) > 10
    for f in out[3:5]:  # kept, not reported lost, not seen
        assert not hidden & set(f.lost_ids.tolist())
        assert not hidden & set(f.ids.tolist())
    back = hidden & set(out[5].ids[~out[5].is_new].tolist())
    assert len(back) > 0.5 * len(hidden)
    # without re-identification the same features end at the occlusion and start again
    plain = _run(FeatureTracker(CAMERA, TrackerParams(kind="klt")), frames)
    assert hidden <= set(np.concatenate([f.lost_ids for f in plain[3:5]]).tolist())
    assert not hidden & set(plain[5].ids.tolist())


def test_a_track_not_found_again_is_lost_after_its_images() -> None:
    frames = _occluded(_frames(9), range(3, 9))  # covered for good
    out = _run(FeatureTracker(CAMERA, TrackerParams(kind="klt", reidentify_images=3)), frames)
    hidden = _under_box(out[2])
    lost_at = {int(i): k for k, f in enumerate(out) for i in f.lost_ids}
    # last seen in image 2, kept for images 3, 4, 5, reported lost in image 6
    assert {lost_at.get(i) for i in hidden} == {6}


def test_track_frames_keep_the_contract_with_reidentification() -> None:
    frames = _occluded(_frames(10), range(3, 5))
    ended: set[int] = set()
    for f in _run(FeatureTracker(CAMERA, TrackerParams(kind="klt", reidentify_images=2)), frames):
        ids = f.ids.astype(np.int64)
        assert np.all(np.diff(ids) > 0)  # unique, in id order
        assert not set(f.lost_ids.tolist()) & set(f.ids.tolist())
        assert not ended & set(f.ids.tolist())  # a lost track never comes back
        ended |= set(f.lost_ids.tolist())
        assert np.allclose(f.tails_px[:, -1], f.raw_px)
        assert np.allclose(f.undistorted_px, f.raw_px, atol=1e-3)


def test_reidentify_must_not_be_negative() -> None:
    with pytest.raises(ConfigError, match="--reidentify"):
        TrackerParams(reidentify_images=-1)


def _occlude_log(src: Path, dst: Path, images: range) -> None:
    """Copy a simulated MCAP with a grey square painted over images ``images``."""
    with src.open("rb") as fin, dst.open("wb") as fout:
        reader = make_reader(fin)
        writer = Writer(fout)
        writer.start(profile=reader.get_header().profile, library="ratkf-tests")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        k = 0
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            assert schema is not None
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            data = message.data
            if schema.name == "sensor_msgs/msg/CompressedImage":
                if k in images:
                    msg = TYPESTORE.deserialize_cdr(data, schema.name)
                    img = cv2.imdecode(np.frombuffer(msg.data, np.uint8), cv2.IMREAD_GRAYSCALE)
                    h, w = img.shape
                    img[h // 4 : 3 * h // 4, w // 3 : 2 * w // 3] = 128
                    msg.data = np.frombuffer(cv2.imencode(".jpg", img)[1].tobytes(), np.uint8)
                    data = TYPESTORE.serialize_cdr(msg, schema.name)
                k += 1
            writer.add_message(channels[channel.id], message.log_time, bytes(data),
                               message.publish_time)  # fmt: skip
        writer.finish()


def test_reidentify_end_to_end_keeps_landmark_ids(tmp_path: Path) -> None:
    sim = tmp_path / "sim.mcap"
    simulate(SimulateConfig(out=sim, scenario=CorridorScenario(seconds=0.8)))
    log = tmp_path / "occluded.mcap"
    _occlude_log(sim, log, range(5, 7))
    frames: list[TrackFrame] = []
    config = RunConfig(input_path=log, output_path=tmp_path / "out.mcap", copy_input=False,
                       tracker=TrackerParams(kind="klt", reidentify_images=3))  # fmt: skip
    run(config, on_tracks=lambda pose, tracks: frames.append(tracks))
    u, v = frames[4].raw_px[:, 0], frames[4].raw_px[:, 1]  # under the square (640x480)
    under = (u > 213 + 16) & (u < 426 - 16) & (v > 120 + 16) & (v < 360 - 16)
    hidden = set(frames[4].ids[under].tolist())
    assert len(hidden) > 20
    assert not hidden & set(np.concatenate([f.lost_ids for f in frames[5:7]]).tolist())
    assert len(hidden & set(frames[7].ids[~frames[7].is_new].tolist())) > 10
    # the CLI: the option, its record in the run's config, each landmark retired once
    out = tmp_path / "cli.mcap"
    args = ["run", str(log), "-o", str(out), "--tracker", "klt", "--reidentify", "3"]
    args += ["--no-copy-input", "--json"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["methods"][0]["landmarks"] > 0
    output = read_run_output(out)
    assert output.config["tracker"]["reidentify_images"] == 3
    final = output.methods["rational"].final_map
    assert len(np.unique(final.ids)) == len(final.ids)

"""TUM RGB-D folders as LOG: run, info, convert and eval read them (issue 22, Done-when 1).

Folders are written here in the TUM layout from a simulation (PNG frames, 16-bit depth at
5000 units per metre, the true camera poses as groundtruth.txt), so the depth truth and
the landmarks can be checked; the real sequence in ../shared/external_datasets is run
directly and through convert when present.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from ratkf_cli.cli import main
from ratkf_cli.evaluation.output_log import read_run_output
from ratkf_cli.logio import adapters, open_log
from ratkf_cli.logio.tum_folder import TUM_CALIBRATIONS, tum_calibration_for
from ratkf_cli.simulate import CorridorScenario, SceneTruth, SimulateConfig, simulate

DEPTH_OFFSET_NS = 8_000_000  # depth 8 ms after colour, as the Kinect streams are


def _stamp(ns: int) -> str:
    return f"{ns // 10**9}.{ns % 10**9:09d}"


def write_tum_folder(folder: Path, seconds: float = 3.0, depth: bool = True) -> Path:
    """A TUM folder from a simulation; returns the ROS calibration YAML of its camera."""
    log = folder.parent / f"{folder.name}.mcap"
    simulate(SimulateConfig(out=log, scenario=CorridorScenario(seconds=seconds), depth=depth))
    truth = SceneTruth.load(log.with_name(log.name + ".truth.json"))
    (folder / "rgb").mkdir(parents=True)
    rgb_lines, depth_lines = ["# color images", "# timestamp filename"], ["# depth maps"]
    with open_log(log) as reader:
        for raw in reader.messages():
            if "image" not in raw.topic or "camera_info" in raw.topic:
                continue
            msg = reader.decode(raw)
            ns = adapters.stamp_ns(msg)
            if "depth" in raw.topic:
                (folder / "depth").mkdir(exist_ok=True)
                mm = np.frombuffer(bytes(msg.data), "<u2").reshape(msg.height, msg.width)
                units = mm.astype(np.int64) * 5
                units[units > 65535] = 0  # beyond 13 m: no return, as a Kinect gives
                name = f"depth/{_stamp(ns + DEPTH_OFFSET_NS)}.png"
                cv2.imwrite(str(folder / name), units.astype(np.uint16))
                depth_lines.append(f"{_stamp(ns + DEPTH_OFFSET_NS)} {name}")
            else:
                name = f"rgb/{_stamp(ns)}.png"
                cv2.imwrite(str(folder / name), adapters.gray_from_image(msg))
                rgb_lines.append(f"{_stamp(ns)} {name}")
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    if depth:
        (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    gt = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    for ns, p, q in zip(
        truth.image_stamps_ns, truth.camera_positions, truth.camera_quat_xyzw, strict=True
    ):
        gt.append(f"{_stamp(int(ns))} " + " ".join(f"{v:.9f}" for v in (*p, *q)))
    (folder / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    cam = truth.camera
    yaml = folder.parent / f"{folder.name}_camera.yaml"
    yaml.write_text(
        f"image_width: {cam.width}\nimage_height: {cam.height}\n"
        f"camera_matrix: {{rows: 3, cols: 3, data: {cam.K.ravel().tolist()}}}\n"
        f"distortion_model: {cam.distortion_model}\n"
        f"distortion_coefficients: {{rows: 1, cols: {cam.D.size}, data: {cam.D.tolist()}}}\n"
    )
    return yaml


def tiny_folder(folder: Path, frames: int = 3) -> Path:
    """Random 64x48 frames with poses around them (no simulation)."""
    rng = np.random.default_rng(0)
    (folder / "rgb").mkdir(parents=True)
    lines = []
    for i in range(frames):
        name = f"rgb/{100 + i}.500000.png"
        cv2.imwrite(str(folder / name), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
        lines.append(f"{100 + i}.500000 {name}")
    (folder / "rgb.txt").write_text("# color images\n" + "\n".join(lines) + "\n")
    poses = [f"{100 + i * 0.5:.4f} {0.1 * i} 0 0 0 0 0 1" for i in range(2 * frames + 2)]
    (folder / "groundtruth.txt").write_text("\n".join(poses) + "\n")
    return folder


@pytest.fixture(scope="module")
def sim_folder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("tum") / "sim_corridor"
    yaml = write_tum_folder(folder)
    return folder, yaml


def test_info_describes_a_tum_folder_with_its_published_calibration(tmp_path: Path) -> None:
    folder = tiny_folder(tmp_path / "rgbd_dataset_freiburg1_desk")
    result = CliRunner().invoke(main, ["info", str(folder), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    assert doc["container"] == "tum"
    counts = {t["topic"]: t["count"] for t in doc["topics"]}
    assert counts == {"/camera/rgb/image_color": 3, "/camera/rgb/camera_info": 3, "/groundtruth": 8}
    assert any("freiburg1" in w and "--intrinsics" in w for w in doc["warnings"])
    with open_log(folder) as log:
        info = next(m for m in log.messages() if m.topic == "/camera/rgb/camera_info")
        cam = adapters.camera_model_from_info(log.decode(info))
        pose = adapters.pose_from_message(
            log.decode(next(m for m in log.messages(["/groundtruth"])))
        )
    fr1 = TUM_CALIBRATIONS[1]
    assert (cam.width, cam.height) == (64, 48)
    assert cam.K[0, 0] == fr1.fx and cam.K[1, 2] == fr1.cy
    assert np.allclose(cam.D[:5], fr1.distortion)
    assert pose.covariance is None  # a covariance-free source: the run's default applies
    assert pose.frame_id == "world" and pose.stamp_ns == 100 * 10**9


@pytest.mark.parametrize(
    ("name", "expected"),
    [("tum_fr3_long_office", 3), ("rgbd_dataset_freiburg2_xyz", 2), ("FR1-room", 1)],
)
def test_calibration_from_the_folder_name(tmp_path: Path, name: str, expected: int) -> None:
    (tmp_path / name).mkdir()
    assert tum_calibration_for(tmp_path / name) == TUM_CALIBRATIONS[expected]


def test_no_calibration_in_the_name_needs_intrinsics(sim_folder: tuple[Path, Path]) -> None:
    folder, yaml = sim_folder
    assert tum_calibration_for(folder) is None
    out = folder.parent / "no_camera.mcap"
    result = CliRunner().invoke(main, ["run", str(folder), "-o", str(out)])
    assert result.exit_code != 0
    assert "Error:" in result.output and "CameraInfo" in result.output
    assert "Traceback" not in result.output and not out.exists()


@pytest.mark.parametrize(
    ("file", "text", "message"),
    [
        ("rgb.txt", "1.0 rgb/missing.png\n", "rgb.txt:1: rgb/missing.png is not a file"),
        ("rgb.txt", "1.0\n", "rgb.txt:1: expected 'timestamp filename'"),
        ("groundtruth.txt", "# c\n1.0 0 0 0 0 0 0\n", "groundtruth.txt:2: expected 'timestamp"),
        ("groundtruth.txt", "1.0 0 0 0 0 0 0 0\n", "groundtruth.txt:1: not a pose"),
        ("groundtruth.txt", "x 0 0 0 0 0 0 1\n", "timestamp 'x' is not a number"),
    ],
)
def test_malformed_lists_are_one_line_errors(
    tmp_path: Path, file: str, text: str, message: str
) -> None:
    folder = tiny_folder(tmp_path / "fr3_broken")
    (folder / file).write_text(text)
    result = CliRunner().invoke(main, ["info", str(folder)])
    assert result.exit_code != 0
    assert "Error:" in result.output and message in result.output, result.output
    assert "Traceback" not in result.output


def test_run_convert_and_eval_depth_truth(sim_folder: tuple[Path, Path]) -> None:
    """A TUM folder runs with --intrinsics, converts to an MCAP that runs the same, and its
    depth images (8 ms off the colour stamps) score the run through ratkf eval."""
    folder, yaml = sim_folder
    runner = CliRunner()
    direct = folder.parent / "direct.mcap"
    args = ["run", str(folder), "-o", str(direct), "--intrinsics", str(yaml), "--json"]
    # the simulated ground truth is exact: say so, instead of the default pose noise that a
    # covariance-free source gets (README, "Pose noise of sources without covariance")
    exact = ["--pose-sigma", "0.001 0.02"]
    result = runner.invoke(main, [*args, "--tracker", "klt", "--init-depth", "10", *exact])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["images_processed"] == summary["images_total"] > 20
    converted = folder.parent / "converted.mcap"
    result = runner.invoke(main, ["convert", str(folder), str(converted)])
    assert result.exit_code == 0, result.output
    with open_log(converted) as log:
        topics = {t.topic: t.count for t in log.topics()}
    assert topics["/camera/depth/image"] == topics["/camera/rgb/image_color"] > 20
    again = folder.parent / "again.mcap"
    args = ["run", str(converted), "-o", str(again), "--intrinsics", str(yaml), "--quiet"]
    result = runner.invoke(main, [*args, "--tracker", "klt", "--init-depth", "10", *exact])
    assert result.exit_code == 0, result.output
    a = read_run_output(direct).methods["rational"].final_map
    b = read_run_output(again).methods["rational"].final_map
    assert np.array_equal(a.ids, b.ids) and np.array_equal(a.positions_xyz, b.positions_xyz)
    result = runner.invoke(main, ["eval", str(direct), "--truth", str(folder), "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    (m,) = report["methods"]
    assert m["scored"] > 50
    assert m["median_rel_error"] < 0.05
    assert "max dt 20 ms" in " ".join(report["notes"])
    result = runner.invoke(
        main, ["eval", str(direct), "--truth", str(folder), "--truth-max-dt", "0.001"]
    )
    assert result.exit_code != 0 and "within 1 ms" in result.output


def test_eval_of_a_folder_without_depth_says_so(tmp_path: Path, sample_log: Path) -> None:
    folder = tiny_folder(tmp_path / "fr3_no_depth")
    out = tmp_path / "out.mcap"
    result = CliRunner().invoke(main, ["run", str(sample_log), "-o", str(out), "--quiet"])
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(main, ["eval", str(out), "--truth", str(folder)])
    assert result.exit_code != 0
    assert "without depth.txt" in result.output and "Traceback" not in result.output


def test_real_sequence_runs_directly_and_through_convert(tum_folder: Path, tmp_path: Path) -> None:
    """Done-when 1: the real TUM folder, directly and converted, gives the same landmarks."""
    runner = CliRunner()
    direct, converted, again = tmp_path / "d.mcap", tmp_path / "c.mcap", tmp_path / "a.mcap"
    result = runner.invoke(main, ["run", str(tum_folder), "-o", str(direct), "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["images_processed"] == 16  # the first frame is before the first pose
    assert summary["skipped"] == {"before_pose_range": 1}
    assert summary["tracker"] == "orb" and "0.996 Hz" in summary["tracker_reason"]
    assert any("freiburg3" in w for w in summary["warnings"])
    result = runner.invoke(main, ["convert", str(tum_folder), str(converted)])
    assert result.exit_code == 0, result.output
    result = runner.invoke(main, ["run", str(converted), "-o", str(again), "--quiet"])
    assert result.exit_code == 0, result.output
    a = read_run_output(direct).methods["rational"].final_map
    b = read_run_output(again).methods["rational"].final_map
    assert len(a) > 500
    assert np.array_equal(a.ids, b.ids) and np.array_equal(a.positions_xyz, b.positions_xyz)

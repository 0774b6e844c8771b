"""The output type store, the message definitions of formats/ and their documentation."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from ratkf_cli.estimation import records
from ratkf_cli.output import (
    PROJECT_MSGTYPES,
    conventions,
    ellipsoids,
    output_typestore,
    schema_text,
)
from ratkf_cli.output.typestore import formats_dir

FORMATS = Path(__file__).resolve().parents[2] / "formats"
README = FORMATS / "README.md"


def msg_fields(path: Path) -> tuple[list[str], list[str]]:
    """``(field names, constant names)`` of a ``.msg`` file."""
    fields, constants = [], []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        _type, rest = line.split(maxsplit=1)
        if "=" in rest:
            constants.append(rest.split("=", 1)[0].strip())
        else:
            fields.append(rest.strip())
    return fields, constants


def test_every_project_message_is_registered() -> None:
    store = output_typestore()
    assert output_typestore() is store  # cached
    assert Path(str(formats_dir())) == FORMATS  # a source checkout
    files = sorted(f"{p.parts[-3]}/msg/{p.stem}" for p in FORMATS.glob("*/msg/*.msg"))
    assert files == sorted(PROJECT_MSGTYPES)
    for msgtype in PROJECT_MSGTYPES:
        assert msgtype in store.types
    assert "sensor_msgs/msg/PointCloud2" in store.types  # Humble is the base


def test_landmark_definition_matches_the_contract() -> None:
    fields, constants = msg_fields(FORMATS / "ratkf_msgs/msg/Landmark.msg")
    assert fields == [
        "id",
        "position",
        "covariance",
        "status",
        "sightings",
        "updates",
        "first_stamp",
        "first_u",
        "first_v",
        "last_r",
        "nis",
    ]
    landmark = output_typestore().types["ratkf_msgs/msg/Landmark"]
    for name in constants:
        assert getattr(landmark, name) == getattr(records, name)
    update = output_typestore().types["ratkf_msgs/msg/UpdateDiagnostics"]
    flags = ("FLAG_CORRECTED", "FLAG_CHEIRALITY_GUARD", "FLAG_GATED", "FLAG_NEGATIVE_DEPTH")
    for name in (*flags, "FLAG_NOT_CONVERGED"):
        assert getattr(update, name) == getattr(records, name)


def test_foxglove_field_names() -> None:
    text = schema_text(output_typestore(), "foxglove_msgs/msg/ImageAnnotations")
    assert text.startswith(
        "foxglove_msgs/CircleAnnotation[] circles\n"
        "foxglove_msgs/PointsAnnotation[] points\n"
        "foxglove_msgs/TextAnnotation[] texts\n"
    )
    fields, _ = msg_fields(FORMATS / "foxglove_msgs/msg/PointsAnnotation.msg")
    assert fields == [
        "timestamp",
        "type",
        "points",
        "outline_color",
        "outline_colors",
        "fill_color",
        "thickness",
    ]


def test_readme_documents_every_message_field_and_topic() -> None:
    readme = README.read_text()
    for path in sorted(FORMATS.glob("*/msg/*.msg")):
        msgtype = f"{path.parts[-3]}/msg/{path.stem}"
        heading = f"### `{msgtype}`"
        assert heading in readme, msgtype
        section = readme.split(heading, 1)[1].split("\n### ", 1)[0]
        fields, constants = msg_fields(path)
        for name in fields + constants:
            assert re.search(rf"`{re.escape(name)}`", section), f"{msgtype}.{name}"
    for topic in (
        "/ratkf/<m>/landmarks",
        "/ratkf/<m>/map",
        "/ratkf/<m>/diagnostics",
        "/ratkf/<m>/cloud",
        "/ratkf/<m>/ellipsoids",
        "/ratkf/tracks",
        "/ratkf/camera_pose",
        "/tf",
        "/diagnostics",
    ):
        assert f"`{topic}`" in readme, topic
    assert "metadata" in readme and '`"ratkf"`' in readme


@given(st.integers(min_value=0, max_value=conventions.MAX_STAMP_NS - 1))
def test_split_stamp(stamp_ns: int) -> None:
    sec, nanosec = conventions.split_stamp_ns(stamp_ns)
    assert 0 <= nanosec < 1_000_000_000
    assert sec * 1_000_000_000 + nanosec == stamp_ns


@settings(max_examples=50)
@given(st.integers(min_value=0, max_value=2**32 - 1), st.floats(-6.0, 2.0))
def test_ellipsoid_geometry_is_a_proper_rotation(seed: int, log_scale: float) -> None:
    rng = np.random.default_rng(seed)
    axes = Rotation.random(8, random_state=rng).as_matrix()
    sigmas = 10.0**log_scale * rng.uniform(0.01, 1.0, size=(8, 3))
    cov = np.einsum("nij,nj,nkj->nik", axes, sigmas**2, axes)
    eigenvalues, quat, sigma_max = ellipsoids.ellipsoid_geometry(cov)
    rotation = Rotation.from_quat(quat).as_matrix()
    recovered = np.einsum("nij,nj,nkj->nik", rotation, eigenvalues, rotation)
    np.testing.assert_allclose(recovered, cov, rtol=1e-8, atol=1e-12 * np.abs(cov).max())
    np.testing.assert_allclose(sigma_max, sigmas.max(axis=1), rtol=1e-6)


def test_installed_layout_finds_the_packaged_formats(tmp_path: Path) -> None:
    """As in the wheel: ``formats/`` shipped as ``ratkf_cli/formats``, no checkout around."""
    package = Path(__file__).resolve().parents[2] / "ratkf_cli"
    site = tmp_path / "site"
    shutil.copytree(package, site / "ratkf_cli", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(FORMATS, site / "ratkf_cli" / "formats")
    code = (
        "from ratkf_cli.output.typestore import formats_dir, output_typestore\n"
        "print(formats_dir())\n"
        "print('ratkf_msgs/msg/LandmarkArray' in output_typestore().types)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(site)},
        capture_output=True,
        text=True,
        check=True,
    )
    assert result.stdout.splitlines() == [str(site / "ratkf_cli" / "formats"), "True"]

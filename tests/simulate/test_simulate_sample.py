"""The bundled sample matches what ``sample_logs/make_samples.py`` would write."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader

from ratkf_cli.simulate import SceneTruth, default_truth_path
from ratkf_cli.simulate.run import truth_document

SAMPLES = Path(__file__).resolve().parents[2] / "sample_logs"


def _make_samples_module():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("make_samples", SAMPLES / "make_samples.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _assert_same(a: object, b: object, where: str = "") -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert np.isclose(a, b, rtol=1e-12, atol=1e-12), where  # type: ignore[arg-type]
    else:
        assert a == b, where


def test_sample_is_what_make_samples_writes(sample_log: Path) -> None:
    config = _make_samples_module().SAMPLES["corridor.mcap"]
    assert config.out.resolve() == sample_log.resolve()
    truth_path = default_truth_path(sample_log)
    on_disk = json.loads(truth_path.read_text())
    _assert_same(on_disk, json.loads(json.dumps(truth_document(config))))
    assert sample_log.stat().st_size + truth_path.stat().st_size < 8_000_000


def test_sample_contents(sample_log: Path) -> None:
    truth = SceneTruth.load(default_truth_path(sample_log))
    with AnyReader([sample_log]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts == {
        "/camera/image_raw/compressed": 100,
        "/camera/camera_info": 100,
        "/odom": 500,
        "/tf_static": 1,
    }
    assert truth.image_stamps_ns.size == 100 and truth.base_stamps_ns.size == 500

"""Why a message or an input record was skipped: the run summary's skip reasons.

A message that cannot be used is skipped and counted under one :class:`SkipReason`. The
values are the keys of ``skipped`` and ``first_skip`` in ``ratkf run --json`` and of the
``ratkf/input`` status on ``/diagnostics`` (``formats/README.md``), so they are part of the
output contract: add a reason here and document it there, never rename one.
"""

from __future__ import annotations

import enum

__all__ = ["IMAGE_SKIP_REASONS", "SkipReason", "not_copied"]


class SkipReason(str, enum.Enum):
    """A skip reason; its value is the key in the run summary (``str(reason)`` too)."""

    # images
    BAD_IMAGE = "bad_image"  # JPEG/PNG or pixel data that does not decode
    BAD_IMAGE_ENCODING = "bad_image_encoding"  # an encoding not understood
    BAD_IMAGE_SIZE = "bad_image_size"  # data length is not height x step
    IMAGE_SIZE_MISMATCH = "image_size_mismatch"  # image size is not the CameraInfo's
    IMAGE_OUT_OF_ORDER = "image_out_of_order"
    IMAGE_DUPLICATE = "image_duplicate"
    BEFORE_CAMERA_INFO = "before_camera_info"
    BEFORE_POSE_RANGE = "before_pose_range"
    AFTER_POSE_RANGE = "after_pose_range"
    POSE_GAP = "pose_gap"  # across a gap longer than --max-pose-gap
    NO_EXTRINSIC = "no_extrinsic"  # no camera mount (/tf_static chain or --extrinsics)
    # CameraInfo, poses and /tf
    BAD_CAMERA_INFO = "bad_camera_info"
    BAD_POSE = "bad_pose"  # a pose message without a pose, or of an unsupported type
    POSE_NONFINITE = "pose_nonfinite"
    POSE_BAD_QUATERNION = "pose_bad_quaternion"
    POSE_BAD_COVARIANCE = "pose_bad_covariance"
    POSE_OUT_OF_ORDER = "pose_out_of_order"
    POSE_DUPLICATE = "pose_duplicate"
    BAD_TF = "bad_tf"
    TF_OUT_OF_ORDER = "tf_out_of_order"  # a --pose-tf link sample going backwards
    TF_DUPLICATE = "tf_duplicate"
    UNDECODABLE = "undecodable"  # a CameraInfo, pose or tf message whose bytes do not decode
    # input not copied into the output
    NOT_COPIED_RATKF_TOPIC = "not_copied_ratkf_topic"
    NOT_COPIED_RATKF_METADATA = "not_copied_ratkf_metadata"
    NOT_COPIED_PROTOBUF = "not_copied_protobuf"
    NOT_COPIED_JSON = "not_copied_json"
    NOT_COPIED_FLATBUFFER = "not_copied_flatbuffer"
    NOT_COPIED_CBOR = "not_copied_cbor"
    NOT_COPIED_MSGPACK = "not_copied_msgpack"
    NOT_COPIED_UNKNOWN = "not_copied_unknown"  # no message encoding, or another one
    # container faults (--on-corrupt skip)
    MCAP_TRUNCATED = "mcap_truncated"
    MCAP_BAD_CHUNK = "mcap_bad_chunk"
    MCAP_UNREADABLE_FILE = "mcap_unreadable_file"

    def __str__(self) -> str:
        return str(self.value)


#: Skip reasons that cost an image (reported by the ``images_skipped`` health finding).
IMAGE_SKIP_REASONS = frozenset(
    {
        SkipReason.BAD_IMAGE,
        SkipReason.BEFORE_CAMERA_INFO,
        SkipReason.AFTER_POSE_RANGE,
        SkipReason.BEFORE_POSE_RANGE,
        SkipReason.POSE_GAP,
        SkipReason.NO_EXTRINSIC,
        SkipReason.IMAGE_DUPLICATE,
        SkipReason.IMAGE_OUT_OF_ORDER,
        SkipReason.IMAGE_SIZE_MISMATCH,
        SkipReason.BAD_IMAGE_ENCODING,
    }
)


def not_copied(encoding: str) -> SkipReason:
    """The reason for an input message of ``encoding`` (an MCAP message encoding such as
    ``protobuf``) that is not copied: ``not_copied_<encoding>`` for the encodings of the
    MCAP registry, ``not_copied_unknown`` for none or any other."""
    return _NOT_COPIED.get(encoding, SkipReason.NOT_COPIED_UNKNOWN)


_NOT_COPIED = {
    "protobuf": SkipReason.NOT_COPIED_PROTOBUF,
    "json": SkipReason.NOT_COPIED_JSON,
    "flatbuffer": SkipReason.NOT_COPIED_FLATBUFFER,
    "cbor": SkipReason.NOT_COPIED_CBOR,
    "msgpack": SkipReason.NOT_COPIED_MSGPACK,
}

"""Reading logs: one entry point, :func:`open_log`, over every supported container."""

from __future__ import annotations

from ratkf_cli.logio.reader import Log, open_log
from ratkf_cli.logio.records import (
    AttachmentInfo,
    AttachmentRecord,
    ChannelInfo,
    MetadataRecord,
    PoseSample,
    RawMessage,
    StaticTransform,
    TopicInfo,
)

__all__ = [
    "AttachmentInfo",
    "AttachmentRecord",
    "ChannelInfo",
    "Log",
    "MetadataRecord",
    "PoseSample",
    "RawMessage",
    "StaticTransform",
    "TopicInfo",
    "open_log",
]

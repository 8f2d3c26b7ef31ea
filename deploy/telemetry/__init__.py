"""Live telemetry: the per-tick snapshot, its wire schema, and the non-blocking publisher.

The control loop builds a :class:`TelemetrySnapshot` each tick and hands it to its
:class:`~deploy.telemetry.robot_link.RobotLink`, whose packing thread writes it into a
shared-memory ring read by the telemetry process (:mod:`deploy.telemetry.link_process`); there a
:class:`TelemetryPublisher` serialises it and puts it on Zenoh under
``prong/<robot>/telemetry/<topic>``. See ``docs/telemetry.md`` for the wire schema.
"""

from deploy.telemetry.publisher import PublisherConfig, PublisherStats, TelemetryPublisher
from deploy.telemetry.schema import (
    SCHEMA_VERSION,
    TOPICS,
    Rfp,
    SafetyEvent,
    SchemaError,
    TelemetrySnapshot,
    TopicPolicy,
    decode_message,
    encode_message,
    topic_key,
)

__all__ = [
    "SCHEMA_VERSION",
    "TOPICS",
    "PublisherConfig",
    "PublisherStats",
    "Rfp",
    "SafetyEvent",
    "SchemaError",
    "TelemetryPublisher",
    "TelemetrySnapshot",
    "TopicPolicy",
    "decode_message",
    "encode_message",
    "topic_key",
]

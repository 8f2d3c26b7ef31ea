"""Telemetry subscriber: a Zenoh ring channel drained by the viewer's own thread.

Samples are never processed in Zenoh's callback (habit 15): the subscriber hands them to a
``RingChannel`` (the oldest are dropped when the viewer falls behind) and :meth:`poll` decodes
them on the caller's thread. :class:`SequenceTracker` counts per topic what arrived and what
was missed from the sequence-number gaps and, with the publisher's ``meta`` message, at the
tail.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import zenoh

from deploy.telemetry.schema import META_TOPIC, Message, SchemaError, decode_message, topic_key

log = logging.getLogger(__name__)


@dataclass
class TopicCount:
    """Per topic: messages received, missed (sequence gaps), and the last sequence number."""

    received: int = 0
    missed: int = 0
    last_seq: int = -1


@dataclass
class SequenceTracker:
    """Counts received and missed messages per topic from their sequence numbers.

    Attributes:
        topics: Counters per topic.
        rejected: Payloads that failed to decode (bad version, malformed); ``last_error`` says
            why.
        publisher: The latest ``meta`` fields from the publisher (its own counters).
    """

    topics: dict[str, TopicCount] = field(default_factory=dict)
    rejected: int = 0
    last_error: str = ""
    publisher: dict[str, object] = field(default_factory=dict)

    def add(self, msg: Message) -> int:
        """Account for one message; returns how many of its topic were missed before it."""
        c = self.topics.setdefault(msg.topic, TopicCount())
        gap = msg.seq - c.last_seq - 1
        if gap < 0:
            # Duplicate or a restarted publisher: start counting again from this one.
            gap = 0
        c.missed += gap
        c.received += 1
        c.last_seq = max(c.last_seq, msg.seq)
        if msg.topic == META_TOPIC:
            self.publisher = dict(msg.fields)
        return gap

    def missed_total(self) -> int:
        """Messages missed in transit, including those the last ``meta`` reveals at the tail."""
        return sum(self.tail_missed(t) + c.missed for t, c in self.topics.items())

    def tail_missed(self, topic: str) -> int:
        """Messages published after the last one received, per the last ``meta``."""
        published = self.publisher.get("published")
        c = self.topics.get(topic)
        if not isinstance(published, dict) or c is None or topic not in published:
            return 0
        return max(0, int(published[topic]) - 1 - c.last_seq)

    def summary(self) -> dict[str, object]:
        """Counters as plain data (JSON-serialisable)."""
        return {
            "topics": {t: {"received": c.received, "missed": c.missed + self.tail_missed(t),
                           "last_seq": c.last_seq} for t, c in sorted(self.topics.items())},
            "rejected": self.rejected, "last_error": self.last_error,
            "publisher": self.publisher,
        }


class TelemetryReceiver:
    """Subscribes to ``prong/<robot>/telemetry/**`` into a bounded ring channel.

    Args:
        session: An open Zenoh session (owned by the caller).
        robot: Robot name in the key expressions.
        capacity: Ring channel length [samples]; the oldest are dropped beyond it.
    """

    def __init__(self, session: zenoh.Session, robot: str, capacity: int = 4096) -> None:
        self.tracker = SequenceTracker()
        self._sub = session.declare_subscriber(
            topic_key(robot, "**"), zenoh.handlers.RingChannel(capacity))
        self._closed = False

    def poll(self, timeout_s: float = 0.05, max_messages: int = 10_000) -> list[Message]:
        """Return the messages available now, waiting up to ``timeout_s`` [s] for the first."""
        out: list[Message] = []
        sample = self._sub.try_recv()
        if sample is None and timeout_s > 0:
            sample = _recv_timeout(self._sub, timeout_s)
        while sample is not None:
            try:
                msg = decode_message(sample.payload.to_bytes())
            except SchemaError as exc:
                self.tracker.rejected += 1
                self.tracker.last_error = f"{sample.key_expr}: {exc}"
                log.warning("rejected telemetry on %s: %s", sample.key_expr, exc)
            else:
                self.tracker.add(msg)
                out.append(msg)
            if len(out) >= max_messages:
                break
            sample = self._sub.try_recv()
        return out

    def close(self) -> None:
        """Undeclare the subscriber (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                self._sub.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare: %s", exc)


def _recv_timeout(sub: zenoh.Subscriber, timeout_s: float) -> zenoh.Sample | None:
    """Wait for one sample at most ``timeout_s`` [s] (short sleeps on try_recv)."""
    deadline = time.monotonic() + timeout_s
    while True:
        s = sub.try_recv()
        if s is not None or time.monotonic() >= deadline:
            return s
        time.sleep(0.001)

"""Telemetry publisher of the telemetry process: snapshots in, a thread serialises and puts.

The telemetry process (:mod:`deploy.telemetry.link_process`) reads the shared-memory rings in
the publisher thread's ``feed`` and calls :meth:`TelemetryPublisher.enqueue` for each snapshot.
``enqueue`` never blocks and never serialises: it copies the snapshot (or takes ownership with
``copy=False``) and appends it to a bounded deque; when the deque is full the oldest snapshot
falls out. Each queued item carries its index (the ring index in the telemetry process), so
the publisher thread counts the dropped snapshots exactly from the gaps, including those lost
in the ring.

The publisher thread (``start()`` / ``stop()``; its owner controls the lifetime) polls the
queue every ``poll_period_s`` (nobody signals it), applies each topic's decimation,
encodes (:mod:`deploy.telemetry.schema`) and puts on publishers declared once with
``CongestionControl.DROP``: a slow or absent subscriber makes Zenoh drop, never wait. Safety
events travel in their own bounded queue so that dropping state snapshots never drops an
event. A ``meta`` message with the counters goes out every ``meta_period_s`` and at
``stop()``; it lets a receiver account for losses at the tail.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import zenoh

from deploy.telemetry.schema import (
    META_TOPIC,
    TOPICS,
    SafetyEvent,
    SchemaError,
    TelemetrySnapshot,
    TopicPolicy,
    change_key,
    encode_message,
    topic_fields,
    topic_key,
)

log = logging.getLogger(__name__)

_PRIORITY = {
    "state": zenoh.Priority.DATA_HIGH,
    "timing": zenoh.Priority.DATA_HIGH,
    "events": zenoh.Priority.INTERACTIVE_HIGH,
    META_TOPIC: zenoh.Priority.INTERACTIVE_LOW,
}


@dataclass(frozen=True)
class PublisherConfig:
    """Publisher settings.

    Attributes:
        queue_length: Snapshots held between the feed and the publisher thread (≈ 0.64 s at
            400 Hz for 256).
        event_queue_length: Safety-event batches held (events are never decimated).
        topics: Policy per topic (default :data:`~deploy.telemetry.schema.TOPICS`).
        meta_period_s: Wall-clock period of the ``meta`` counters message [s].
        dims: ``(nq, nv, n_joints)`` to check each snapshot on the publisher thread (a bad
            snapshot is counted in ``invalid`` and skipped); ``None`` skips the check.
        poll_period_s: The publisher thread, and in the robot process the packing thread
            (:class:`~deploy.telemetry.packing.HandoverThread`), look at their queue every
            ``poll_period_s`` [s]. The producer never signals them: a wake-up
            (``threading.Event.set``) from the loop thread costs a futex call and contends
            for the event's lock with the waking thread (enqueue wall p99 up to 0.3 ms with
            per-tick wake-ups, ``tools/bench_telemetry.py``); polling adds at most this much
            latency.
        thread_priority: SCHED_FIFO priority (1..99) of the packing thread in the robot
            process, the one telemetry thread that takes the control loop's interpreter
            lock; ``None``: normal scheduling. Give it a priority below the loop's and above
            every other real-time task on the machine (priority ceiling for the interpreter
            lock): a normal-priority thread preempted while it holds the lock keeps the loop
            waiting until the scheduler runs it again. The telemetry process's own threads,
            this publisher's included, run under normal scheduling: they have their own
            interpreter lock.
    """

    queue_length: int = 256
    event_queue_length: int = 1024
    topics: Mapping[str, TopicPolicy] = field(default_factory=lambda: dict(TOPICS))
    meta_period_s: float = 1.0
    dims: tuple[int, int, int] | None = None
    poll_period_s: float = 0.002
    thread_priority: int | None = None

    def __post_init__(self) -> None:
        if self.queue_length < 1:
            raise ValueError(f"queue_length: must be >= 1, got {self.queue_length}")
        if self.event_queue_length < 1:
            raise ValueError(f"event_queue_length: must be >= 1, got {self.event_queue_length}")
        unknown = set(self.topics) - set(TOPICS)
        if unknown:
            raise ValueError(f"topics: unknown topic {sorted(unknown)[0]!r} "
                             f"(known: {', '.join(TOPICS)})")
        for name, pol in self.topics.items():
            if pol.rate_hz is not None and not pol.rate_hz > 0:
                raise ValueError(f"topics[{name!r}].rate_hz: must be > 0 Hz, got {pol.rate_hz}")
        if not self.meta_period_s > 0:
            raise ValueError(f"meta_period_s: must be > 0 s, got {self.meta_period_s}")
        if not 0 < self.poll_period_s <= 1.0:
            raise ValueError(f"poll_period_s: must be in (0, 1] s, got {self.poll_period_s}")
        if self.thread_priority is not None and not 1 <= self.thread_priority <= 99:
            raise ValueError(f"thread_priority: SCHED_FIFO priority 1..99, got "
                             f"{self.thread_priority}")


@dataclass
class PublisherStats:
    """Counters of a publisher (a consistent copy; see :meth:`TelemetryPublisher.stats`).

    Attributes:
        enqueued: Snapshots passed to ``enqueue``.
        processed: Snapshots taken off the queue by the publisher thread.
        queue_dropped: Snapshots that fell out of the full queue (oldest first).
        events_dropped: Event batches that fell out of the full event queue.
        invalid: Snapshots refused by the schema check (``last_invalid`` says why).
        put_errors: Zenoh ``put`` calls that raised.
        published: Messages put per topic (equals the topic's next sequence number).
    """

    enqueued: int = 0
    processed: int = 0
    queue_dropped: int = 0
    events_dropped: int = 0
    invalid: int = 0
    put_errors: int = 0
    last_invalid: str = ""
    published: dict[str, int] = field(default_factory=dict)


class TelemetryPublisher:
    """Publishes telemetry snapshots of one robot on ``prong/<robot>/telemetry/<topic>``.

    Args:
        session: An open Zenoh session (owned by the caller, who closes it after ``stop()``).
        robot: Robot name used in the key expressions.
        config: Queue length, topic policies, checks.

    The producer calls only :meth:`enqueue` / :meth:`enqueue_events` (or passes a ``feed`` to
    :meth:`start` that does, on the publisher thread). :meth:`start` declares the publishers and
    starts the publisher thread; :meth:`stop` drains the queue, publishes the final ``meta``
    and joins the thread. Without :meth:`start`, :meth:`drain` publishes from the caller's
    thread (deterministic tests, single-threaded tools).
    """

    def __init__(self, session: zenoh.Session, robot: str,
                 config: PublisherConfig | None = None) -> None:
        self._session = session
        self.robot = robot
        self.config = config or PublisherConfig()
        topic_key(robot, "state")  # validates the robot name
        self._queue: deque[tuple[int, TelemetrySnapshot]] = deque(
            maxlen=self.config.queue_length)
        self._events: deque[tuple[int, int, float, list[SafetyEvent]]] = deque(
            maxlen=self.config.event_queue_length)
        # Written by the producer (the feed) only.
        self._n_enqueued = 0
        self._n_event_batches = 0
        # Written by the publishing thread only.
        self._last_index = -1
        self._last_event_index = -1
        self._seq: dict[str, int] = {t: 0 for t in (*self.config.topics, "events", META_TOPIC)}
        self._last_time: dict[str, float] = {}
        self._last_change: dict[str, object] = {}
        self._last_tick = 0
        self._last_time_s = 0.0
        self._stats = PublisherStats()
        self._stats_lock = threading.Lock()
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._feed: Callable[[], object] | None = None
        self._drain_lock = threading.Lock()
        self._closed = False

    # ---------------------------------------------------------------- producer side

    def enqueue(self, snapshot: TelemetrySnapshot, *, copy: bool = True,
                index: int | None = None) -> None:
        """Queue one snapshot without blocking (from one producer thread, the feed).

        Args:
            snapshot: This tick's snapshot.
            copy: Copy the arrays (default). Pass ``False`` when the caller builds a fresh
                snapshot each tick and never mutates it afterwards (ownership passes here).
            index: The snapshot's index in the producer's count (0, 1, ...) when it comes
                from another queue that may itself have lost some (the shared-memory ring of
                :mod:`deploy.telemetry.link_process`): gaps count as dropped. ``None``: the
                next index.
        """
        snap = snapshot.copy() if copy else snapshot
        n = self._n_enqueued if index is None else index
        self._n_enqueued = n + 1
        self._queue.append((n, snap))  # deque.append is atomic; a full deque drops the oldest
        if snap.events:
            self.enqueue_events(snap.tick, snap.time_s, snap.events)
        # No wake-up: the publisher thread polls (PublisherConfig.poll_period_s).

    def enqueue_events(self, tick: int, time_s: float, events: list[SafetyEvent],
                       index: int | None = None) -> None:
        """Queue one tick's safety events (never dropped with state snapshots).

        ``index`` as in :meth:`enqueue`, counted per event batch.
        """
        k = self._n_event_batches if index is None else index
        self._n_event_batches = k + 1
        self._events.append((k, tick, time_s, events))

    # ---------------------------------------------------------------- lifetime

    def declare(self) -> None:
        """Declare the Zenoh publishers (once; :meth:`start` and :meth:`drain` call it)."""
        if self._publishers:
            return
        if self._closed:
            raise RuntimeError("TelemetryPublisher: already stopped")
        for topic in self._seq:
            self._publishers[topic] = self._session.declare_publisher(
                topic_key(self.robot, topic),
                congestion_control=zenoh.CongestionControl.DROP,
                priority=_PRIORITY.get(topic, zenoh.Priority.DATA),
            )

    def start(self, feed: Callable[[], object] | None = None) -> None:
        """Declare the publishers and start the publisher thread (daemon, named).

        Args:
            feed: Called on the publisher thread before each drain, to :meth:`enqueue` what
                another queue holds; returns how many it enqueued. After :meth:`stop` it is
                called (and the queue drained) until it returns 0.
        """
        if self._thread is not None:
            raise RuntimeError("TelemetryPublisher: already started")
        self._feed = feed
        self.declare()
        self._thread = threading.Thread(target=self._run, name=f"telemetry-{self.robot}",
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> bool:
        """Drain, publish the final ``meta``, join the thread and undeclare. Idempotent.

        Returns:
            True when the thread ended within ``timeout_s`` [s] (or was never started).
        """
        if self._closed:
            return True
        self._stop.set()
        self._wake.set()
        ended = True
        if self._thread is not None:
            self._thread.join(timeout_s)
            ended = not self._thread.is_alive()
            if not ended:
                log.error("telemetry publisher thread did not end within %.1f s "
                          "(is a Zenoh put stuck?)", timeout_s)
        elif self._publishers:
            self.drain()
            self._publish_meta(final=True)
        if ended:
            for pub in self._publishers.values():
                try:
                    pub.undeclare()
                except zenoh.ZError as exc:  # the session may already be closed
                    log.debug("undeclare: %s", exc)
            self._publishers.clear()
        self._closed = True
        return ended

    def __enter__(self) -> TelemetryPublisher:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def stats(self) -> PublisherStats:
        """Return a copy of the counters (``enqueued`` as seen by the producer)."""
        with self._stats_lock:
            s = PublisherStats(**{**self._stats.__dict__, "published": dict(self._seq)})
        s.enqueued = self._n_enqueued
        return s

    # ---------------------------------------------------------------- publishing thread

    def _run(self) -> None:
        last_meta = time.monotonic()
        while not self._stop.is_set():
            self._wake.wait(self.config.poll_period_s)  # set only by stop()
            try:
                if self._feed is not None:
                    self._feed()
                self.drain()
                now = time.monotonic()
                if now - last_meta >= self.config.meta_period_s:
                    last_meta = now
                    self._publish_meta(final=False)
            except Exception:  # the thread must survive anything a snapshot can cause
                log.exception("telemetry publisher: unexpected error (continuing)")
        while True:  # the final feed: until the other queue is empty
            got: object = 0
            if self._feed is not None:
                try:
                    got = self._feed()
                except Exception:
                    log.exception("telemetry publisher: final feed")
            self.drain()
            if not got:
                break
        self._publish_meta(final=True)

    def drain(self) -> int:
        """Publish everything queued now; returns the number of snapshots taken off."""
        self.declare()
        n = 0
        with self._drain_lock:
            while self._events:
                k, tick, t, events = self._events.popleft()
                self._count("events_dropped", k - self._last_event_index - 1)
                self._last_event_index = k
                self._put("events", tick, t,
                          {"events": [[e.severity, e.text, e.source] for e in events]})
            while self._queue:
                idx, snap = self._queue.popleft()
                self._count("queue_dropped", idx - self._last_index - 1)
                self._last_index = idx
                self._count("processed", 1)
                self._publish_snapshot(snap)
                n += 1
                time.sleep(0)  # let the feed and the command threads run between snapshots
        return n

    def _count(self, name: str, k: int) -> None:
        if k:
            with self._stats_lock:
                setattr(self._stats, name, getattr(self._stats, name) + k)

    def _publish_snapshot(self, snap: TelemetrySnapshot) -> None:
        if self.config.dims is not None:
            try:
                snap.check(*self.config.dims)
            except SchemaError as exc:
                with self._stats_lock:
                    self._stats.invalid += 1
                    self._stats.last_invalid = str(exc)
                log.warning("telemetry snapshot refused: %s", exc)
                return
        self._last_tick, self._last_time_s = int(snap.tick), float(snap.time_s)
        for topic, pol in self.config.topics.items():
            if topic == "events":
                continue  # from the event queue
            if not self._due(topic, pol, snap):
                continue
            fields = topic_fields(topic, snap)
            if not fields:
                continue
            self._put(topic, snap.tick, snap.time_s, fields)

    def _due(self, topic: str, pol: TopicPolicy, snap: TelemetrySnapshot) -> bool:
        changed = False
        if pol.on_change:
            key = change_key(topic, snap)
            if isinstance(key, tuple) and key and isinstance(key[0], float) and math.isnan(key[0]):
                key = None
            changed = key is not None and key != self._last_change.get(topic)
            if changed:
                self._last_change[topic] = key
        if pol.rate_hz is None:
            due = changed if pol.on_change else True
        else:
            last = self._last_time.get(topic)
            due = changed or last is None or snap.time_s - last >= 1.0 / pol.rate_hz - 1e-9
        if due:
            self._last_time[topic] = snap.time_s
        return due

    def _put(self, topic: str, tick: int, time_s: float, fields: Mapping[str, Any]) -> None:
        seq = self._seq[topic]
        payload = encode_message(topic, seq, tick, time_s, fields)
        self._seq[topic] = seq + 1
        try:
            self._publishers[topic].put(payload)
        except zenoh.ZError as exc:
            with self._stats_lock:
                self._stats.put_errors += 1
            log.warning("telemetry put on %s failed: %s", topic, exc)

    def _publish_meta(self, *, final: bool) -> None:
        if not self._publishers:
            return
        s = self.stats()
        seq_after = dict(self._seq)
        seq_after[META_TOPIC] += 1  # this message included
        self._put(META_TOPIC, self._last_tick, self._last_time_s, {
            "final": final, "enqueued": s.enqueued, "processed": s.processed,
            "queue_dropped": s.queue_dropped, "events_dropped": s.events_dropped,
            "invalid": s.invalid, "put_errors": s.put_errors, "last_invalid": s.last_invalid,
            "published": seq_after,
        })

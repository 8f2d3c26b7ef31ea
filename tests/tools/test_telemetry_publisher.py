"""Publisher over real Zenoh sessions on 127.0.0.1: round trip, decimation, drop accounting."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zenoh

from deploy.telemetry.publisher import PublisherConfig, TelemetryPublisher
from deploy.telemetry.schema import TOPICS, decode_message, topic_key
from tools.synthetic_telemetry import SyntheticTelemetry
from tools.viewer.receiver import SequenceTracker, TelemetryReceiver

ROBOT = "anymal_b"


def _wait(pred, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def _wait_matching(session: zenoh.Session) -> None:
    probe = session.declare_publisher(topic_key(ROBOT, "state"))
    try:
        assert _wait(lambda: probe.matching_status.matching), "subscriber never matched"
    finally:
        probe.undeclare()


def test_every_topic_arrives_with_decimation_and_sequence(zenoh_pair, anymal):
    robot, client, _ = zenoh_pair
    receiver = TelemetryReceiver(client, ROBOT)
    try:
        _wait_matching(robot)
        gen = SyntheticTelemetry(anymal)
        pub = TelemetryPublisher(robot, ROBOT, PublisherConfig(dims=(19, 18, 12)))
        ticks = range(380, 820)  # 1.1 s across the STAND -> LOWER_TO_PRONGS change
        for k in ticks:
            pub.enqueue(gen.snapshot(k))
            if k % 50 == 0:
                pub.drain()
        pub.stop()
        msgs = []
        published = pub.stats().published

        def done() -> bool:
            msgs.extend(receiver.poll(timeout_s=0.01))
            return sum(c.received for c in receiver.tracker.topics.values()) == sum(
                published.values())

        assert _wait(done), receiver.tracker.summary()
    finally:
        receiver.close()
    by_topic: dict[str, list] = {}
    for m in msgs:
        by_topic.setdefault(m.topic, []).append(m)
    assert set(by_topic) == set(TOPICS) | {"meta"}
    for topic, ms in by_topic.items():
        assert [m.seq for m in ms] == list(range(len(ms))), topic
    assert len(by_topic["state"]) == len(ticks) == len(by_topic["timing"])
    assert len(by_topic["thermal"]) == 11  # 10 Hz over 1.1 s
    assert len(by_topic["tasks"]) == 110  # 100 Hz
    assert [m.fields["revision"] for m in by_topic["rfp"]] == [0, 1, 2]
    assert by_topic["events"][0].tick == 400
    s = gen.snapshot(500)
    m = next(m for m in by_topic["state"] if m.tick == 500)
    assert np.array_equal(m.fields["q"], s.q)
    assert np.array_equal(m.fields["contact_forces_N"]["FRONT_PRONG"],
                          s.contact_forces_N["FRONT_PRONG"])
    meta = by_topic["meta"][-1]
    assert meta.fields["final"] and meta.fields["published"] == published
    assert meta.fields["queue_dropped"] == 0


def test_full_queue_drops_the_oldest_and_counts_them(zenoh_pair, anymal):
    robot, _client, _ = zenoh_pair
    gen = SyntheticTelemetry(anymal)
    pub = TelemetryPublisher(robot, ROBOT, PublisherConfig(queue_length=64,
                                                           event_queue_length=1))
    for k in range(300):
        pub.enqueue(gen.snapshot(k), copy=False)
    assert pub.drain() == 64
    st = pub.stats()
    assert (st.enqueued, st.processed, st.queue_dropped) == (300, 64, 236)
    assert st.published["state"] == 64
    pub.stop()


def test_invalid_snapshots_are_counted_not_published(zenoh_pair, anymal):
    robot, _, _ = zenoh_pair
    gen = SyntheticTelemetry(anymal)
    pub = TelemetryPublisher(robot, ROBOT, PublisherConfig(dims=(19, 18, 12)))
    bad = gen.snapshot(1)
    bad.v = bad.v[:6]
    pub.enqueue(gen.snapshot(0))
    pub.enqueue(bad)
    pub.drain()
    st = pub.stats()
    assert st.invalid == 1 and "v: expected shape (18,)" in st.last_invalid
    assert st.published["state"] == 1
    pub.stop()


def test_stalled_subscriber_losses_are_all_accounted_for(zenoh_pair, anymal):
    """A subscriber that stops reading: the loop keeps enqueuing; every loss is counted."""
    robot, client, _ = zenoh_pair
    release = threading.Event()
    tracker = SequenceTracker()
    lock = threading.Lock()

    def stalled(sample: zenoh.Sample) -> None:
        release.wait(30.0)  # blocks Zenoh's delivery: the worst kind of slow subscriber
        with lock:
            tracker.add(decode_message(sample.payload.to_bytes()))

    sub = client.declare_subscriber(topic_key(ROBOT, "**"), stalled)
    try:
        _wait_matching(robot)
        gen = SyntheticTelemetry(anymal)
        pub = TelemetryPublisher(robot, ROBOT, PublisherConfig(queue_length=128))
        pub.start()
        n = 4000
        t_enqueue = time.perf_counter()
        for k in range(n):
            pub.enqueue(gen.snapshot(k % 2400), copy=False)
        enqueue_s = time.perf_counter() - t_enqueue
        # Let the publisher push everything it still has into the stalled link.
        assert _wait(lambda: pub.stats().processed + pub.stats().queue_dropped == n)
        release.set()
        assert pub.stop(timeout_s=10.0)
        st = pub.stats()
        published = st.published

        def accounted() -> bool:
            with lock:
                return tracker.publisher.get("final") is True

        assert _wait(accounted, 20.0), tracker.summary()
    finally:
        release.set()
        sub.undeclare()
    assert st.enqueued == n == st.processed + st.queue_dropped
    with lock:
        summary = tracker.summary()
    for topic, count in summary["topics"].items():
        assert count["received"] + count["missed"] == published[topic], (topic, count)
    lost = sum(c["missed"] for c in summary["topics"].values())
    print(f"stalled subscriber: enqueue of {n} took {enqueue_s * 1e3:.1f} ms, queue dropped "
          f"{st.queue_dropped}, lost in transit {lost}")


def test_stop_is_idempotent_and_meta_counts(zenoh_pair, anymal):
    robot, _, _ = zenoh_pair
    pub = TelemetryPublisher(robot, ROBOT)
    pub.start()
    pub.enqueue(SyntheticTelemetry(anymal).snapshot(0))
    assert pub.stop() and pub.stop()
    assert pub.stats().published["meta"] >= 1
    with pytest.raises(RuntimeError):
        pub.declare()


def test_thread_priority_out_of_range_is_refused():
    for bad in (0, 100, -3):
        with pytest.raises(ValueError, match="thread_priority"):
            PublisherConfig(thread_priority=bad)

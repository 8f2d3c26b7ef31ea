"""The loop-to-telemetry-process hand-over: the shared-memory ring and the snapshot packing."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from dataclasses import dataclass

import numpy as np
import pytest

from deploy.telemetry.packing import (
    MAX_EVENT_TEXT,
    HandoverThread,
    Rings,
    RingSizes,
    SnapshotReader,
    SnapshotWriter,
)
from deploy.telemetry.schema import Rfp, SafetyEvent, TelemetrySnapshot
from deploy.telemetry.shm_ring import HEADER_BYTES, SLOT_HEADER_BYTES, RingError, ShmRing
from tools.synthetic_telemetry import SyntheticTelemetry


def _attach_copy(ring: ShmRing) -> ShmRing:
    """The consumer's view of ``ring`` (its own descriptor, as a child would have)."""
    return ShmRing.attach(os.dup(ring.fd))


def test_ring_delivers_in_order_and_counts_overwritten_items():
    with ShmRing.create(8, 64) as ring:
        reader = _attach_copy(ring)
        for k in range(5):
            assert ring.write(f"item {k}".encode(), tag=k) == k
        got = list(reader.read())
        assert [(n, tag, d) for n, tag, d in got] == [(k, k, f"item {k}".encode())
                                                      for k in range(5)]
        for k in range(5, 25):  # 20 more into 8 slots: the oldest 12 are overwritten
            ring.write(b"x%d" % k)
        got = list(reader.read())
        assert [n for n, _, _ in got] == list(range(17, 25))
        assert reader.stats.lost == 12 and reader.stats.read == 13
        assert list(reader.read()) == []
        reader.close()


def test_skipped_indices_are_counted_as_lost_never_delivered():
    with ShmRing.create(8, 64) as ring:
        reader = _attach_copy(ring)
        for k in range(10):  # wrapped once: the slots the skip passes hold older items
            ring.write(b"a%d" % k)
            assert len(list(reader.read())) == 1
        ring.skip(3)
        assert ring.write(b"after") == 13
        got = list(reader.read())
        assert [(n, d) for n, _, d in got] == [(13, b"after")]
        assert reader.stats.lost == 3
        reader.close()


def test_ring_refuses_an_item_larger_than_a_slot_and_writes_nothing():
    with ShmRing.create(4, 16) as ring:
        with pytest.raises(RingError, match="does not fit"):
            ring.write(b"y" * 17)
        assert ring.head == 0


def test_ring_never_delivers_a_corrupted_slot():
    with ShmRing.create(4, 32) as ring:
        reader = _attach_copy(ring)
        ring.write(b"a" * 32)
        ring.write(b"b" * 32)
        off = HEADER_BYTES + SLOT_HEADER_BYTES + 5  # slot 0, payload byte 5
        ring.buffer[off] ^= 0xFF  # a torn copy looks like this: CRC mismatch
        got = list(reader.read())
        assert [d for _, _, d in got] == [b"b" * 32] and reader.stats.lost == 1
        reader.close()


def test_attach_refuses_a_file_that_is_not_a_ring(tmp_path):
    p = tmp_path / "junk"
    p.write_bytes(b"\0" * 4096)
    fd = os.open(p, os.O_RDWR)
    with pytest.raises(RingError, match="not a prong ring"):
        ShmRing.attach(fd)
    os.close(fd)


def test_ring_is_shared_with_a_child_process_by_descriptor():
    with ShmRing.create(16, 64) as ring:
        for k in range(3):
            ring.write(b"from parent %d" % k)
        code = textwrap.dedent(f"""
            from deploy.telemetry.shm_ring import ShmRing
            r = ShmRing.attach({ring.fd})
            r._next = 0
            print([d.decode() for _, _, d in r.read()])
            r.write(b"from child")
        """)
        out = subprocess.run([sys.executable, "-c", code], pass_fds=(ring.fd,),
                             capture_output=True, text=True, timeout=60,
                             cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
        assert out.returncode == 0, out.stderr
        assert "['from parent 0', 'from parent 1', 'from parent 2']" in out.stdout
        assert ring.head == 4


@pytest.fixture
def rings():
    r = Rings.create(RingSizes(state_slots=64, event_slots=16, rfp_slots=2,
                               rfp_bytes=1 << 16, layout_slots=4))
    consumer = Rings.attach(tuple(os.dup(fd) for fd in r.fds))
    yield r, consumer
    consumer.close()
    r.close()


@dataclass
class Pipe:
    """The rings' two ends, a snapshot generator, a writer on one end and a reader on the other."""

    producer: Rings
    consumer: Rings
    gen: SyntheticTelemetry
    w: SnapshotWriter
    r: SnapshotReader

    def write(self, s: TelemetrySnapshot) -> None:
        """Write one snapshot as the packing thread does: its state item, then its extras."""
        self.w.write_extras(s, self.w.write_state(s))


@pytest.fixture
def pipe(rings, anymal):
    producer, consumer = rings
    return Pipe(producer, consumer, SyntheticTelemetry(anymal), SnapshotWriter(producer),
                SnapshotReader(consumer))


def _unpackable(gen, k):
    """Snapshot ``k`` with a 2-D ``q``: a state item the writer cannot pack."""
    s = gen.snapshot(k)
    s.q = np.zeros((3, 3))
    return s


def _assert_same(a, b):
    for f in ("time_s", "tick", "phase", "deadline_misses", "contact_state", "can_counters",
              "stage_times_s", "bus_load", "suf_thresholds_N"):
        assert getattr(a, f) == getattr(b, f), f
    for f in ("q", "v", "tau_cmd_Nm", "tau_meas_Nm", "temperature_C", "suf_direction"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.suf_N == b.suf_N and a.suf_age_s == b.suf_age_s
    assert a.contact_forces_N.keys() == b.contact_forces_N.keys()
    for k in a.contact_forces_N:
        assert np.array_equal(a.contact_forces_N[k], b.contact_forces_N[k]), k
    assert a.task_errors.keys() == b.task_errors.keys()
    for k in a.task_errors:
        assert np.array_equal(a.task_errors[k], b.task_errors[k]), k


def test_every_field_survives_the_hand_over(pipe):
    gen, w, r = pipe.gen, pipe.w, pipe.r
    ticks = list(range(0, 40)) + list(range(395, 405))  # crosses an RFP revision
    for k in ticks:
        pipe.write(gen.snapshot(k))
    got = r.snapshots()
    assert [n for n, _ in got] == list(range(len(ticks)))
    sent = {}  # revision -> the mesh of the first snapshot that carried it (sent once)
    for k in ticks:
        sent.setdefault(gen.snapshot(k).rfp.revision, gen.snapshot(k).rfp)
    assert sorted(sent) == [0, 1]
    for (_, s), k in zip(got, ticks, strict=True):
        ref = gen.snapshot(k)
        _assert_same(ref, s)
        assert s.rfp is not None and s.rfp.revision == ref.rfp.revision
        assert np.array_equal(s.rfp.vertices_N, sent[ref.rfp.revision].vertices_N)
        assert np.array_equal(s.rfp.faces, sent[ref.rfp.revision].faces)
    assert w.written == len(ticks) and w.invalid == 0 and r.lost == 0 and r.malformed == 0


def test_events_survive_when_state_items_are_lost(pipe):
    gen, r = pipe.gen, pipe.r
    long_text = "z" * (MAX_EVENT_TEXT + 50)
    n = 200  # more than the 64 state slots, fewer event batches than the 16 event slots
    for k in range(n):
        s = gen.snapshot(k)
        if k % 20 == 0:
            s.events = [SafetyEvent("warning", f"tick {k}", "test"),
                        SafetyEvent("info", long_text, "test")]
        pipe.write(s)
    got = r.snapshots()
    assert len(got) == 64 and r.lost == n - 64
    batches = r.events()
    assert [b.tick for b in batches] == list(range(0, n, 20))
    assert [b.seq for b in batches] == list(range(len(batches)))
    assert batches[3].events[0] == SafetyEvent("warning", "tick 60", "test")
    assert batches[3].index == 60  # the state item of that tick
    assert batches[0].events[1].text.endswith("[cut]")
    assert len(batches[0].events[1].text) < MAX_EVENT_TEXT + 10


def test_a_new_layout_mid_stream_is_followed(pipe):
    consumer, gen, r = pipe.consumer, pipe.gen, pipe.r
    a = gen.snapshot(10)
    b = gen.snapshot(11)
    b.task_errors = {**b.task_errors, "new_task": np.arange(4.0)}
    b.can_counters = {**b.can_counters, "bus_off": 7}
    b.phase = "LEAN_FREE_LEFT_LEGS"
    pipe.write(a)
    pipe.write(b)
    pipe.write(a)
    got = [s for _, s in r.snapshots()]
    _assert_same(a, got[0])
    _assert_same(b, got[1])
    _assert_same(a, got[2])
    assert consumer.layout.stats.read == 3


def test_a_snapshot_that_cannot_be_packed_is_counted_not_raised(pipe):
    gen, w, r = pipe.gen, pipe.w, pipe.r
    bad = _unpackable(gen, 1)
    pipe.write(bad)
    worse = gen.snapshot(2)
    worse.contact_forces_N = {"LF_FOOT": np.zeros(2)}  # wrong length for its layout slot
    pipe.write(gen.snapshot(3))
    pipe.write(worse)
    assert w.invalid == 2 and "error" in w.last_invalid.lower()
    assert [s.tick for _, s in r.snapshots()] == [3]


def test_an_rfp_is_sent_once_per_revision(pipe):
    producer, gen, r = pipe.producer, pipe.gen, pipe.r
    mesh = Rfp(np.eye(3), np.array([[0, 1, 2]], dtype=np.int32), 5)
    for k in range(10):
        s = gen.snapshot(k)
        s.rfp = mesh if k < 5 else Rfp(mesh.vertices_N * 2, mesh.faces, 6)
        pipe.write(s)
    assert producer.rfp.head == 2
    got = r.snapshots()
    assert [s.rfp.revision for _, s in got] == [5] * 5 + [6] * 5


def test_a_slot_whose_index_shows_before_its_payload_is_refused():
    # On a CPU that reorders stores the consumer may see item n's index with the payload of
    # item n - n_slots still in the slot: the CRC is seeded with the index, so it fails.
    with ShmRing.create(4, 16) as ring:
        reader = _attach_copy(ring)
        for k in range(4):
            ring.write(b"old%d" % k)
        list(reader.read())
        import struct as _struct

        _struct.pack_into("<Q", ring.buffer, HEADER_BYTES, 4)  # slot 0 claims item 4
        _struct.pack_into("<Q", ring.buffer, 16, 5)  # head
        assert list(reader.read()) == [] and reader.stats.lost == 1
        reader.close()


def test_events_are_handed_over_even_when_the_state_item_is_not(pipe):
    gen, w, r = pipe.gen, pipe.w, pipe.r
    bad = _unpackable(gen, 1)
    bad.events = [SafetyEvent("critical", "pushed over", "safety")]
    pipe.write(bad)
    huge = gen.snapshot(2)
    huge.task_errors = {"huge": np.zeros(5000)}  # 40 kB: larger than a state slot
    huge.events = [SafetyEvent("warning", "still here", "safety")]
    pipe.write(huge)
    pipe.write(huge)  # the too-large layout is remembered, not re-encoded
    assert w.invalid == 1 and w.oversize == 2 and w.written == 0
    assert [b.events[0].text for b in r.events()] == ["pushed over", "still here", "still here"]
    assert r.snapshots() == []


def test_alternating_layouts_reuse_their_ids(pipe):
    gen, w, r = pipe.gen, pipe.w, pipe.r
    got = []
    for k in range(100):
        s = gen.snapshot(k)
        if k % 2:
            s.task_errors = {**s.task_errors, "swing": np.ones(3)}
        pipe.write(s)
        got += r.snapshots()
    assert len(got) == 100 and r.lost == 0
    assert w._layout_id == 2 and len(r._layouts) == 2
    assert all(("swing" in s.task_errors) == (k % 2 == 1) for k, (_, s) in enumerate(got))


def test_a_layout_written_between_the_readers_two_reads_is_found(pipe):
    gen, r = pipe.gen, pipe.r
    pipe.write(gen.snapshot(0))
    assert len(r.snapshots()) == 1
    orig, calls = r._read_layouts, []

    def late_first_read():  # the writer's new layout lands just after this read
        calls.append(1)
        if len(calls) > 1:
            orig()

    r._read_layouts = late_first_read
    s = gen.snapshot(1)
    s.task_errors = {"new": np.arange(2.0)}
    pipe.write(s)
    got = r.snapshots()
    assert [x.tick for _, x in got] == [1] and r.unknown_layout == 0 and len(calls) == 2


def test_the_handover_thread_packs_in_order_and_counts_its_own_overflow(rings, anymal):
    producer, consumer = rings
    gen = SyntheticTelemetry(anymal)
    snaps = [gen.snapshot(k) for k in range(20)]
    for k in (3, 11, 17):  # events on a dropped tick (3, 11) and on a kept one (17)
        snaps[k].events = [SafetyEvent("warning", f"tick {k}", "test")]
    w, r = SnapshotWriter(producer), SnapshotReader(consumer)
    h = HandoverThread(w, queue_length=4, start=False)
    try:
        for s in snaps:  # 20 before the thread runs: the queue keeps the last 4
            h.put(s)
        assert h.queued == 4
        h.start()
        assert h.flush(timeout_s=10.0)
        got = r.snapshots()
        assert [n for n, _ in got] == [16, 17, 18, 19]  # the ring index is the put index
        assert r.lost == 16  # the 16 the queue dropped, counted by the consumer
        for n, s in got:
            _assert_same(snaps[n], s)
        batches = r.events()
        assert [(b.index, b.events[0].text) for b in batches] == [
            (3, "tick 3"), (11, "tick 11"), (17, "tick 17")]
        assert consumer.events.stats.lost == 0
        assert h.packed == 4 and h.extras_dropped == 0 and w.written == 4
    finally:
        assert h.close()
    h.put(snaps[0])  # after close: ignored, never an error
    assert h.queued == 0 and h.put_count == 20


def test_event_batches_lost_in_the_handover_are_a_gap_the_consumer_counts(pipe):
    consumer, gen, w, r = pipe.consumer, pipe.gen, pipe.w, pipe.r
    h = HandoverThread(w, queue_length=4, extras_length=2, start=False)
    try:
        for k in range(6):
            s = gen.snapshot(k)
            s.events = [SafetyEvent("info", f"tick {k}", "test")]
            h.put(s)
        h.start()
        assert h.flush(timeout_s=10.0)
        batches = r.events()
        assert [(b.seq, b.tick) for b in batches] == [(4, 4), (5, 5)]
        assert consumer.events.stats.lost == 4  # what the telemetry process reports
        assert h.extras_dropped == 4
    finally:
        assert h.close()


def test_the_packing_thread_runs_under_the_priority_it_is_given(rings, anymal):
    producer, _ = rings
    w = SnapshotWriter(producer)
    with pytest.raises(ValueError, match="thread_priority"):
        HandoverThread(w, thread_priority=0, start=False)
    h = HandoverThread(w, thread_priority=3)
    try:
        h.put(SyntheticTelemetry(anymal).snapshot(0))
        assert h.flush(timeout_s=5.0)  # packed: the thread set its scheduling before
        permitted = os.geteuid() == 0
        assert h.scheduling == "SCHED_FIFO 3" if permitted else "not permitted" in h.scheduling
    finally:
        assert h.close()
    h2 = HandoverThread(w)
    try:
        assert h2.scheduling == "normal"
    finally:
        assert h2.close()

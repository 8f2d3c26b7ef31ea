"""Hand-over of telemetry snapshots from the control loop to the telemetry process.

The loop thread must not serialise (msgpack of a whole snapshot costs more than the 50 µs
enqueue budget) and must not share its interpreter lock with a publisher thread. So each
snapshot goes as one flat float64 vector into a slot of a shared-memory ring
(:mod:`deploy.telemetry.shm_ring`): the loop thread only appends it to the queue of a
:class:`HandoverThread`, whose thread writes it with :class:`SnapshotWriter`; the telemetry
process reads it back with :class:`SnapshotReader` into a
:class:`~deploy.telemetry.schema.TelemetrySnapshot`:

- **layout**: which names and lengths the vector holds (contacts, tasks, stages, CAN
  counters, buses, thresholds). It changes rarely; each new layout gets an id and travels as
  msgpack in the ``layout`` ring. Every state item carries its layout id as the ring tag.
- **state** item: ``phase`` (1 length byte + up to :data:`PHASE_BYTES` - 1 UTF-8 bytes,
  padded to :data:`PHASE_BYTES`) then the float64 values in layout order. Integers (tick,
  counters) are exact below 2**53.
- **events** item (msgpack ``[index, tick, time_s, [[severity, text, source], ...]]``): only
  on ticks that raise events; their own ring so that losing state items never loses an event.
- **rfp** item (msgpack ``[index, revision, vertices bytes, faces bytes]``): only when the
  revision changes; the consumer attaches the latest polytope to every later snapshot.

``index`` is the state item's ring index of the tick the item belongs to.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from deploy.telemetry.sched import fifo_this_thread
from deploy.telemetry.schema import Rfp, SafetyEvent, SchemaError, TelemetrySnapshot
from deploy.telemetry.shm_ring import RingError, ShmRing

log = logging.getLogger(__name__)

PHASE_BYTES = 48
"""Bytes reserved for the phase name in a state item."""

N_HEAD = 5  # time_s, tick, deadline_misses, suf_N, suf_age_s
MAX_EVENT_TEXT = 1000
"""Longest event text carried [characters] (longer ones are cut, with a marker)."""


@dataclass(frozen=True)
class RingSizes:
    """Slots and slot sizes [bytes] of the four rings of one robot link.

    The state ring holds ``state_slots`` ticks (1.3 s at 400 Hz for 512): the telemetry
    process may fall that far behind before a snapshot is lost.
    """

    state_slots: int = 512
    state_bytes: int = 8192
    event_slots: int = 1024
    event_bytes: int = 8192
    rfp_slots: int = 4
    rfp_bytes: int = 1 << 20
    layout_slots: int = 16
    layout_bytes: int = 65536


@dataclass
class Rings:
    """The four rings of a link (see :class:`RingSizes`)."""

    state: ShmRing
    events: ShmRing
    rfp: ShmRing
    layout: ShmRing

    @classmethod
    def create(cls, sizes: RingSizes | None = None) -> Rings:
        """Make the four rings (memfds) in the producer's process."""
        s = sizes or RingSizes()
        made: list[ShmRing] = []
        try:
            for n, b, name in ((s.state_slots, s.state_bytes, "state"),
                               (s.event_slots, s.event_bytes, "events"),
                               (s.rfp_slots, s.rfp_bytes, "rfp"),
                               (s.layout_slots, s.layout_bytes, "layout")):
                made.append(ShmRing.create(n, b, f"prong-telemetry-{name}"))
        except BaseException:
            for r in made:
                r.close()
            raise
        return cls(*made)

    @classmethod
    def attach(cls, fds: tuple[int, int, int, int]) -> Rings:
        """Attach to rings made by the producer (descriptors inherited).

        State, events and RFP are read from the next item on; layouts from the oldest one
        still held (one written before the consumer attached still describes what comes).
        """
        state, events, rfp, layout = fds
        return cls(ShmRing.attach(state), ShmRing.attach(events), ShmRing.attach(rfp),
                   ShmRing.attach(layout, from_oldest=True))

    @property
    def fds(self) -> tuple[int, int, int, int]:
        """Descriptors to pass to the consumer, in constructor order."""
        return (self.state.fd, self.events.fd, self.rfp.fd, self.layout.fd)

    def close(self) -> None:
        """Unmap and close all four."""
        for r in (self.state, self.events, self.rfp, self.layout):
            r.close()


@dataclass(frozen=True)
class Layout:
    """Names and lengths of one state vector (see the module docstring)."""

    id: int
    nq: int
    nv: int
    nj: int
    contacts: tuple[str, ...]
    contact_state: tuple[str, ...]
    task_errors: tuple[tuple[str, int], ...]
    stages: tuple[str, ...]
    can: tuple[str, ...]
    bus: tuple[str, ...]
    thresholds: tuple[str, ...]

    @property
    def n_values(self) -> int:
        """Length of the float64 vector."""
        return (N_HEAD + self.nq + self.nv + 3 * self.nj + 3 * len(self.contacts)
                + len(self.contact_state) + sum(n for _, n in self.task_errors)
                + len(self.stages) + len(self.can) + len(self.bus) + 3 + len(self.thresholds))

    def encode(self) -> bytes:
        """Msgpack form (for the layout ring)."""
        return bytes(msgpack.packb([self.id, self.nq, self.nv, self.nj, list(self.contacts),
                                    list(self.contact_state),
                                    [list(t) for t in self.task_errors], list(self.stages),
                                    list(self.can), list(self.bus), list(self.thresholds)]))

    @classmethod
    def decode(cls, data: bytes) -> Layout:
        """Parse :meth:`encode`'s output; raises :class:`SchemaError`."""
        try:
            (lid, nq, nv, nj, contacts, cstate, tasks, stages, can, bus,
             thr) = msgpack.unpackb(data)
            return cls(int(lid), int(nq), int(nv), int(nj), tuple(map(str, contacts)),
                       tuple(map(str, cstate)), tuple((str(k), int(n)) for k, n in tasks),
                       tuple(map(str, stages)), tuple(map(str, can)), tuple(map(str, bus)),
                       tuple(map(str, thr)))
        except (ValueError, TypeError, msgpack.ExtraData) as exc:
            raise SchemaError(f"layout: malformed ({exc})") from exc


MAX_WRITER_LAYOUTS = 64
"""Layouts the writer remembers (and re-sends by id when the snapshot switches back)."""
MAX_READER_LAYOUTS = 1024
"""Layouts the reader keeps; the oldest ids are forgotten first."""


@dataclass(frozen=True)
class _WriterLayout:
    id: int
    nbytes: int
    values: struct.Struct
    encoded: bytes


def _signature(s: TelemetrySnapshot) -> tuple[Any, ...]:
    return (s.q.shape[0], s.v.shape[0], s.tau_cmd_Nm.shape[0], tuple(s.contact_forces_N),
            tuple(s.contact_state), tuple((k, e.shape[0]) for k, e in s.task_errors.items()),
            tuple(s.stage_times_s), tuple(s.can_counters), tuple(s.bus_load),
            tuple(s.suf_thresholds_N))


class SnapshotWriter:
    """The producer's side: writes each snapshot into the rings (never blocks).

    Args:
        rings: The link's rings (this object is their only producer; in the robot process
            it is called from the :class:`HandoverThread` only).

    :meth:`write_state` costs one ``struct.pack_into`` into the slot and a CRC of the
    ~1.2 KiB item (≈ 8 µs warm); :meth:`write_extras` msgpack-encodes the events and a new
    RFP revision on the ticks that carry them. Counters: ``written``, ``oversize`` (items
    that did not fit their slot and were dropped), ``invalid`` (snapshots that could not be
    packed, e.g. a 2-D array; ``last_invalid`` says why).
    """

    def __init__(self, rings: Rings) -> None:
        self.rings = rings
        self._sig: tuple[Any, ...] | None = None
        self._layout: _WriterLayout | None = None
        self._layouts: dict[tuple[Any, ...], _WriterLayout | None] = {}  # None: too large
        self._layout_id = 0
        self._phase_cache: dict[str, bytes] = {}
        self._rfp: Rfp | None = None
        self._packer = msgpack.Packer(use_bin_type=True)
        self.written = 0
        self.oversize = 0
        self.invalid = 0
        self.last_invalid = ""

    def write_state(self, s: TelemetrySnapshot, index: int | None = None) -> int:
        """Write the state item of ``s``; returns the ring index it has (or would have had).

        Never raises: a snapshot that cannot be packed (a field of the wrong shape) or is
        too large for a slot is counted (``invalid``, ``oversize``), and its events and RFP
        can still be written with :meth:`write_extras` under the returned index.

        Args:
            s: The snapshot.
            index: Its index in the producer's count when snapshots may have been lost
                before they reached this writer (a bounded hand-over queue): the ring skips
                ahead to it, so the consumer counts the gap as lost. ``None``: the next one.
        """
        ring = self.rings.state
        if index is not None and index > ring.head:
            ring.skip(index - ring.head)
        try:
            sig = _signature(s)
            if sig != self._sig:
                self._switch_layout(s, sig)
            lay = self._layout
            if lay is None:
                self.oversize += 1
            else:
                # One flat list and one struct.pack_into: the fewest C calls (a
                # concatenation of ~25 small arrays and tuples costs twice as much).
                vals = [s.time_s, s.tick, s.deadline_misses, s.suf_N, s.suf_age_s]
                vals += s.q.tolist()
                vals += s.v.tolist()
                vals += s.tau_cmd_Nm.tolist()
                vals += s.tau_meas_Nm.tolist()
                vals += s.temperature_C.tolist()
                for f in s.contact_forces_N.values():
                    vals += f.tolist()
                vals += s.contact_state.values()
                for e in s.task_errors.values():
                    vals += e.tolist()
                vals += s.stage_times_s.values()
                vals += s.can_counters.values()
                vals += s.bus_load.values()
                vals += s.suf_direction.tolist()
                vals += s.suf_thresholds_N.values()
                k, off = ring.begin()
                buf = ring.buffer
                buf[off:off + PHASE_BYTES] = self._phase(s.phase)
                lay.values.pack_into(buf, off + PHASE_BYTES, *vals)
                ring.commit(k, lay.nbytes, lay.id)
                self.written += 1
                return k
        except (ValueError, TypeError, AttributeError, struct.error) as exc:
            self._invalid(exc)
        return ring.head  # the index the next state item will have

    def write_extras(self, s: TelemetrySnapshot, index: int) -> None:
        """Write the events of ``s`` and its RFP if new (state item ``index``; never raises).

        Call it after :meth:`write_state` of the same snapshot, with the index that returned.
        """
        try:
            if s.events:
                self._put(self.rings.events, [index, s.tick, s.time_s,
                                              [[e.severity, _cut(e.text), e.source]
                                               for e in s.events]])
            if s.rfp is not None and s.rfp is not self._rfp:
                prev, self._rfp = self._rfp, s.rfp
                if prev is None or prev.revision != s.rfp.revision:
                    self._put(self.rings.rfp, [
                        index, int(s.rfp.revision),
                        np.ascontiguousarray(s.rfp.vertices_N, "<f8").tobytes(),
                        np.ascontiguousarray(s.rfp.faces, "<i4").tobytes()])
        except (ValueError, TypeError, AttributeError) as exc:
            self._invalid(exc)

    def _invalid(self, exc: BaseException) -> None:
        self.invalid += 1
        self.last_invalid = f"{type(exc).__name__}: {exc}"
        if self.invalid <= 3:
            log.warning("telemetry snapshot not packed: %s", self.last_invalid)

    def _phase(self, phase: str) -> bytes:
        b = self._phase_cache.get(phase)
        if b is None:
            raw = str(phase).encode()[:PHASE_BYTES - 1]
            b = bytes([len(raw)]) + raw.ljust(PHASE_BYTES - 1, b"\0")
            if len(self._phase_cache) < 256:
                self._phase_cache[phase] = b
        return b

    def _switch_layout(self, s: TelemetrySnapshot, sig: tuple[Any, ...]) -> None:
        """Use the layout of ``sig``.

        A known one is sent again (same id, already encoded), a new one gets the next id.
        The contact set changes with the phase, so a few layouts alternate; at most
        :data:`MAX_WRITER_LAYOUTS` are remembered.
        """
        if sig in self._layouts:
            wl = self._layouts[sig]
        else:
            if s.q.ndim != 1 or s.v.ndim != 1 or s.tau_cmd_Nm.ndim != 1:
                raise ValueError("q, v, tau_cmd_Nm: expected 1-D arrays")
            self._layout_id += 1
            lay = Layout(self._layout_id, sig[0], sig[1], sig[2], tuple(map(str, sig[3])),
                         tuple(map(str, sig[4])), tuple((str(k), int(n)) for k, n in sig[5]),
                         tuple(map(str, sig[6])), tuple(map(str, sig[7])),
                         tuple(map(str, sig[8])), tuple(map(str, sig[9])))
            nbytes = PHASE_BYTES + 8 * lay.n_values
            encoded = lay.encode()
            wl = (_WriterLayout(lay.id, nbytes, struct.Struct(f"<{lay.n_values}d"), encoded)
                  if nbytes <= self.rings.state.slot_bytes
                  and len(encoded) <= self.rings.layout.slot_bytes else None)
            if wl is None:
                log.warning("telemetry: a snapshot of %d values does not fit a ring slot "
                            "(RingSizes): such snapshots are dropped and counted", lay.n_values)
            if len(self._layouts) >= MAX_WRITER_LAYOUTS:
                self._layouts.pop(next(iter(self._layouts)))
            self._layouts[sig] = wl
        if wl is not None:
            self.rings.layout.write(wl.encoded, tag=wl.id)
        self._sig, self._layout = sig, wl

    def _put(self, ring: ShmRing, item: list[Any]) -> None:
        try:
            ring.write(self._packer.pack(item))
        except RingError as exc:
            self.oversize += 1
            log.warning("telemetry: %s (dropped)", exc)
        except BaseException:
            self._packer.reset()
            raise


class HandoverThread:
    """Takes snapshots from the loop thread in a bounded queue; a thread packs them into rings.

    The loop thread's :meth:`put` is a ``deque.append`` (≈ 1 µs; no lock, no system call,
    no wake-up): the packing (:meth:`SnapshotWriter.write_state` and
    :meth:`~SnapshotWriter.write_extras`, ≈ 8 µs warm, 20–30 µs in a loop whose caches the
    other processes have cooled) runs on this object's thread, which polls every
    ``poll_period_s``, packs one snapshot at a time and yields the interpreter lock between
    them.

    Nothing is lost silently: a full queue drops its oldest snapshot, and the state ring skips
    that index, so the telemetry process counts it in ``queue_dropped`` as any other loss.
    Events and a new RFP go through a second queue and are handed over even when their state
    snapshot is dropped; when that one overflows, the events ring skips the lost batches'
    indices (``events_dropped`` in the telemetry process) and ``extras_dropped`` counts the
    entries (events or RFP) here. A snapshot put while :meth:`close` runs is not delivered.

    Args:
        writer: The rings' writer (this thread becomes its only caller).
        queue_length: Snapshots held [-] (≈ 0.64 s at 400 Hz for 256).
        extras_length: Ticks with events or a new RFP held.
        poll_period_s: How often the thread looks at the queue [s] (adds at most this much
            latency).
        name: Thread name.
        thread_priority: Run the packing thread under SCHED_FIFO at this priority (1..99),
            below the control loop's: it takes the loop's interpreter lock, and a thread of
            normal priority preempted while it holds it keeps the loop waiting (the
            priority ceiling of :class:`~deploy.telemetry.publisher.PublisherConfig`);
            ``None``: normal scheduling. Not permitted: logged, normal scheduling.
        start: Start the thread now (``False``: call :meth:`start`).
    """

    def __init__(self, writer: SnapshotWriter, *, queue_length: int = 256,
                 extras_length: int = 1024, poll_period_s: float = 0.002,
                 name: str = "telemetry-handover", thread_priority: int | None = None,
                 start: bool = True) -> None:
        if queue_length < 1 or extras_length < 1:
            raise ValueError("queue_length, extras_length: must be >= 1")
        if not 0 < poll_period_s <= 1.0:
            raise ValueError(f"poll_period_s: must be in (0, 1] s, got {poll_period_s}")
        if thread_priority is not None and not 1 <= thread_priority <= 99:
            raise ValueError(f"thread_priority: SCHED_FIFO priority 1..99, got "
                             f"{thread_priority}")
        self.writer = writer
        self.poll_period_s = poll_period_s
        self.thread_priority = thread_priority
        self.scheduling = "normal"
        # (put index, snapshot); (extras index, put index, event batch index or -1, snapshot)
        self._q: deque[tuple[int, TelemetrySnapshot]] = deque(maxlen=queue_length)
        self._x: deque[tuple[int, int, int, TelemetrySnapshot]] = deque(maxlen=extras_length)
        self._n = 0  # snapshots put (loop thread)
        self._n_x = 0  # extras put (loop thread)
        self._n_ev = 0  # event batches put (loop thread)
        self._last_rfp: Rfp | None = None
        self._next_x = 0  # next extras index expected (packing thread)
        self.extras_dropped = 0
        self.packed = 0
        self._through = 0  # snapshots 0 .. _through - 1 are in the ring (or were dropped)
        self._lock = threading.Lock()  # one packer at a time (the thread, or close())
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        if start:
            self._thread.start()

    def start(self) -> None:
        """Start the packing thread (with ``start=False``)."""
        self._thread.start()

    def put(self, s: TelemetrySnapshot) -> None:
        """Queue this tick's snapshot (the loop thread; never blocks, never raises).

        Ownership passes here: do not mutate ``s`` afterwards.
        """
        if self._closed:
            return
        n = self._n
        self._n = n + 1
        self._q.append((n, s))  # atomic; a full deque drops its oldest
        rfp = s.rfp
        if s.events or (rfp is not None and rfp is not self._last_rfp):
            if rfp is not None:
                self._last_rfp = rfp
            ev = -1
            if s.events:
                ev = self._n_ev
                self._n_ev = ev + 1
            k = self._n_x
            self._n_x = k + 1
            self._x.append((k, n, ev, s))

    @property
    def put_count(self) -> int:
        """Snapshots put so far."""
        return self._n

    @property
    def queued(self) -> int:
        """Snapshots waiting to be packed."""
        return len(self._q)

    def _drain(self) -> None:
        """Pack everything queued, each tick's extras right after its state item."""
        with self._lock:
            q = self._q
            while q:
                n, s = q.popleft()
                try:
                    self._extras(before=n)  # of ticks whose state item was dropped
                    self.writer.write_state(s, n)
                    self.packed += 1
                    self._extras(before=n + 1)
                finally:
                    self._through = n + 1
                time.sleep(0)  # the interpreter lock back to the loop between snapshots
            self._extras(before=None)

    def _extras(self, before: int | None) -> None:
        x, w = self._x, self.writer
        while x and (before is None or x[0][1] < before):
            k, n, ev, s = x.popleft()
            if k > self._next_x:
                self.extras_dropped += k - self._next_x
            self._next_x = k + 1
            events = w.rings.events
            if ev > events.head:  # batches lost in this queue: a gap the consumer counts
                events.skip(ev - events.head)
            w.write_extras(s, n)

    def flush(self, timeout_s: float) -> bool:
        """Wait until what was put before this call is in the rings (or dropped).

        Returns:
            False when that took longer than ``timeout_s`` [s].
        """
        target, target_x = self._n, self._n_x
        deadline = time.monotonic() + timeout_s
        while self._through < target or self._next_x < target_x:
            if time.monotonic() > deadline or not self._thread.is_alive():
                return False
            time.sleep(self.poll_period_s)
        return True

    def _run(self) -> None:
        self.scheduling = fifo_this_thread(self.thread_priority, "telemetry hand-over")
        while not self._stop.is_set():
            self._drain_logged()
            self._stop.wait(self.poll_period_s)

    def _drain_logged(self) -> None:
        try:
            self._drain()
        except Exception:  # the writer does not raise; should anything else, go on
            log.exception("telemetry hand-over: packing failed")

    def close(self, timeout_s: float = 5.0) -> bool:
        """Stop taking snapshots, pack what is queued, end the thread (idempotent).

        Returns:
            Whether the thread ended within ``timeout_s`` [s] (then everything put before
            the call is in the rings).
        """
        self._closed = True
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                return False
        self._drain_logged()
        return True


def _cut(text: str) -> str:
    return text if len(text) <= MAX_EVENT_TEXT else text[:MAX_EVENT_TEXT] + "…[cut]"


@dataclass(frozen=True)
class EventBatch:
    """Events of one tick, as read back by the telemetry process.

    ``seq`` is the batch's index in the events ring, ``index`` the tick's state item index.
    """

    seq: int
    index: int
    tick: int
    time_s: float
    events: list[SafetyEvent]


class SnapshotReader:
    """The telemetry process's side: reads the rings back into snapshots.

    Counters: ``unknown_layout`` (state items whose layout was lost, counted as lost),
    ``malformed`` (items that failed to decode). Ring losses are in each ring's ``stats``.
    """

    def __init__(self, rings: Rings) -> None:
        self.rings = rings
        self._layouts: dict[int, Layout] = {}
        self._rfp: Rfp | None = None
        self._pending_rfp: list[tuple[int, Rfp]] = []
        self.unknown_layout = 0
        self.malformed = 0

    def events(self) -> list[EventBatch]:
        """Event batches written since the last call (in order)."""
        out: list[EventBatch] = []
        for seq, _, data in self.rings.events.read():
            try:
                idx, tick, t, evs = msgpack.unpackb(data)
                out.append(EventBatch(seq, int(idx), int(tick), float(t),
                                      [SafetyEvent(str(a), str(b), str(c)) for a, b, c in evs]))
            except (ValueError, TypeError, msgpack.ExtraData):
                self.malformed += 1
        return out

    def snapshots(self, limit: int | None = None) -> list[tuple[int, TelemetrySnapshot]]:
        """``(index, snapshot)`` of the state items written since the last call (in order)."""
        self._read_layouts()
        for _, _, data in self.rings.rfp.read():
            try:
                idx, rev, vtx, faces = msgpack.unpackb(data)
                self._pending_rfp.append((int(idx), Rfp(
                    np.frombuffer(vtx, "<f8").reshape(-1, 3).astype(np.float64),
                    np.frombuffer(faces, "<i4").reshape(-1, 3).astype(np.int32), int(rev))))
            except (ValueError, TypeError, msgpack.ExtraData):
                self.malformed += 1
        out: list[tuple[int, TelemetrySnapshot]] = []
        for n, tag, data in self.rings.state.read(limit):
            while self._pending_rfp and self._pending_rfp[0][0] <= n:
                self._rfp = self._pending_rfp.pop(0)[1]
            lay = self._layouts.get(tag)
            if lay is None:  # written after the layouts were read: read them again
                self._read_layouts()
                lay = self._layouts.get(tag)
            if lay is None:
                self.unknown_layout += 1
                continue
            try:
                out.append((n, self._decode(lay, data)))
            except (ValueError, SchemaError):
                self.malformed += 1
        return out

    def _read_layouts(self) -> None:
        for _, tag, data in self.rings.layout.read():
            try:
                self._layouts[tag] = Layout.decode(data)
            except SchemaError:
                self.malformed += 1
        while len(self._layouts) > MAX_READER_LAYOUTS:
            self._layouts.pop(min(self._layouts))

    @property
    def lost(self) -> int:
        """State items lost (overwritten, torn, or of an unknown layout)."""
        return self.rings.state.stats.lost + self.unknown_layout

    def _decode(self, lay: Layout, data: bytes) -> TelemetrySnapshot:
        k = data[0]
        if k >= PHASE_BYTES:
            raise SchemaError("phase: bad length")
        phase = data[1:1 + k].decode(errors="replace")
        x = np.frombuffer(data, np.float64, offset=PHASE_BYTES)
        if x.shape[0] != lay.n_values:
            raise SchemaError(f"state item: {x.shape[0]} values, layout {lay.id} has "
                              f"{lay.n_values}")
        x = x.copy()
        t, tick, misses, suf, suf_age = x[:N_HEAD].tolist()
        i = N_HEAD

        def take(m: int) -> np.ndarray:
            nonlocal i
            a = x[i:i + m]
            i += m
            return a

        q, v = take(lay.nq), take(lay.nv)
        tau_c, tau_m, temp = take(lay.nj), take(lay.nj), take(lay.nj)
        forces = {c: take(3) for c in lay.contacts}
        cstate = {c: bool(b) for c, b in zip(lay.contact_state, take(len(lay.contact_state)),
                                             strict=True)}
        tasks = {name: take(m) for name, m in lay.task_errors}
        stages = dict(zip(lay.stages, take(len(lay.stages)).tolist(), strict=True))
        can = {name: int(c) for name, c in zip(lay.can, take(len(lay.can)).tolist(),
                                               strict=True)}
        bus = dict(zip(lay.bus, take(len(lay.bus)).tolist(), strict=True))
        direction = take(3)
        thr = dict(zip(lay.thresholds, take(len(lay.thresholds)).tolist(), strict=True))
        return TelemetrySnapshot(
            time_s=t, tick=int(tick), phase=phase, q=q, v=v, tau_cmd_Nm=tau_c,
            tau_meas_Nm=tau_m, temperature_C=temp, contact_forces_N=forces,
            contact_state=cstate, task_errors=tasks, stage_times_s=stages,
            deadline_misses=int(misses), can_counters=can, bus_load=bus,
            suf_N=suf, suf_age_s=suf_age,
            suf_direction=direction, suf_thresholds_N=thr, rfp=self._rfp, events=[])

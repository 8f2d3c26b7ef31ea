"""Single-producer single-consumer ring of fixed-size slots in shared memory (memfd).

The control loop (producer) and the telemetry process (consumer) share one of these per
stream. The producer never waits: :meth:`ShmRing.write` overwrites the oldest slot when the
consumer is behind, and the consumer counts what it lost from the item indices. Nothing is
locked and no system call is made on the producer's side; the mapping is an anonymous
``memfd`` whose descriptor the child process inherits (no name in ``/dev/shm`` to clean up).

Memory layout (little endian)::

    header   (64 bytes) magic u32 | version u32 | n_slots u32 | slot_bytes u32 | head u64 | 0...
    slot k   (32-byte header + slot_bytes payload, 8-byte aligned)
             index u64 | nbytes u32 | tag u32 | crc32 u32 | 0 u32 | 0 u64 | payload...

``head`` is the number of indices used: items written plus any the producer skipped
(:meth:`ShmRing.skip`). Item ``n`` lives in slot ``n % n_slots``; its slot
index field reads :data:`WRITING` while the producer fills it and ``n`` once it is complete.
The consumer copies a slot and accepts it only when the index reads ``n`` before and after
the copy and the CRC-32 of the copied payload, seeded with ``n``, matches: a slot being
overwritten during the copy (the consumer fell a whole ring behind) is counted as lost, never
delivered torn, and on CPUs that reorder stores an index seen before its payload cannot pass
with the previous lap's payload either.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

MAGIC = 0x50524E47  # "PRNG"
VERSION = 1
HEADER_BYTES = 64
SLOT_HEADER_BYTES = 32
WRITING = (1 << 64) - 1
"""Slot index value while the producer writes the slot."""

_HDR = struct.Struct("<IIII")
_U64 = struct.Struct("<Q")
_POPULATE = getattr(mmap, "MAP_POPULATE", 0)
_META = struct.Struct("<III")  # nbytes, tag, crc32


class RingError(RuntimeError):
    """A mapping that is not a ring of this version, or an item that does not fit."""


@dataclass
class RingStats:
    """Consumer-side counters.

    Attributes:
        read: Items delivered.
        lost: Items overwritten before the consumer got to them (or torn while copied).
    """

    read: int = 0
    lost: int = 0


class ShmRing:
    """A ring of ``n_slots`` slots of ``slot_bytes`` payload bytes each.

    Create it in the producer's process with :meth:`create`, pass :attr:`fd` to the consumer
    (``subprocess.Popen(pass_fds=...)``), which calls :meth:`attach`. One process writes,
    one reads.
    """

    def __init__(self, fd: int, *, owner: bool) -> None:
        self.fd = fd
        self._owner = owner
        size = os.fstat(fd).st_size
        if size < HEADER_BYTES:
            raise RingError(f"ring fd {fd}: {size} bytes is smaller than the header")
        # MAP_POPULATE: every page is faulted in now, not on the loop's first write into it
        # (a page fault per slot in the first pass round the ring, measured as p99 outliers)
        self._mm = mmap.mmap(fd, size, flags=mmap.MAP_SHARED | _POPULATE)
        magic, version, n_slots, slot_bytes = _HDR.unpack_from(self._mm, 0)
        if magic != MAGIC or version != VERSION:
            self._mm.close()
            raise RingError(f"ring fd {fd}: not a prong ring of version {VERSION} "
                            f"(magic {magic:#x}, version {version})")
        self.n_slots = int(n_slots)
        self.slot_bytes = int(slot_bytes)
        self._stride = SLOT_HEADER_BYTES + self.slot_bytes
        if HEADER_BYTES + self.n_slots * self._stride > size:
            self._mm.close()
            raise RingError(f"ring fd {fd}: {size} bytes cannot hold {self.n_slots} slots "
                            f"of {self.slot_bytes} bytes")
        self._mv = memoryview(self._mm)  # struct.pack_into / unpack_from on the mapping
        self._next = 0  # consumer: next item index to read
        self.stats = RingStats()

    # ------------------------------------------------------------------ construction

    @classmethod
    def create(cls, n_slots: int, slot_bytes: int, name: str = "prong-ring") -> ShmRing:
        """Make a new ring in an anonymous memfd (inheritable, so a child can attach).

        Args:
            n_slots: Number of slots (items the consumer may fall behind before losing any).
            slot_bytes: Largest item [bytes] (rounded up to a multiple of 8).
            name: Name shown in ``/proc/<pid>/fd``.
        """
        if n_slots < 1:
            raise ValueError(f"n_slots: must be >= 1, got {n_slots}")
        if slot_bytes < 8:
            raise ValueError(f"slot_bytes: must be >= 8, got {slot_bytes}")
        slot_bytes = (slot_bytes + 7) // 8 * 8
        # close-on-exec: only the child started with pass_fds=(fd, ...) gets it
        fd = os.memfd_create(name, os.MFD_CLOEXEC)
        try:
            os.ftruncate(fd, HEADER_BYTES + n_slots * (SLOT_HEADER_BYTES + slot_bytes))
            with mmap.mmap(fd, HEADER_BYTES) as mm:
                _HDR.pack_into(mm, 0, MAGIC, VERSION, n_slots, slot_bytes)
            ring = cls(fd, owner=True)
        except BaseException:
            os.close(fd)
            raise
        for k in range(n_slots):  # nothing valid yet
            _U64.pack_into(ring._mv, ring._slot(k), WRITING)
        return ring

    @classmethod
    def attach(cls, fd: int, *, from_oldest: bool = False) -> ShmRing:
        """Map a ring created by another process (the descriptor is closed by :meth:`close`).

        Args:
            fd: The ring's descriptor.
            from_oldest: Start reading at the oldest item still in the ring (for items that
                stay valid, such as layouts); default: at the next item written.
        """
        ring = cls(fd, owner=False)
        head = ring.head
        ring._next = max(0, head - ring.n_slots) if from_oldest else head
        return ring

    def close(self) -> None:
        """Unmap and close the descriptor (idempotent)."""
        if self._mm.closed:
            return
        self._mv.release()
        try:
            self._mm.close()
        except BufferError:  # a view is still alive somewhere: the mapping goes with it
            pass
        try:
            os.close(self.fd)
        except OSError:
            pass

    def __enter__(self) -> ShmRing:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    @property
    def head(self) -> int:
        """Items written so far."""
        return int(_U64.unpack_from(self._mv, 16)[0])

    def _slot(self, k: int) -> int:
        return HEADER_BYTES + k * self._stride

    # ------------------------------------------------------------------ producer

    def begin(self) -> tuple[int, int]:
        """Start writing the next item in place: returns its index and its payload's offset.

        Fill up to :attr:`slot_bytes` bytes from the offset in :attr:`buffer`, then call
        :meth:`commit` with the number of bytes written.
        """
        n = int(_U64.unpack_from(self._mv, 16)[0])
        slot = self._slot(n % self.n_slots)
        _U64.pack_into(self._mv, slot, WRITING)
        return n, slot + SLOT_HEADER_BYTES

    @property
    def buffer(self) -> memoryview:
        """The whole mapping (for ``struct.pack_into`` at :meth:`begin`'s offset)."""
        return self._mv

    def commit(self, n: int, nbytes: int, tag: int = 0) -> None:
        """Publish item ``n`` (from :meth:`begin`) of ``nbytes`` payload bytes."""
        slot = self._slot(n % self.n_slots)
        data = slot + SLOT_HEADER_BYTES
        _META.pack_into(self._mv, slot + 8, nbytes, tag,
                        zlib.crc32(self._mv[data:data + nbytes], n & 0xFFFFFFFF))
        _U64.pack_into(self._mv, slot, n)  # after the payload and its CRC
        _U64.pack_into(self._mv, 16, n + 1)

    def skip(self, k: int) -> None:
        """Leave out the next ``k`` indices (items lost before they reached the ring).

        Their slots keep older indices, so the consumer counts them as lost.
        """
        if k > 0:
            _U64.pack_into(self._mv, 16, self.head + k)

    def write(self, payload: bytes | bytearray | memoryview, tag: int = 0) -> int:
        """Copy one item into the ring (overwriting the oldest); returns its index.

        Raises:
            RingError: the item is larger than a slot (nothing is written).
        """
        nbytes = len(payload)
        if nbytes > self.slot_bytes:
            raise RingError(f"item of {nbytes} bytes does not fit a slot of "
                            f"{self.slot_bytes} bytes")
        n, off = self.begin()
        self._mv[off:off + nbytes] = payload
        self.commit(n, nbytes, tag)
        return n

    # ------------------------------------------------------------------ consumer

    def read(self, limit: int | None = None) -> Iterator[tuple[int, int, bytes]]:
        """Yield ``(index, tag, payload)`` of the items written since the last read, in order.

        Items overwritten before they could be copied are skipped and counted in
        ``stats.lost``. ``limit`` bounds the number of items yielded by this call.
        """
        head = self.head
        if head - self._next > self.n_slots:
            self.stats.lost += head - self.n_slots - self._next
            self._next = head - self.n_slots
        count = 0
        mv = self._mv
        while self._next < head and (limit is None or count < limit):
            n = self._next
            self._next = n + 1
            slot = self._slot(n % self.n_slots)
            if _U64.unpack_from(mv, slot)[0] != n:
                self.stats.lost += 1
                continue
            nbytes, tag, crc = _META.unpack_from(mv, slot + 8)
            if nbytes > self.slot_bytes:
                self.stats.lost += 1
                continue
            data = bytes(mv[slot + SLOT_HEADER_BYTES:slot + SLOT_HEADER_BYTES + nbytes])
            if _U64.unpack_from(mv, slot)[0] != n or zlib.crc32(data, n & 0xFFFFFFFF) != crc:
                self.stats.lost += 1  # overwritten while copying
                continue
            self.stats.read += 1
            count += 1
            yield n, tag, data

    @property
    def next_index(self) -> int:
        """Index of the next item the consumer will read."""
        return self._next

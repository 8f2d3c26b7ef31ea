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

``head`` is the number of items written. Item ``n`` lives in slot ``n % n_slots``; its slot
index field reads :data:`WRITING` while the producer fills it and ``n`` once it is complete.
The consumer copies a slot and accepts it only when the index reads ``n`` before and after
the copy and the CRC-32 of the copied payload matches: a slot being overwritten during the
copy (the consumer fell a whole ring behind) is counted as lost, never delivered torn, also
on CPUs that reorder stores.
"""

from __future__ import annotations

import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

MAGIC = 0x50524E47  # "PRNG"
VERSION = 1
HEADER_BYTES = 64
SLOT_HEADER_BYTES = 32
WRITING = (1 << 64) - 1
"""Slot index value while the producer writes the slot."""

_HDR = struct.Struct("<IIII")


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
        self._mm = mmap.mmap(fd, size)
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
        buf = self._mm
        self._head = np.ndarray((1,), np.uint64, buf, offset=16)
        self._index = np.ndarray((self.n_slots,), np.uint64, buf, offset=HEADER_BYTES,
                                 strides=(self._stride,))
        self._meta = np.ndarray((self.n_slots, 3), np.uint32, buf, offset=HEADER_BYTES + 8,
                                strides=(self._stride, 4))
        self._payload = np.ndarray((self.n_slots, self.slot_bytes), np.uint8, buf,
                                   offset=HEADER_BYTES + SLOT_HEADER_BYTES,
                                   strides=(self._stride, 1))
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
        fd = os.memfd_create(name, 0)  # no MFD_CLOEXEC: the child inherits it via pass_fds
        try:
            os.ftruncate(fd, HEADER_BYTES + n_slots * (SLOT_HEADER_BYTES + slot_bytes))
            with mmap.mmap(fd, HEADER_BYTES) as mm:
                _HDR.pack_into(mm, 0, MAGIC, VERSION, n_slots, slot_bytes)
            ring = cls(fd, owner=True)
        except BaseException:
            os.close(fd)
            raise
        ring._index[:] = WRITING  # nothing valid yet
        return ring

    @classmethod
    def attach(cls, fd: int) -> ShmRing:
        """Map a ring created by another process (the descriptor is closed by :meth:`close`)."""
        ring = cls(fd, owner=False)
        ring._next = ring.head  # read what comes from now on
        return ring

    def close(self) -> None:
        """Unmap and close the descriptor (idempotent)."""
        if self._mm.closed:
            return
        del self._head, self._index, self._meta, self._payload
        self._mm.close()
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
        return int(self._head[0])

    # ------------------------------------------------------------------ producer

    def begin(self) -> tuple[int, npt.NDArray[np.uint8]]:
        """Start writing the next item in place: returns its index and its slot's payload.

        Fill the payload, then call :meth:`commit` with the number of bytes written.
        """
        n = int(self._head[0])
        self._index[n % self.n_slots] = WRITING
        return n, self._payload[n % self.n_slots]

    def commit(self, n: int, nbytes: int, tag: int = 0) -> None:
        """Publish item ``n`` (from :meth:`begin`) of ``nbytes`` payload bytes."""
        k = n % self.n_slots
        meta = self._meta[k]
        meta[0] = nbytes
        meta[1] = tag
        meta[2] = zlib.crc32(self._payload[k, :nbytes].data)
        self._index[k] = n
        self._head[0] = n + 1

    def write(self, payload: bytes | bytearray | memoryview, tag: int = 0) -> int:
        """Copy one item into the ring (overwriting the oldest); returns its index.

        Raises:
            RingError: the item is larger than a slot (nothing is written).
        """
        nbytes = len(payload)
        if nbytes > self.slot_bytes:
            raise RingError(f"item of {nbytes} bytes does not fit a slot of "
                            f"{self.slot_bytes} bytes")
        n, view = self.begin()
        view[:nbytes] = np.frombuffer(payload, np.uint8)
        self.commit(n, nbytes, tag)
        return n

    # ------------------------------------------------------------------ consumer

    def read(self, limit: int | None = None) -> Iterator[tuple[int, int, bytes]]:
        """Yield ``(index, tag, payload)`` of the items written since the last read, in order.

        Items overwritten before they could be copied are skipped and counted in
        ``stats.lost``. ``limit`` bounds the number of items yielded by this call.
        """
        head = int(self._head[0])
        if head - self._next > self.n_slots:
            self.stats.lost += head - self.n_slots - self._next
            self._next = head - self.n_slots
        count = 0
        while self._next < head and (limit is None or count < limit):
            n = self._next
            self._next = n + 1
            k = n % self.n_slots
            if int(self._index[k]) != n:
                self.stats.lost += 1
                continue
            nbytes, tag, crc = (int(x) for x in self._meta[k])
            if nbytes > self.slot_bytes:
                self.stats.lost += 1
                continue
            data = self._payload[k, :nbytes].tobytes()
            if int(self._index[k]) != n or zlib.crc32(data) != crc:
                self.stats.lost += 1  # overwritten while copying
                continue
            self.stats.read += 1
            count += 1
            yield n, tag, data

    @property
    def next_index(self) -> int:
        """Index of the next item the consumer will read."""
        return self._next

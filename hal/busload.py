"""CAN bus load from frame bit times: worst-case budgets and a meter of the load actually sent.

Frame lengths follow ISO 11898-1 for base-format (11-bit id) data frames, including the 3-bit
intermission, so that back-to-back frames tile the bus:

* Classic CAN, ``n`` data bytes: ``47 + 8n`` bits plus at most ``floor((34 + 8n - 1) / 4)``
  dynamic stuff bits over the 34 + 8n stuffed bits (SOF to CRC), the bound of Davis et al.,
  "Controller Area Network (CAN) schedulability analysis: refuted, revisited and revised",
  Real-Time Systems 35 (2007). 8 bytes: 135 bits, 135 µs at 1 Mbit/s.
* CAN FD, ``n`` in {0..8, 12, 16, 20, 24, 32, 48, 64}: dynamic stuffing over SOF .. end of data
  (22 + 8n bits, at most ``floor((22 + 8n - 1) / 4)`` stuff bits), then the stuff count
  (3-bit Gray code + parity), CRC-17 (n <= 16) or CRC-21, with fixed stuff bits (one before the
  stuff count and one after every 4 bits: 6 with CRC-17, 7 with CRC-21). With bit-rate switch
  the bits from ESI to the end of the CRC run at the data bit rate; SOF .. BRS, the CRC
  delimiter, ACK, EOF and intermission at the nominal (arbitration) rate. The bound charges
  the CRC delimiter and the 4 stuff bits that SOF .. BRS can hold to the nominal rate, so it
  is an upper bound. 8 bytes at 1/5 Mbit/s: 34 nominal + 113 data bits = 56.6 µs.

Times are in seconds [s], rates in frames per second [1/s], bit rates in [bit/s], loads as a
fraction of the bus time (0..1, can exceed 1 when over-subscribed).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

__all__ = [
    "CLASSIC_LENGTHS", "FD_LENGTHS", "BusLoadMeter", "bus_load", "classic_frame_bits",
    "classic_frame_bits_exact", "crc15", "fd_frame_bits", "frame_time_s", "max_tick_rate_hz",
]

CLASSIC_LENGTHS: tuple[int, ...] = tuple(range(9))
"""Valid classic CAN data lengths [bytes]."""
FD_LENGTHS: tuple[int, ...] = (*range(9), 12, 16, 20, 24, 32, 48, 64)
"""Valid CAN FD data lengths [bytes]."""


def _check_length(dlc: int, fd: bool) -> int:
    valid = FD_LENGTHS if fd else CLASSIC_LENGTHS
    if isinstance(dlc, bool) or not isinstance(dlc, int) or dlc not in valid:
        raise ValueError(f"dlc: {dlc!r} is not a valid {'CAN FD' if fd else 'classic CAN'} "
                         f"data length in bytes (valid: {', '.join(map(str, valid))})")
    return dlc


def _check_rate(name: str, value: float) -> float:
    if not (isinstance(value, int | float) and value > 0 and value < float("inf")):
        raise ValueError(f"{name}: expected a positive finite bit rate [bit/s], got {value!r}")
    return float(value)


def classic_frame_bits(dlc: int, worst_case: bool = True) -> int:
    """Length [bit] of a classic base-format data frame of ``dlc`` bytes, intermission included.

    With ``worst_case`` the maximum number of stuff bits is added (the budget figure), else
    none (the shortest possible frame).
    """
    n = _check_length(dlc, fd=False)
    stuffed = 34 + 8 * n  # SOF, id 11, RTR, IDE, r0, DLC 4, data, CRC 15
    fixed = 13  # CRC delimiter, ACK slot and delimiter, EOF 7, intermission 3
    return stuffed + fixed + ((stuffed - 1) // 4 if worst_case else 0)


def fd_frame_bits(dlc: int) -> tuple[int, int]:
    """Worst-case length of a CAN FD base-format data frame of ``dlc`` bytes.

    Returns:
        ``(nominal_bits, data_bits)``: bits sent at the nominal (arbitration) bit rate and bits
        sent at the data bit rate when the bit-rate switch is on (see the module docstring).
    """
    n = _check_length(dlc, fd=True)
    dynamic = 22 + 8 * n  # SOF, id 11, RRS, IDE, FDF, res, BRS, ESI, DLC 4, data
    stuff = (dynamic - 1) // 4
    arb_stuff = min(stuff, (17 - 1) // 4)  # SOF .. BRS hold at most 4 stuff bits
    crc_len, fixed_stuff = (17, 6) if n <= 16 else (21, 7)
    nominal = 17 + arb_stuff + 1 + 2 + 7 + 3  # SOF..BRS, stuff, CRC delimiter, ACK 2, EOF, IFS
    data = 1 + 4 + 8 * n + (stuff - arb_stuff) + 4 + crc_len + fixed_stuff
    return nominal, data


def frame_time_s(dlc: int, bitrate: float = 1_000_000, fd: bool = False,
                 data_bitrate: float | None = None) -> float:
    """Worst-case time [s] one frame of ``dlc`` bytes occupies the bus, intermission included.

    Args:
        dlc: Data length [bytes].
        bitrate: Nominal (arbitration) bit rate [bit/s].
        fd: CAN FD frame.
        data_bitrate: CAN FD data-phase bit rate [bit/s] with bit-rate switch; ``None`` means
            no switch (the whole frame at ``bitrate``). Ignored for classic frames.
    """
    nominal_rate = _check_rate("bitrate", bitrate)
    if not fd:
        return classic_frame_bits(dlc) / nominal_rate
    data_rate = nominal_rate if data_bitrate is None else _check_rate("data_bitrate", data_bitrate)
    nominal, data = fd_frame_bits(dlc)
    return nominal / nominal_rate + data / data_rate


def bus_load(frames_per_s: float, dlc: int, bitrate: float = 1_000_000, fd: bool = False,
             data_bitrate: float | None = None) -> float:
    """Worst-case fraction of bus time used by ``frames_per_s`` frames [1/s] of ``dlc`` bytes.

    Example: 6 frames of 8 bytes per 400 Hz tick on classic 1 Mbit/s CAN,
    ``bus_load(2400, 8)`` = 0.324.
    """
    if not (isinstance(frames_per_s, int | float) and 0 <= frames_per_s < float("inf")):
        raise ValueError(f"frames_per_s: expected a finite rate >= 0 [1/s], got {frames_per_s!r}")
    return frames_per_s * frame_time_s(dlc, bitrate, fd, data_bitrate)


def max_tick_rate_hz(frames_per_tick: int, dlc: int, bitrate: float = 1_000_000,
                     load_cap: float = 0.7, fd: bool = False,
                     data_bitrate: float | None = None) -> float:
    """Highest tick rate [Hz] at which ``frames_per_tick`` frames stay within ``load_cap``.

    Example: 6 frames of 8 bytes per tick on classic 1 Mbit/s CAN at a 70 % cap:
    ``max_tick_rate_hz(6, 8)`` = 864 Hz.
    """
    if isinstance(frames_per_tick, bool) or not isinstance(frames_per_tick, int) \
            or frames_per_tick < 1:
        raise ValueError(f"frames_per_tick: expected an integer >= 1, got {frames_per_tick!r}")
    if not (isinstance(load_cap, int | float) and 0 < load_cap <= 1):
        raise ValueError(f"load_cap: expected a fraction in (0, 1], got {load_cap!r}")
    return load_cap / (frames_per_tick * frame_time_s(dlc, bitrate, fd, data_bitrate))


def crc15(bits: Iterable[int] | bytes) -> int:
    """Compute CAN's CRC-15 (polynomial 0x4599, init 0) of bits, or of bytes taken MSB first."""
    seq: Iterable[int] = ([(b >> (7 - i)) & 1 for b in bits for i in range(8)]
                          if isinstance(bits, bytes | bytearray) else bits)
    crc = 0
    for bit in seq:
        flip = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if flip:
            crc ^= 0x4599
    return crc


def classic_frame_bits_exact(arbitration_id: int, data: bytes | bytearray) -> int:
    """Actual length [bit] of one classic base-format data frame, stuff bits counted.

    Builds the frame's bit stream (SOF, id, RTR, IDE, r0, DLC, data, CRC-15), applies the
    stuffing rule (a complement bit after 5 equal bits, the stuff bit starting the next run) and
    adds the 13 unstuffed bits (CRC delimiter, ACK, EOF, intermission). Slow (pure Python, tens
    of µs); for analysing logs and checking :func:`classic_frame_bits`, not for the control loop.
    """
    if not (isinstance(arbitration_id, int) and 0 <= arbitration_id <= 0x7FF):
        raise ValueError(f"arbitration_id: {arbitration_id!r} is not an 11-bit identifier")
    n = _check_length(len(data), fd=False)
    bits = [0]  # SOF (dominant)
    bits += [(arbitration_id >> (10 - i)) & 1 for i in range(11)]
    bits += [0, 0, 0]  # RTR (data frame), IDE (base format), r0
    bits += [(n >> (3 - i)) & 1 for i in range(4)]
    bits += [(b >> (7 - i)) & 1 for b in data for i in range(8)]
    crc = crc15(bits)
    bits += [(crc >> (14 - i)) & 1 for i in range(15)]
    stuff = 0
    run_bit, run_len = bits[0], 0
    for bit in bits:
        if bit == run_bit:
            run_len += 1
        else:
            run_bit, run_len = bit, 1
        if run_len == 5:
            stuff += 1
            run_bit, run_len = 1 - bit, 1  # the stuff bit starts a new run
    return len(bits) + stuff + 13


@dataclass
class _Window:
    events: deque[tuple[float, float, int]]
    busy_s: float = 0.0
    frames: int = 0
    total_frames: int = 0


class BusLoadMeter:
    """Measured load per bus over a sliding time window, from the frames the driver counts.

    Every frame sent or received is reported with :meth:`record` (or :meth:`record_message`);
    the meter charges it its worst-case bit time (:func:`frame_time_s`), so the reported load is
    an upper bound of the real one (actual stuffing is data dependent). The window is measured
    with the injected ``clock``; for the first ``window_s`` after construction the load is
    averaged over the full window and so under-reports (see :attr:`warm`).

    Args:
        bitrate: Nominal bit rate of every bus [bit/s].
        data_bitrate: CAN FD data bit rate [bit/s] for frames sent with bit-rate switch;
            ``None``: FD frames run at ``bitrate`` throughout.
        window_s: Averaging window [s].
        clock: Monotonic clock [s] (``time.monotonic`` by default; inject a fake for tests or
            the sim's lockstep clock).
    """

    def __init__(self, bitrate: float = 1_000_000, data_bitrate: float | None = None,
                 window_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._bitrate = _check_rate("bitrate", bitrate)
        self._data_bitrate = None if data_bitrate is None else _check_rate("data_bitrate",
                                                                           data_bitrate)
        if not (isinstance(window_s, int | float) and 0 < window_s < float("inf")):
            raise ValueError(f"window_s: expected a positive finite window [s], got {window_s!r}")
        self._window_s = float(window_s)
        self._clock = clock
        self._start = clock()
        self._buses: dict[str, _Window] = {}
        self._frame_s: dict[tuple[int, bool, bool], float] = {}

    @property
    def window_s(self) -> float:
        """Averaging window [s]."""
        return self._window_s

    @property
    def warm(self) -> bool:
        """True once a full window has elapsed since construction (or :meth:`reset`)."""
        return self._clock() - self._start >= self._window_s

    def _frame_time(self, dlc: int, is_fd: bool, brs: bool) -> float:
        key = (dlc, is_fd, brs)
        t = self._frame_s.get(key)
        if t is None:
            t = frame_time_s(dlc, self._bitrate, is_fd, self._data_bitrate if brs else None)
            self._frame_s[key] = t
        return t

    def record(self, bus: str, dlc: int, is_fd: bool = False, count: int = 1,
               bitrate_switch: bool = True) -> None:
        """Count ``count`` frames of ``dlc`` bytes seen on ``bus`` now.

        Args:
            bus: Bus name (e.g. ``"can0"``).
            dlc: Data length [bytes].
            is_fd: CAN FD frames.
            count: Number of such frames (>= 1).
            bitrate_switch: FD frames use the data bit rate (BRS); ignored for classic frames.
        """
        busy = self._frame_time(dlc, is_fd, is_fd and bitrate_switch) * count
        w = self._buses.get(bus)
        if w is None:
            w = self._buses[bus] = _Window(deque())
        now = self._clock()
        w.events.append((now, busy, count))
        w.busy_s += busy
        w.frames += count
        w.total_frames += count
        self._prune(w, now)

    def record_message(self, bus: str, msg: Any) -> None:
        """Count one python-can ``Message`` (uses its ``dlc``, ``is_fd``, ``bitrate_switch``)."""
        self.record(bus, msg.dlc, bool(msg.is_fd), 1, bool(getattr(msg, "bitrate_switch", True)))

    def _prune(self, w: _Window, now: float) -> None:
        horizon = now - self._window_s
        ev = w.events
        while ev and ev[0][0] <= horizon:
            _, busy, count = ev.popleft()
            w.busy_s -= busy
            w.frames -= count
        if not ev:
            w.busy_s = 0.0

    def load(self, bus: str) -> float:
        """Worst-case load fraction of ``bus`` over the last window (0 for an unseen bus)."""
        w = self._buses.get(bus)
        if w is None:
            return 0.0
        self._prune(w, self._clock())
        return w.busy_s / self._window_s

    def loads(self) -> dict[str, float]:
        """:meth:`load` of every bus seen so far."""
        return {bus: self.load(bus) for bus in self._buses}

    def frames_per_s(self, bus: str) -> float:
        """Frame rate [1/s] of ``bus`` over the last window."""
        w = self._buses.get(bus)
        if w is None:
            return 0.0
        self._prune(w, self._clock())
        return w.frames / self._window_s

    def total_frames(self, bus: str) -> int:
        """Frames counted on ``bus`` since construction (or :meth:`reset`)."""
        w = self._buses.get(bus)
        return 0 if w is None else w.total_frames

    def reset(self) -> None:
        """Forget every frame and restart the warm-up window."""
        self._buses.clear()
        self._start = self._clock()

"""Fault injection of the sim bank: frame faults on the CAN side, scheduled device faults.

Configured by one TOML table (typically ``[faults]`` of the sim config), parsed into a frozen
:class:`FaultConfig`; every unknown key or bad value raises :class:`FaultConfigError` naming
the dotted key::

    [faults]
    drop_outgoing = 0.01        # fraction of frames the bank sends that are lost
    drop_incoming = 0.01        # fraction of frames the bank receives that are lost
    delay_outgoing = 0.05       # fraction held back ...
    delay_incoming = 0.0
    delay_s = 0.005             # ... by this long [s]  (or delay_ticks = 2: release_due calls)
    corrupt_outgoing = 0.001    # fraction whose payload is damaged ...
    corrupt_incoming = 0.001
    corrupt_kind = "flip"       # ... "flip" bits, "truncate" the DLC, or "both" (50/50)
    corrupt_bits = 1            # bits flipped per corrupted frame
    [faults.bus_off]            # one bus silent (no frames in or out) for t0_s <= t < t1_s
    bus = "can2"
    t0_s = 1.0
    t1_s = 2.0                  # optional: forever
    [[faults.actuator]]         # latch an actuator fault once, at t_s
    joint = "LF_KFE"
    t_s = 3.0
    kind = "internal"           # internal | overcurrent | encoder | overtemperature
    [[faults.stuck_encoder]]    # joint encoder frozen for t0_s <= t < t1_s
    joint = "RH_HFE"
    t0_s = 4.0
    t1_s = 5.0                  # optional: forever
    [faults.imu_loss]           # no IMU samples for t0_s <= t < t1_s
    t0_s = 6.0

Directions: *outgoing* = frames the bank sends (STATE, HEARTBEAT, EMCY, IMU), *incoming* =
frames it receives (COMMAND, CONTROL).

:class:`FrameFaultInjector` (one per bus) sits between the bank's python-can bus and its
logic. For each frame it draws three uniforms from the injected generator (only if a fraction
of that direction is non-zero): the frame is dropped if ``u0 < drop``; else corrupted if
``u1 < corrupt``; then (the corrupted copy too) held if ``u2 < delay``. Held frames come back
from :meth:`FrameFaultInjector.release_due`, which the bank calls once per control tick. While
the bus is off every frame, in or out, is discarded (held frames that fall due then too). Every
action is counted in :attr:`FrameFaultInjector.counts`, so tests can compare what was injected
with what the driver detected.

:class:`ScheduledFaults` turns the time-based entries into calls on the
:class:`~hal.sim.actuators.ActuatorBank` and :class:`~hal.sim.imu.ImuModel` at each step.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import can
import numpy as np
import numpy.typing as npt

from hal.config_reader import ConfigReader
from hal.errors import HalError
from hal.sim.actuators import ActuatorBank, ActuatorFaultKind
from hal.sim.imu import ImuModel

BoolArray = npt.NDArray[np.bool_]

__all__ = [
    "ActuatorFaultSpec",
    "BusOffSpec",
    "CorruptKind",
    "DirectionCounts",
    "FaultConfig",
    "FaultConfigError",
    "FrameFaultInjector",
    "ImuLossSpec",
    "InjectionCounts",
    "ReleasedFrames",
    "ScheduledFaults",
    "StuckEncoderSpec",
    "total_counts",
]


class FaultConfigError(HalError, ValueError):
    """A fault-injection configuration is invalid; the message names the dotted key."""


class CorruptKind(Enum):
    """How a corrupted frame's payload is damaged."""

    FLIP = "flip"
    """Flip ``corrupt_bits`` distinct random bits of the data field."""
    TRUNCATE = "truncate"
    """Shorten the data field (and DLC) to a random shorter length (0 included)."""
    BOTH = "both"
    """Either of the two, with equal probability."""


@dataclass(frozen=True)
class BusOffSpec:
    """Bus ``bus`` is off (no frames in or out) for ``t0_s <= t < t1_s`` [s]."""

    bus: str
    t0_s: float
    t1_s: float = math.inf

    def active(self, t_s: float) -> bool:
        """Whether the bus is off at ``t_s`` [s]."""
        return self.t0_s <= t_s < self.t1_s


@dataclass(frozen=True)
class ActuatorFaultSpec:
    """Latch a fault of ``kind`` on actuator ``joint`` once, at ``t_s`` [s]."""

    joint: str
    t_s: float
    kind: ActuatorFaultKind


@dataclass(frozen=True)
class StuckEncoderSpec:
    """The joint encoder of ``joint`` is stuck for ``t0_s <= t < t1_s`` [s]."""

    joint: str
    t0_s: float
    t1_s: float = math.inf

    def active(self, t_s: float) -> bool:
        """Whether the encoder is stuck at ``t_s`` [s]."""
        return self.t0_s <= t_s < self.t1_s


@dataclass(frozen=True)
class ImuLossSpec:
    """The IMU produces nothing for ``t0_s <= t < t1_s`` [s]."""

    t0_s: float
    t1_s: float = math.inf

    def active(self, t_s: float) -> bool:
        """Whether the IMU is lost at ``t_s`` [s]."""
        return self.t0_s <= t_s < self.t1_s


@dataclass(frozen=True)
class FaultConfig:
    """Fault injection of the sim bank (see the module docstring for the TOML form).

    Attributes:
        drop_outgoing: Fraction of sent frames lost, in [0, 1].
        drop_incoming: Fraction of received frames lost, in [0, 1].
        delay_outgoing: Fraction of sent frames delayed, in [0, 1].
        delay_incoming: Fraction of received frames delayed, in [0, 1].
        delay_s: Delay of a delayed frame [s] (exclusive with ``delay_ticks``).
        delay_ticks: Delay of a delayed frame in :meth:`FrameFaultInjector.release_due` calls.
        corrupt_outgoing: Fraction of sent frames corrupted, in [0, 1].
        corrupt_incoming: Fraction of received frames corrupted, in [0, 1].
        corrupt_kind: How payloads are damaged.
        corrupt_bits: Bits flipped per corrupted frame (FLIP).
        bus_off: One bus off for a time window, or None.
        actuator: Actuator faults, one-shot at their time.
        stuck_encoder: Stuck-encoder windows.
        imu_loss: IMU-loss window, or None.
    """

    drop_outgoing: float = 0.0
    drop_incoming: float = 0.0
    delay_outgoing: float = 0.0
    delay_incoming: float = 0.0
    delay_s: float | None = None
    delay_ticks: int | None = None
    corrupt_outgoing: float = 0.0
    corrupt_incoming: float = 0.0
    corrupt_kind: CorruptKind = CorruptKind.FLIP
    corrupt_bits: int = 1
    bus_off: BusOffSpec | None = None
    actuator: tuple[ActuatorFaultSpec, ...] = ()
    stuck_encoder: tuple[StuckEncoderSpec, ...] = ()
    imu_loss: ImuLossSpec | None = None

    @property
    def frame_faults(self) -> bool:
        """Whether any frame-level fault (drop, delay, corrupt, bus-off) is configured."""
        return bool(self.bus_off is not None or any(
            getattr(self, f"{k}_{d}") > 0.0 for k in ("drop", "delay", "corrupt")
            for d in ("outgoing", "incoming")))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "faults", *,
                     joint_names: Sequence[str] | None = None,
                     bus_names: Sequence[str] | None = None) -> FaultConfig:
        """Parse and validate a dict / TOML table.

        Args:
            data: The table (``tomllib`` output or an equivalent dict).
            where: Dotted name of the table, used in error messages.
            joint_names: If given, every ``joint`` must be one of them.
            bus_names: If given, ``bus_off.bus`` must be one of them.

        Raises:
            FaultConfigError: naming the dotted key (unknown key, wrong type, out of range,
                unknown joint or bus, inconsistent delay settings).
        """
        p = ConfigReader(FaultConfigError)
        p.check_keys(data, where, _TOP_KEYS)
        kw: dict[str, Any] = {}
        for k in _FRACTIONS:
            if k in data:
                kw[k] = p.number(data, k, where, lo=0.0, hi=1.0)  # a fraction
        if "delay_s" in data:
            kw["delay_s"] = p.number(data, "delay_s", where, "s", positive=True)
        if "delay_ticks" in data:
            kw["delay_ticks"] = p.integer(data, "delay_ticks", where, lo=1)
        if "delay_s" in kw and "delay_ticks" in kw:
            raise p.fail(f"{where}.delay_ticks", "give delay_s or delay_ticks, not both")
        if (kw.get("delay_outgoing", 0.0) > 0.0 or kw.get("delay_incoming", 0.0) > 0.0) \
                and "delay_s" not in kw and "delay_ticks" not in kw:
            raise p.fail(f"{where}.delay_s", "a delay fraction is set but neither delay_s [s] "
                         "nor delay_ticks is")
        if "corrupt_kind" in data:
            kw["corrupt_kind"] = CorruptKind(p.choice(data, "corrupt_kind", where,
                                                      [c.value for c in CorruptKind]))
        if "corrupt_bits" in data:
            kw["corrupt_bits"] = p.integer(data, "corrupt_bits", where, lo=1, hi=64)
        if "bus_off" in data:
            w = f"{where}.bus_off"
            t = p.check_keys(data["bus_off"], w, {"bus", "t0_s", "t1_s"}, {"bus", "t0_s"})
            bus = p.string(t, "bus", w)
            if bus_names is not None and bus not in bus_names:
                raise p.fail(f"{w}.bus", f"unknown bus {bus!r} (buses: {', '.join(bus_names)})")
            t0, t1 = _window(p, t, w)
            kw["bus_off"] = BusOffSpec(bus, t0, t1)
        if "actuator" in data:
            out_a = []
            for pos, t in enumerate(p.array(data["actuator"], f"{where}.actuator")):
                w = f"{where}.actuator[{pos}]"
                t = p.check_keys(t, w, {"joint", "t_s", "kind"}, {"joint", "t_s", "kind"})
                joint = _joint(p, t, w, joint_names)
                ts = p.number(t, "t_s", w, "s", lo=0.0)
                kind = ActuatorFaultKind(p.choice(t, "kind", w,
                                                  [c.value for c in ActuatorFaultKind]))
                out_a.append(ActuatorFaultSpec(joint, ts, kind))
            kw["actuator"] = tuple(out_a)
        if "stuck_encoder" in data:
            out_s = []
            for pos, t in enumerate(p.array(data["stuck_encoder"], f"{where}.stuck_encoder")):
                w = f"{where}.stuck_encoder[{pos}]"
                t = p.check_keys(t, w, {"joint", "t0_s", "t1_s"}, {"joint", "t0_s"})
                joint = _joint(p, t, w, joint_names)
                t0, t1 = _window(p, t, w)
                out_s.append(StuckEncoderSpec(joint, t0, t1))
            kw["stuck_encoder"] = tuple(out_s)
        if "imu_loss" in data:
            w = f"{where}.imu_loss"
            t = p.check_keys(data["imu_loss"], w, {"t0_s", "t1_s"}, {"t0_s"})
            t0, t1 = _window(p, t, w)
            kw["imu_loss"] = ImuLossSpec(t0, t1)
        return cls(**kw)


_FRACTIONS = ("drop_outgoing", "drop_incoming", "delay_outgoing", "delay_incoming",
              "corrupt_outgoing", "corrupt_incoming")
_TOP_KEYS = {*_FRACTIONS, "delay_s", "delay_ticks", "corrupt_kind", "corrupt_bits", "bus_off",
             "actuator", "stuck_encoder", "imu_loss"}


def _joint(p: ConfigReader, t: Mapping[str, Any], where: str,
           joint_names: Sequence[str] | None) -> str:
    """The table's ``joint``, checked against ``joint_names`` when given."""
    joint = p.string(t, "joint", where)
    if joint_names is not None and joint not in joint_names:
        raise p.fail(f"{where}.joint",
                     f"unknown joint {joint!r} (joints: {', '.join(joint_names)})")
    return joint


def _window(p: ConfigReader, t: Mapping[str, Any], where: str) -> tuple[float, float]:
    """The time window ``t0_s <= t < t1_s`` [s] of a table (``t1_s`` absent: forever)."""
    t0 = p.number(t, "t0_s", where, "s", lo=0.0)
    t1 = p.number(t, "t1_s", where, "s", lo=0.0, allow_inf=True) if "t1_s" in t else math.inf
    if t1 <= t0:
        raise p.fail(f"{where}.t1_s", f"must be > t0_s ({t0} s), got {t1} s")
    return t0, t1


# --------------------------------------------------------------------------------------------
# Frame faults


@dataclass
class DirectionCounts:
    """What the injector did to the frames of one direction.

    Attributes:
        seen: Frames given to the filter.
        passed: Frames returned at once (corrupted ones included).
        dropped: Frames dropped by the drop fraction.
        corrupted_flip: Frames whose bits were flipped.
        corrupted_truncate: Frames whose data field was shortened.
        delayed: Frames held back.
        released: Held frames returned by :meth:`FrameFaultInjector.release_due`.
        bus_off: Frames discarded because the bus was off (held ones falling due included).
    """

    seen: int = 0
    passed: int = 0
    dropped: int = 0
    corrupted_flip: int = 0
    corrupted_truncate: int = 0
    delayed: int = 0
    released: int = 0
    bus_off: int = 0

    @property
    def corrupted(self) -> int:
        """Frames corrupted either way."""
        return self.corrupted_flip + self.corrupted_truncate


@dataclass
class InjectionCounts:
    """Counts per direction (outgoing = sent by the bank, incoming = received by it)."""

    outgoing: DirectionCounts = field(default_factory=DirectionCounts)
    incoming: DirectionCounts = field(default_factory=DirectionCounts)


@dataclass
class ReleasedFrames:
    """Held frames that fell due: to send (outgoing) and to process (incoming)."""

    outgoing: list[can.Message]
    incoming: list[can.Message]


_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


class FrameFaultInjector:
    """Frame-level faults of one bus (drop, delay, corrupt, bus-off), counted.

    Args:
        config: The fault configuration (its frame-level part is used).
        bus_name: Name of the bus this injector sits on (matched against ``bus_off.bus``).
        rng: Seeded random generator (one per injector: spawn one per bus).
    """

    def __init__(self, config: FaultConfig, bus_name: str, rng: np.random.Generator) -> None:
        self.config = config
        self.bus_name = bus_name
        self._rng = rng
        self.counts = InjectionCounts()
        self._ticks = 0
        self._held_out: deque[tuple[float, can.Message]] = deque()
        self._held_in: deque[tuple[float, can.Message]] = deque()
        c = config
        self._bus_off = c.bus_off if c.bus_off is not None and c.bus_off.bus == bus_name \
            else None
        self._p_out = (c.drop_outgoing, c.corrupt_outgoing, c.delay_outgoing)
        self._p_in = (c.drop_incoming, c.corrupt_incoming, c.delay_incoming)
        self._draw_out = any(p > 0.0 for p in self._p_out)
        self._draw_in = any(p > 0.0 for p in self._p_in)

    def bus_off(self, t_s: float) -> bool:
        """Whether this bus is off at ``t_s`` [s]."""
        return self._bus_off is not None and self._bus_off.active(t_s)

    @property
    def held(self) -> int:
        """Frames currently held back (both directions)."""
        return len(self._held_out) + len(self._held_in)

    def filter_outgoing(self, msg: can.Message, t_s: float) -> list[can.Message]:
        """Filter a frame the bank is about to send at ``t_s`` [s]; send what is returned."""
        return self._filter(msg, t_s, self._p_out, self._draw_out, self.counts.outgoing,
                            self._held_out)

    def filter_incoming(self, msg: can.Message, t_s: float) -> list[can.Message]:
        """Filter a frame the bank received at ``t_s`` [s]; process what is returned."""
        return self._filter(msg, t_s, self._p_in, self._draw_in, self.counts.incoming,
                            self._held_in)

    def release_due(self, t_s: float) -> ReleasedFrames:
        """Return the held frames due at ``t_s`` [s]; call once per control tick.

        With ``delay_ticks = N`` a frame held between two calls comes back from the N-th
        call after it was held; with ``delay_s`` once ``t_s >= t_held + delay_s``.
        """
        self._ticks += 1
        off = self.bus_off(t_s)
        return ReleasedFrames(self._release(self._held_out, t_s, off, self.counts.outgoing),
                              self._release(self._held_in, t_s, off, self.counts.incoming))

    def _release(self, held: deque[tuple[float, can.Message]], t_s: float, off: bool,
                 counts: DirectionCounts) -> list[can.Message]:
        out: list[can.Message] = []
        now = float(self._ticks) if self.config.delay_ticks is not None else t_s
        while held and held[0][0] <= now:
            _, msg = held.popleft()
            if off:
                counts.bus_off += 1
            else:
                counts.released += 1
                out.append(msg)
        return out

    def _filter(self, msg: can.Message, t_s: float, p: tuple[float, float, float], draw: bool,
                counts: DirectionCounts,
                held: deque[tuple[float, can.Message]]) -> list[can.Message]:
        counts.seen += 1
        if self.bus_off(t_s):
            counts.bus_off += 1
            return []
        if not draw:
            counts.passed += 1
            return [msg]
        u = self._rng.random(3)
        if u[0] < p[0]:
            counts.dropped += 1
            return []
        if u[1] < p[1] and len(msg.data) > 0:
            msg = self._corrupt(msg, counts)
        if u[2] < p[2]:
            counts.delayed += 1
            c = self.config
            due = (self._ticks + c.delay_ticks if c.delay_ticks is not None
                   else t_s + (c.delay_s or 0.0))
            held.append((float(due), msg))
            return []
        counts.passed += 1
        return [msg]

    def _corrupt(self, msg: can.Message, counts: DirectionCounts) -> can.Message:
        c = self.config
        rng = self._rng
        kind = c.corrupt_kind
        if kind is CorruptKind.BOTH:
            kind = CorruptKind.FLIP if rng.random() < 0.5 else CorruptKind.TRUNCATE
        out = copy.copy(msg)
        data = bytearray(msg.data)
        if kind is CorruptKind.FLIP:
            nbits = 8 * len(data)
            for b in rng.choice(nbits, size=min(c.corrupt_bits, nbits), replace=False):
                data[int(b) // 8] ^= 1 << (int(b) % 8)
            counts.corrupted_flip += 1
        else:
            lengths = [n for n in (_FD_LENGTHS if msg.is_fd else range(9)) if n < len(data)]
            data = data[:lengths[int(rng.integers(len(lengths)))]]
            counts.corrupted_truncate += 1
        out.data = data
        out.dlc = len(data)
        return out


def total_counts(injectors: Sequence[FrameFaultInjector]) -> InjectionCounts:
    """Sum of the counts of several injectors (one per bus)."""
    tot = InjectionCounts()
    for inj in injectors:
        for d in ("outgoing", "incoming"):
            a, b = getattr(tot, d), getattr(inj.counts, d)
            for f in DirectionCounts.__dataclass_fields__:
                setattr(a, f, getattr(a, f) + getattr(b, f))
    return tot


# --------------------------------------------------------------------------------------------
# Scheduled device faults


class ScheduledFaults:
    """The time-based device faults of a :class:`FaultConfig`, by actuator index.

    Args:
        config: The fault configuration.
        joint_names: Joint order of the actuator bank (the description's).

    Raises:
        FaultConfigError: a joint of the config is not in ``joint_names``.
    """

    def __init__(self, config: FaultConfig, joint_names: Sequence[str]) -> None:
        self.config = config
        names = list(joint_names)
        self.n = len(names)

        def index(joint: str, key: str) -> int:
            if joint not in names:
                raise FaultConfigError(f"faults.{key}: unknown joint {joint!r}")
            return names.index(joint)

        self._actuator = sorted(((s.t_s, index(s.joint, "actuator"), s.kind)
                                 for s in config.actuator), key=lambda e: e[0])
        self._next_actuator = 0
        self._stuck = [(index(s.joint, "stuck_encoder"), s) for s in config.stuck_encoder]
        self._stuck_mask = np.zeros(self.n, dtype=bool)

    def due_actuator_faults(self, t_s: float) -> list[tuple[int, ActuatorFaultKind]]:
        """Actuator faults whose time has come since the last call (each is returned once)."""
        out = []
        while (self._next_actuator < len(self._actuator)
               and self._actuator[self._next_actuator][0] <= t_s):
            _, i, kind = self._actuator[self._next_actuator]
            out.append((i, kind))
            self._next_actuator += 1
        return out

    def stuck_encoders(self, t_s: float) -> BoolArray:
        """Actuators whose encoder is stuck at ``t_s`` [s] (an internal buffer)."""
        m = self._stuck_mask
        m[:] = False
        for i, s in self._stuck:
            if s.active(t_s):
                m[i] = True
        return m

    def imu_lost(self, t_s: float) -> bool:
        """Whether the IMU is lost at ``t_s`` [s]."""
        return self.config.imu_loss is not None and self.config.imu_loss.active(t_s)

    def apply(self, t_s: float, bank: ActuatorBank, imu: ImuModel | None = None) -> list[str]:
        """Push the faults active at ``t_s`` [s] into the bank and the IMU; call every step.

        Returns:
            One line per change made (for the bank's log), empty when nothing changed.
        """
        log = []
        for i, kind in self.due_actuator_faults(t_s):
            bank.inject_fault(i, kind, t_s)
            log.append(f"t={t_s:.4f} s: {kind.value} fault on {bank.joint_names[i]}")
        stuck = self.stuck_encoders(t_s)
        for j in np.flatnonzero(stuck != bank.encoder_stuck):
            on = bool(stuck[j])
            bank.stick_encoder(int(j), on)
            log.append(f"t={t_s:.4f} s: encoder of {bank.joint_names[j]} "
                       f"{'stuck' if on else 'released'}")
        if imu is not None:
            lost = self.imu_lost(t_s)
            if lost != imu.lost:
                imu.set_lost(lost)
                log.append(f"t={t_s:.4f} s: IMU {'lost' if lost else 'back'}")
        return log

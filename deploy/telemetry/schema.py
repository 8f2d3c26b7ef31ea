"""Telemetry snapshot and its versioned wire schema (msgpack with raw little-endian arrays).

One :class:`TelemetrySnapshot` per control tick. The publisher splits it into *topics* (groups
of fields with their own rate), each published under ``prong/<robot>/telemetry/<topic>``.
Every message is a msgpack map::

    {"v": SCHEMA_VERSION, "topic": str, "seq": int, "tick": int, "t": float, "f": {field: value}}

``seq`` counts the messages of that topic from 0 (per publisher), so a receiver counts what it
missed from the gaps. Numpy arrays travel as msgpack extension type 1 whose payload is the
msgpack array ``[dtype, shape, data]``: ``dtype`` a numpy type string with explicit byte order
(``"<f8"``, ``"<i4"``), ``shape`` a list of ints, ``data`` the C-ordered little-endian bytes.
docs/telemetry.md documents every topic and field.

Units and frames: time [s] (controller clock), q and v in pinocchio's free-flyer convention
(base position in world [m], base quaternion x, y, z, w base-to-world, joints [rad]; v: base
linear and angular velocity in the base frame [m/s], [rad/s], joints [rad/s]), torques [N·m],
temperatures [°C], contact forces in the world frame [N], SUF [N], bus load as a fraction of
the bus bit rate.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int32]

SCHEMA_VERSION = 1
"""Wire schema version. A receiver refuses messages with another version."""

KEY_PREFIX = "prong"
ARRAY_EXT_CODE = 1
SEVERITIES = ("info", "warning", "error", "critical")


class SchemaError(ValueError):
    """A snapshot or a wire message does not follow the schema (the message names the field)."""


@dataclass(frozen=True)
class SafetyEvent:
    """One safety event: ``severity`` in :data:`SEVERITIES`, free text, and its source."""

    severity: str
    text: str
    source: str = ""


@dataclass
class Rfp:
    """Rejectable force polytope as a triangle mesh in force space [N] (world axes).

    Attributes:
        vertices_N: (n, 3) vertices [N].
        faces: (m, 3) vertex indices of triangles.
        revision: Increases when the polytope is recomputed (the ``rfp`` topic publishes on
            change of revision).
    """

    vertices_N: FloatArray
    faces: IntArray
    revision: int


@dataclass
class TelemetrySnapshot:
    """Everything the viewer shows about one control tick (SI units, pinocchio joint order).

    Attributes:
        time_s: Controller time of the tick [s].
        tick: Tick counter.
        phase: Name of the current phase (``"STAND"``, ``"ON_PRONGS"``...).
        q: Pinocchio configuration (nq; free flyer first, quaternion x, y, z, w).
        v: Pinocchio velocity (nv).
        tau_cmd_Nm: Commanded joint torques [N·m].
        tau_meas_Nm: Measured joint torques [N·m].
        temperature_C: Actuator temperatures [°C].
        contact_forces_N: Contact force per foot and prong, world frame [N].
        contact_state: In contact (True) or not, per foot and prong.
        task_errors: Error vector per WBC task (units of the task).
        stage_times_s: Duration of each stage of the tick [s].
        deadline_misses: Cumulative count of missed tick deadlines.
        can_counters: Cumulative CAN counters (frames sent/received, errors...).
        bus_load: Load per CAN bus as a fraction of its bit rate.
        suf_N: Smallest unrejectable force [N]; NaN when none computed yet.
        suf_age_s: Age of ``suf_N`` [s].
        suf_direction: Unit direction of the worst disturbance (world frame).
        suf_thresholds_N: Named SUF thresholds [N] (e.g. ``warn``, ``lower``).
        rfp: The rejectable force polytope when the SUF worker publishes it.
        events: Safety events raised during this tick.
    """

    time_s: float
    tick: int
    phase: str
    q: FloatArray
    v: FloatArray
    tau_cmd_Nm: FloatArray
    tau_meas_Nm: FloatArray
    temperature_C: FloatArray
    contact_forces_N: dict[str, FloatArray] = field(default_factory=dict)
    contact_state: dict[str, bool] = field(default_factory=dict)
    task_errors: dict[str, FloatArray] = field(default_factory=dict)
    stage_times_s: dict[str, float] = field(default_factory=dict)
    deadline_misses: int = 0
    can_counters: dict[str, int] = field(default_factory=dict)
    bus_load: dict[str, float] = field(default_factory=dict)
    suf_N: float = math.nan
    suf_age_s: float = math.inf
    suf_direction: FloatArray = field(default_factory=lambda: np.zeros(3))
    suf_thresholds_N: dict[str, float] = field(default_factory=dict)
    rfp: Rfp | None = None
    events: list[SafetyEvent] = field(default_factory=list)

    def copy(self) -> TelemetrySnapshot:
        """Return a copy that shares no mutable array or container with this snapshot."""
        rfp = self.rfp
        return TelemetrySnapshot(
            time_s=self.time_s, tick=self.tick, phase=self.phase,
            q=self.q.copy(), v=self.v.copy(), tau_cmd_Nm=self.tau_cmd_Nm.copy(),
            tau_meas_Nm=self.tau_meas_Nm.copy(), temperature_C=self.temperature_C.copy(),
            contact_forces_N={k: a.copy() for k, a in self.contact_forces_N.items()},
            contact_state=dict(self.contact_state),
            task_errors={k: a.copy() for k, a in self.task_errors.items()},
            stage_times_s=dict(self.stage_times_s), deadline_misses=self.deadline_misses,
            can_counters=dict(self.can_counters), bus_load=dict(self.bus_load),
            suf_N=self.suf_N, suf_age_s=self.suf_age_s, suf_direction=self.suf_direction.copy(),
            suf_thresholds_N=dict(self.suf_thresholds_N),
            # The RFP is replaced, never mutated, by the SUF worker: share it.
            rfp=rfp, events=list(self.events),
        )

    def check(self, nq: int, nv: int, n_joints: int) -> None:
        """Raise :class:`SchemaError` naming the first field with a wrong type or shape."""
        if not isinstance(self.tick, int | np.integer) or self.tick < 0:
            raise SchemaError(f"tick: expected a non-negative int, got {self.tick!r}")
        if not math.isfinite(self.time_s):
            raise SchemaError(f"time_s: must be finite [s], got {self.time_s!r}")
        if not isinstance(self.phase, str):
            raise SchemaError(f"phase: expected a str, got {type(self.phase).__name__}")
        for name, n in (("q", nq), ("v", nv), ("tau_cmd_Nm", n_joints),
                        ("tau_meas_Nm", n_joints), ("temperature_C", n_joints),
                        ("suf_direction", 3)):
            _check_vector(name, getattr(self, name), n)
        for name, vec in self.contact_forces_N.items():
            _check_vector(f"contact_forces_N[{name!r}]", vec, 3)
        for name, err in self.task_errors.items():
            if not isinstance(err, np.ndarray) or err.ndim != 1:
                raise SchemaError(f"task_errors[{name!r}]: expected a 1-D numpy array")
        for ev in self.events:
            if not isinstance(ev, SafetyEvent) or ev.severity not in SEVERITIES:
                raise SchemaError(f"events: expected SafetyEvent with severity in {SEVERITIES}, "
                                  f"got {ev!r}")
        if self.rfp is not None:
            vtx, faces = self.rfp.vertices_N, self.rfp.faces
            if vtx.ndim != 2 or vtx.shape[1] != 3:
                raise SchemaError(f"rfp.vertices_N: expected shape (n, 3), got {vtx.shape}")
            if faces.ndim != 2 or faces.shape[1] != 3:
                raise SchemaError(f"rfp.faces: expected shape (m, 3), got {faces.shape}")
            if faces.size and (faces.min() < 0 or faces.max() >= len(vtx)):
                raise SchemaError("rfp.faces: vertex index out of range")


def _check_vector(name: str, value: Any, n: int) -> None:
    if not isinstance(value, np.ndarray):
        raise SchemaError(f"{name}: expected a numpy array, got {type(value).__name__}")
    if value.shape != (n,):
        raise SchemaError(f"{name}: expected shape ({n},), got {value.shape}")


# --------------------------------------------------------------------------------------------
# Topics


@dataclass(frozen=True)
class TopicPolicy:
    """When a topic is published.

    Attributes:
        rate_hz: Maximum rate [Hz] (by controller time); ``None`` publishes every snapshot.
        on_change: Publish as soon as the topic's change key differs from the last published
            one (SUF recomputed, new RFP revision), even between rate slots; with ``rate_hz``
            None and ``on_change`` True, publish only on change.
        when_nonempty: Publish only when the topic has content (events).
    """

    rate_hz: float | None = None
    on_change: bool = False
    when_nonempty: bool = False


TOPICS: dict[str, TopicPolicy] = {
    "state": TopicPolicy(),
    "timing": TopicPolicy(),
    "tasks": TopicPolicy(rate_hz=100.0),
    "thermal": TopicPolicy(rate_hz=10.0),
    "can": TopicPolicy(rate_hz=10.0),
    "suf": TopicPolicy(rate_hz=10.0, on_change=True),
    "rfp": TopicPolicy(rate_hz=None, on_change=True),
    "events": TopicPolicy(when_nonempty=True),
}
"""Default policy per snapshot topic. ``meta`` (publisher counters) is published apart."""

META_TOPIC = "meta"


def topic_key(robot: str, topic: str) -> str:
    """Zenoh key expression of a telemetry topic: ``prong/<robot>/telemetry/<topic>``."""
    if not robot or "/" in robot or "*" in robot:
        raise SchemaError(f"robot: expected a plain name without '/' or '*', got {robot!r}")
    return f"{KEY_PREFIX}/{robot}/telemetry/{topic}"


def topic_fields(topic: str, s: TelemetrySnapshot) -> dict[str, Any]:
    """Return the fields a snapshot contributes to one topic (arrays kept as numpy arrays)."""
    if topic == "state":
        return {"phase": s.phase, "q": s.q, "v": s.v, "tau_cmd_Nm": s.tau_cmd_Nm,
                "tau_meas_Nm": s.tau_meas_Nm, "contact_forces_N": s.contact_forces_N,
                "contact_state": s.contact_state}
    if topic == "timing":
        return {"stage_times_s": s.stage_times_s, "deadline_misses": int(s.deadline_misses)}
    if topic == "tasks":
        return {"task_errors": s.task_errors}
    if topic == "thermal":
        return {"temperature_C": s.temperature_C}
    if topic == "can":
        return {"can_counters": {k: int(v) for k, v in s.can_counters.items()},
                "bus_load": {k: float(v) for k, v in s.bus_load.items()}}
    if topic == "suf":
        return {"suf_N": float(s.suf_N), "suf_age_s": float(s.suf_age_s),
                "suf_direction": s.suf_direction, "suf_thresholds_N": s.suf_thresholds_N}
    if topic == "rfp":
        if s.rfp is None:
            return {}
        return {"vertices_N": s.rfp.vertices_N, "faces": s.rfp.faces.astype("<i4", copy=False),
                "revision": int(s.rfp.revision)}
    if topic == "events":
        return {"events": [[e.severity, e.text, e.source] for e in s.events]}
    raise SchemaError(f"topic: unknown topic {topic!r} (known: {', '.join(TOPICS)})")


def change_key(topic: str, s: TelemetrySnapshot) -> object:
    """Value whose change triggers an ``on_change`` publication of ``topic``."""
    if topic == "suf":
        # The SUF worker resets the age when it publishes a new value.
        return (s.suf_N, tuple(s.suf_direction.tolist()))
    if topic == "rfp":
        return None if s.rfp is None else s.rfp.revision
    return None


# --------------------------------------------------------------------------------------------
# Encoding


_PACKERS = threading.local()


def _packers() -> tuple[msgpack.Packer, msgpack.Packer]:
    """Return the calling thread's (message, array) packers.

    ``msgpack.packb`` builds a Packer per call, the largest part of encoding a message of
    small arrays; a Packer is not thread-safe, hence one pair per thread.
    """
    p = getattr(_PACKERS, "p", None)
    if p is None:
        p = (msgpack.Packer(default=_default, use_bin_type=True),
             msgpack.Packer(use_bin_type=True))
        _PACKERS.p = p
    return p


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        if arr.dtype.byteorder == ">" or (arr.dtype.byteorder == "=" and not _LITTLE):
            arr = arr.astype(arr.dtype.newbyteorder("<"))
        dtype = arr.dtype.str
        if dtype[0] not in "<|":
            dtype = "<" + dtype[1:]
        payload = _packers()[1].pack([dtype, list(arr.shape), arr.tobytes()])
        return msgpack.ExtType(ARRAY_EXT_CODE, payload)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    raise TypeError(f"cannot encode {type(obj).__name__} in telemetry")


_LITTLE = np.little_endian


def _ext_hook(code: int, data: bytes) -> Any:
    if code != ARRAY_EXT_CODE:
        raise SchemaError(f"unknown msgpack extension type {code}")
    try:
        dtype, shape, raw = msgpack.unpackb(data, raw=False)
        arr = np.frombuffer(raw, dtype=np.dtype(dtype)).reshape(shape)
    except (ValueError, TypeError) as exc:
        raise SchemaError(f"malformed array: {exc}") from exc
    return arr


@dataclass(frozen=True)
class Message:
    """A decoded telemetry message: header and the topic's fields."""

    topic: str
    seq: int
    tick: int
    time_s: float
    fields: Mapping[str, Any]


def encode_message(topic: str, seq: int, tick: int, time_s: float,
                   fields: Mapping[str, Any]) -> bytes:
    """Serialise one topic message (see the module docstring for the layout)."""
    packer = _packers()[0]
    try:
        out: bytes = packer.pack({"v": SCHEMA_VERSION, "topic": topic, "seq": int(seq),
                                  "tick": int(tick), "t": float(time_s), "f": fields})
    except BaseException:
        packer.reset()  # a failed pack leaves partial bytes in the buffer
        raise
    return out


def decode_message(data: bytes | bytearray | memoryview) -> Message:
    """Parse a message; raises :class:`SchemaError` on a wrong version or a malformed payload."""
    try:
        obj = msgpack.unpackb(data, raw=False, ext_hook=_ext_hook, strict_map_key=False)
    except SchemaError:
        raise
    except (ValueError, TypeError, msgpack.ExtraData, msgpack.FormatError,
            msgpack.StackError) as exc:
        raise SchemaError(f"not a telemetry message: {exc}") from exc
    if not isinstance(obj, dict):
        raise SchemaError(f"not a telemetry message: top level is {type(obj).__name__}")
    version = obj.get("v")
    if version != SCHEMA_VERSION:
        raise SchemaError(f"v: schema version {version!r}, this reader understands "
                          f"{SCHEMA_VERSION}")
    try:
        return Message(topic=str(obj["topic"]), seq=int(obj["seq"]), tick=int(obj["tick"]),
                       time_s=float(obj["t"]), fields=obj["f"])
    except KeyError as exc:
        raise SchemaError(f"{exc.args[0]}: missing header field") from None

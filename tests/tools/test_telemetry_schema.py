"""Wire schema: every topic round-trips, versions and malformed payloads are refused."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from deploy.telemetry.schema import (
    SCHEMA_VERSION,
    TOPICS,
    SchemaError,
    decode_message,
    encode_message,
    topic_fields,
    topic_key,
)
from tools.synthetic_telemetry import SyntheticTelemetry


def _equal(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.mark.parametrize("topic", list(TOPICS))
def test_every_topic_round_trips(anymal, topic):
    gen = SyntheticTelemetry(anymal)
    snap = gen.snapshot(400)  # a phase change: events present
    fields = topic_fields(topic, snap)
    msg = decode_message(encode_message(topic, 7, snap.tick, snap.time_s, fields))
    assert (msg.topic, msg.seq, msg.tick, msg.time_s) == (topic, 7, 400, 1.0)
    assert _equal(fields, dict(msg.fields))
    if topic == "events":
        assert msg.fields["events"] == [["info", "phase -> LOWER_TO_PRONGS", "wbc.phases"]]


def test_arrays_are_little_endian_raw_bytes():
    arr = np.arange(3, dtype=">f8")
    raw = encode_message("state", 0, 0, 0.0, {"x": arr})
    top = msgpack.unpackb(raw, raw=False)
    ext = top["f"]["x"]
    dtype, shape, data = msgpack.unpackb(ext.data, raw=False)
    assert (ext.code, dtype, shape) == (1, "<f8", [3])
    assert data == np.arange(3, dtype="<f8").tobytes()
    assert np.array_equal(decode_message(raw).fields["x"], arr)


def test_other_schema_version_is_refused():
    raw = msgpack.packb({"v": SCHEMA_VERSION + 1, "topic": "state", "seq": 0, "tick": 0,
                         "t": 0.0, "f": {}})
    with pytest.raises(SchemaError, match="schema version"):
        decode_message(raw)


@pytest.mark.parametrize("raw,match", [
    (b"\xc1", "not a telemetry message"),
    (msgpack.packb([1, 2]), "top level"),
    (msgpack.packb({"v": SCHEMA_VERSION, "topic": "state", "tick": 0, "t": 0, "f": {}}), "seq"),
    (msgpack.packb({"v": SCHEMA_VERSION, "f": msgpack.ExtType(9, b"")}), "extension type 9"),
])
def test_malformed_messages_are_refused(raw, match):
    with pytest.raises(SchemaError, match=match):
        decode_message(raw)


def test_snapshot_check_names_the_field(anymal):
    snap = SyntheticTelemetry(anymal).snapshot(0)
    snap.check(19, 18, 12)
    snap.q = snap.q[:7]
    with pytest.raises(SchemaError, match=r"^q: expected shape \(19,\)"):
        snap.check(19, 18, 12)
    snap = SyntheticTelemetry(anymal).snapshot(0)
    snap.contact_forces_N["LF_FOOT"] = np.zeros(2)
    with pytest.raises(SchemaError, match="contact_forces_N\\['LF_FOOT'\\]"):
        snap.check(19, 18, 12)


def test_copy_shares_no_arrays(anymal):
    snap = SyntheticTelemetry(anymal).snapshot(10)
    c = snap.copy()
    snap.q[:] = 0.0
    snap.contact_forces_N["LF_FOOT"][:] = 0.0
    assert c.q[2] > 0.3 and c.contact_forces_N["LF_FOOT"][2] > 10.0


def test_key_expressions():
    assert topic_key("anymal_b", "state") == "prong/anymal_b/telemetry/state"
    with pytest.raises(SchemaError, match="robot"):
        topic_key("a/b", "state")


def test_synthetic_forces_carry_the_weight(anymal):
    gen = SyntheticTelemetry(anymal, mass_kg=30.0)
    for tick in range(0, int(gen.cycle_s * 400), 97):
        s = gen.snapshot(tick)
        total = sum(f[2] for f in s.contact_forces_N.values())
        assert total == pytest.approx(30.0 * 9.81, rel=1e-9)
        assert np.all(np.abs(s.tau_cmd_Nm) <= anymal.tau_max_Nm)

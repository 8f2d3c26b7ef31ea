"""The codec against the DBC (via cantools): layout, round trips, range errors, malformed frames."""

from __future__ import annotations

import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal import codec
from hal.codec import FrameKind, SignalSpec
from hal.errors import EncodeRangeError, MalformedFrameError, ProtocolError
from hal.types import JointMode

KINDS = [k for k in FrameKind if k is not FrameKind.UNKNOWN]
NODE_KINDS = [FrameKind.COMMAND, FrameKind.STATE, FrameKind.CONTROL, FrameKind.HEARTBEAT,
              FrameKind.EMCY]
IMU_KINDS = [FrameKind.IMU_QUAT, FrameKind.IMU_GYRO, FrameKind.IMU_ACCEL]
FEW = settings(max_examples=200, deadline=None)


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    d = cantools.database.load_file(str(codec.DBC_PATH))  # strict: no overlaps, all fit
    assert isinstance(d, cantools.database.can.Database)
    return d


def _db_message(db: Any, kind: FrameKind, node: int) -> Any:
    return db.get_message_by_name(codec.dbc_message_name(kind, node))


def _raw_range(s: SignalSpec) -> tuple[int, int]:
    """Raw integers whose physical value is within [minimum, maximum]."""
    lo = math.ceil(round((s.minimum - s.offset) / s.factor, 6))
    hi = math.floor(round((s.maximum - s.offset) / s.factor, 6))
    return lo, hi


def _value(s: SignalSpec) -> st.SearchStrategy[Any]:
    """Any encodable value of a signal: integers for integer signals, else floats in range."""
    if s.integer:
        return st.integers(int(s.minimum), int(s.maximum))
    return st.floats(s.minimum, s.maximum, allow_nan=False, allow_infinity=False)


def _on_grid(s: SignalSpec) -> st.SearchStrategy[Any]:
    """An exactly representable value (raw * factor + offset)."""
    lo, hi = _raw_range(s)
    if s.integer:
        return st.integers(lo, hi)
    return st.integers(lo, hi).map(lambda r: r * s.factor + s.offset)


def _values(kind: FrameKind, per_signal: Callable[[SignalSpec], Any]) -> Any:
    return st.tuples(*(per_signal(s) for s in codec.LAYOUTS[kind]))


def _nominal(kind: FrameKind) -> list[Any]:
    """A valid value per signal (the integer minimum, or mid-range for scaled signals)."""
    return [int(s.minimum) if s.integer else 0.5 * (s.minimum + s.maximum)
            for s in codec.LAYOUTS[kind]]


# ------------------------------------------------------------------------------ layout vs DBC


def test_dbc_has_exactly_the_codec_messages(db: Any) -> None:
    expected = {codec.dbc_message_name(k, n): codec.frame_id(k, n)
                for k in NODE_KINDS for n in range(1, 16)}
    expected |= {k.value: codec.frame_id(k) for k in IMU_KINDS}
    assert {m.name: m.frame_id for m in db.messages} == expected
    assert len(expected) == 78
    assert sorted(n.name for n in db.nodes) == ["ACTUATOR", "HOST", "IMU"]


@pytest.mark.parametrize("kind", KINDS)
def test_dbc_signals_equal_codec_layout(db: Any, kind: FrameKind) -> None:
    senders = {FrameKind.COMMAND: "HOST", FrameKind.CONTROL: "HOST"}
    nodes = range(1, 16) if kind in NODE_KINDS else [0]
    for node in nodes:
        msg = _db_message(db, kind, node)
        assert msg.length == codec.FRAME_DLC[kind]
        assert not msg.is_extended_frame and not msg.is_fd
        assert msg.senders == [senders.get(kind, "IMU" if kind in IMU_KINDS else "ACTUATOR")]
        by_name = {s.name: s for s in msg.signals}
        assert set(by_name) == {s.name for s in codec.LAYOUTS[kind]}
        for spec in codec.LAYOUTS[kind]:
            sig = by_name[spec.name]
            got = (sig.start, sig.length, sig.byte_order, sig.is_signed, sig.is_float,
                   sig.scale, sig.offset, sig.minimum, sig.maximum, sig.unit or "")
            want = (spec.start, spec.length, "little_endian", spec.signed, False, spec.factor,
                    spec.offset, spec.minimum, spec.maximum, spec.unit)
            assert got == want, f"{msg.name}.{spec.name}"
            assert sig.comment, f"{msg.name}.{spec.name} has no comment"
        # fields cover the frame exactly: no gaps, no overlaps (cantools checks overlaps)
        assert sum(s.length for s in msg.signals) == 8 * msg.length
        assert msg.comment


def test_dbc_value_tables_match_enums(db: Any) -> None:
    cases = [(FrameKind.COMMAND, "mode", JointMode), (FrameKind.CONTROL, "code", codec.ControlCode),
             (FrameKind.HEARTBEAT, "nmt_state", codec.NmtState),
             (FrameKind.EMCY, "error_code", codec.EmcyCode)]
    for kind, name, enum in cases:
        for node in range(1, 16):
            sig = _db_message(db, kind, node).get_signal_by_name(name)
            assert {int(v): str(t) for v, t in sig.choices.items()} == \
                {int(e): e.name for e in enum}


def test_signal_ranges_match_layout() -> None:
    for kind, sigs in codec.LAYOUTS.items():
        for s in sigs:
            assert codec.SIGNAL_RANGES[kind][s.name] == (s.minimum, s.maximum)
            assert codec.signal_range(kind, s.name) == (s.minimum, s.maximum)
    assert codec.SIGNAL_RANGES[FrameKind.COMMAND]["tau_ff"] == (-81.92, 81.88)
    with pytest.raises(ProtocolError, match="no signal 'nope'"):
        codec.signal_range(FrameKind.STATE, "nope")


# ------------------------------------------------------------------------------ ids


def test_classify_every_standard_id(db: Any) -> None:
    known = {}
    for m in db.messages:
        name, _, node = m.name.rpartition("_")
        if node.isdigit():
            known[m.frame_id] = (FrameKind(name), int(node))
        else:
            known[m.frame_id] = (FrameKind(m.name), 0)
    for arb_id in range(0x800):
        assert codec.classify(arb_id) == known.get(arb_id, (FrameKind.UNKNOWN, 0)), hex(arb_id)
        assert codec.classify(arb_id, is_extended_id=True) == (FrameKind.UNKNOWN, 0)
    assert codec.classify(0x1FFFFFFF) == (FrameKind.UNKNOWN, 0)


def test_id_functions() -> None:
    for n in range(1, 16):
        assert codec.command_id(n) == 0x100 + n
        assert codec.state_id(n) == 0x180 + n
        assert codec.control_id(n) == 0x200 + n
        assert codec.heartbeat_id(n) == 0x700 + n
        assert codec.emcy_id(n) == 0x080 + n
        for k in NODE_KINDS:
            assert codec.classify(codec.frame_id(k, n)) == (k, n)
    assert (codec.IMU_QUAT_ID, codec.IMU_GYRO_ID, codec.IMU_ACCEL_ID) == (0x050, 0x051, 0x052)
    for bad in (0, 16, -1, 1.0, "3"):
        with pytest.raises(ProtocolError, match="node id"):
            codec.command_id(bad)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError):
        codec.frame_id(FrameKind.UNKNOWN, 1)


# ------------------------------------------------------------------------------ round trips


def _check_close(kind: FrameKind, values: tuple[Any, ...], decoded: tuple[Any, ...]) -> None:
    for spec, v, d in zip(codec.LAYOUTS[kind], values, decoded, strict=True):
        if spec.integer:
            assert isinstance(d, int) and not isinstance(d, bool)
            assert d == v, spec.name
        else:
            assert type(d) is float, spec.name
            assert abs(d - v) <= 0.5 * spec.factor * (1 + 1e-9) + 1e-12, spec.name


def _roundtrip_test(kind: FrameKind) -> Callable[..., None]:
    @FEW
    @given(values=_values(kind, _value))
    def test(values: tuple[Any, ...]) -> None:
        data = codec.ENCODERS[kind](*values)
        assert type(data) is bytes and len(data) == codec.FRAME_DLC[kind]
        decoded = codec.DECODERS[kind](data)
        _check_close(kind, values, decoded)
        # decoding is exact on the grid: re-encoding the decoded values gives the same bytes
        assert codec.ENCODERS[kind](*decoded) == data
    return test


@pytest.mark.parametrize("kind", KINDS)
def test_roundtrip_within_half_lsb(kind: FrameKind) -> None:
    _roundtrip_test(kind)()


def _cantools_test(kind: FrameKind, db: Any) -> Callable[..., None]:
    nodes = st.integers(1, 15) if kind in NODE_KINDS else st.just(0)

    @FEW
    @given(values=_values(kind, _value), node=nodes)
    def test(values: tuple[Any, ...], node: int) -> None:
        msg = _db_message(db, kind, node)
        ours = codec.ENCODERS[kind](*values)
        # cantools decoding the DBC agrees exactly with our decoder on our bytes
        theirs = msg.decode(ours, decode_choices=False)
        mine = codec.DECODERS[kind](ours)
        assert theirs == mine._asdict()
        # cantools-encoded bytes (strict range check) are byte-identical and decode with ours
        named = dict(zip(type(mine)._fields, values, strict=True))
        their_bytes = msg.encode(named)
        assert their_bytes == ours
        _check_close(kind, values, codec.DECODERS[kind](their_bytes))
    return test


@pytest.mark.parametrize("kind", KINDS)
def test_agrees_with_cantools(kind: FrameKind, db: Any) -> None:
    _cantools_test(kind, db)()


def _grid_test(kind: FrameKind) -> Callable[..., None]:
    @FEW
    @given(values=_values(kind, _on_grid))
    def test(values: tuple[Any, ...]) -> None:
        decoded = codec.DECODERS[kind](codec.ENCODERS[kind](*values))
        for spec, v, d in zip(codec.LAYOUTS[kind], values, decoded, strict=True):
            assert d == v or abs(d - v) <= 1e-9 * spec.factor, spec.name
    return test


@pytest.mark.parametrize("kind", KINDS)
def test_grid_values_roundtrip_exactly(kind: FrameKind) -> None:
    _grid_test(kind)()


def _bijection_test(kind: FrameKind) -> Callable[..., None]:
    @FEW
    @given(data=st.binary(min_size=codec.FRAME_DLC[kind], max_size=codec.FRAME_DLC[kind]))
    def test(data: bytes) -> None:
        try:
            decoded = codec.DECODERS[kind](data)
        except MalformedFrameError:
            assert kind in (FrameKind.COMMAND, FrameKind.CONTROL, FrameKind.HEARTBEAT)
            return
        if kind is FrameKind.IMU_QUAT and any(
                int.from_bytes(data[i:i + 2], "little", signed=True) == -32768
                for i in range(0, 8, 2)):
            with pytest.raises(EncodeRangeError):  # raw -32768 is -1.00003, outside [-1, 1]
                codec.ENCODERS[kind](*decoded)
            return
        assert codec.ENCODERS[kind](*decoded) == data
    return test


@pytest.mark.parametrize("kind", KINDS)
def test_every_valid_payload_reencodes_identically(kind: FrameKind) -> None:
    _bijection_test(kind)()


@pytest.mark.parametrize("kind", KINDS)
def test_extremes_encode(kind: FrameKind) -> None:
    """The clamping bounds of SIGNAL_RANGES are themselves encodable."""
    for i, spec in enumerate(codec.LAYOUTS[kind]):
        for bound in codec.SIGNAL_RANGES[kind][spec.name]:
            values = _nominal(kind)
            values[i] = int(bound) if spec.integer else bound
            d = codec.DECODERS[kind](codec.ENCODERS[kind](*values))
            assert abs(d[i] - bound) <= 1e-9 * spec.factor, spec.name


def test_known_frames() -> None:
    b = codec.encode_command(JointMode.PVT, 0.5, -1.0, 3.0, 100.0, 1.0, 5)
    assert b == bytes.fromhex("52c4099cbf043214")
    d = codec.decode_command(b)
    assert d.mode is JointMode.PVT and d.counter == 5 and d.kp == 100.0
    assert codec.encode_state(0.0, 0.0, 0.0, -20.0, 0, 0, 0) == bytes(8)
    assert codec.encode_control(codec.ControlCode.ENABLE, 7) == b"\x01\x07"
    assert codec.decode_heartbeat(b"\x03\x07") == (codec.NmtState.WATCHDOG_DAMPING, 7)
    assert codec.decode_heartbeat(b"\x03\x07").nmt_state is codec.NmtState.WATCHDOG_DAMPING
    assert codec.encode_emcy(codec.EmcyCode.COMMAND_WATCHDOG, 0x10, 1) == b"\x30\x81\x10\x01"
    assert codec.decode_emcy(b"\x34\x12\x00\x00").error_code == 0x1234  # unknown code: int
    assert codec.encode_imu_quat(0.0, 0.0, 0.0, 1.0) == bytes(6) + b"\xff\x7f"


def test_numpy_scalars_and_buffer_types() -> None:
    ref = codec.encode_command(2, 0.25, 1.5, -7.0, 50.0, 0.5, 15)
    npv = codec.encode_command(np.int64(2), np.float64(0.25), np.float32(1.5), np.float64(-7.0),
                               np.float64(50.0), np.float64(0.5), np.int64(15))
    assert npv == ref
    for buf in (bytearray(ref), memoryview(ref)):
        assert codec.decode_command(buf) == codec.decode_command(ref)
    fields = codec.decode_state(codec.encode_state(np.float64(0.1), 0.0, 0.0, 30.0, 1, 2, 3))
    assert all(type(v) in (float, int) for v in fields)


# ------------------------------------------------------------------------------ range errors


def _bad_values(spec: SignalSpec) -> list[Any]:
    if spec.integer:
        return [int(spec.maximum) + 1, int(spec.minimum) - 1, 1.5, float(spec.minimum), "1",
                None]
    lsb = spec.factor
    return [spec.maximum + lsb, spec.minimum - lsb, spec.maximum + 1e-3 * lsb,
            spec.minimum - 1e-3 * lsb, math.nan, math.inf, -math.inf, 1e300, "0.1", None]


@pytest.mark.parametrize("kind", KINDS)
def test_out_of_range_names_the_signal(kind: FrameKind) -> None:
    for i, spec in enumerate(codec.LAYOUTS[kind]):
        for bad in _bad_values(spec):
            values = _nominal(kind)
            values[i] = bad
            with pytest.raises(EncodeRangeError) as exc:
                codec.ENCODERS[kind](*values)
            assert exc.value.signal == spec.name, (spec.name, bad)
            assert repr(spec.name) in str(exc.value)


def _out_of_range_test(kind: FrameKind) -> Callable[..., None]:
    specs = codec.LAYOUTS[kind]

    def bad_for(s: SignalSpec) -> st.SearchStrategy[Any]:
        if s.integer:
            return st.one_of(st.integers(max_value=int(s.minimum) - 1),
                             st.integers(min_value=int(s.maximum) + 1))
        margin = 1e-5 * s.factor
        return st.one_of(st.floats(max_value=s.minimum - margin),
                         st.floats(min_value=s.maximum + margin),
                         st.sampled_from([math.nan, math.inf, -math.inf]))

    @FEW
    @given(data=st.data(), i=st.integers(0, len(specs) - 1))
    def test(data: st.DataObject, i: int) -> None:
        values = list(data.draw(_values(kind, _value)))
        values[i] = data.draw(bad_for(specs[i]))
        with pytest.raises(EncodeRangeError) as exc:
            codec.ENCODERS[kind](*values)
        assert exc.value.signal == specs[i].name
    return test


@pytest.mark.parametrize("kind", KINDS)
def test_out_of_range_property(kind: FrameKind) -> None:
    _out_of_range_test(kind)()


def test_cantools_also_rejects_what_we_reject(db: Any) -> None:
    """Our ranges are the DBC's: cantools' strict encode refuses the same values."""
    msg = _db_message(db, FrameKind.COMMAND, 1)
    values = dict(zip(codec.CommandFields._fields, _nominal(FrameKind.COMMAND), strict=True))
    for name, bad in (("q_ref", 6.5536), ("tau_ff", -81.96), ("kd", 12.8), ("mode", 3)):
        with pytest.raises(EncodeRangeError):
            codec.encode_command(**{**values, name: bad})
        with pytest.raises(cantools.database.EncodeError):
            msg.encode({**values, name: bad})


# ------------------------------------------------------------------------------ malformed


@pytest.mark.parametrize("kind", KINDS)
def test_wrong_length_is_malformed(kind: FrameKind) -> None:
    dlc = codec.FRAME_DLC[kind]
    for n in range(0, 65):
        if n == dlc:
            continue
        with pytest.raises(MalformedFrameError, match=rf"{kind.value} frame: wrong length {n}"):
            codec.DECODERS[kind](bytes(n))


@FEW
@given(mode=st.integers(3, 15), rest=st.binary(min_size=7, max_size=7), hi=st.integers(0, 15))
def test_invalid_mode_is_malformed(mode: int, rest: bytes, hi: int) -> None:
    with pytest.raises(MalformedFrameError, match=f"COMMAND frame: invalid mode {mode}"):
        codec.decode_command(bytes([mode | hi << 4]) + rest)


def test_invalid_control_code_and_nmt_state_are_malformed() -> None:
    for code in [0, *range(4, 256)]:
        with pytest.raises(MalformedFrameError, match=f"CONTROL frame: invalid code {code}"):
            codec.decode_control(bytes([code, 0]))
    for code in range(1, 4):
        assert codec.decode_control(bytes([code, 9])) == (codec.ControlCode(code), 9)
    for state in range(4, 256):
        msg = f"HEARTBEAT frame: invalid nmt_state {state} "
        with pytest.raises(MalformedFrameError, match=msg):
            codec.decode_heartbeat(bytes([state, 0]))


# ------------------------------------------------------------------------------ tools


def test_candump_log_decodes_with_cantools_cli(tmp_path: Path) -> None:
    log = tmp_path / "trial.log"
    writer = can.CanutilsLogWriter(str(log), channel="can0")
    frames = [(codec.command_id(3), codec.encode_command(2, 0.5, -1.0, 3.0, 100.0, 1.0, 5)),
              (codec.state_id(3), codec.encode_state(0.5, -1.0, 3.0, 30.0, 1, 5, 0)),
              (codec.heartbeat_id(3), codec.encode_heartbeat(codec.NmtState.ENABLED, 4)),
              (codec.IMU_GYRO_ID, codec.encode_imu_gyro(0.1, 0.2, -0.3, 9, 0))]
    for i, (arb, data) in enumerate(frames):
        writer.on_message_received(can.Message(arbitration_id=arb, data=data,
                                               is_extended_id=False, timestamp=1.0 + i * 1e-3))
    writer.stop()
    with log.open() as stdin:
        out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                              str(codec.DBC_PATH)], stdin=stdin, capture_output=True, text=True,
                             timeout=60, check=True).stdout
    assert "COMMAND_03(mode: PVT, counter: 5, q_ref: 0.5 rad" in out
    assert "STATE_03(q: 0.5 rad, dq: -1.0 rad/s, tau: 3.0 N.m, temperature_C: 30.0 degC" in out
    assert "HEARTBEAT_03(nmt_state: ENABLED, seq: 4)" in out
    assert "IMU_GYRO(wx: 0.1 rad/s" in out


def test_bench_codec_reports_every_figure() -> None:
    fig = codec.bench_codec(20)
    assert set(fig) == {f"{who}{f}_{d}_us" for who in ("", "cantools_")
                        for f in ("command", "state") for d in ("encode", "decode")}
    assert all(isinstance(v, float) and v > 0 for v in fig.values())
    with pytest.raises(ValueError, match="n must be"):
        codec.bench_codec(0)

"""Bus-load formulas (frame lengths, the bus budget) and the load meter, with an injected clock."""

from __future__ import annotations

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal import codec
from hal.busload import (
    FD_LENGTHS,
    BusLoadMeter,
    bus_load,
    classic_frame_bits,
    classic_frame_bits_exact,
    crc15,
    fd_frame_bits,
    frame_time_s,
    max_tick_rate_hz,
)

LEG_FRAMES_PER_TICK = 6  # 3 COMMAND + 3 STATE per leg bus
IMU_FRAMES_PER_TICK = 3


class FakeClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


# ------------------------------------------------------------------- frame lengths and the budget


def test_classic_8_byte_frame_is_135_bits() -> None:
    assert classic_frame_bits(8) == 135
    assert frame_time_s(8, 1_000_000) == pytest.approx(135e-6, rel=1e-12)
    assert classic_frame_bits(8, worst_case=False) == 111
    assert classic_frame_bits(0) == 55  # 47 + floor(33 / 4)
    assert classic_frame_bits(2) == 75  # CONTROL / HEARTBEAT: 47 + 16 + floor(49 / 4)
    assert frame_time_s(8, 500_000) == pytest.approx(270e-6, rel=1e-12)


def test_leg_bus_budget_classic() -> None:
    # 6 frames per tick allow about 860 Hz at 70 % load
    assert max_tick_rate_hz(LEG_FRAMES_PER_TICK, 8, 1_000_000, load_cap=0.7) == \
        pytest.approx(864.2, abs=0.1)
    # the 400 Hz default is about 32 %
    assert bus_load(400 * LEG_FRAMES_PER_TICK, 8, 1_000_000) == pytest.approx(0.324, abs=1e-9)
    # 1 kHz does not fit a classic bus at 70 %
    assert bus_load(1000 * LEG_FRAMES_PER_TICK, 8, 1_000_000) == pytest.approx(0.81, abs=1e-9)
    assert bus_load(400 * IMU_FRAMES_PER_TICK, 8) == pytest.approx(0.162, abs=1e-9)


def test_fd_frame_layout() -> None:
    # 8 bytes: nominal SOF..BRS 17 + 4 stuff + CRC delimiter + ACK 2 + EOF 7 + IFS 3 = 34;
    # data ESI + DLC 4 + 64 + (21 - 4) stuff + stuff count 4 + CRC-17 + 6 fixed stuff = 113
    assert fd_frame_bits(8) == (34, 113)
    assert fd_frame_bits(16) == (34, 1 + 4 + 128 + 33 + 4 + 17 + 6)  # last CRC-17 length
    assert fd_frame_bits(20) == (34, 1 + 4 + 160 + 41 + 4 + 21 + 7)  # CRC-21 from 20 bytes
    assert fd_frame_bits(64) == (34, 678)
    assert fd_frame_bits(0) == (34, 1 + 4 + 0 + (5 - 4) + 4 + 17 + 6)


def test_leg_bus_budget_fd() -> None:
    t = frame_time_s(8, 1_000_000, fd=True, data_bitrate=5_000_000)
    assert t == pytest.approx(34e-6 + 113 / 5e6, rel=1e-12)  # 56.6 µs
    assert bus_load(1000 * LEG_FRAMES_PER_TICK, 8, fd=True, data_bitrate=5_000_000) == \
        pytest.approx(0.3396, abs=1e-9)
    assert max_tick_rate_hz(LEG_FRAMES_PER_TICK, 8, fd=True, data_bitrate=5_000_000) == \
        pytest.approx(2061.2, abs=0.1)
    # FD without bit-rate switch is longer than classic (stuff count, CRC-17, fixed stuff bits)
    assert frame_time_s(8, 1_000_000, fd=True) == pytest.approx(147e-6, rel=1e-12)


def test_bad_arguments_name_the_field() -> None:
    with pytest.raises(ValueError, match="dlc: 9 is not a valid classic CAN"):
        frame_time_s(9)
    with pytest.raises(ValueError, match="dlc: 10 is not a valid CAN FD"):
        frame_time_s(10, fd=True, data_bitrate=5e6)
    assert frame_time_s(12, fd=True) > frame_time_s(8, fd=True)
    with pytest.raises(ValueError, match="bitrate"):
        frame_time_s(8, 0)
    with pytest.raises(ValueError, match="data_bitrate"):
        frame_time_s(8, fd=True, data_bitrate=float("nan"))
    with pytest.raises(ValueError, match="frames_per_s"):
        bus_load(-1, 8)
    with pytest.raises(ValueError, match="load_cap"):
        max_tick_rate_hz(6, 8, load_cap=1.5)
    with pytest.raises(ValueError, match="frames_per_tick"):
        max_tick_rate_hz(0, 8)


# ------------------------------------------------------------------------------ exact stuffing


def test_crc15_check_value() -> None:
    assert crc15(b"123456789") == 0x059E  # CRC-15/CAN catalogue check value


def test_exact_length_of_an_all_zero_frame() -> None:
    # 34 dominant bits (id 0, DLC 0, CRC 0): a stuff bit after every 5 zeros -> 6 stuff bits
    assert classic_frame_bits_exact(0x000, b"") == 34 + 6 + 13


@settings(max_examples=200, deadline=None)
@given(arb=st.integers(0, 0x7FF), data=st.binary(min_size=0, max_size=8))
def test_worst_case_bounds_every_real_frame(arb: int, data: bytes) -> None:
    exact = classic_frame_bits_exact(arb, data)
    assert classic_frame_bits(len(data), worst_case=False) <= exact <= classic_frame_bits(len(data))


def test_worst_case_bounds_protocol_frames() -> None:
    frames = [(codec.command_id(n), codec.encode_command(2, q, -20.48, 81.88, 510.0, 0.0, c))
              for n in range(1, 16) for q, c in ((0.0, 0), (-6.5536, 15), (1e-3, 5))]
    frames += [(codec.state_id(1), bytes(8)), (codec.state_id(1), b"\xff" * 8)]
    for arb, data in frames:
        assert classic_frame_bits_exact(arb, data) <= 135


# ------------------------------------------------------------------------------ meter


def _tick(meter: BusLoadMeter, clock: FakeClock, buses: list[str], period_s: float,
          n_ticks: int, frames: int, is_fd: bool = False) -> None:
    t0 = clock.t
    for k in range(n_ticks):
        clock.t = t0 + k * period_s
        for bus in buses:
            meter.record(bus, 8, is_fd=is_fd, count=frames // 2)  # commands out
            for _ in range(frames - frames // 2):  # states in, one by one
                meter.record(bus, 8, is_fd=is_fd)


def test_meter_reports_the_budget_load() -> None:
    clock = FakeClock()
    meter = BusLoadMeter(bitrate=1_000_000, window_s=1.0, clock=clock)
    assert not meter.warm and meter.load("can0") == 0.0
    legs = ["can0", "can1", "can2", "can3"]
    _tick(meter, clock, legs, 1 / 400, 800, LEG_FRAMES_PER_TICK)  # 2 s at 400 Hz
    _tick(meter, clock, ["can4"], 1 / 400, 1, IMU_FRAMES_PER_TICK)
    assert meter.warm
    for bus in legs:
        assert meter.load(bus) == pytest.approx(0.324, abs=0.002)
        assert meter.frames_per_s(bus) == pytest.approx(2400, abs=10)
        assert meter.total_frames(bus) == 800 * LEG_FRAMES_PER_TICK
    assert set(meter.loads()) == {*legs, "can4"}
    assert meter.load("can4") == pytest.approx(3 * 135e-6, rel=1e-9)  # one tick in the window
    # frames leave the window
    clock.t += 1.01
    assert meter.loads() == {b: 0.0 for b in (*legs, "can4")}
    assert meter.total_frames("can0") == 800 * LEG_FRAMES_PER_TICK
    meter.reset()
    assert meter.loads() == {} and meter.total_frames("can0") == 0 and not meter.warm


def test_meter_partial_window_and_half_rate() -> None:
    clock = FakeClock(0.0)
    meter = BusLoadMeter(window_s=0.5, clock=clock)
    _tick(meter, clock, ["can0"], 1 / 200, 400, LEG_FRAMES_PER_TICK)  # 2 s at 200 Hz
    assert meter.load("can0") == pytest.approx(0.162, abs=0.002)
    assert meter.window_s == 0.5


def test_meter_fd_frames_and_messages() -> None:
    clock = FakeClock()
    meter = BusLoadMeter(bitrate=1_000_000, data_bitrate=5_000_000, window_s=1.0, clock=clock)
    _tick(meter, clock, ["can0"], 1e-3, 2000, LEG_FRAMES_PER_TICK, is_fd=True)  # 2 s at 1 kHz
    assert meter.load("can0") == pytest.approx(0.3396, abs=0.002)
    clock.t += 5.0
    msgs = [can.Message(arbitration_id=codec.state_id(1), data=bytes(8), is_extended_id=False),
            can.Message(arbitration_id=codec.state_id(1), data=bytes(8), is_extended_id=False,
                        is_fd=True, bitrate_switch=True),
            can.Message(arbitration_id=codec.state_id(1), data=bytes(8), is_extended_id=False,
                        is_fd=True, bitrate_switch=False),
            can.Message(arbitration_id=codec.control_id(1), data=bytes(2), is_extended_id=False)]
    for m in msgs:
        meter.record_message("can1", m)
    expected = (135e-6 + 56.6e-6 + 147e-6 + 75e-6) / 1.0
    assert meter.load("can1") == pytest.approx(expected, rel=1e-9)


def test_meter_rejects_bad_config_and_frames() -> None:
    with pytest.raises(ValueError, match="window_s"):
        BusLoadMeter(window_s=0)
    with pytest.raises(ValueError, match="bitrate"):
        BusLoadMeter(bitrate=-1)
    meter = BusLoadMeter(clock=FakeClock())
    with pytest.raises(ValueError, match="dlc: 9"):
        meter.record("can0", 9)
    assert 12 in FD_LENGTHS

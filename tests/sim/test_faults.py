"""Fault injection: frame faults with exact counts on seeded runs, schedules, config errors."""

from __future__ import annotations

import math
import tomllib
import uuid

import can
import numpy as np
import pytest

from hal import codec
from hal.description import RobotDescription
from hal.errors import MalformedFrameError
from hal.sim import faults as faults_mod
from hal.sim.actuators import ActuatorBank, ActuatorFaultKind
from hal.sim.faults import (
    CorruptKind,
    FaultConfig,
    FaultConfigError,
    FrameFaultInjector,
    ScheduledFaults,
    total_counts,
)
from hal.sim.imu import ImuModel, ImuNoiseConfig
from hal.types import ErrorBits

TICK = 0.0025


def frame(k: int, node: int = 1) -> can.Message:
    """A real COMMAND frame whose q_ref carries the frame number."""
    data = codec.encode_command(2, (k % 30000) * 2e-4, 0.0, 0.0, 10.0, 1.0, k % 16)
    return can.Message(arbitration_id=codec.command_id(node), data=data, is_extended_id=False)


def ident(msg: can.Message) -> int:
    return round(codec.decode_command(msg.data).q_ref / 2e-4)


def bit_diff(a: bytes | bytearray, b: bytes | bytearray) -> int:
    return sum(bin(x ^ y).count("1") for x, y in zip(a, b, strict=True))


def run_frames(inj: FrameFaultInjector, n: int, incoming: bool) -> list[can.Message]:
    out: list[can.Message] = []
    for k in range(n):
        t = k * TICK
        rel = inj.release_due(t)
        out += rel.incoming if incoming else rel.outgoing
        f = inj.filter_incoming if incoming else inj.filter_outgoing
        out += f(frame(k), t)
    return out


@pytest.mark.parametrize("incoming", [True, False])
def test_drop_exact_counts_seeded(incoming: bool) -> None:
    key = "drop_incoming" if incoming else "drop_outgoing"
    cfg = FaultConfig.from_mapping({key: 0.3})
    n = 2000
    inj = FrameFaultInjector(cfg, "can0", np.random.default_rng(5))
    out = run_frames(inj, n, incoming)
    c = inj.counts.incoming if incoming else inj.counts.outgoing
    other = inj.counts.outgoing if incoming else inj.counts.incoming
    assert c.seen == n and c.dropped == n - len(out) and c.passed == len(out)
    assert c.corrupted == c.delayed == c.bus_off == 0
    assert other.seen == 0
    # each passed frame is the original object, in order
    ids = [ident(m) for m in out]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    assert abs(c.dropped - 0.3 * n) < 4 * math.sqrt(n * 0.3 * 0.7)
    # seeded: the same seed drops exactly the same frames
    inj2 = FrameFaultInjector(cfg, "can0", np.random.default_rng(5))
    assert [ident(m) for m in run_frames(inj2, n, incoming)] == ids
    inj3 = FrameFaultInjector(cfg, "can0", np.random.default_rng(6))
    assert [ident(m) for m in run_frames(inj3, n, incoming)] != ids


def test_delay_seconds_released_when_due() -> None:
    cfg = FaultConfig.from_mapping({"delay_outgoing": 0.2, "delay_s": 0.006})
    inj = FrameFaultInjector(cfg, "can1", np.random.default_rng(11))
    n = 1000
    sent_at: dict[int, float] = {}
    arrived: dict[int, float] = {}
    for k in range(n):
        t = k * TICK
        for m in inj.release_due(t).outgoing:
            arrived[ident(m)] = t
        sent_at[k] = t
        for m in inj.filter_outgoing(frame(k), t):
            arrived[ident(m)] = t
    c = inj.counts.outgoing
    late = {k: arrived[k] - sent_at[k] for k in arrived if arrived[k] > sent_at[k]}
    assert c.delayed == len(late) + inj.held
    assert c.released == len(late)
    assert c.passed + c.delayed == n and c.dropped == 0
    assert inj.held <= 3
    # due at t_held + 0.006 s, released at the first tick not earlier: 7.5 ms after
    assert set(np.round(list(late.values()), 9)) == {0.0075}
    assert abs(c.delayed - 0.2 * n) < 4 * math.sqrt(n * 0.2 * 0.8)


def test_delay_ticks() -> None:
    cfg = FaultConfig.from_mapping({"delay_incoming": 0.5, "delay_ticks": 2})
    inj = FrameFaultInjector(cfg, "can0", np.random.default_rng(2))
    held_at: dict[int, int] = {}
    for tick in range(200):
        for m in inj.release_due(tick * 1.0).incoming:
            assert tick - held_at.pop(ident(m)) == 2
        if not inj.filter_incoming(frame(tick), tick * 1.0):
            held_at[tick] = tick
    assert inj.counts.incoming.released == inj.counts.incoming.delayed - len(held_at)
    assert inj.counts.incoming.delayed > 60


@pytest.mark.parametrize("bits", [1, 3])
def test_corrupt_flip_bits(bits: int) -> None:
    cfg = FaultConfig.from_mapping({"corrupt_outgoing": 0.25, "corrupt_bits": bits})
    inj = FrameFaultInjector(cfg, "can0", np.random.default_rng(9))
    n = 800
    changed = 0
    for k in range(n):
        orig = frame(k)
        before = bytes(orig.data)
        out = inj.filter_outgoing(orig, k * TICK)
        assert len(out) == 1
        assert bytes(orig.data) == before  # the original is never modified
        d = bit_diff(out[0].data, before)
        assert d in (0, bits)
        if d:
            changed += 1
            assert out[0] is not orig and out[0].arbitration_id == orig.arbitration_id
            assert out[0].dlc == 8
    assert inj.counts.outgoing.corrupted_flip == changed
    assert inj.counts.outgoing.corrupted_truncate == 0
    assert abs(changed - 0.25 * n) < 4 * math.sqrt(n * 0.25 * 0.75)


def test_corrupt_truncate_is_detected_as_malformed() -> None:
    cfg = FaultConfig.from_mapping({"corrupt_incoming": 0.3, "corrupt_kind": "truncate"})
    inj = FrameFaultInjector(cfg, "can0", np.random.default_rng(4))
    n = 600
    malformed = 0
    decoded = 0
    lengths = set()
    for k in range(n):
        orig = frame(k)
        (m,) = inj.filter_incoming(orig, k * TICK)
        try:
            codec.decode_command(m.data)
            decoded += 1
        except MalformedFrameError:
            malformed += 1
            assert m.dlc == len(m.data) < 8
            assert bytes(m.data) == bytes(orig.data[:m.dlc])
            lengths.add(m.dlc)
    assert inj.counts.incoming.corrupted_truncate == malformed
    assert decoded + malformed == n
    assert lengths == set(range(8))


def test_corrupt_truncate_fd_uses_valid_lengths() -> None:
    cfg = FaultConfig.from_mapping({"corrupt_outgoing": 1.0, "corrupt_kind": "truncate"})
    inj = FrameFaultInjector(cfg, "can0", np.random.default_rng(4))
    for _ in range(100):
        m = can.Message(arbitration_id=0x181, data=bytes(range(64)), is_fd=True)
        (out,) = inj.filter_outgoing(m, 0.0)
        assert out.dlc in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48)
        assert out.is_fd


def test_corrupt_both_kinds() -> None:
    cfg = FaultConfig.from_mapping({"corrupt_outgoing": 0.5, "corrupt_kind": "both",
                                    "corrupt_bits": 2})
    inj = FrameFaultInjector(cfg, "can0", np.random.default_rng(8))
    flips = truncs = 0
    for k in range(400):
        orig = frame(k)
        (m,) = inj.filter_outgoing(orig, 0.0)
        if m.dlc < 8:
            truncs += 1
        elif bit_diff(m.data, orig.data):
            flips += 1
    c = inj.counts.outgoing
    assert (c.corrupted_flip, c.corrupted_truncate) == (flips, truncs)
    assert flips > 50 and truncs > 50


def test_bus_off_window_only_on_the_named_bus() -> None:
    cfg = FaultConfig.from_mapping({"bus_off": {"bus": "can2", "t0_s": 1.0, "t1_s": 2.0},
                                    "delay_outgoing": 1.0, "delay_s": 0.011},
                                   bus_names=["can0", "can1", "can2", "can3"])
    rng = np.random.default_rng(0)
    off = FrameFaultInjector(cfg, "can2", rng)
    on = FrameFaultInjector(cfg, "can1", rng)
    got = {"can1": [0, 0], "can2": [0, 0]}
    n = 1200  # 3 s
    in_window = 0
    for k in range(n):
        t = k * TICK
        in_window += 1.0 <= t < 2.0
        for name, inj in (("can1", on), ("can2", off)):
            got[name][0] += len(inj.release_due(t).outgoing)
            got[name][1] += len(inj.filter_incoming(frame(k), t))
            inj.filter_outgoing(frame(k), t)
            if 1.0 <= t < 2.0:
                assert inj.bus_off(t) == (name == "can2")
    assert in_window == 400
    c_in = off.counts.incoming
    assert c_in.bus_off == in_window and got["can2"][1] == n - in_window
    assert on.counts.incoming.bus_off == 0 and got["can1"][1] == n
    # outgoing: every frame is held 11 ms (released 5 ticks later); the 5 held ones that fall
    # due inside the window are discarded, frames sent in the window never enter, and the last
    # 5 are still held at the end
    c_out = off.counts.outgoing
    assert c_out.delayed == n - in_window
    assert c_out.bus_off == in_window + 5
    assert off.held == 5
    assert c_out.released == got["can2"][0] == c_out.delayed - 10
    tot = total_counts([off, on])
    assert tot.incoming.seen == 2 * n and tot.incoming.bus_off == in_window


def test_injector_between_real_virtual_buses() -> None:
    channel = f"faults-{uuid.uuid4().hex}"
    bank_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    host_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        cfg = FaultConfig.from_mapping({"drop_outgoing": 0.2, "corrupt_outgoing": 0.1,
                                        "corrupt_kind": "truncate"})
        inj = FrameFaultInjector(cfg, "can0", np.random.default_rng(21))
        n = 300
        for k in range(n):
            for m in inj.filter_outgoing(frame(k), k * TICK):
                bank_bus.send(m)
        received = []
        while (m := host_bus.recv(timeout=0.2)) is not None:
            received.append(m)
        c = inj.counts.outgoing
        assert len(received) == n - c.dropped
        short = [m for m in received if m.dlc < 8]
        assert len(short) == c.corrupted_truncate > 0
    finally:
        bank_bus.shutdown()
        host_bus.shutdown()


def test_scheduled_faults_drive_bank_and_imu(anymal: RobotDescription) -> None:
    cfg = FaultConfig.from_mapping({
        "actuator": [{"joint": "LF_KFE", "t_s": 0.01, "kind": "overcurrent"}],
        "stuck_encoder": [{"joint": "RH_HFE", "t0_s": 0.02, "t1_s": 0.03}],
        "imu_loss": {"t0_s": 0.025},
    }, joint_names=anymal.joint_names)
    sched = ScheduledFaults(cfg, anymal.joint_names)
    dt = 0.0005
    bank = ActuatorBank(anymal, dt)
    imu = ImuModel(ImuNoiseConfig(), np.random.default_rng(0))
    kfe = anymal.joint_index("LF_KFE")
    hfe = anymal.joint_index("RH_HFE")
    q = np.zeros(bank.n)
    logs: list[str] = []
    samples = 0
    stuck_steps = 0
    for k in range(80):
        t = k * dt
        logs += sched.apply(t, bank, imu)
        q[:] = 0.0002 * k  # slow: 4 mrad while stuck, below the plausibility threshold
        bank.step(q, q, t)
        if bank.encoder_stuck[hfe]:
            stuck_steps += 1
            assert bank.q[hfe] == pytest.approx(0.0002 * 39)
        else:
            assert bank.q[hfe] == q[hfe]
        if imu.sample([1.0, 0, 0, 0], np.zeros(3), [0, 0, 9.81], t) is not None:
            samples += 1
        assert (bank.error[kfe] == ErrorBits.OVERCURRENT) == (t >= 0.01)
    assert stuck_steps == 20
    assert samples == 50  # lost from 25 ms on
    assert [e.error_code for e in bank.pending_emcy()] == [codec.EmcyCode.OVERCURRENT]
    assert len(logs) == 4 and "overcurrent fault on LF_KFE" in logs[0]
    assert "encoder of RH_HFE stuck" in logs[1] and "released" in logs[3]
    assert "IMU lost" in logs[2]
    assert sched.due_actuator_faults(1.0) == []  # one-shot


def test_config_from_toml_docstring_example(anymal: RobotDescription) -> None:
    doc = faults_mod.__doc__ or ""
    toml_text = doc.split("::", 1)[1].split("\n\nDirections", 1)[0]
    toml_text = "\n".join(line[4:] for line in toml_text.splitlines())
    cfg = FaultConfig.from_mapping(tomllib.loads(toml_text)["faults"],
                                   joint_names=anymal.joint_names,
                                   bus_names=[b.name for b in anymal.can.buses])
    assert cfg.drop_outgoing == 0.01 and cfg.delay_s == 0.005
    assert cfg.corrupt_kind is CorruptKind.FLIP and cfg.bus_off is not None
    assert cfg.bus_off.bus == "can2" and cfg.bus_off.t1_s == 2.0
    assert cfg.actuator[0].kind is ActuatorFaultKind.INTERNAL
    assert cfg.stuck_encoder[0].t1_s == 5.0
    assert cfg.imu_loss is not None and cfg.imu_loss.t1_s == math.inf
    assert cfg.frame_faults and not FaultConfig().frame_faults


@pytest.mark.parametrize("data,match", [
    ({"drop_outgoin": 0.1}, r"faults\.drop_outgoin: unknown key"),
    ({"drop_outgoing": 1.5}, r"faults\.drop_outgoing: must be <= 1"),
    ({"drop_incoming": "x"}, r"faults\.drop_incoming: expected a number"),
    ({"corrupt_outgoing": math.nan}, r"faults\.corrupt_outgoing: must be finite"),
    ({"delay_outgoing": 0.1}, r"faults\.delay_s: a delay fraction is set"),
    ({"delay_s": 0.01, "delay_ticks": 2}, r"faults\.delay_ticks: give delay_s or"),
    ({"delay_s": 0.0}, r"faults\.delay_s: must be > 0"),
    ({"delay_ticks": 1.5}, r"faults\.delay_ticks: expected an integer"),
    ({"corrupt_kind": "scramble"}, r"faults\.corrupt_kind: expected one of"),
    ({"corrupt_bits": 0}, r"faults\.corrupt_bits: must be in"),
    ({"bus_off": {"bus": "can9", "t0_s": 1.0}}, r"faults\.bus_off\.bus: unknown bus 'can9'"),
    ({"bus_off": {"bus": "can1", "t0_s": 1.0, "t1": 2.0}}, r"faults\.bus_off\.t1: unknown key"),
    ({"bus_off": {"bus": "can1"}}, r"faults\.bus_off\.t0_s: missing key"),
    ({"bus_off": {"bus": "can1", "t0_s": 2.0, "t1_s": 1.0}}, r"faults\.bus_off\.t1_s: must be >"),
    ({"actuator": [{"joint": "LF_KFE", "t_s": 1.0, "kind": "fire"}]},
     r"faults\.actuator\[0\]\.kind: expected one of"),
    ({"actuator": [{"joint": "LF_KFE", "t_s": 1.0, "kind": "internal"},
                   {"joint": "XX_KFE", "t_s": 1.0, "kind": "internal"}]},
     r"faults\.actuator\[1\]\.joint: unknown joint 'XX_KFE'"),
    ({"actuator": "LF_KFE"}, r"faults\.actuator: expected an array of tables"),
    ({"stuck_encoder": [{"joint": "LF_KFE", "t0_s": -1.0}]},
     r"faults\.stuck_encoder\[0\]\.t0_s: must be >= 0"),
    ({"stuck_encoder": [{"joint": "LF_KFE", "t0_s": 1.0, "until": 2.0}]},
     r"faults\.stuck_encoder\[0\]\.until: unknown key"),
    ({"imu_loss": 3.0}, r"faults\.imu_loss: expected a table"),
])
def test_config_errors_name_the_key(anymal: RobotDescription, data: dict, match: str) -> None:
    with pytest.raises(FaultConfigError, match=match):
        FaultConfig.from_mapping(data, joint_names=anymal.joint_names,
                                 bus_names=[b.name for b in anymal.can.buses])


def test_scheduled_faults_check_joint_names(anymal: RobotDescription) -> None:
    cfg = FaultConfig.from_mapping({"stuck_encoder": [{"joint": "ARM_1", "t0_s": 0.0}]})
    with pytest.raises(FaultConfigError, match="ARM_1"):
        ScheduledFaults(cfg, anymal.joint_names)

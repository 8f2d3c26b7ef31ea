"""The driver's last clamp, frame accounting and error paths, over real python-can virtual buses.

The peer side is a second python-can bus on the same channels, sending and reading raw frames.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import can
import numpy as np
import pytest

from hal import codec
from hal.driver import ActuatorDriver
from hal.errors import BusError, HalTimeoutError
from hal.transport import TransportConfig, check_socketcan, close_buses, open_buses
from hal.types import JointCommand, JointMode


@pytest.fixture
def buses(anymal) -> Iterator[tuple[dict[str, can.BusABC], dict[str, can.BusABC]]]:
    cfg = TransportConfig("virtual", channel_prefix=f"d{uuid.uuid4().hex[:8]}-")
    mine, peer = open_buses(anymal, cfg), open_buses(anymal, cfg)
    try:
        yield mine, peer
    finally:
        close_buses(mine)
        close_buses(peer)


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout=0.0)) is not None:
        out.append(m)
    return out


def test_clamp_limits_and_nan_never_reaches_a_frame(anymal, buses) -> None:
    mine, peer = buses
    drv = ActuatorDriver(anymal, mine)
    cmd = JointCommand.zeros(anymal.n_joints, JointMode.PVT)
    cmd.q_ref[:] = 9.0          # beyond every joint limit
    cmd.tau_ff[:] = -500.0      # beyond τ̄
    cmd.kd[:] = 1e3
    cmd.tau_ff[4] = np.nan
    cmd.q_ref[5] = np.inf
    cmd.mode[6] = 9             # no such mode
    drv.send(cmd)
    frames = {}
    for name, bus in peer.items():
        for m in _drain(bus):
            kind, node = codec.classify(m.arbitration_id)
            assert kind is codec.FrameKind.COMMAND
            frames[(name, node)] = codec.decode_command(bytes(m.data))
    assert len(frames) == anymal.n_joints
    for a in anymal.can.actuators:
        f = frames[(a.bus, a.node_id)]
        j = a.joint_index
        if j in (4, 5, 6):
            assert f.mode == JointMode.DAMPING and f.tau_ff == 0.0 and f.q_ref == 0.0
            continue
        assert f.mode == JointMode.PVT
        assert f.q_ref == pytest.approx(anymal.q_max_rad[j], abs=2e-4)
        assert f.tau_ff == pytest.approx(-anymal.tau_max_Nm[j], abs=0.04)
        assert f.kd == pytest.approx(anymal.actuator.kd_max_Nms_rad, abs=0.05)
    assert drv.counters.nonfinite_commands == 3
    assert drv.counters.clamped > 0


def test_malformed_and_unknown_frames_are_counted_and_ignored(anymal, buses) -> None:
    mine, peer = buses
    drv = ActuatorDriver(anymal, mine)
    good = codec.encode_state(0.5, 0.1, 2.0, 40.0, 1, 0, 0)
    peer["can0"].send(can.Message(arbitration_id=codec.state_id(1), data=good,
                                  is_extended_id=False))
    peer["can0"].send(can.Message(arbitration_id=codec.state_id(2), data=good[:5],
                                  is_extended_id=False))          # short
    peer["can1"].send(can.Message(arbitration_id=0x3FF, data=b"\x00" * 8,
                                  is_extended_id=False))          # unknown id
    peer["can1"].send(can.Message(arbitration_id=codec.state_id(9), data=good,
                                  is_extended_id=False))          # no such node on can1
    peer["can2"].send(can.Message(arbitration_id=codec.IMU_QUAT_ID,
                                  data=codec.encode_imu_quat(0, 0, 0, 1),
                                  is_extended_id=False))          # IMU frame on a leg bus
    state, _ = drv.receive(timeout_s=0.0)
    lf_haa = anymal.joint_index("LF_HAA")
    lf_hfe = anymal.joint_index("LF_HFE")
    assert state.q[lf_haa] == pytest.approx(0.5, abs=2e-4)
    assert state.q[lf_hfe] == 0.0 and np.isinf(state.age_s[lf_hfe])
    assert drv.counters.malformed == {"can0": 1, "can1": 1, "can2": 1, "can3": 0, "can4": 0}
    assert drv.counters.unknown_node["can1"] == 1


def test_enable_timeout_names_the_silent_actuators(anymal, buses) -> None:
    mine, peer = buses
    drv = ActuatorDriver(anymal, mine)
    with pytest.raises(HalTimeoutError) as info:
        drv.enable(timeout_s=0.05)
    msg = str(info.value)
    assert "LF_HAA" in msg and "RH_KFE" in msg and "sim bank running" in msg
    # the CONTROL frames went out: one per actuator
    sent = sum(len(_drain(b)) for b in peer.values())
    assert sent == anymal.n_joints


def test_missing_bus_object_is_an_error(anymal, buses) -> None:
    mine, _ = buses
    partial = {k: v for k, v in mine.items() if k != "can3"}
    with pytest.raises(BusError, match="can3"):
        ActuatorDriver(anymal, partial)


def test_socketcan_refuses_with_a_clear_reason_here(anymal) -> None:
    problems = check_socketcan(anymal)
    if not problems:
        pytest.skip("this machine has SocketCAN interfaces can0..can4 up")
    with pytest.raises(BusError, match="SocketCAN not ready"):
        open_buses(anymal, TransportConfig("socketcan"))


def test_udp_multicast_refused_in_the_root_namespace(anymal) -> None:
    from hal.transport import in_private_network_namespace

    if in_private_network_namespace():
        pytest.skip("running inside a private network namespace")
    with pytest.raises(BusError, match="private network namespace"):
        open_buses(anymal, TransportConfig("udp_multicast"))

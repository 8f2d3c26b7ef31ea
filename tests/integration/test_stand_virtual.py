"""Acceptance (hal): the driver against the sim bank over the in-process virtual bus, lockstep.

The robot stands with joint PD and gravity feed-forward for 10 s; the base height stays within
5 mm of where it settles.
"""

from __future__ import annotations

import numpy as np
import pytest

from hal.driver import ActuatorDriver
from hal.sim.bank import BankConfig
from hal.types import JointCommand
from tests.integration.helpers import sim_bank_thread
from wbc.joint_pd import JointPdStand
from wbc.model import build_model

RATE_HZ = 400.0


@pytest.mark.slow
def test_stand_10s_with_joint_pd_over_virtual_can(anymal) -> None:
    rm = build_model(anymal)
    q_ref = rm.stand_at_height(rm.standing_height_m())
    ctrl = JointPdStand(rm, q_ref, list(rm.foot_contact_frame_ids))
    cfg = BankConfig(mode="lockstep", control_rate_hz=RATE_HZ,
                     initial_base_height_m=float(q_ref[2]) + 0.002,
                     initial_q_joints_rad=tuple(q_ref[7:]))
    with sim_bank_thread(anymal, cfg) as sim:
        drv = ActuatorDriver(anymal, sim.driver_buses)
        drv.receive(timeout_s=1.0)
        drv.send(JointCommand.damping(anymal.n_joints))
        drv.enable(timeout_s=2.0)
        heights = []
        for _k in range(int(10.0 * RATE_HZ)):
            state, imu = drv.receive(timeout_s=1.0)
            assert np.all(state.age_s < 0.5)
            heights.append(sim.bank.q_pin()[2])
            drv.send(ctrl.command(state))
        drv.send_stop()
        counters = drv.counters.as_dict()
    h = np.array(heights)
    settled = h[int(1.0 * RATE_HZ):]  # after 1 s
    assert settled.max() - settled.min() < 0.005, (settled.min(), settled.max())
    assert abs(settled.mean() - q_ref[2]) < 0.01
    assert counters["lost"] == 0
    assert counters["malformed"] == 0
    assert counters["state_frames"] >= 12 * 4000
    assert sim.bank.counters.lockstep_timeouts == 0
    assert imu.stamp_s > 0 and abs(np.linalg.norm(imu.quat_xyzw) - 1) < 1e-3


@pytest.mark.slow
def test_kinova_variant_stands_over_virtual_can(anymal_kinova) -> None:
    """The arm's six actuators (bus can5) run through the same driver and sim bank."""
    desc = anymal_kinova
    rm = build_model(desc)
    q_ref = rm.stand_at_height(rm.standing_height_m())
    ctrl = JointPdStand(rm, q_ref, list(rm.foot_contact_frame_ids))
    with sim_bank_thread(desc, BankConfig(initial_q_joints_rad=tuple(q_ref[7:]))) as sim:
        drv = ActuatorDriver(desc, sim.driver_buses)
        drv.receive(timeout_s=1.0)
        drv.enable(timeout_s=2.0)
        heights = []
        for _ in range(int(3.0 * RATE_HZ)):
            state, _ = drv.receive(timeout_s=1.0)
            heights.append(sim.bank.q_pin()[2])
            drv.send(ctrl.command(state))
        counters = drv.counters.as_dict()
    assert desc.n_joints == 18 and counters["lost"] == 0
    arm = [desc.joint_index(f"j2s6s200_joint_{i}") for i in range(1, 7)]
    assert np.all(np.abs(state.q[arm] - q_ref[7:][arm]) < 0.05)
    h = np.array(heights[int(RATE_HZ):])
    assert h.max() - h.min() < 0.005


def test_stand_over_socketcan_vcan_where_the_kernel_has_it(anymal) -> None:
    """The same stand over SocketCAN vcan0..vcan4 (deploy/setup_can.sh --vcan)."""
    from hal.sim.bank import SimBank
    from hal.sim.inprocess import bank_thread
    from hal.transport import TransportConfig, check_socketcan, close_buses, open_buses

    problems = check_socketcan(anymal, prefix="v")
    if problems:
        pytest.skip("needs SocketCAN vcan0..vcan4: " + "; ".join(problems))
    cfg = TransportConfig("socketcan", channel_prefix="v")
    rm = build_model(anymal)
    q_ref = rm.stand_at_height(rm.standing_height_m())
    ctrl = JointPdStand(rm, q_ref, list(rm.foot_contact_frame_ids))
    bank_buses, drv_buses = open_buses(anymal, cfg), open_buses(anymal, cfg)
    try:
        bank = SimBank(anymal, bank_buses, BankConfig(initial_q_joints_rad=tuple(q_ref[7:])))
        with bank_thread(bank):
            drv = ActuatorDriver(anymal, drv_buses)
            drv.receive(timeout_s=1.0)
            drv.enable(timeout_s=2.0)
            heights = []
            for _ in range(int(3.0 * RATE_HZ)):
                state, _ = drv.receive(timeout_s=1.0)
                heights.append(bank.q_pin()[2])
                drv.send(ctrl.command(state))
    finally:
        close_buses(drv_buses)
        close_buses(bank_buses)
    h = np.array(heights[int(RATE_HZ):])
    assert h.max() - h.min() < 0.005
    assert drv.counters.lost.sum() == 0

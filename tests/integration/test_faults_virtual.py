"""Acceptance (hal): each fault the sim bank injects is detected and counted by the driver.

In-process, lockstep, over virtual CAN buses; the robot stands with joint PD meanwhile.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hal.driver import ActuatorDriver, BusHealth
from hal.sim.actuators import ActuatorBankOptions
from hal.sim.bank import BankConfig, SimBank
from hal.sim.faults import FaultConfig, total_counts
from hal.types import ErrorBits, JointCommand, StatusBits
from tests.integration.helpers import sim_bank_thread
from wbc.joint_pd import JointPdStand
from wbc.model import build_model

RATE_HZ = 400.0


def run_with_faults(desc: Any, faults: dict[str, Any], seconds: float = 1.5,
                    options: ActuatorBankOptions | None = None,
                    ref_offset: dict[str, float] | None = None
                    ) -> tuple[ActuatorDriver, SimBank, list[dict[str, Any]]]:
    rm = build_model(desc)
    q_ref = rm.stand_at_height(rm.standing_height_m())
    ctrl = JointPdStand(rm, q_ref, list(rm.foot_contact_frame_ids))
    cfg = BankConfig(
        mode="lockstep", control_rate_hz=RATE_HZ, lockstep_timeout_s=0.005,
        initial_base_height_m=float(q_ref[2]) + 0.002, initial_q_joints_rad=tuple(q_ref[7:]),
        faults=FaultConfig.from_mapping(faults, joint_names=desc.joint_names,
                                        bus_names=[b.name for b in desc.can.buses]),
        actuator_options=options or ActuatorBankOptions(), seed=7)
    trace: list[dict[str, Any]] = []
    with sim_bank_thread(desc, cfg) as sim:
        drv = ActuatorDriver(desc, sim.driver_buses, silence_timeout_s=0.05)
        drv.receive(timeout_s=1.0)
        drv.send(JointCommand.damping(desc.n_joints))
        drv.enable(timeout_s=2.0)
        for k in range(int(seconds * RATE_HZ)):
            state, _imu = drv.receive(timeout_s=0.01)
            cmd = ctrl.command(state)
            if ref_offset and k > 0.3 * RATE_HZ:
                for j, off in ref_offset.items():
                    cmd.q_ref[desc.joint_index(j)] += off
            trace.append({"t": sim.bank.t_s, "health": dict(drv.health),
                          "status": state.status.copy(), "error": state.error.copy()})
            drv.send(cmd)
        bank = sim.bank
    return drv, bank, trace


@pytest.mark.slow
def test_dropped_state_frames_are_counted_as_lost(anymal) -> None:
    drv, bank, _ = run_with_faults(anymal, {"drop_outgoing": 0.02})
    inj = total_counts(list(bank.injectors.values())).outgoing
    lost = int(drv.counters.lost.sum())
    assert inj.dropped > 0
    assert 0 < lost <= inj.dropped
    assert drv.counters.malformed == dict.fromkeys(drv.buses, 0)


@pytest.mark.slow
def test_truncated_frames_are_counted_malformed_and_never_used(anymal) -> None:
    drv, bank, _ = run_with_faults(anymal, {"corrupt_outgoing": 0.02,
                                            "corrupt_kind": "truncate",
                                            "corrupt_incoming": 0.02})
    counts = total_counts(list(bank.injectors.values()))
    assert counts.outgoing.corrupted_truncate > 0
    # every truncated frame that reached the driver was counted (the last period's frames,
    # sent after the driver's final receive, may not have)
    malformed = sum(drv.counters.malformed.values())
    assert counts.outgoing.corrupted_truncate - 15 <= malformed
    assert malformed <= counts.outgoing.corrupted_truncate
    assert counts.incoming.corrupted_truncate > 0
    assert bank.counters.rx_malformed == counts.incoming.corrupted_truncate
    assert bank.actuators.invalid_commands.sum() == 0  # never decoded into a command
    assert np.all(np.isfinite(drv.state.q))


@pytest.mark.slow
def test_delayed_frames_are_counted_late(anymal) -> None:
    drv, bank, _ = run_with_faults(anymal, {"delay_outgoing": 0.02, "delay_ticks": 2})
    inj = total_counts(list(bank.injectors.values())).outgoing
    assert inj.delayed > 0
    assert drv.counters.late.sum() > 0
    assert drv.counters.lost.sum() > 0  # the late frame did not answer in time


@pytest.mark.slow
def test_bus_off_is_detected_and_recovers(anymal) -> None:
    drv, bank, trace = run_with_faults(
        anymal, {"bus_off": {"bus": "can2", "t0_s": 0.5, "t1_s": 0.7}})
    assert drv.counters.bus_silent_events["can2"] >= 1
    assert drv.counters.bus_recoveries["can2"] >= 1
    # (silence is judged on the wall clock: a loaded machine may add one elsewhere)
    others = [v for b, v in drv.counters.bus_silent_events.items() if b != "can2"]
    assert drv.counters.bus_silent_events["can2"] >= max(others)
    lh = [anymal.joint_index(j) for j in ("LH_HAA", "LH_HFE", "LH_KFE")]
    others = [i for i in range(anymal.n_joints) if i not in lh]
    assert np.all(drv.counters.lost[lh] > 0)
    # other buses: at most a tick or two lost to the lockstep timeout around the outage
    assert drv.counters.lost[lh].min() > 10 * drv.counters.lost[others].max()
    assert trace[-1]["health"]["can2"] is BusHealth.OK
    # the LH actuators' own watchdog tripped while their commands were gone
    assert np.all(bank.actuators.watchdog_trips[lh] >= 1)


@pytest.mark.slow
def test_actuator_fault_reported_with_emcy(anymal) -> None:
    drv, _bank, _ = run_with_faults(
        anymal, {"actuator": [{"joint": "LF_KFE", "t_s": 0.5, "kind": "internal"}]})
    j = anymal.joint_index("LF_KFE")
    assert drv.state.status[j] & StatusBits.FAULT
    assert drv.state.error[j] & ErrorBits.INTERNAL
    assert drv.counters.emcy[j] >= 1
    assert [e.joint for e in drv.emcy_events] == ["LF_KFE"]
    assert drv.faulted_joints() == ["LF_KFE"]


@pytest.mark.slow
def test_stuck_encoder_latches_encoder_fault(anymal) -> None:
    drv, _bank, _ = run_with_faults(
        anymal, {"stuck_encoder": [{"joint": "RH_HFE", "t0_s": 0.2}]},
        options=ActuatorBankOptions(encoder_plausibility_rad=0.005),
        ref_offset={"RH_HFE": 0.05})
    j = anymal.joint_index("RH_HFE")
    assert drv.state.error[j] & ErrorBits.ENCODER
    assert drv.faulted_joints() == ["RH_HFE"]


@pytest.mark.slow
def test_imu_loss_is_detected(anymal) -> None:
    drv, _bank, trace = run_with_faults(anymal, {"imu_loss": {"t0_s": 0.5, "t1_s": 1.0}})
    lost_ticks = drv.counters.imu_lost
    assert 0.4 * RATE_HZ <= lost_ticks <= 0.6 * RATE_HZ
    assert drv.counters.bus_silent_events["can4"] >= 1
    assert trace[-1]["health"]["can4"] is BusHealth.OK

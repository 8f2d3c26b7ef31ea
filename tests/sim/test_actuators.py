"""The simulated joint drives: impedance law, bandwidth, saturation, thermal, watchdog, faults."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hal.codec import ControlCode, EmcyCode, NmtState
from hal.description import RobotDescription
from hal.sim.actuators import ActuatorBank, ActuatorBankOptions, ActuatorFaultKind
from hal.types import ErrorBits, JointMode, StatusBits

DT = 0.0005


def cmd(mode: JointMode = JointMode.PVT, q_ref: float = 0.0, dq_ref: float = 0.0,
        tau_ff: float = 0.0, kp: float = 0.0, kd: float = 0.0, counter: int = 0) -> dict:
    return {"mode": int(mode), "q_ref": q_ref, "dq_ref": dq_ref, "tau_ff": tau_ff, "kp": kp,
            "kd": kd, "counter": counter}


def enabled_bank(desc: RobotDescription, dt: float = DT, **opts: object) -> ActuatorBank:
    bank = ActuatorBank(desc, dt, ActuatorBankOptions(**opts))  # type: ignore[arg-type]
    bank.control(ControlCode.ENABLE, seq=1, t_s=0.0)
    assert all(bank.nmt_state(i) is NmtState.ENABLED for i in range(bank.n))
    return bank


def with_actuator(desc: RobotDescription, **changes: float) -> RobotDescription:
    return dataclasses.replace(desc, actuator=dataclasses.replace(desc.actuator, **changes))


def test_impedance_law_values(anymal: RobotDescription) -> None:
    bank = enabled_bank(anymal)
    n = bank.n
    a = math.exp(-2 * math.pi * anymal.actuator.torque_bandwidth_Hz * DT)
    q = np.linspace(-0.3, 0.3, n)
    dq = np.linspace(-1.0, 1.0, n)
    bank.apply_command(0, cmd(JointMode.PVT, q_ref=0.1, dq_ref=0.5, tau_ff=1.5, kp=40.0, kd=2.0),
                       0.0)
    bank.apply_command(1, cmd(JointMode.DAMPING, q_ref=1.0, tau_ff=3.0, kp=100.0, kd=3.0), 0.0)
    bank.apply_command(2, cmd(JointMode.OFF, tau_ff=5.0, kp=100.0, kd=3.0), 0.0)
    expected = np.zeros(n)
    expected[0] = 1.5 + 40.0 * (0.1 - q[0]) + 2.0 * (0.5 - dq[0])
    expected[1] = -3.0 * dq[1]
    tau = bank.step(q, dq, 0.0).copy()
    np.testing.assert_allclose(tau, (1 - a) * expected, rtol=1e-12, atol=1e-15)
    for k in range(1, 90):  # 45 ms: within the watchdog timeout
        tau = bank.step(q, dq, k * DT)
    np.testing.assert_allclose(tau, expected * (1 - a ** 90), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(bank.tau_measured, tau)
    s = bank.state(0)
    assert s.tau == pytest.approx(tau[0])
    assert s.q == q[0] and s.dq == dq[0]
    assert s.status == StatusBits.ENABLED and s.error == 0


def test_disabled_gives_zero_torque(anymal: RobotDescription) -> None:
    bank = ActuatorBank(anymal, DT)
    bank.apply_command(0, cmd(tau_ff=10.0), 0.0)
    for k in range(50):
        tau = bank.step(np.zeros(bank.n), np.ones(bank.n), k * DT)
    assert np.all(tau == 0.0)
    assert bank.nmt_state(0) is NmtState.DISABLED
    assert bank.state(0).counter == 0  # echoed even while disabled
    assert bank.state(0).status == 0


def test_torque_bandwidth_time_constant(anymal: RobotDescription) -> None:
    dt = 1e-5
    bank = enabled_bank(anymal, dt)
    bank.apply_command(3, cmd(tau_ff=10.0), 0.0)
    f = anymal.actuator.torque_bandwidth_Hz
    time_constant = 1.0 / (2 * math.pi * f)
    z = np.zeros(bank.n)
    taus = []
    for k in range(int(5 * time_constant / dt)):
        taus.append(bank.step(z, z, k * dt)[3])
    taus_a = np.array(taus)
    t_end = dt * np.arange(1, len(taus) + 1)
    np.testing.assert_allclose(taus_a, 10.0 * (1 - np.exp(-t_end / time_constant)), rtol=1e-9)
    t63 = t_end[np.argmax(taus_a >= 10.0 * (1 - math.exp(-1)))]
    assert t63 == pytest.approx(time_constant, abs=dt)


def test_saturation_flag(anymal: RobotDescription) -> None:
    bank = enabled_bank(anymal)
    tmax = anymal.tau_max_Nm[0]
    z = np.zeros(bank.n)
    bank.apply_command(0, cmd(q_ref=0.5, kp=400.0, tau_ff=tmax), 0.0)  # 200 + 40 N·m wanted
    bank.apply_command(1, cmd(tau_ff=tmax - 1.0), 0.0)
    for k in range(90):
        tau = bank.step(z, z, k * DT)
    assert tau[0] == pytest.approx(tmax, rel=1e-9) and tau[0] <= tmax
    assert bank.status[0] & StatusBits.SATURATED
    assert not bank.status[1] & StatusBits.SATURATED
    assert tau[1] == pytest.approx(tmax - 1.0)
    bank.apply_command(0, cmd(tau_ff=-5.0, counter=1), 90 * DT)
    bank.step(z, z, 90 * DT)
    assert not bank.status[0] & StatusBits.SATURATED


def test_thermal_rise_to_steady_state(anymal: RobotDescription) -> None:
    desc = with_actuator(anymal, thermal_time_constant_s=0.5)
    dt = 0.001
    bank = enabled_bank(desc, dt)
    p = desc.actuator
    tau_c = 20.0
    power = (tau_c / p.torque_constant_Nm_A) ** 2 * p.winding_resistance_Ohm
    d_t_ss = power * p.thermal_resistance_K_W
    assert p.ambient_temperature_C + d_t_ss < p.max_temperature_C
    z = np.zeros(bank.n)
    temps = []
    for k in range(int(10 * 0.5 / dt)):
        if k % 20 == 0:
            bank.apply_command(0, cmd(tau_ff=tau_c, counter=k % 256), k * dt)
        bank.step(z, z, k * dt)
        temps.append(bank.temperature_C[0])
    rise = np.array(temps) - p.ambient_temperature_C
    # one time constant: 63 % of the steady rise (the torque filter lags by ~0.6 ms)
    assert rise[int(0.5 / dt) - 1] == pytest.approx(d_t_ss * (1 - math.exp(-1)), rel=5e-3)
    assert rise[-1] == pytest.approx(d_t_ss * (1 - math.exp(-10)), rel=1e-3)
    assert np.all(np.diff(rise) > 0)
    assert bank.temperature_C[1] == p.ambient_temperature_C
    assert bank.nmt_state(0) is NmtState.ENABLED


def test_overtemperature_latch_and_reset(anymal: RobotDescription) -> None:
    desc = with_actuator(anymal, thermal_time_constant_s=0.2)
    dt = 0.001
    bank = enabled_bank(desc, dt, fault_damping_Nms_rad=3.0)
    p = desc.actuator
    z = np.zeros(bank.n)
    dq = np.full(bank.n, 0.5)
    t = 0.0
    k = 0
    # full torque: the steady rise (~170 K) is above the limit
    while bank.nmt_state(0) is not NmtState.FAULT:
        bank.apply_command(0, cmd(tau_ff=40.0, counter=k % 256), t)
        bank.step(z, z, t)
        t += dt
        k += 1
        assert t < 2.0, "never tripped"
    assert bank.temperature_C[0] > p.max_temperature_C
    assert bank.error[0] & ErrorBits.OVERTEMPERATURE
    assert bank.status[0] & StatusBits.FAULT and not bank.status[0] & StatusBits.ENABLED
    events = [e for e in bank.pending_emcy() if e.node_index == 0]  # others: watchdog
    assert [(e.node_index, e.error_code) for e in events] == [(0, EmcyCode.OVERTEMPERATURE)]
    assert events[0].error_bits & ErrorBits.OVERTEMPERATURE
    assert bank.pending_emcy() == []
    # reset while still hot: it latches again at the next step
    bank.control(ControlCode.RESET_FAULT, 4, t, index=0)
    assert bank.nmt_state(0) is NmtState.DISABLED and bank.error[0] == 0
    bank.step(z, z, t)
    t += dt
    assert bank.temperature_C[0] > p.max_temperature_C
    assert bank.nmt_state(0) is NmtState.FAULT
    assert [e.error_code for e in bank.pending_emcy()] == [EmcyCode.NO_ERROR,
                                                           EmcyCode.OVERTEMPERATURE]
    # in FAULT: damping with the fault gain, commands ignored, ENABLE/DISABLE ignored
    for _ in range(50):
        bank.apply_command(0, cmd(tau_ff=40.0, counter=1), t)
        bank.control(ControlCode.ENABLE, 2, t, index=0)
        bank.control(ControlCode.DISABLE, 3, t, index=0)
        tau = bank.step(z, dq, t)
        t += dt
    assert tau[0] == pytest.approx(-3.0 * 0.5, rel=1e-6)
    assert bank.nmt_state(0) is NmtState.FAULT
    # cool down (zero velocity: no damping torque, no heat), then reset
    while bank.temperature_C[0] > p.max_temperature_C - 10.0:
        bank.step(z, z, t)
        t += dt
    bank.control(ControlCode.RESET_FAULT, 5, t, index=0)
    bank.step(z, z, t)
    assert bank.nmt_state(0) is NmtState.DISABLED and bank.error[0] == 0
    # a command alone does not drive torque: ENABLE is needed again
    for _ in range(20):
        bank.apply_command(0, cmd(tau_ff=5.0, counter=7), t)
        tau = bank.step(z, z, t)
        t += dt
    assert tau[0] == pytest.approx(0.0, abs=1e-9)
    bank.control(ControlCode.ENABLE, 6, t, index=0)
    for _ in range(20):
        bank.apply_command(0, cmd(tau_ff=5.0, counter=8), t)
        tau = bank.step(z, z, t)
        t += dt
    assert bank.nmt_state(0) is NmtState.ENABLED
    assert tau[0] == pytest.approx(5.0, rel=1e-6)
    assert bank.state(0).counter == 8
    assert bank.control_seq[0] == 6


def test_watchdog_trips_after_timeout_and_clears_on_resume(anymal: RobotDescription) -> None:
    bank = enabled_bank(anymal, safe_damping_Nms_rad=2.5)
    timeout = anymal.actuator.watchdog_timeout_s
    assert timeout == 0.05
    z = np.zeros(bank.n)
    dq = np.full(bank.n, -2.0)
    for i in range(bank.n):
        bank.apply_command(i, cmd(tau_ff=1.0, counter=9), 0.0)
    k = 0
    while k * DT <= timeout:
        bank.step(z, dq, k * DT)
        assert bank.nmt_state(0) is NmtState.ENABLED, f"tripped early at {k * DT} s"
        k += 1
    assert bank.pending_emcy() == []
    tau = bank.step(z, dq, k * DT)
    assert all(bank.nmt_state(i) is NmtState.WATCHDOG_DAMPING for i in range(bank.n))
    st = bank.state(0)
    assert st.status == StatusBits.ENABLED | StatusBits.WATCHDOG
    assert st.error == ErrorBits.WATCHDOG
    events = bank.pending_emcy()
    assert sorted(e.node_index for e in events) == list(range(bank.n))
    assert {e.error_code for e in events} == {0x8130}
    assert np.all(bank.watchdog_trips == 1)
    for _ in range(100):
        k += 1
        tau = bank.step(z, dq, k * DT)
    np.testing.assert_allclose(tau, 2.5 * 2.0, rtol=1e-9)
    # commands resume on joint 4 only: it goes back to ENABLED, the others stay in damping
    bank.apply_command(4, cmd(tau_ff=-1.0, counter=10), k * DT)
    assert bank.nmt_state(4) is NmtState.ENABLED and bank.nmt_state(5) is NmtState.WATCHDOG_DAMPING
    assert bank.state(4).error == 0
    assert [(e.node_index, e.error_code) for e in bank.pending_emcy()] == [(4, EmcyCode.NO_ERROR)]
    for _ in range(80):
        k += 1
        bank.apply_command(4, cmd(tau_ff=-1.0, counter=10), k * DT)
        tau = bank.step(z, dq, k * DT)
    assert tau[4] == pytest.approx(-1.0, rel=1e-6)
    assert bank.state(4).status == StatusBits.ENABLED
    # DISABLE from watchdog damping
    bank.control(ControlCode.DISABLE, 11, k * DT, index=5)
    assert bank.nmt_state(5) is NmtState.DISABLED and bank.error[5] == 0


def test_enable_without_commands_trips_from_enable_time(anymal: RobotDescription) -> None:
    bank = ActuatorBank(anymal, DT)
    z = np.zeros(bank.n)
    bank.apply_command(0, cmd(tau_ff=9.0), 0.0)  # stale by the time of ENABLE
    t_en = 1.0
    bank.control(ControlCode.ENABLE, 1, t_en)
    tau = bank.step(z, z, t_en)
    assert tau[0] == 0.0  # the stale command was dropped to OFF
    bank.step(z, z, t_en + 0.049)
    assert bank.nmt_state(0) is NmtState.ENABLED
    bank.step(z, z, t_en + 0.051)
    assert bank.nmt_state(0) is NmtState.WATCHDOG_DAMPING


@pytest.mark.parametrize("field,value", [
    ("q_ref", math.nan), ("q_ref", 5.0), ("dq_ref", math.inf), ("dq_ref", 20.0),
    ("tau_ff", 41.0), ("tau_ff", -math.inf), ("kp", -1.0), ("kp", 600.0), ("kd", 13.0),
    ("kd", math.nan), ("mode", 7), ("mode", 1.5), ("counter", -1), ("counter", 2.5),
    ("q_ref", "x"),
])
def test_invalid_command_rejected_and_counted(anymal: RobotDescription, field: str,
                                              value: object) -> None:
    bank = enabled_bank(anymal)
    z = np.zeros(bank.n)
    assert bank.apply_command(2, cmd(tau_ff=2.0, counter=3), 0.0)
    bad = cmd(tau_ff=-2.0, counter=4)
    bad[field] = value
    assert not bank.apply_command(2, bad, 0.001)
    assert bank.invalid_commands[2] == 1 and bank.invalid_commands.sum() == 1
    assert bank.accepted_commands[2] == 1
    for k in range(80):  # 41 ms after the last valid command: no watchdog yet
        tau = bank.step(z, z, 0.001 + k * DT)
    assert tau[2] == pytest.approx(2.0, rel=1e-6)  # previous command still in effect
    s = bank.state(2)
    assert s.counter == 3 and s.error == ErrorBits.COMMAND_INVALID
    assert bank.nmt_state(2) is NmtState.ENABLED
    assert bank.pending_emcy() == []  # no EMCY for a rejected command
    # a second bad one: counted; a valid one clears the bit
    assert not bank.apply_command(2, bad, 0.01)
    assert bank.invalid_commands[2] == 2 and bank.error[2] == ErrorBits.COMMAND_INVALID
    assert bank.apply_command(2, cmd(counter=5), 0.02)
    assert bank.error[2] == 0 and bank.counter[2] == 5


def test_limits_accept_fixed_point_rounding(anymal: RobotDescription) -> None:
    bank = enabled_bank(anymal)
    tmax = anymal.tau_max_Nm[0]
    assert bank.apply_command(0, cmd(q_ref=anymal.q_max_rad[0] + 1e-5, tau_ff=tmax + 1e-4,
                                     kp=anymal.actuator.kp_max_Nm_rad, kd=0.0), 0.0)
    assert bank.invalid_commands[0] == 0


def test_missing_field_is_a_programming_error(anymal: RobotDescription) -> None:
    bank = enabled_bank(anymal)
    c = cmd()
    del c["kd"]
    with pytest.raises(KeyError, match="kd"):
        bank.apply_command(0, c, 0.0)


def test_invalid_control_code_rejected(anymal: RobotDescription) -> None:
    bank = ActuatorBank(anymal, DT)
    bank.control(9, 1, 0.0, index=[1, 2])
    assert list(bank.invalid_commands[:4]) == [0, 1, 1, 0]
    assert bank.error[1] == ErrorBits.COMMAND_INVALID
    assert bank.nmt_state(1) is NmtState.DISABLED
    bank.control(ControlCode.RESET_FAULT, 2, 0.0, index=1)
    assert bank.error[1] == 0


@pytest.mark.parametrize("kind", list(ActuatorFaultKind))
def test_injected_fault_latches_until_reset(anymal: RobotDescription,
                                            kind: ActuatorFaultKind) -> None:
    bank = enabled_bank(anymal)
    z = np.zeros(bank.n)
    dq = np.full(bank.n, 1.0)
    for i in range(bank.n):
        bank.apply_command(i, cmd(tau_ff=3.0), 0.0)
    bank.inject_fault(7, kind, 0.001)
    events = bank.pending_emcy()
    assert [(e.node_index, e.error_code, e.error_bits) for e in events] == [
        (7, kind.emcy_code, kind.error_bit)]
    for k in range(100):
        for i in range(bank.n):
            bank.apply_command(i, cmd(tau_ff=3.0, counter=k), k * DT)
        tau = bank.step(z, dq, k * DT)
    assert tau[7] == pytest.approx(-2.0, rel=1e-6)  # default fault damping 2 N·m·s/rad
    assert tau[6] == pytest.approx(3.0, rel=1e-6)
    assert bank.state(7).status == StatusBits.FAULT
    assert bank.state(7).error == kind.error_bit
    bank.control(ControlCode.ENABLE, 1, 0.05, index=7)
    assert bank.nmt_state(7) is NmtState.FAULT
    bank.control(ControlCode.RESET_FAULT, 2, 0.05, index=7)
    assert bank.nmt_state(7) is NmtState.DISABLED and bank.error[7] == 0
    bank.control(ControlCode.ENABLE, 3, 0.05, index=7)
    bank.apply_command(7, cmd(tau_ff=3.0, counter=1), 0.05)
    for k in range(100):
        tau = bank.step(z, z, 0.05 + k * DT / 10)
    assert tau[7] == pytest.approx(3.0, rel=1e-6)


def test_fault_from_watchdog_damping(anymal: RobotDescription) -> None:
    bank = enabled_bank(anymal)
    z = np.zeros(bank.n)
    bank.step(z, z, 0.06)
    assert bank.nmt_state(0) is NmtState.WATCHDOG_DAMPING
    bank.inject_fault(0, ActuatorFaultKind.INTERNAL, 0.06)
    assert bank.nmt_state(0) is NmtState.FAULT
    assert bank.error[0] == ErrorBits.INTERNAL  # WATCHDOG bit replaced by the fault
    bank.apply_command(0, cmd(), 0.07)  # a valid command does not clear a fault
    assert bank.nmt_state(0) is NmtState.FAULT


def test_stuck_encoder_freezes_reading_and_latches_on_implausibility(
        anymal: RobotDescription) -> None:
    bank = enabled_bank(anymal, encoder_plausibility_rad=0.02)
    n = bank.n
    q = np.full(n, 0.2)
    dq = np.zeros(n)
    bank.apply_command(5, cmd(q_ref=0.2, kp=100.0), 0.0)
    bank.step(q, dq, 0.0)
    bank.stick_encoder(5, True)
    bank.stick_encoder(5, True)  # idempotent: keeps the first frozen value
    t = 0.0
    for k in range(1, 60):
        t = k * DT
        q[:] = 0.2 + 0.0005 * k  # the joint moves 0.5 mrad a step
        dq[:] = 1.0
        bank.apply_command(5, cmd(q_ref=0.2, kp=100.0, counter=k), t)
        tau = bank.step(q, dq, t)
        st = bank.state(5)
        assert st.q == 0.2 and st.dq == 0.0
        assert bank.state(4).q == q[4]
        if 0.0005 * k <= 0.02:
            assert bank.nmt_state(5) is NmtState.ENABLED
            # the law sees the frozen reading: no restoring torque
            assert abs(tau[5]) < 1e-9
        else:
            assert bank.nmt_state(5) is NmtState.FAULT
            assert st.error == ErrorBits.ENCODER
    assert [e.error_code for e in bank.pending_emcy()] == [EmcyCode.ENCODER]
    # released but still latched; reset clears it
    bank.stick_encoder(5, False)
    bank.step(q, dq, t + DT)
    assert bank.nmt_state(5) is NmtState.FAULT
    assert bank.state(5).q == q[5]
    bank.control(ControlCode.RESET_FAULT, 1, t + DT, index=5)
    bank.step(q, dq, t + 2 * DT)
    assert bank.nmt_state(5) is NmtState.DISABLED


def test_stuck_encoder_without_check_only_freezes(anymal: RobotDescription) -> None:
    bank = enabled_bank(anymal, encoder_plausibility_rad=None)
    q = np.zeros(bank.n)
    bank.step(q, q, 0.0)
    bank.stick_encoder(0, True)
    bank.step(q + 1.0, q, 0.001)
    assert bank.state(0).q == 0.0 and bank.nmt_state(0) is NmtState.ENABLED


def test_torque_noise_seeded(anymal: RobotDescription) -> None:
    with pytest.raises(ValueError, match="rng"):
        ActuatorBank(anymal, DT, ActuatorBankOptions(torque_noise_std_Nm=0.1))
    bank = ActuatorBank(anymal, DT, ActuatorBankOptions(torque_noise_std_Nm=0.1),
                        rng=np.random.default_rng(3))
    bank.control(ControlCode.ENABLE, 1, 0.0)
    z = np.zeros(bank.n)
    samples = []
    for k in range(2000):
        bank.apply_command(0, cmd(tau_ff=1.0), k * DT)
        tau = bank.step(z, z, k * DT)
        samples.append(bank.tau_measured[0] - tau[0])
    assert np.std(samples) == pytest.approx(0.1, rel=0.05)
    assert tau[0] == pytest.approx(1.0)


def test_bad_options_name_the_field(anymal: RobotDescription) -> None:
    with pytest.raises(ValueError, match="safe_damping_Nms_rad"):
        ActuatorBankOptions(safe_damping_Nms_rad=-1.0)
    with pytest.raises(ValueError, match="encoder_plausibility_rad"):
        ActuatorBankOptions(encoder_plausibility_rad=0.0)
    with pytest.raises(ValueError, match="dt_s"):
        ActuatorBank(anymal, 0.0)


def test_decoded_codec_frames_drive_the_bank(anymal: RobotDescription) -> None:
    from hal import codec

    bank = ActuatorBank(anymal, DT)
    ctl = codec.decode_control(codec.encode_control(int(ControlCode.ENABLE), 17))
    bank.control(ctl.code, ctl.seq, 0.0, index=3)
    assert bank.nmt_state(3) is NmtState.ENABLED and bank.control_seq[3] == 17
    q_stand = float(anymal.q_stand_rad[3])
    frame = codec.encode_command(int(JointMode.PVT), q_stand, 0.0, 4.0, 80.0, 2.0, 11)
    assert bank.apply_command(3, codec.decode_command(frame), 0.0)
    q = anymal.q_stand_rad.copy()
    z = np.zeros(bank.n)
    for k in range(60):
        bank.step(q, z, k * DT)
    s = bank.state(3)
    assert s.counter == 11 and s.tau == pytest.approx(4.0, abs=0.04)
    back = codec.decode_state(codec.encode_state(s.q, s.dq, s.tau, s.temperature_C, s.status,
                                                 s.counter, s.error))
    assert back.counter == 11 and back.status == StatusBits.ENABLED
    assert back.q == pytest.approx(q_stand, abs=1e-4)


def test_states_bulk_matches_state(anymal: RobotDescription) -> None:
    bank = enabled_bank(anymal)
    z = np.zeros(bank.n)
    bank.apply_command(0, cmd(tau_ff=39.0, q_ref=0.3, kp=400.0, counter=2),
                       0.0)
    bank.inject_fault(5, ActuatorFaultKind.INTERNAL, 0.0)
    for k in range(150):  # past the watchdog for the joints without commands
        bank.apply_command(0, cmd(tau_ff=39.0, q_ref=0.3, kp=400.0, counter=2), k * DT)
        bank.step(z + 0.01, z + 0.1, k * DT)
    bulk = bank.states()
    assert bulk == [bank.state(i) for i in range(bank.n)]
    assert bulk[0].status == StatusBits.ENABLED | StatusBits.SATURATED
    assert bulk[5].status == StatusBits.FAULT and bulk[5].nmt_state == NmtState.FAULT
    assert bulk[1].status == StatusBits.ENABLED | StatusBits.WATCHDOG
    np.testing.assert_array_equal(bank.status, [s.status for s in bulk])

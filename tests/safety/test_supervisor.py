"""The safety supervisor on plain data: latched faults, e-stop, the decision to lower."""

from __future__ import annotations

import numpy as np
import pytest

from hal.types import ImuSample, JointState, StatusBits
from safety.suf_worker import SufSample, SufWorker
from safety.supervisor import SafetyConfig, Severity, Supervisor


@pytest.fixture
def sup(anymal) -> Supervisor:
    return Supervisor(anymal.joint_names, anymal.tau_max_Nm, anymal.actuator.max_temperature_C,
                      SafetyConfig(startup_grace_s=0.0))


def fresh(n: int = 12) -> JointState:
    st = JointState.empty(n)
    st.age_s[:] = 0.001
    st.temperature_C[:] = 40.0
    return st


Q_LEVEL = np.array([0, 0, 0.48, 0, 0, 0, 1.0] + [0.0] * 12)


def suf(value: float, t: float) -> SufSample:
    return SufSample(value, np.array([0.0, 1.0, 0.0]), "optimal", t, ("LF_FOOT",), 1.0)


def test_nominal_tick_is_quiet(sup) -> None:
    v = sup.check(0.1, fresh(), ImuSample(), Q_LEVEL, np.full(12, 5.0), "STAND", suf(100, 0.1))
    assert not v.damping and v.request is None and v.events == []


def test_actuator_fault_latches_damping_until_reset(sup) -> None:
    st = fresh()
    st.status[4] = StatusBits.FAULT
    v = sup.check(1.0, st, ImuSample(), Q_LEVEL, None, "STAND")
    assert v.damping and "LH_HFE" in v.fault
    assert v.events[0].severity is Severity.FAULT
    # still latched after the actuator recovers, until an explicit reset
    assert sup.check(1.1, fresh(), ImuSample(), Q_LEVEL, None, "STAND").damping
    ok, _ = sup.reset(1.2)
    assert ok
    assert not sup.check(1.3, fresh(), ImuSample(), Q_LEVEL, None, "STAND").damping


def test_stale_actuator_is_a_fault(sup) -> None:
    st = fresh()
    st.age_s[7] = 0.2
    st.missed[7] = 19
    assert not sup.check(1.0, st, ImuSample(), Q_LEVEL, None, "ON_PRONGS").damping
    st.missed[7] = 20
    v = sup.check(1.0, st, ImuSample(), Q_LEVEL, None, "ON_PRONGS")
    assert v.damping and "RF_HFE" in v.fault


def test_tilt_means_falling(sup) -> None:
    q = Q_LEVEL.copy()
    angle = 0.8  # rad about x
    q[3:7] = [np.sin(angle / 2), 0, 0, np.cos(angle / 2)]
    v = sup.check(1.0, fresh(), ImuSample(), q, None, "STAND")
    assert v.damping and "tilted" in v.fault


def test_nan_state_is_a_fault(sup) -> None:
    q = Q_LEVEL.copy()
    q[2] = np.nan
    assert sup.check(1.0, fresh(), ImuSample(), q, None, "STAND").damping


def test_estop_latches(sup) -> None:
    sup.estop(2.0, "alice")
    v = sup.check(2.1, fresh(), ImuSample(), Q_LEVEL, None, "ON_PRONGS")
    assert v.damping and "alice" in v.fault


def test_low_suf_while_standing_requests_lowering(sup) -> None:
    v = sup.check(1.0, fresh(), ImuSample(), Q_LEVEL, None, "STAND", suf(10.0, 0.95))
    assert v.request == "lower" and not v.damping
    # the same SUF on the prongs is only a warning, and a stale SUF is ignored
    v = sup.check(1.0, fresh(), ImuSample(), Q_LEVEL, None, "ON_PRONGS", suf(10.0, 0.95))
    assert v.request is None
    v = sup.check(5.0, fresh(), ImuSample(), Q_LEVEL, None, "STAND", suf(10.0, 0.95))
    assert v.request is None


def test_sustained_torque_margin_requests_lowering(sup, anymal) -> None:
    tau = 0.95 * anymal.tau_max_Nm
    assert sup.check(1.0, fresh(), ImuSample(), Q_LEVEL, tau, "STAND").request is None
    assert sup.check(1.1, fresh(), ImuSample(), Q_LEVEL, tau, "STAND").request is None
    assert sup.check(1.25, fresh(), ImuSample(), Q_LEVEL, tau, "STAND").request == "lower"
    # a short peak does not
    assert sup.check(1.3, fresh(), ImuSample(), Q_LEVEL, 0.1 * tau, "STAND").request is None


def test_suf_worker_with_the_real_monitor(anymal) -> None:
    from suf.monitor import SufMonitor
    from wbc.model import build_model

    rm = build_model(anymal)
    worker = SufWorker(SufMonitor(rm), rate_hz=100.0)
    q = rm.stand_at_height(rm.standing_height_m())
    s = worker.compute_now(q, list(rm.foot_contact_frame_ids), 0.0)
    assert s.status == "optimal" and 50.0 < s.suf_N < 500.0
    worker.start()
    try:
        worker.submit(rm.q_on_prongs(), rm.contact_names, 1.0)
        for _ in range(200):
            latest = worker.latest()
            if latest is not None and latest.t_s == 1.0:
                break
            import time

            time.sleep(0.01)
        assert worker.latest() is not None and worker.latest().t_s == 1.0
        assert worker.latest().suf_N >= s.suf_N * 0.5
    finally:
        worker.stop()
    bad = worker.compute_now(np.full(rm.nq, np.nan), list(rm.foot_contact_frame_ids), 2.0)
    assert np.isnan(bad.suf_N) and bad.status.startswith("error")


def test_suf_process_worker_answers_without_blocking(anymal) -> None:
    import time

    from deploy.suf_host import suf_monitor
    from safety.suf_worker import SufProcessWorker
    from wbc.model import build_model

    rm = build_model(anymal)
    worker = SufProcessWorker("anymal_b", suf_monitor, rate_hz=100.0)
    worker.start()
    try:
        q = rm.q_on_prongs()
        deadline = time.monotonic() + 60
        t = 0.0
        while time.monotonic() < deadline:
            t += 0.02
            worker.submit(q, rm.contact_names, t)   # returns at once
            s = worker.latest()
            if s is not None:
                break
            time.sleep(0.02)
        assert s is not None and s.status == "optimal"
        assert abs(s.suf_N - 132.6) < 5.0  # the torso-push SUF on the prongs (docs/suf.md)
    finally:
        worker.stop()
    assert worker.stats.computed >= 1

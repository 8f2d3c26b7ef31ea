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


def _tilted(deg: float) -> np.ndarray:
    q = Q_LEVEL.copy()
    half = np.radians(deg) / 2.0
    q[3:7] = [np.sin(half), 0.0, 0.0, np.cos(half)]  # roll about x (quaternion x y z w)
    return q


def test_the_tilt_check_fires_after_a_controller_fault(sup) -> None:
    sup.latch_fault(1.0, "controller", "InfeasibleProblem: level 1")
    v = sup.pre_check(1.1, fresh(), ImuSample(), Q_LEVEL)
    assert v.damping and v.events == []  # nothing new while the robot is level
    v = sup.pre_check(1.2, fresh(), ImuSample(), _tilted(45.0))
    assert [e.source for e in v.events] == ["tilt"]  # seen on live data, reported once
    assert sup.latched.startswith("controller")  # the first fault stays latched
    assert sup.pre_check(1.3, fresh(), ImuSample(), _tilted(50.0)).events == []


def _support(value: float, direction, t: float, suf_n: float = 110.0) -> SufSample:
    d = np.asarray(direction, dtype=float)
    return SufSample(suf_n, np.array([1.0, 0.0, 0.0]), "optimal", t, ("LF_FOOT",), 1.0,
                     value, d / np.linalg.norm(d))


def test_a_push_near_the_rejectable_force_in_its_direction_lowers(sup) -> None:
    cfg = sup.cfg
    # a steady push at 60 % of the 120 N that can be rejected along +y: no lowering
    for k in range(40):
        t = 1.0 + k * 0.0025
        v = sup.post_check(t, None, "STAND", _support(120.0, [0, 1, 0], t), [0.0, 72.0, 0.0])
        assert v.request is None
    assert sup.push_ratio == pytest.approx(0.6)
    # at the threshold: lower, with the figures in the event
    t = 1.2
    v = sup.post_check(t, None, "STAND", _support(120.0, [0, 1, 0], t),
                       [0.0, cfg.push_lower_ratio * 120.0 + 1.0, 0.0])
    assert v.request == "lower" and v.events[0].source == "push"
    assert "120 N" in v.events[0].message


def test_a_rising_push_lowers_before_it_reaches_the_threshold(sup) -> None:
    cfg = sup.cfg
    rate = 100.0  # N/s
    requested = None
    for k in range(400):
        t = 1.0 + k * 0.0025
        f = rate * (t - 1.0)
        v = sup.post_check(t, None, "STAND", _support(120.0, [0, 1, 0], t), [0.0, f, 0.0])
        if v.request == "lower":
            requested = f
            break
    assert requested is not None
    # the trend looks push_horizon_s ahead: lowering starts about rate · horizon early
    early = cfg.push_lower_ratio * 120.0 - requested
    assert early == pytest.approx(rate * cfg.push_horizon_s, abs=8.0)


def test_the_push_check_ignores_small_pushes_other_phases_and_old_samples(sup) -> None:
    cfg = sup.cfg
    t = 2.0
    small = cfg.push_min_N - 1.0
    assert sup.post_check(t, None, "STAND", _support(10.0, [0, 1, 0], t),
                          [0.0, small, 0.0]).request is None
    assert sup.post_check(t, None, "ON_PRONGS", _support(120.0, [0, 1, 0], t),
                          [0.0, 110.0, 0.0]).request is None
    old = _support(120.0, [0, 1, 0], t - 1.0)
    assert sup.post_check(t, None, "STAND", old, [0.0, 110.0, 0.0]).request is None


def test_without_a_support_in_the_push_direction_the_suf_is_the_limit(sup) -> None:
    t = 3.0
    # the support was computed for +x; the push is along +y: judged against the SUF (50 N)
    v = sup.post_check(t, None, "STAND", _support(500.0, [1, 0, 0], t, suf_n=50.0),
                       [0.0, 40.0, 0.0])
    assert v.request == "lower" and "SUF" in v.events[0].message

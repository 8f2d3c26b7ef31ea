"""The external-wrench observer on the real pinocchio model: exact on static data, and what the
prongs leave observable.

Static data are built from the floating-base equations themselves: chosen foot (and prong)
forces and a chosen wrench on the base give the joint torques that hold the robot at rest
(``g = Sᵀτ + Σ J_cᵀ f_c + J_bᵀ w``); the observer, fed those torques, must return the wrench.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from hal.description import load_description
from wbc.external_wrench import ExternalWrenchObserver, ObserverConfig
from wbc.model import build_model

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
DT = 1.0 / 400.0


@pytest.fixture(scope="module")
def rm():
    return build_model(load_description("anymal_b"))


def _static_torques(rm, q, contact_forces, wrench_world):
    """Joint torques [N·m] that hold ``q`` at rest under the given forces (world)."""
    model, data = rm.model, rm.new_data()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    g = pin.computeGeneralizedGravity(model, data, q)
    tau_ext = np.zeros(model.nv)
    for name, f in contact_forces.items():
        fid = rm.contact_frame_ids([name])[0]
        tau_ext += pin.getFrameJacobian(model, data, fid, LWA)[:3].T @ f
    Jb = pin.getFrameJacobian(model, data, rm.base_frame_id, LWA)
    tau_ext += Jb.T @ wrench_world
    total = g - tau_ext  # = Sᵀ τ: the base rows must vanish at rest
    return total, tau_ext


def _run(obs, q, tau, contacts, prong_cmd=None, seconds=0.5):
    v = np.zeros(len(q) - 1)
    est = None
    for k in range(round(seconds / DT)):
        est = obs.update(q, v, tau, contacts, k * DT, prong_cmd)
    return est


def _balanced(rm, q, names, wrench_world):
    """Contact forces on ``names`` that balance weight and wrench (least squares), world."""
    model, data = rm.model, rm.new_data()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    g = pin.computeGeneralizedGravity(model, data, q)
    Jb = pin.getFrameJacobian(model, data, rm.base_frame_id, LWA)
    cols = [pin.getFrameJacobian(model, data, rm.contact_frame_ids([n])[0], LWA)[:3, :6].T
            for n in names]
    A = np.hstack(cols)
    rhs = g[:6] - (Jb.T @ wrench_world)[:6]
    f, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    return {n: f[3 * i:3 * i + 3] for i, n in enumerate(names)}


def test_standing_the_wrench_is_recovered_exactly(rm):
    q = rm.q_stand()
    feet = list(rm.foot_contact_frame_ids)
    w = np.array([35.0, -20.0, 5.0, 1.5, -2.0, 0.5])  # force [N], moment [N·m], world
    forces = _balanced(rm, q, feet, w)
    total, _ = _static_torques(rm, q, forces, w)
    assert np.abs(total[:6]).max() < 1e-6  # a static state: the base rows balance
    obs = ExternalWrenchObserver(rm, ObserverConfig(gain_1_s=50.0))
    est = _run(obs, q, total[6:], feet)
    assert est.valid and not est.prongs_assumed
    np.testing.assert_allclose(est.force_world_N, w[:3], atol=1e-3)
    np.testing.assert_allclose(est.moment_world_Nm, w[3:], atol=1e-3)
    np.testing.assert_allclose(est.observed_wrench_world, w, atol=1e-3)
    for f in feet:
        np.testing.assert_allclose(est.foot_forces_world_N[f], forces[f], atol=1e-3)


def test_the_estimate_follows_a_step_with_the_observer_time_constant(rm):
    q = rm.q_stand()
    feet = list(rm.foot_contact_frame_ids)
    w = np.array([40.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    rest = _static_torques(rm, q, _balanced(rm, q, feet, np.zeros(6)), np.zeros(6))[0][6:]
    pushed = _static_torques(rm, q, _balanced(rm, q, feet, w), w)[0][6:]
    cfg = ObserverConfig(gain_1_s=25.0)
    obs = ExternalWrenchObserver(rm, cfg)
    _run(obs, q, rest, feet, seconds=0.3)
    v = np.zeros(rm.nv)
    t0 = (round(0.3 / DT) - 1) * DT  # the last update of _run
    trace = []
    for k in range(1, 201):
        trace.append(obs.update(q, v, pushed, feet, t0 + k * DT).force_world_N[0])
    # first order, discrete: 1 − (1 − K dt)^k of the step after k ticks (≈ 1 − e^(−K t))
    k = np.arange(1, 201)
    np.testing.assert_allclose(trace, 40.0 * (1.0 - (1.0 - cfg.gain_1_s * DT) ** k), atol=1e-3)
    assert trace[round(0.2 / DT) - 1] > 0.99 * 40.0  # settled within 0.2 s


def test_on_the_prongs_only_the_moment_about_the_prong_line_is_observed(rm):
    q = rm.q_on_prongs()
    feet = list(rm.foot_contact_frame_ids)
    prongs = list(rm.prong_frame_ids)
    names = feet + prongs
    w = np.array([0.0, 60.0, 0.0, 0.0, 0.0, 0.0])  # a lateral push on the base origin
    forces = _balanced(rm, q, names, w)
    total, _ = _static_torques(rm, q, forces, w)
    assert np.abs(total[:6]).max() < 1e-6
    obs = ExternalWrenchObserver(rm, ObserverConfig(gain_1_s=50.0))
    # the true prong forces as the commanded ones: everything is recovered
    est = _run(obs, q, total[6:], names, {p: forces[p] for p in prongs})
    assert est.prongs_assumed
    np.testing.assert_allclose(est.force_world_N, w[:3], atol=1e-3)
    # commanded prong forces that ignore the push: the force is lost, the moment about the
    # prong line (roll, with the prongs on the base x axis) is not
    obs.reset()
    cmd = _balanced(rm, q, names, np.zeros(6))
    est = _run(obs, q, total[6:], names, {p: cmd[p] for p in prongs})
    data = rm.new_data()
    pin.framesForwardKinematics(rm.model, data, q)
    tips = [data.oMf[rm.contact_frame_ids([p])[0]].translation for p in prongs]
    axis = (tips[1] - tips[0]) / np.linalg.norm(tips[1] - tips[0])
    o_p = q[:3] - tips[0]
    true_line = float(axis @ (w[3:] + np.cross(o_p, w[:3])))
    assert abs(true_line) > 10.0  # the push does roll the robot
    np.testing.assert_allclose(est.observed_wrench_world[3:], true_line * axis, atol=1e-3)
    np.testing.assert_allclose(est.observed_wrench_world[:3], 0.0)
    # the push square to the prong line that has this moment: the lateral push itself
    np.testing.assert_allclose(est.line_push_world_N, w[:3], atol=1e-3)


def test_bad_input_keeps_the_estimate_and_restarts(rm):
    q = rm.q_stand()
    feet = list(rm.foot_contact_frame_ids)
    obs = ExternalWrenchObserver(rm)
    tau = _static_torques(rm, q, _balanced(rm, q, feet, np.zeros(6)), np.zeros(6))[0][6:]
    before = _run(obs, q, tau, feet).copy()
    bad = tau.copy()
    bad[3] = np.nan
    after = obs.update(q, np.zeros(rm.nv), bad, feet, 1.0)
    np.testing.assert_array_equal(after.force_world_N, before.force_world_N)
    assert obs.restarts == 1
    with pytest.raises(ValueError):
        ObserverConfig(gain_1_s=0.0)

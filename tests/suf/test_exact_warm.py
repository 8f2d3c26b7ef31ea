"""Warm-started exact SUF (suf.exact.WarmStart, SufMonitor across ticks) equals the cold one.

Sequences of nearby configurations of ANYmal B (torso push, 40 N·m legs): small joint motion,
lowering the base onto the prongs, contacts made and broken, a jump. Every warm answer is
compared with a cold solve of the same problem and, on some ticks, with an independent
brute-force feasibility LP (τ kept, W = [B  J_cᵀ], scipy/HiGHS).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _suf_models import bruteforce_static_feasible

from hal.description import load_description
from suf import ExactSolver
from suf.dense_lp import SupportDaqp
from suf.exact import WarmStart
from suf.lp import SupportLP
from suf.monitor import SufMonitor
from wbc.model import build_model

FEET = ("LF_FOOT", "LH_FOOT", "RF_FOOT", "RH_FOOT")
PRONGS = ("FRONT_PRONG", "HIND_PRONG")
REL = 1e-7


@pytest.fixture(scope="module")
def rm():
    return build_model(load_description("anymal_b"))


def _wiggle(q0: np.ndarray, k: int, amp: float = 0.01) -> np.ndarray:
    q = q0.copy()
    q[7:] += amp * np.sin(0.3 * k + np.arange(q.size - 7))
    return q


def _cold(mon: SufMonitor, q: np.ndarray, contacts):
    builder, _ = mon._entry(contacts)
    prob = builder.build(q)
    return prob, ExactSolver().solve(prob)


def _assert_same(prob, warm, cold) -> None:
    """Same SUF; same worst direction, or (a tie) the warm one is also a worst direction."""
    assert warm.status == cold.status == "optimal"
    assert warm.suf_N == pytest.approx(cold.suf_N, rel=REL)
    if np.linalg.norm(warm.direction - cold.direction) > 1e-6:
        lp = SupportLP()
        lp.load(prob)
        h = lp.support(warm.direction).value
        assert h <= cold.suf_N * (1 + REL) + 1e-9, (warm.direction, cold.direction)


def _oracle_feasible(rm, q: np.ndarray, contacts, F: np.ndarray) -> bool:
    """Is F on the base rejectable at q? Full (τ, λ), sphere-bottom contacts, scipy linprog."""
    model = rm.model.copy()
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    fids = []
    for name, fid in zip(contacts, rm.contact_frame_ids(contacts), strict=True):
        frame = model.frames[fid]
        om = data.oMf[fid]
        bottom = om.translation - rm.contact_radius_m(name) * np.array([0.0, 0.0, 1.0])
        local = om.rotation.T @ (bottom - om.translation)
        fids.append(model.addFrame(pin.Frame(f"oracle_{name}", frame.parentJoint, fid,
                                             frame.placement * pin.SE3(np.eye(3), local),
                                             pin.FrameType.OP_FRAME)))
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    Jc = np.vstack([pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:3]
                    for f in fids])
    Je = pin.getFrameJacobian(model, data, rm.base_frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
    g = pin.computeGeneralizedGravity(model, data, q)
    return bruteforce_static_feasible(Jc, Je, g, rm.tau_max_Nm, rm.desc.friction, F)


def _assert_oracle(rm, q, contacts, res) -> None:
    F = res.suf_N * res.direction
    assert _oracle_feasible(rm, q, contacts, 0.999 * F)
    assert not _oracle_feasible(rm, q, contacts, 1.001 * F)


# (The prongs do not touch the ground at standing height.)
@pytest.mark.parametrize(("pose", "contacts"), [("on_prongs", FEET), ("on_prongs", FEET + PRONGS),
                                                ("standing", FEET)],
                         ids=["on prongs, 4 feet", "on prongs, 4 feet + prongs",
                              "standing, 4 feet"])
def test_small_joint_motion_warm_equals_cold(rm, pose, contacts):
    q0 = rm.q_on_prongs() if pose == "on_prongs" else rm.stand_at_height(rm.standing_height_m())
    mon = SufMonitor(rm)
    for k in range(12):
        q = _wiggle(q0, k)
        res = mon.compute(q, contacts)
        assert res.info["warm"] is (k > 0)
        prob, cold = _cold(mon, q, contacts)
        _assert_same(prob, res, cold)
        if k in (1, 11):
            _assert_oracle(rm, q, contacts, res)


def test_lowering_onto_the_prongs(rm):
    """Base lowered from standing until the prongs touch: warm on the feet, cold at touchdown."""
    mon = SufMonitor(rm)
    h0 = rm.standing_height_m()
    h1 = float(rm.q_on_prongs()[2])
    heights = np.linspace(h0, h1, 9)
    prev = None
    for k, h in enumerate(heights):
        q = rm.stand_at_height(float(h))
        contacts = FEET + PRONGS if k == len(heights) - 1 else FEET
        if prev is not None:
            assert np.abs(q - prev).max() <= mon.warm_max_jump  # steps small enough to warm
        res = mon.compute(q, contacts)
        assert res.info["warm"] is (0 < k < len(heights) - 1)
        prob, cold = _cold(mon, q, contacts)
        _assert_same(prob, res, cold)
        if k in (4, len(heights) - 1):
            _assert_oracle(rm, q, contacts, res)
        prev = q


def test_contacts_made_and_broken_fall_back_cold(rm):
    mon = SufMonitor(rm)
    q0 = rm.q_on_prongs()
    lifted = ("LH_FOOT", "RF_FOOT", "RH_FOOT", *PRONGS)     # LF foot lifted, on the prongs
    seq = [FEET + PRONGS, FEET + PRONGS, FEET, FEET, lifted, lifted, FEET + PRONGS,
           FEET + PRONGS]
    for k, contacts in enumerate(seq):
        q = _wiggle(q0, k)
        res = mon.compute(q, contacts)
        assert res.info["warm"] is (k > 0 and seq[k - 1] == contacts)
        prob, cold = _cold(mon, q, contacts)
        _assert_same(prob, res, cold)
        if contacts == lifted and res.info["warm"]:
            _assert_oracle(rm, q, contacts, res)


def test_jump_falls_back_cold_in_the_monitor(rm):
    mon = SufMonitor(rm)
    stand = rm.stand_at_height(rm.standing_height_m())
    assert mon.compute(stand, FEET).info["warm"] is False
    assert mon.compute(_wiggle(stand, 1), FEET).info["warm"] is True
    res = mon.compute(rm.q_on_prongs(), FEET)              # base 13 cm lower in one tick
    assert res.info["warm"] is False
    prob, cold = _cold(mon, rm.q_on_prongs(), FEET)
    _assert_same(prob, res, cold)


def test_stale_or_foreign_warm_start_keeps_the_exact_answer(rm):
    """ExactSolver with a warm start from far away (or from another contact set) stays exact."""
    mon = SufMonitor(rm)
    stand = rm.stand_at_height(rm.standing_height_m())
    b4, _ = mon._entry(FEET)
    b6, _ = mon._entry(FEET + PRONGS)
    solver = ExactSolver()
    far = solver.solve(b4.build(stand)).info["warm_start"]
    assert isinstance(far, WarmStart) and far.shape == (12, 4 * 4 + 24)
    q = rm.q_on_prongs()
    prob = b4.build(q)
    res = solver.solve(prob, warm=far)
    assert res.info["warm"] is True
    _assert_same(prob, res, ExactSolver().solve(prob))
    _assert_oracle(rm, q, FEET, res)
    prob6 = b6.build(q)
    res6 = solver.solve(prob6, warm=far)                 # another shape: ignored
    assert res6.info["warm"] is False
    _assert_same(prob6, res6, ExactSolver().solve(prob6))


def test_complete_polytope_with_warm_start(rm):
    mon = SufMonitor(rm)
    b, _ = mon._entry(FEET)
    q0 = rm.q_on_prongs()
    solver = ExactSolver()
    w = solver.solve(b.build(q0)).info["warm_start"]
    prob = b.build(_wiggle(q0, 3))
    full = solver.solve(prob, complete=True, warm=w)
    ref = ExactSolver().solve(prob, complete=True)
    assert full.suf_N == pytest.approx(ref.suf_N, rel=REL)
    lp = SupportLP()
    lp.load(prob)
    P = full.polytope
    assert P is not None
    for n, o in zip(P.normals[::5], P.offsets[::5], strict=True):
        assert lp.support(n).value == pytest.approx(o, rel=1e-6, abs=1e-6)


def test_support_many_matches_single_lps_and_highs(rm):
    mon = SufMonitor(rm)
    b, _ = mon._entry(FEET + PRONGS)
    prob = b.build(rm.q_on_prongs())
    rng = np.random.default_rng(0)
    C = rng.normal(size=(10, 3))
    dl = SupportDaqp()
    dl.load(prob)
    batch = dl.support_many(C)
    assert batch.status == "optimal"
    highs = SupportLP()
    highs.load(prob)
    for c, v, F, act in zip(C, batch.values, batch.F, batch.active, strict=True):
        ref = highs.support(c).value
        assert v == pytest.approx(ref, rel=1e-7, abs=1e-6)
        assert float(c @ F) == pytest.approx(v, rel=1e-12, abs=1e-9)
        # The same LP from its own active set gives the same value.
        assert dl.support(c, act).value == pytest.approx(ref, rel=1e-7, abs=1e-6)
    # Warm-started batch from the batch's own active sets.
    again = dl.support_many(C, batch.active)
    assert np.allclose(again.values, batch.values, rtol=1e-7, atol=1e-6)
    with pytest.raises(ValueError, match="active"):
        dl.support(C[0], np.zeros(3, dtype=bool))


def test_pruned_warm_start_is_smaller_and_equal(rm):
    """Pruning drops hull vertices from the warm start; the SUFs stay those of the cold solve."""
    mon = SufMonitor(rm)
    b, _ = mon._entry(FEET + PRONGS)
    q0 = rm.q_on_prongs()
    pruned, full = ExactSolver(), ExactSolver(prune_trials=0)
    wp = wf = None
    for k in range(10):
        prob = b.build(_wiggle(q0, k))
        rp = pruned.solve(prob, warm=wp)
        rf = full.solve(prob, warm=wf)
        wp, wf = rp.info["warm_start"], rf.info["warm_start"]
        _assert_same(prob, rp, rf)
        _assert_same(prob, rf, ExactSolver().solve(prob))
    assert wp.needed is not None and wp.needed.shape == (wp.directions.shape[0],)
    assert wp.directions.shape[0] < wf.directions.shape[0]
    assert rp.lp_count < rf.lp_count
    with pytest.raises(ValueError, match="prune_trials"):
        ExactSolver(prune_trials=-1)

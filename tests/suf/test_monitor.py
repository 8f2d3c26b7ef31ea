"""suf.monitor.SufMonitor on the robot description's model (wbc.model)."""

from __future__ import annotations

import numpy as np
import pytest

from hal.description import load_description
from suf import ExactSolver, SufInputError
from suf.case import parse_case
from suf.models import wbc_contacts
from suf.monitor import SufMonitor
from suf.problem import contact_positions
from wbc.model import build_model

FEET = ("LF_FOOT", "LH_FOOT", "RF_FOOT", "RH_FOOT")
PRONGS = ("FRONT_PRONG", "HIND_PRONG")


@pytest.fixture(scope="module")
def rm():
    return build_model(load_description("anymal_b"))


@pytest.fixture(scope="module")
def monitor(rm):
    return SufMonitor(rm)


def test_push_point_is_the_base_without_arm(monitor, rm):
    assert monitor.end_effector == rm.desc.base_link
    assert np.all(monitor.tau_max == 40.0)  # the description's 40 N·m legs
    assert monitor.mu == pytest.approx(rm.desc.friction)


@pytest.mark.parametrize("contacts", [FEET, FEET + PRONGS], ids=["4 feet", "4 feet + prongs"])
def test_on_prongs_pose_positive_and_equal_to_case_file(monitor, rm, contacts):
    q = rm.q_on_prongs()
    res = monitor.compute(q, contacts)
    print(f"\nSUF at q_on_prongs, {len(contacts)} contacts: {res.suf_N:.3f} N, "
          f"direction {np.round(res.direction, 3)}, {res.time_ms:.2f} ms")
    assert res.status == "optimal"
    assert res.suf_N > 0.0
    case = parse_case(monitor.case_dict(q, contacts))
    ref = ExactSolver().solve(case.problem())
    assert ref.status == "optimal"
    assert res.suf_N == pytest.approx(ref.suf_N, rel=1e-6)
    # Second call (warm start) gives the same answer.
    again = monitor.compute(q, contacts)
    assert again.info["warm"] is True
    assert again.suf_N == pytest.approx(res.suf_N, rel=1e-7)


def test_contact_points_are_sphere_bottoms_on_the_floor(monitor, rm):
    q = rm.q_on_prongs()
    builder, _ = monitor._entry(FEET + PRONGS)
    pts = contact_positions(builder, q)
    assert np.abs(pts[:, 2]).max() < 1e-9


def test_prongs_never_lower_the_suf(rm):
    """Adding contacts only enlarges the RFP; checked on a few perturbed prong poses."""
    mon = SufMonitor(rm)
    rng = np.random.default_rng(3)
    q0 = rm.q_on_prongs()
    for _ in range(3):
        q = q0.copy()
        q[7:] += rng.uniform(-0.05, 0.05, q.size - 7)
        a = mon.compute(q, FEET)
        b = mon.compute(q, FEET + PRONGS)
        assert b.suf_N >= a.suf_N * (1 - 1e-7)


def test_methods_order_in_monitor(rm):
    q = rm.q_on_prongs()
    cs = FEET + PRONGS
    exact = SufMonitor(rm).compute(q, cs).suf_N
    assert SufMonitor(rm, method="affine").compute(q, cs).suf_N <= exact * (1 + 1e-6)
    assert SufMonitor(rm, method="fibonacci").compute(q, cs).suf_N <= exact * (1 + 1e-9)
    assert SufMonitor(rm, method="single").compute(q, cs).suf_N >= exact * (1 - 1e-9)


def test_bad_input_names_the_field(monitor, rm):
    with pytest.raises(SufInputError, match=r"contacts\[1\]"):
        monitor.compute(rm.q_on_prongs(), ("LF_FOOT", "NOSE"))
    with pytest.raises(SufInputError, match=r"^q:"):
        monitor.compute(np.zeros(3), FEET)
    with pytest.raises(SufInputError, match="end_effector"):
        SufMonitor(rm, end_effector="nowhere")
    with pytest.raises(SufInputError, match="method"):
        SufMonitor(rm, method="magic")
    with pytest.raises(SufInputError, match="warm_max_jump"):
        SufMonitor(rm, warm_max_jump=float("nan"))


def test_warm_ticks_equal_cold_ticks(rm):
    """The monitor's warm-started ticks give what a monitor without warm starts gives."""
    warm = SufMonitor(rm)
    cold = SufMonitor(rm, warm_start=False)
    q0 = rm.q_on_prongs()
    for k in range(6):
        q = q0.copy()
        q[7:] += 0.02 * np.cos(0.4 * k + np.arange(12))
        a = warm.compute(q, FEET + PRONGS)
        b = cold.compute(q, FEET + PRONGS)
        assert a.info["warm"] is (k > 0)
        assert b.info["warm"] is False
        assert a.suf_N == pytest.approx(b.suf_N, rel=1e-7)


def test_arm_robot_defaults_to_the_arm_end_effector():
    rm = build_model(load_description("anymal_b_kinova"))
    mon = SufMonitor(rm)
    assert mon.end_effector == rm.desc.end_effector
    res = mon.compute(rm.q_on_prongs(), FEET + PRONGS)
    assert res.status == "optimal" and res.suf_N > 0.0


@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (-1.0, 1.0, 0.0)])
def test_support_along_a_direction_is_the_single_metric_of_the_same_problem(monitor, rm,
                                                                             direction):
    from suf.methods import make_solver
    from suf.problem import ProblemBuilder

    q = rm.q_stand()
    res = monitor.compute(q, FEET, support_direction=np.array(direction) * 3.0)
    builder = ProblemBuilder(rm.model, wbc_contacts(rm, FEET), monitor.end_effector,
                             monitor.mu, monitor.tau_max)
    single = make_solver("single", direction=np.array(direction)).solve(builder.build(q))
    assert res.info["support_N"] == pytest.approx(single.suf_N, rel=1e-6)
    assert res.info["support_N"] >= res.suf_N - 1e-6  # no direction is below the SUF
    with pytest.raises(SufInputError):
        monitor.compute(q, FEET, support_direction=np.zeros(3))

"""A release the other contacts cannot take over stops safely instead of faulting.

Real controller (pinocchio + DAQP), real phase logic, on a robot whose legs are limited to
8 N·m (0.2 of the description's 40 N·m): on the prongs the legs need at most 8 N·m, on four
feet alone level 1 (torque bounds) is infeasible. Rising must then stop releasing the prongs
and return to ON_PRONGS with a warning, every tick within the torque bounds.
"""

from __future__ import annotations

import numpy as np
import pytest

from hal.description import load_description
from wbc.controller import WholeBodyController
from wbc.errors import InfeasibleProblem
from wbc.formulation import LevelBuilder, Regularisation
from wbc.model import build_model
from wbc.phases import Phase, PhaseManager

SCALE = 0.2


@pytest.fixture(scope="module")
def rm():
    return build_model(load_description("anymal_b"))


def _weak_controller(rm, **kw) -> WholeBodyController:
    ctrl = WholeBodyController(rm, 400.0, **kw)
    ctrl.builder = LevelBuilder(rm.model, rm.tau_max_Nm * SCALE, rm.desc.friction,
                                Regularisation())
    return ctrl


def _run(rm, ctrl, ph, q, v, t0, seconds, dt=1 / 400):
    forces = None
    outs = []
    t = t0
    for _ in range(round(seconds / dt)):
        targets = ph.targets(t, q, v, forces)
        out = ctrl.compute(q, v, targets)
        if out.caps_lifted:
            ph.release_stalled(out.caps_lifted, t)
        forces = out.forces_N
        outs.append(out)
        t += dt
    return t, outs


def test_rise_that_the_legs_cannot_carry_returns_to_the_prongs(rm):
    q, v = rm.q_on_prongs(), np.zeros(rm.nv)
    ctrl = _weak_controller(rm)
    ph = PhaseManager(rm)
    t, _ = _run(rm, ctrl, ph, q, v, 0.0, 0.01)
    ok, why = ph.request("lower", t)
    assert ok, why
    t, _ = _run(rm, ctrl, ph, q, v, t, ph.cfg.blend_s + 0.2)  # prongs touch and load
    assert ph.phase is Phase.ON_PRONGS
    ok, why = ph.request("rise", t)
    assert ok, why
    t, outs = _run(rm, ctrl, ph, q, v, t, ph.cfg.blend_s + 0.2)
    assert ph.phase is Phase.ON_PRONGS
    assert all(p in ph.contacts for p in ph.prongs) and not ph.releasing
    assert any(e.kind == "warning" and "release of" in e.message for e in ph.events)
    assert ctrl.caps_lifted_ticks >= 1
    limit = rm.tau_max_Nm * SCALE + 1e-6
    assert all(np.all(np.abs(o.tau_Nm) <= limit) for o in outs)
    # The prongs kept carrying load: the legs alone could not.
    assert all(sum(o.forces_N[p][2] for p in ph.prongs) > 1.0 for o in outs[-10:])


def test_without_the_lift_the_same_rise_is_infeasible(rm):
    q, v = rm.q_on_prongs(), np.zeros(rm.nv)
    ctrl = _weak_controller(rm)
    ph = PhaseManager(rm)
    t, _ = _run(rm, ctrl, ph, q, v, 0.0, 0.01)
    assert ph.request("lower", t)[0]
    t, _ = _run(rm, ctrl, ph, q, v, t, ph.cfg.blend_s + 0.2)  # (the make blend lifts too)
    ctrl.lift_caps_on_infeasible = False
    ctrl.relax_on_infeasible = False
    assert ph.request("rise", t)[0]
    with pytest.raises(InfeasibleProblem):
        _run(rm, ctrl, ph, q, v, t, ph.cfg.blend_s + 0.2)

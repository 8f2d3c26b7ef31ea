"""An infeasible level 1 is relaxed by least violation instead of sending the robot to damping.

Real controller (pinocchio + DAQP/proxsuite), real phase targets. At rest level 1 is always
feasible (the robot may sag); it becomes infeasible when the robot moves fast: keeping the
stance feet from accelerating then needs more torque or friction than there is. Two such
states (seeded random joint and base velocities around the standing pose) make it infeasible
for the friction pyramids alone, and for the torque limits too.
"""

from __future__ import annotations

import numpy as np
import pytest

from hal.description import load_description
from wbc.controller import WholeBodyController
from wbc.errors import InfeasibleProblem
from wbc.model import build_model
from wbc.phases import PhaseManager


@pytest.fixture(scope="module")
def rm():
    return build_model(load_description("anymal_b"))


def _moving(rm, seed: int, scale: float):
    """Standing pose, velocities N(0, scale) [rad/s] at the joints, scale/5 at the base."""
    q = rm.q_stand()
    d = np.random.default_rng(seed).standard_normal(rm.nv)
    v = np.concatenate([d[:6] * scale / 5.0, d[6:] * scale])
    return q, v, PhaseManager(rm).targets(0.0, q, np.zeros(rm.nv))


def _pyramid_excess(out, mu):
    """Largest excess of a contact's tangential force over its pyramid bound [N]."""
    c = mu / np.sqrt(2.0)
    return max(max(abs(f[0]), abs(f[1])) - c * f[2] for f in out.forces_N.values())


@pytest.mark.parametrize(("seed", "scale", "stage"), [(1, 20.0, "friction"),
                                                      (0, 12.0, "torque+friction")])
def test_an_infeasible_level_1_is_relaxed_with_its_priority(rm, seed, scale, stage):
    q, v, targets = _moving(rm, seed, scale)
    strict = WholeBodyController(rm, 400.0, relax_on_infeasible=False)
    with pytest.raises(InfeasibleProblem):
        strict.compute(q, v, targets)
    ctrl = WholeBodyController(rm, 400.0)
    out = ctrl.compute(q, v, targets)
    assert out.relaxed == stage and ctrl.relaxed_ticks == 1
    assert "infeasible" in (ctrl.last_relaxed or "")
    assert len(out.level_status) == 5
    assert all(f[2] >= -1e-6 for f in out.forces_N.values())  # no contact pulls
    # the floating-base dynamics hold exactly (level 0's equalities)
    L0 = ctrl.last_problem.levels[0]
    assert np.abs(L0.A @ out.solution.x - L0.b).max() < 1e-6
    cmd = ctrl.command(out, v)
    assert np.all(np.abs(cmd.tau_ff) <= rm.tau_max_Nm + 1e-9)
    if stage == "friction":  # torque limits held; only the pyramids gave way
        assert np.all(np.abs(out.tau_Nm) <= rm.tau_max_Nm + 1e-6)
        assert _pyramid_excess(out, rm.desc.friction) > 0.0
    else:
        assert np.abs(out.tau_Nm).max() > rm.tau_max_Nm.max()

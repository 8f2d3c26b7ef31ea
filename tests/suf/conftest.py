from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _suf_models import box_model

from suf.models import load_model
from suf.problem import ContactPoint, ProblemBuilder
from suf.scenarios import sample_configurations


@pytest.fixture(scope="session")
def box():
    model = box_model()
    contacts = [ContactPoint(parent=f) for f in ("c0", "c1", "c2", "c3")]
    builder = ProblemBuilder(model, contacts, "ee", 0.7, tau_max=np.zeros(0) + 1.0)
    q = pin.neutral(model)
    return model, builder, q


@pytest.fixture(scope="session")
def scenario_problems():
    """Two seeded configurations of each scenario with and without prongs."""
    out = []
    for scenario in ("teleoperation", "manipulation"):
        for prongs in (False, True):
            it = sample_configurations(scenario, prongs, seed=7)
            for _ in range(2):
                s, _ = next(it)
                b = ProblemBuilder(load_model(s.urdf), s.contacts, s.end_effector, 0.7)
                out.append((f"{scenario}-{'prongs' if prongs else 'feet'}", s, b, b.build(s.q)))
    return out

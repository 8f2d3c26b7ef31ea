"""Seeded random configurations of the paper's two scenarios, feet on the ground (z = 0).

Sampling (documented in docs/suf.md):

1. Stance feet: the nominal standing footholds (forward kinematics of the description's
   standing pose) plus a uniform offset of ±``foot_offset_m`` in x and y, on z = 0.
2. Base: yaw ±0.1 rad, roll ±0.08 rad; pitch ±0.08 rad without prongs, 0 with prongs (two
   prongs on the base x axis fix the pitch). Height uniform in [0.42, 0.52] m without prongs;
   with prongs the height that puts both prong contact points on z = 0. Base x, y: the centroid
   of the support polygon (teleoperation: the stance triangle, else the feet would put the
   CoM on the triangle's diagonal and SUF ≈ 0) plus ±0.02 m.
3. Legs: position IK (:func:`suf.kinematics.solve_ik`) puts the stance feet on their
   footholds; the teleoperation end-effector foot is lifted to 0.08-0.15 m above its
   nominal foothold. Manipulation: arm joints = standing pose ± 0.6 rad (clipped to limits).
4. Samples whose IK misses by > 0.1 mm, or that cannot hold F = 0 (exact status not optimal),
   are redrawn; the number of redraws is reported.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hal.description import load_description
from suf.kinematics import base_configuration, solve_ik
from suf.models import ARM_END_EFFECTOR, FEET, foot_contacts, load_model, prong_contacts
from suf.problem import ContactPoint

FloatArray = npt.NDArray[np.float64]

SCENARIOS = ("teleoperation", "manipulation")


@dataclass(frozen=True)
class Sample:
    """One sampled configuration.

    Attributes:
        scenario: "teleoperation" or "manipulation".
        prongs: whether the two prongs are contacts.
        q: pinocchio configuration.
        contacts: the contacts (stance feet [+ prongs]).
        end_effector: frame where F is applied.
        urdf: model name.
    """

    scenario: str
    prongs: bool
    q: FloatArray
    contacts: tuple[ContactPoint, ...]
    end_effector: str
    urdf: str


def sample_configurations(scenario: str, prongs: bool, seed: int,
                          foot_offset_m: float = 0.05,
                          max_attempts: int = 1000) -> Iterator[tuple[Sample, int]]:
    """Endless iterator of (sample, IK rejections so far); the caller checks feasibility."""
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario: expected one of {SCENARIOS}, got {scenario!r}")
    rng = np.random.default_rng(seed)
    arm = scenario == "manipulation"
    urdf = "anymal-kinova.urdf" if arm else "anymal.urdf"
    desc = load_description("anymal_b_kinova" if arm else "anymal_b")
    model = load_model(urdf)
    data = model.createData()
    q_stand = desc.q_stand_pinocchio.copy()
    pin.framesForwardKinematics(model, data, q_stand)
    nominal = {f: data.oMf[model.getFrameId(f)].translation.copy() for f in FEET}
    for f in FEET:
        nominal[f][2] = 0.0
    prong_pts = prong_contacts()
    rejected = 0
    for _ in range(10**9):
        if rejected > max_attempts:
            raise RuntimeError(f"{scenario}: more than {max_attempts} IK rejections")
        ee_foot = FEET[rng.integers(4)] if not arm else None
        stance = [f for f in FEET if f != ee_foot]
        holds = {f: nominal[f] + np.append(rng.uniform(-foot_offset_m, foot_offset_m, 2), 0.0)
                 for f in stance}
        centroid = np.mean([holds[f] for f in stance], axis=0)
        xy = centroid[:2] + rng.uniform(-0.02, 0.02, 2)
        roll = rng.uniform(-0.08, 0.08)
        pitch = 0.0 if prongs else rng.uniform(-0.08, 0.08)
        yaw = rng.uniform(-0.1, 0.1)
        height = rng.uniform(0.42, 0.52)
        q = base_configuration(q_stand, np.array([xy[0], xy[1], height]),
                               np.array([roll, pitch, yaw]))
        if prongs:
            R = pin.rpy.rpyToMatrix(roll, pitch, yaw)
            zs = [(R @ p.position_m)[2] for p in prong_pts]
            q[2] = -float(np.mean(zs))
        if arm:
            lo = model.lowerPositionLimit[19:]
            hi = model.upperPositionLimit[19:]
            q[19:] = np.clip(q_stand[19:] + rng.uniform(-0.6, 0.6, 6), lo, hi)
        targets = dict(holds)
        if ee_foot is not None:
            lift = nominal[ee_foot] + np.array([0.0, 0.0, rng.uniform(0.08, 0.15)])
            targets[ee_foot] = lift
        q, res = solve_ik(model, data, q, targets)
        if res > 1e-4 or np.abs(q[7:19] - q_stand[7:19]).max() > 1.5:
            rejected += 1
            continue
        contacts = foot_contacts(tuple(stance)) + (prong_pts if prongs else ())
        ee = ARM_END_EFFECTOR if arm else str(ee_foot)
        yield Sample(scenario, prongs, q, contacts, ee, urdf), rejected

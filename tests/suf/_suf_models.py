"""Small pinocchio models with closed-form SUF for the suf tests."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

G0 = 9.81


def box_model(mass: float = 10.0, a: float = 0.3, b: float = 0.2) -> pin.Model:
    """A free-floating rigid body (no joints) with 4 contact frames at the CoM height.

    Contacts at (±a, ±b, 0) relative to the CoM, an end-effector frame at the CoM.
    """
    model = pin.Model()
    jid = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root_joint")
    inertia = pin.Inertia.FromBox(mass, 2 * a, 2 * b, 0.1)
    model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
    body = model.addBodyFrame("body", jid, pin.SE3.Identity(), 0)
    for name, (x, y) in {"c0": (a, b), "c1": (a, -b), "c2": (-a, b), "c3": (-a, -b)}.items():
        model.addFrame(pin.Frame(name, jid, body, pin.SE3(np.eye(3), np.array([x, y, 0.0])),
                                 pin.FrameType.OP_FRAME))
    model.addFrame(pin.Frame("ee", jid, body, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    return model




def bruteforce_static_feasible(Jc: np.ndarray, Je: np.ndarray, g: np.ndarray,
                               tau_max: np.ndarray, mu: float, F: np.ndarray) -> bool:
    """The independent oracle: is there (τ, λ) holding the robot against F? (scipy HiGHS LP).

    Statics ``g = Bτ + Jcᵀλ + Jeᵀ F`` (actuated joints after the 6 base rows), friction
    pyramids ``|λx|, |λy| ≤ (√2/2) μ λz`` per contact, ``|τ| ≤ τ_max``; Jc (3k × nv) and
    Je (3 × nv) world-aligned, F [N] applied by the environment on the robot.
    """
    from scipy.optimize import linprog

    nt, m = Jc.shape[1] - 6, Jc.shape[0]
    B = np.vstack([np.zeros((6, nt)), np.eye(nt)])
    c = np.sqrt(2) / 2 * mu
    rows = []
    for i in range(m // 3):
        for ax in (0, 1):
            for sg in (1, -1):
                r = np.zeros(nt + m)
                r[nt + 3 * i + ax] = sg
                r[nt + 3 * i + 2] = -c
                rows.append(r)
    bounds = [(-t, t) for t in tau_max] + [(None, None)] * m
    res = linprog(np.zeros(nt + m), A_ub=np.array(rows), b_ub=np.zeros(len(rows)),
                  A_eq=np.hstack([B, Jc.T]), b_eq=g - Je.T @ F, bounds=bounds, method="highs")
    return bool(res.status == 0)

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



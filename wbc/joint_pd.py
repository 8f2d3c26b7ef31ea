"""Joint-space PD with contact-consistent gravity feed-forward: the simplest standing controller.

Used to stand the robot over the bus before (and as a fallback beside) the whole-body
controller, and by the HAL acceptance tests. The feed-forward torques are the static torques
that hold the robot at the reference pose with the given contacts carrying its weight:

    g(q) = Sᵀ τ + J_cᵀ λ     (static equilibrium, joint-space)

The 6 floating-base rows ``g_u = J_cuᵀ λ`` give the contact forces (minimum-norm solution, so
the weight spreads evenly over redundant contacts); the actuated rows then give τ.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hal.types import JointCommand, JointMode, JointState
from wbc.model import RobotModel

FloatArray = npt.NDArray[np.float64]


def static_contact_torques(rm: RobotModel, q: npt.ArrayLike, contacts: Sequence[str],
                           data: pin.Data | None = None) -> tuple[FloatArray, FloatArray]:
    """Joint torques [N·m] and contact forces [N] (world, 3 per contact) holding ``q`` at rest.

    Args:
        rm: Robot model.
        q: Configuration (pinocchio convention).
        contacts: Feet / prongs carrying the weight (names of :meth:`RobotModel.contact_names`).
        data: pinocchio data to use (default: a new one).

    Returns:
        ``(tau, lam)``: ``tau`` per actuated joint, ``lam`` of shape (len(contacts), 3): the force
        of the ground on the robot at each contact, world frame.
    """
    d = data if data is not None else rm.new_data()
    qa = np.asarray(q, dtype=float)
    g = pin.computeGeneralizedGravity(rm.model, d, qa)
    pin.computeJointJacobians(rm.model, d, qa)
    pin.updateFramePlacements(rm.model, d)
    ids = rm.contact_frame_ids(contacts)
    jc = np.vstack([pin.getFrameJacobian(rm.model, d, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
                    for fid in ids])
    lam, *_ = np.linalg.lstsq(jc[:, :6].T, g[:6], rcond=None)
    tau = g[6:] - jc[:, 6:].T @ lam
    return tau, lam.reshape(-1, 3)


@dataclass
class JointPdGains:
    """Joint PD gains [N·m/rad], [N·m·s/rad]."""

    kp_Nm_rad: float = 150.0
    kd_Nms_rad: float = 4.0


class JointPdStand:
    """Hold a joint reference with PD plus the static feed-forward of that reference.

    Args:
        rm: Robot model.
        q_ref: Reference configuration (pinocchio convention; its joints are the PD targets and
            its base pose defines the feed-forward).
        contacts: Contacts that carry the weight at ``q_ref``.
        gains: PD gains.
    """

    def __init__(self, rm: RobotModel, q_ref: npt.ArrayLike, contacts: Sequence[str],
                 gains: JointPdGains | None = None) -> None:
        self.rm = rm
        self.gains = gains or JointPdGains()
        self.contacts = tuple(contacts)
        self.set_reference(q_ref)

    def set_reference(self, q_ref: npt.ArrayLike) -> None:
        """Change the reference configuration (recomputes the feed-forward)."""
        self.q_ref = np.array(q_ref, dtype=float)
        self.tau_ff, self.lam = static_contact_torques(self.rm, self.q_ref, self.contacts)
        n = self.rm.n_joints
        cmd = JointCommand.zeros(n, JointMode.PVT)
        cmd.q_ref[:] = self.q_ref[7:]
        cmd.tau_ff[:] = self.tau_ff
        cmd.kp[:] = self.gains.kp_Nm_rad
        cmd.kd[:] = self.gains.kd_Nms_rad
        self._cmd = cmd

    def command(self, state: JointState | None = None) -> JointCommand:
        """The command for this tick (independent of the state: the actuators close the loop)."""
        return self._cmd.copy()

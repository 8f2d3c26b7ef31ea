"""Position inverse kinematics with the base pose fixed (damped least squares, pinocchio).

Used to put feet on the ground (z = 0) and the arm's end-effector at a target, for the bench
scenarios and the prong design. Positions are world [m], joints [rad].
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import numpy.typing as npt
import pinocchio as pin

FloatArray = npt.NDArray[np.float64]


def solve_ik(model: pin.Model, data: pin.Data, q0: FloatArray,
             targets: Mapping[str, FloatArray], max_iter: int = 60,
             tol_m: float = 1e-5, damping: float = 1e-4) -> tuple[FloatArray, float]:
    """Move the joints (not the base) so each frame in ``targets`` reaches its world position.

    Joint position limits of the model are respected by clipping after every step.

    Returns:
        (q, residual): the configuration and the largest remaining position error [m].
    """
    q = q0.copy()
    fids = [model.getFrameId(f) for f in targets]
    goal = np.concatenate([np.asarray(t, dtype=float) for t in targets.values()])
    lo = model.lowerPositionLimit[7:]
    hi = model.upperPositionLimit[7:]
    err = np.zeros(goal.size)
    J = np.zeros((goal.size, model.nv - 6))
    for _ in range(max_iter):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for k, fid in enumerate(fids):
            err[3 * k:3 * k + 3] = goal[3 * k:3 * k + 3] - data.oMf[fid].translation
            J[3 * k:3 * k + 3] = pin.getFrameJacobian(
                model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3, 6:]
        if np.abs(err).max() < tol_m:
            break
        JJt = J @ J.T + damping * np.eye(goal.size)
        dq = J.T @ np.linalg.solve(JJt, err)
        q[7:] = np.clip(q[7:] + dq, lo, hi)
    pin.framesForwardKinematics(model, data, q)
    for k, fid in enumerate(fids):
        err[3 * k:3 * k + 3] = goal[3 * k:3 * k + 3] - data.oMf[fid].translation
    return q, float(np.abs(err).max())


def base_configuration(q: FloatArray, position_m: FloatArray, rpy_rad: FloatArray) -> FloatArray:
    """Copy of ``q`` with the base at ``position_m`` (world) and roll/pitch/yaw ``rpy_rad``."""
    out = q.copy()
    out[:3] = position_m
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(*rpy_rad))
    out[3:7] = quat.coeffs()  # x, y, z, w
    return out

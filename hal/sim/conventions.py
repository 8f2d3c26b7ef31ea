"""Exact conversions between pinocchio's and MuJoCo's free-flyer conventions.

Both models have the same joint order (:mod:`hal.sim.model` sorts the URDF's joints into
pinocchio's order), so only the free joint differs:

* configuration: ``q_pin = [p, qx, qy, qz, qw, qj]``, ``q_mj = [p, qw, qx, qy, qz, qj]``; ``p`` is
  the base position in world [m], the quaternion rotates base to world (both libraries).
* velocity: pinocchio's ``v_pin = [v_B, ω_B, dq]`` has the base's linear and angular velocity
  in the base frame (``LOCAL``); MuJoCo's free-joint ``qvel = [v_W, ω_B, dq]`` has the linear
  velocity in world and the angular velocity in the body frame. So ``qvel = T v_pin`` with
  ``T = blkdiag(R, I3, I_nj)``, ``R`` the base-to-world rotation.
* generalised forces are dual: ``tau_pin = Tᵀ qfrc_mj``; mass matrix ``M_pin = Tᵀ M_mj T``.
* accelerations: ``qacc = T a_pin + c`` with ``c = [R (ω_B × v_B), 0...]`` (derivative of ``T``
  along the motion: pinocchio's free-flyer acceleration is the time derivative of the local
  twist coordinates), hence bias forces ``nle_pin = Tᵀ (qfrc_bias_mj + M_mj c)``.

All functions take and return the robot's part only (``7 + nj`` / ``6 + nj`` entries); place it
into a MuJoCo ``qpos``/``qvel`` that also holds other bodies with the slices of
:class:`hal.sim.model.SimIndex`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def quat_xyzw_to_wxyz(quat_xyzw: npt.ArrayLike) -> FloatArray:
    """Reorder a quaternion from (x, y, z, w) (pinocchio) to (w, x, y, z) (MuJoCo)."""
    q = _vec(quat_xyzw, 4, "quat_xyzw")
    return np.array([q[3], q[0], q[1], q[2]])


def quat_wxyz_to_xyzw(quat_wxyz: npt.ArrayLike) -> FloatArray:
    """Reorder a quaternion from (w, x, y, z) (MuJoCo) to (x, y, z, w) (pinocchio)."""
    q = _vec(quat_wxyz, 4, "quat_wxyz")
    return np.array([q[1], q[2], q[3], q[0]])


def quat_xyzw_to_matrix(quat_xyzw: npt.ArrayLike) -> FloatArray:
    """Rotation matrix of a unit quaternion (x, y, z, w); it is normalised first."""
    x, y, z, w = _vec(quat_xyzw, 4, "quat_xyzw")
    n = np.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0.0:
        raise ValueError("quat_xyzw: zero or non-finite quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def q_pin_to_mj(q_pin: npt.ArrayLike) -> FloatArray:
    """Convert a pinocchio configuration ``[p, x,y,z,w, qj]`` to MuJoCo's ``[p, w,x,y,z, qj]``."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    out = q.copy()
    out[3:7] = quat_xyzw_to_wxyz(q[3:7])
    return out


def q_mj_to_pin(q_mj: npt.ArrayLike) -> FloatArray:
    """Convert a MuJoCo configuration ``[p, w,x,y,z, qj]`` to pinocchio's ``[p, x,y,z,w, qj]``."""
    q = _vec(q_mj, None, "q_mj", min_len=7)
    out = q.copy()
    out[3:7] = quat_wxyz_to_xyzw(q[3:7])
    return out


def base_rotation_from_q_pin(q_pin: npt.ArrayLike) -> FloatArray:
    """Base-to-world rotation matrix of a pinocchio configuration."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    return quat_xyzw_to_matrix(q[3:7])


def velocity_map(q_pin: npt.ArrayLike) -> FloatArray:
    """Return ``T = blkdiag(R, I3, I_nj)`` with ``qvel_mj = T v_pin`` ((6+nj) x (6+nj))."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    nv = q.size - 1
    t = np.eye(nv)
    t[:3, :3] = quat_xyzw_to_matrix(q[3:7])
    return t


def v_pin_to_mj(q_pin: npt.ArrayLike, v_pin: npt.ArrayLike) -> FloatArray:
    """Convert a pinocchio velocity (base twist in the base frame) to MuJoCo's ``qvel``."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    v = _vec(v_pin, q.size - 1, "v_pin")
    out = v.copy()
    out[:3] = quat_xyzw_to_matrix(q[3:7]) @ v[:3]
    return out


def v_mj_to_pin(q_pin: npt.ArrayLike, qvel_mj: npt.ArrayLike) -> FloatArray:
    """Convert MuJoCo's ``qvel`` (world linear, body angular) to a pinocchio velocity."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    v = _vec(qvel_mj, q.size - 1, "qvel_mj")
    out = v.copy()
    out[:3] = quat_xyzw_to_matrix(q[3:7]).T @ v[:3]
    return out


def qfrc_mj_to_pin(q_pin: npt.ArrayLike, qfrc_mj: npt.ArrayLike) -> FloatArray:
    """Map a MuJoCo generalised force to pinocchio's: ``tau_pin = Tᵀ qfrc_mj`` [N, N·m]."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    f = _vec(qfrc_mj, q.size - 1, "qfrc_mj")
    out = f.copy()
    out[:3] = quat_xyzw_to_matrix(q[3:7]).T @ f[:3]
    return out


def qfrc_pin_to_mj(q_pin: npt.ArrayLike, tau_pin: npt.ArrayLike) -> FloatArray:
    """Map a pinocchio generalised force to MuJoCo's: ``qfrc_mj = T⁻ᵀ tau_pin`` [N, N·m]."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    f = _vec(tau_pin, q.size - 1, "tau_pin")
    out = f.copy()
    out[:3] = quat_xyzw_to_matrix(q[3:7]) @ f[:3]
    return out


def mass_matrix_mj_to_pin(q_pin: npt.ArrayLike, m_mj: npt.ArrayLike) -> FloatArray:
    """Map MuJoCo's joint-space inertia (``mj_fullM``) to pinocchio's: ``Tᵀ M_mj T``."""
    t = velocity_map(q_pin)
    m = np.asarray(m_mj, dtype=float)
    if m.shape != t.shape:
        raise ValueError(f"m_mj: expected shape {t.shape}, got {m.shape}")
    return t.T @ m @ t


def acceleration_offset_mj(q_pin: npt.ArrayLike, v_pin: npt.ArrayLike) -> FloatArray:
    """Return ``c`` with ``qacc_mj = T a_pin + c``: ``c = [R (ω_B × v_B), 0...]`` [m/s²]."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    v = _vec(v_pin, q.size - 1, "v_pin")
    c = np.zeros_like(v)
    c[:3] = quat_xyzw_to_matrix(q[3:7]) @ np.cross(v[3:6], v[:3])
    return c


def a_pin_to_mj(q_pin: npt.ArrayLike, v_pin: npt.ArrayLike, a_pin: npt.ArrayLike) -> FloatArray:
    """Convert a pinocchio acceleration to MuJoCo's ``qacc``: ``T a_pin + c``."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    a = _vec(a_pin, q.size - 1, "a_pin")
    out = a.copy()
    out[:3] = quat_xyzw_to_matrix(q[3:7]) @ a[:3]
    return out + acceleration_offset_mj(q, v_pin)


def a_mj_to_pin(q_pin: npt.ArrayLike, v_pin: npt.ArrayLike, qacc_mj: npt.ArrayLike) -> FloatArray:
    """Convert MuJoCo's ``qacc`` to a pinocchio acceleration: ``T⁻¹ (qacc - c)``."""
    q = _vec(q_pin, None, "q_pin", min_len=7)
    a = _vec(qacc_mj, q.size - 1, "qacc_mj") - acceleration_offset_mj(q, v_pin)
    a[:3] = quat_xyzw_to_matrix(q[3:7]).T @ a[:3]
    return a


def bias_mj_to_pin(q_pin: npt.ArrayLike, v_pin: npt.ArrayLike, m_mj: npt.ArrayLike,
                   qfrc_bias_mj: npt.ArrayLike) -> FloatArray:
    """Map MuJoCo's ``qfrc_bias`` to pinocchio's nonlinear effects ``nle``.

    ``nle_pin = Tᵀ (qfrc_bias_mj + M_mj c)`` with ``c`` from :func:`acceleration_offset_mj`;
    without the ``M_mj c`` term the two differ by the spatial-vs-classical acceleration (up to
    about 143 N on ANYmal at a brisk base motion).
    """
    m = np.asarray(m_mj, dtype=float)
    b = np.asarray(qfrc_bias_mj, dtype=float)
    return qfrc_mj_to_pin(q_pin, b + m @ acceleration_offset_mj(q_pin, v_pin))


def _vec(x: npt.ArrayLike, n: int | None, name: str, *, min_len: int = 0) -> FloatArray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a vector, got shape {arr.shape}")
    if n is not None and arr.size != n:
        raise ValueError(f"{name}: expected {n} entries, got {arr.size}")
    if arr.size < min_len:
        raise ValueError(f"{name}: expected at least {min_len} entries, got {arr.size}")
    return arr

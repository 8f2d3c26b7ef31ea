"""The robot model the viewer draws: pinocchio kinematics and collision primitives of the URDF.

Built from the same robot description as the controller. :meth:`RobotModel.joint_poses` runs
forward kinematics on a received configuration and returns each joint frame's pose in the
world; geometry is attached to joint frames with fixed placements (from the URDF's collision
elements: boxes, cylinders, spheres), plus the prongs as capsules on the base.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from deploy.telemetry.schema import FloatArray
from hal.description import RobotDescription


@dataclass(frozen=True)
class Primitive:
    """One collision primitive fixed to a joint frame.

    Attributes:
        name: Geometry name (unique).
        joint: Name of the pinocchio joint frame it is attached to.
        kind: ``"box"``, ``"cylinder"``, ``"sphere"`` or ``"capsule"``.
        translation_m: Placement in the joint frame [m].
        rotation: Placement rotation matrix (joint frame).
        size_m: Box full sizes (3), cylinder (radius, length), sphere (radius,),
            capsule (radius, length) [m].
    """

    name: str
    joint: str
    kind: str
    translation_m: FloatArray
    rotation: FloatArray
    size_m: tuple[float, ...]


class RobotModel:
    """Kinematics and drawable primitives of a robot description (free-flyer base)."""

    def __init__(self, desc: RobotDescription) -> None:
        self.desc = desc
        self.model = pin.buildModelFromUrdf(str(desc.urdf_path), pin.JointModelFreeFlyer())
        self.data = self.model.createData()
        self.joint_names = [self.model.names[i] for i in range(1, self.model.njoints)]
        pkg = desc.urdf_path.parents[2]
        geom = pin.buildGeomFromUrdf(self.model, str(desc.urdf_path), pin.GeometryType.COLLISION,
                                     package_dirs=[str(pkg)])
        prims: list[Primitive] = []
        for o in geom.geometryObjects:
            g = o.geometry
            kind = type(g).__name__
            joint = self.model.names[o.parentJoint]
            t, r = np.array(o.placement.translation), np.array(o.placement.rotation)
            if kind == "Box":
                size: tuple[float, ...] = tuple(float(x) for x in 2.0 * np.asarray(g.halfSide))
                prims.append(Primitive(o.name, joint, "box", t, r, size))
            elif kind == "Cylinder":
                prims.append(Primitive(o.name, joint, "cylinder", t, r,
                                       (float(g.radius), 2.0 * float(g.halfLength))))
            elif kind == "Sphere":
                prims.append(Primitive(o.name, joint, "sphere", t, r, (float(g.radius),)))
        base_joint = self.model.names[1]
        for p in desc.prongs:
            a, b = p.attach_position_m, p.tip_position_m
            prims.append(_capsule(p.name, base_joint, a, b, p.tip_radius_m))
        self.primitives = tuple(prims)
        self.foot_frames = {f: self.model.getFrameId(f) for f in desc.feet}
        self.prong_tips_m = {p.name: p.contact_point_m for p in desc.prongs}
        if self.model.nq != 7 + desc.n_joints:
            raise ValueError(f"URDF has nq={self.model.nq}, description {7 + desc.n_joints}")

    @property
    def nq(self) -> int:
        """Configuration size."""
        return int(self.model.nq)

    def joint_poses(self, q: FloatArray) -> dict[str, tuple[FloatArray, FloatArray]]:
        """World pose of every joint frame: name -> (translation [m], quaternion x, y, z, w)."""
        pin.forwardKinematics(self.model, self.data, q)
        out = {}
        for i, name in enumerate(self.joint_names, start=1):
            m = self.data.oMi[i]
            quat = pin.Quaternion(m.rotation)
            out[name] = (np.array(m.translation), np.array([quat.x, quat.y, quat.z, quat.w]))
        return out

    def contact_points(self, q: FloatArray) -> dict[str, FloatArray]:
        """World position [m] of each foot frame and prong tip contact point.

        Call after :meth:`joint_poses` (uses its forward kinematics).
        """
        pin.updateFramePlacements(self.model, self.data)
        out: dict[str, FloatArray] = {}
        for name, fid in self.foot_frames.items():
            out[name] = np.array(self.data.oMf[fid].translation)
        base = self.data.oMi[1]
        for name, tip in self.prong_tips_m.items():
            out[name] = np.array(base.act(tip))
        return out


def _capsule(name: str, joint: str, a: FloatArray, b: FloatArray, radius: float) -> Primitive:
    """Build a capsule from point ``a`` to ``b`` (joint frame [m]) with its axis along local z."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    z = axis / length
    x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    rot = np.column_stack([x, np.cross(z, x), z])
    return Primitive(name, joint, "capsule", a, rot, (radius, length))

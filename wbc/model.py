"""The pinocchio model of the robot, built from the one robot description.

:func:`build_model` loads ``desc.urdf_path`` with a free-flyer root and adds the frames the
controller, the estimator and the SUF code need:

* one operational frame per prong, named :attr:`ProngSpec.name`, on the root joint, at
  :attr:`ProngSpec.tip_position_m` (the centre of the prong's hemispherical tip, base frame);
* one contact frame per foot, ``<FOOT>_CONTACT`` (``LF_FOOT_CONTACT``...), on the knee joint, at
  the centre of the foot's collision sphere. The URDF puts that sphere 0.02325 m *above* the
  ``FOOT`` frame along the shank's axis with radius 0.031 m, so the sphere's bottom is 7.75 mm
  below the ``FOOT`` frame when the shank is vertical (8.8 mm at the SRDF standing pose, where the
  shank is tilted by 0.3 rad: that pose has the ``FOOT`` frames at z = 0 and the spheres in the
  floor).

Contact convention (used everywhere in :mod:`wbc`, :mod:`suf` and :mod:`hal.sim`): a foot or a
prong touches the ground at a *point contact placed at its sphere centre*. On flat, level ground
the sphere centre is exactly one radius above the true contact point, for any orientation of the
foot or the base, so "the sphere touches the floor" is "the contact frame is at z = radius" with
no approximation, and the contact force passes through the sphere centre (a sphere on a plane
transmits no moment about its centre). :meth:`RobotModel.contact_frame_ids` returns these frames.

Inertia fix (the same as the MuJoCo model gets): an ``<inertia>`` of the URDF whose 3x3 matrix is
not positive definite gets its products of inertia set to zero. The only one is the ``base``
link's (mass 1e-6 kg, every entry 1e-6 kg·m², singular), which becomes diag(1e-6) kg·m²; MuJoCo
refuses the original, and applying the same fix here keeps both mass matrices equal to 1e-12.

Conventions: ``q = [p_base_in_world (3) [m], quat_base_to_world (x, y, z, w), joints [rad]]``,
``v = [v_base (3) [m/s], ω_base (3) [rad/s], dq [rad/s]]`` with the base twist in the *base*
frame (pinocchio's free-flyer). Joint order is :attr:`RobotDescription.joint_names`.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from hal.description import RobotDescription, fix_urdf_inertias
from hal.errors import DescriptionError

FloatArray = npt.NDArray[np.float64]

CONTACT_SUFFIX = "_CONTACT"
"""Suffix of the foot contact frames (``LF_FOOT`` -> ``LF_FOOT_CONTACT``)."""


class KinematicsError(ValueError):
    """An inverse-kinematics request has no solution within the joint limits."""


@dataclass(frozen=True)
class FootSphere:
    """The collision sphere of a foot, read from the URDF.

    Attributes:
        offset_m: Sphere centre in the ``FOOT`` link frame [m].
        radius_m: Sphere radius [m].

    """

    offset_m: FloatArray
    radius_m: float


def urdf_xml_with_valid_inertias(urdf_path: Path) -> str:
    """Return the URDF text with every non-positive-definite inertia made diagonal.

    An ``<inertia>`` whose matrix has an eigenvalue <= 0 keeps its diagonal (ixx, iyy, izz) and
    loses its products of inertia. :mod:`hal.sim.model` applies the same rule before MuJoCo
    loads the file, so pinocchio and MuJoCo see the same masses and inertias.
    """
    try:
        root = ET.parse(urdf_path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DescriptionError(f"cannot read URDF {urdf_path}: {exc}") from exc
    fix_urdf_inertias(root)
    return ET.tostring(root, encoding="unicode")


def urdf_foot_spheres(urdf_path: Path, feet: Iterable[str]) -> dict[str, FootSphere]:
    """Read each foot link's collision sphere (centre in the foot frame, radius) from a URDF.

    Raises:
        DescriptionError: a foot link is missing or has not exactly one sphere collision.

    """
    root = ET.parse(urdf_path).getroot()
    links = {str(lk.get("name")): lk for lk in root.iter("link")}
    out: dict[str, FootSphere] = {}
    for foot in feet:
        link = links.get(foot)
        if link is None:
            raise DescriptionError(f"{urdf_path}: robot.feet: no link {foot!r}")
        spheres = [c for c in link.findall("collision") if c.find("geometry/sphere") is not None]
        if len(spheres) != 1:
            raise DescriptionError(
                f"{urdf_path}: robot.feet: link {foot!r} needs exactly one <sphere> collision, "
                f"found {len(spheres)}")
        col = spheres[0]
        origin = col.find("origin")
        xyz = np.zeros(3)
        if origin is not None:
            if any(abs(float(a)) > 0.0 for a in origin.get("rpy", "0 0 0").split()):
                raise DescriptionError(f"{urdf_path}: foot {foot!r}: rotated sphere origin")
            xyz = np.array([float(a) for a in origin.get("xyz", "0 0 0").split()])
        sphere = col.find("geometry/sphere")
        assert sphere is not None
        out[foot] = FootSphere(offset_m=xyz, radius_m=float(sphere.get("radius", "nan")))
    return out


@dataclass
class RobotModel:
    """The pinocchio model of one robot plus the frame ids and limits the controller needs.

    Attributes:
        desc: The robot description it was built from.
        model: pinocchio model with a free-flyer root (joint 1 is ``root_joint``).
        data: A pinocchio data owned by whoever holds this object; use :meth:`new_data` for more
            (one per thread).
        nq: Configuration size (7 + number of actuated joints).
        nv: Velocity size (6 + number of actuated joints).
        joint_names: Actuated joints, pinocchio order (= ``desc.joint_names``).
        foot_frame_ids: URDF ``FOOT`` frames by foot name (``LF_FOOT`` ...).
        foot_contact_frame_ids: Foot contact frames (sphere centres) by foot name.
        prong_frame_ids: Prong tip frames (tip sphere centres) by prong name.
        base_frame_id: The base link's frame.
        imu_frame_id: The IMU link's frame (rotated by π about y relative to the base).
        end_effector_frame_id: The arm's end-effector frame, or ``None`` without an arm.
        tau_max_Nm: Torque bound per actuated joint [N·m].
        mass_kg: Total mass [kg].
        foot_spheres: Collision sphere of each foot (centre in the ``FOOT`` frame, radius).

    """

    desc: RobotDescription
    model: pin.Model
    data: pin.Data
    nq: int
    nv: int
    joint_names: tuple[str, ...]
    foot_frame_ids: dict[str, int]
    foot_contact_frame_ids: dict[str, int]
    prong_frame_ids: dict[str, int]
    base_frame_id: int
    imu_frame_id: int
    end_effector_frame_id: int | None
    tau_max_Nm: FloatArray
    mass_kg: float
    foot_spheres: dict[str, FootSphere] = field(repr=False)

    # ----------------------------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    @property
    def contact_names(self) -> tuple[str, ...]:
        """Every possible contact: the feet, then the prongs."""
        return tuple(self.foot_contact_frame_ids) + tuple(self.prong_frame_ids)

    def new_data(self) -> pin.Data:
        """Create a fresh pinocchio data for this model."""
        return self.model.createData()

    def contact_frame_ids(self, names: Sequence[str]) -> list[int]:
        """Contact frame ids (sphere centres) for feet (``LF_FOOT``) and prongs (``FRONT_PRONG``).

        Raises:
            ValueError: naming any unknown contact.

        """
        out: list[int] = []
        for n in names:
            if n in self.foot_contact_frame_ids:
                out.append(self.foot_contact_frame_ids[n])
            elif n in self.prong_frame_ids:
                out.append(self.prong_frame_ids[n])
            else:
                raise ValueError(f"unknown contact {n!r} (known: {', '.join(self.contact_names)})")
        return out

    def contact_radius_m(self, name: str) -> float:
        """Radius of the sphere of a foot or prong tip [m] (its contact frame is the centre)."""
        if name in self.foot_spheres:
            return self.foot_spheres[name].radius_m
        for p in self.desc.prongs:
            if p.name == name:
                return p.tip_radius_m
        raise ValueError(f"unknown contact {name!r} (known: {', '.join(self.contact_names)})")

    def leg_joint_indices(self, foot: str) -> list[int]:
        """Return the indices (into the actuated joints) of a foot's leg joints, root to foot."""
        fid = self.foot_frame_ids[foot]
        jid = self.model.frames[fid].parentJoint
        chain: list[int] = []
        while jid > 1:
            chain.append(jid - 2)
            jid = self.model.parents[jid]
        return chain[::-1]

    # ----------------------------------------------------------------------------------------
    def q_stand(self) -> FloatArray:
        """Return the description's standing pose (SRDF "standing", FOOT frames at z = 0).

        The foot spheres are 8.8 mm into the floor at this pose; a simulation settles about
        that much higher. Use :meth:`stand_at_height` for a pose with the spheres on the floor.
        """
        return np.array(self.desc.q_stand_pinocchio, dtype=float)

    def standing_height_m(self) -> float:
        """Base height [m] at which the standing joint angles put the foot spheres on the floor.

        The SRDF "standing" height has the ``FOOT`` frames at z = 0 and the spheres 8.8 mm in
        the floor; this is that height plus the sink (about 0.488 m for ANYmal B).
        """
        lowest = min(float(p[2]) - self.foot_spheres[f].radius_m
                     for f, p in self.standing_foot_positions_m().items())
        return float(self.desc.stand_base_height_m - lowest)

    def standing_foot_positions_m(self) -> dict[str, FloatArray]:
        """Foot contact frame (sphere centre) positions in world at :meth:`q_stand` [m]."""
        data = self.new_data()
        pin.framesForwardKinematics(self.model, data, self.q_stand())
        return {f: data.oMf[i].translation.copy() for f, i in self.foot_contact_frame_ids.items()}

    def stand_at_height(self, base_height_m: float) -> FloatArray:
        """Return a level-base configuration at a given base height with the feet on the floor.

        The base is at (0, 0, ``base_height_m``) with identity orientation; each foot's sphere
        centre is at its :meth:`q_stand` (x, y) in world and at z = foot radius (sphere touching
        the plane z = 0); arm joints (if any) keep their standing values. Solved per leg by
        damped Newton on the contact frame position.

        Raises:
            KinematicsError: the height is out of reach or needs joints outside their limits.

        """
        if not np.isfinite(base_height_m) or base_height_m <= 0.0:
            raise KinematicsError(f"base_height_m must be a finite height > 0 m, got "
                                  f"{base_height_m!r}")
        q = self.q_stand()
        q[2] = base_height_m
        targets = self.standing_foot_positions_m()
        for foot, target in targets.items():
            target = target.copy()
            target[2] = self.foot_spheres[foot].radius_m
            q = self._solve_leg(q, foot, target)
        return q

    def q_on_prongs(self) -> FloatArray:
        """Return a level-base configuration with both prong tips and the feet on the floor.

        The base is lowered until the prong tip spheres touch the plane z = 0 (tip centre at
        z = tip radius); the feet stay on the floor at their standing (x, y), see
        :meth:`stand_at_height`.

        Raises:
            KinematicsError: the prongs are not at one height (a level base cannot put both
                down) or the legs cannot reach.

        """
        heights = [p.tip_radius_m - float(p.tip_position_m[2]) for p in self.desc.prongs]
        if not heights:
            raise KinematicsError(f"{self.desc.name} has no prongs")
        if max(heights) - min(heights) > 1e-9:
            raise KinematicsError(
                "prong tips are at different heights in the base frame "
                f"({', '.join(f'{h:.4f}' for h in heights)} m): a level base cannot touch all")
        return self.stand_at_height(heights[0])

    def _solve_leg(self, q: FloatArray, foot: str, target_m: FloatArray) -> FloatArray:
        data = self.new_data()
        fid = self.foot_contact_frame_ids[foot]
        idx = self.leg_joint_indices(foot)
        cols = [6 + i for i in idx]
        q = q.copy()
        err = np.inf
        for _ in range(100):
            pin.forwardKinematics(self.model, data, q)
            pin.updateFramePlacement(self.model, data, fid)
            e = target_m - data.oMf[fid].translation
            err = float(np.linalg.norm(e))
            if err < 1e-12:
                break
            jac = pin.computeFrameJacobian(self.model, data, q, fid,
                                           pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3, cols]
            lam2 = 1e-8
            dq = np.linalg.solve(jac.T @ jac + lam2 * np.eye(len(cols)), jac.T @ e)
            step = np.linalg.norm(dq)
            if step > 0.3:
                dq *= 0.3 / step
            for k, i in enumerate(idx):
                q[7 + i] += dq[k]
        if err > 1e-9:
            raise KinematicsError(f"{foot}: cannot reach {target_m.round(4).tolist()} m "
                                  f"(residual {err:.2e} m)")
        for i in idx:
            qi = q[7 + i]
            if not self.desc.q_min_rad[i] <= qi <= self.desc.q_max_rad[i]:
                raise KinematicsError(
                    f"{foot}: joint {self.joint_names[i]} = {qi:.4f} rad outside its limits "
                    f"[{self.desc.q_min_rad[i]}, {self.desc.q_max_rad[i]}] rad")
        return q


def build_model(desc: RobotDescription) -> RobotModel:
    """Build the pinocchio model of a robot description (see the module docstring).

    Raises:
        DescriptionError: the URDF's joints disagree with ``desc.joint_names``, or a frame the
            description names is missing.

    """
    xml = urdf_xml_with_valid_inertias(desc.urdf_path)
    model = pin.buildModelFromXML(xml, pin.JointModelFreeFlyer())
    names = tuple(model.names[2:])
    if names != desc.joint_names:
        raise DescriptionError(
            f"{desc.source}: joints.order: pinocchio orders the joints of {desc.urdf_path.name} "
            f"as {list(names)}, the description as {list(desc.joint_names)}")
    if model.nq != 7 + len(names) or model.nv != 6 + len(names):
        raise DescriptionError(
            f"{desc.urdf_path}: expected one configuration and one velocity per joint "
            f"(continuous joints are not supported), got nq={model.nq}, nv={model.nv}")

    def frame(name: str, key: str) -> int:
        if not model.existFrame(name):
            raise DescriptionError(f"{desc.source}: {key}: no frame {name!r} in the model")
        return int(model.getFrameId(name))

    base_id = frame(desc.base_link, "robot.base_link")
    if model.frames[base_id].parentJoint != 1:
        raise DescriptionError(f"{desc.source}: robot.base_link: {desc.base_link!r} is not the "
                               "root link")
    spheres = urdf_foot_spheres(desc.urdf_path, desc.feet)
    foot_ids: dict[str, int] = {}
    contact_ids: dict[str, int] = {}
    for foot in desc.feet:
        sph = spheres[foot]
        if abs(sph.radius_m - desc.foot_radius_m) > 1e-12:
            raise DescriptionError(
                f"{desc.source}: robot.foot_radius_m: {desc.foot_radius_m} m but the URDF "
                f"sphere of {foot} has radius {sph.radius_m} m")
        fid = frame(foot, "robot.feet")
        foot_ids[foot] = fid
        f = model.frames[fid]
        placement = f.placement * pin.SE3(np.eye(3), sph.offset_m)
        contact_ids[foot] = int(model.addFrame(pin.Frame(
            foot + CONTACT_SUFFIX, f.parentJoint, fid, placement, pin.FrameType.OP_FRAME)))
    prong_ids: dict[str, int] = {}
    for p in desc.prongs:
        prong_ids[p.name] = int(model.addFrame(pin.Frame(
            p.name, 1, base_id, pin.SE3(np.eye(3), np.asarray(p.tip_position_m, dtype=float)),
            pin.FrameType.OP_FRAME)))
    imu_id = frame(desc.imu_link, "robot.imu_link")
    ee_id = frame(desc.end_effector, "robot.end_effector") if desc.end_effector else None
    data = model.createData()
    return RobotModel(
        desc=desc, model=model, data=data, nq=model.nq, nv=model.nv, joint_names=names,
        foot_frame_ids=foot_ids, foot_contact_frame_ids=contact_ids, prong_frame_ids=prong_ids,
        base_frame_id=base_id, imu_frame_id=imu_id, end_effector_frame_id=ee_id,
        tau_max_Nm=np.array(desc.tau_max_Nm, dtype=float),
        mass_kg=float(pin.computeTotalMass(model)), foot_spheres=spheres,
    )

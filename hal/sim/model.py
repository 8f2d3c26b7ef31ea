"""The MuJoCo model of the robot, built from the same URDF and description as pinocchio's.

:func:`build_mujoco_model` turns a :class:`~hal.description.RobotDescription` into a compiled
``mujoco.MjModel`` and a :class:`SimIndex` of the addresses the sim bank needs. Every pitfall
measured on this project is handled here:

* the URDF's ``<joint>`` elements are sorted into pinocchio's order (depth first, siblings by
  name) before MuJoCo reads the file, and the compiled joint names are checked against
  ``desc.joint_names``;
* a free joint is added on the base (without it MuJoCo welds the base to the world);
* every ``<inertia>`` that is not positive definite loses its products of inertia (the base's
  1e-6 kg·m² matrix becomes diag(1e-6)); :mod:`wbc.model` applies the same rule;
* ``fusestatic`` merges fixed links (``base_inertia``, ``imu_link``, adapters, ``FOOT``) into
  their moving parents, so sites for those frames are added to the spec *before* compiling;
  ``discardvisual`` is off (visual meshes are stripped from the URDF instead, so nothing later
  added is discarded);
* mesh collision geometry is dropped (MuJoCo cannot read the Kinova's ``.dae`` files; ANYmal's
  collision geometry is all primitives). The Kinova arm therefore has no collision geometry.

Geometry added from the description: one capsule per prong on the base, from
``attach_position_m`` to ``tip_position_m`` with radius ``tip_radius_m`` (massless, like the
pinocchio model's prongs), a site at each tip centre, and a floor plane z = 0.

Contacts: friction ``desc.friction`` (the floor's, when :attr:`SceneConfig.floor_friction` is set,
has priority), condim 3, solref (0.005, 1), solimp (0.9, 0.95, 0.001), elliptic cones,
impratio 100, the ``implicitfast`` integrator. Pairs the SRDF disables are excluded (this
removes the base–thigh overlaps at the standing pose). The shin (adapter) cylinders clear flat
ground by at least 3.3 mm for any shank tilt while the foot sphere touches it, so the feet are
the only leg contacts on flat ground.

Actuation: one MuJoCo ``motor`` per joint, pinocchio order, gear 1, ``ctrlrange`` ±tau_max
[N·m]. The sim bank writes the joint torques it computes into ``data.ctrl[index.actuator_ids]``
(clamped to ±tau_max by MuJoCo); external pushes go in ``data.xfrc_applied[index.base_body_id]``
(world-frame force [N] and torque [N·m] applied at the base body's centre of mass).

Sensors: at the IMU site (``imu_link`` frame: z points down, it is rotated by π about the base's
y axis) a ``framequat`` (IMU frame to world, w, x, y, z), a ``gyro`` [rad/s] and an
``accelerometer`` [m/s²] (specific force: reads +9.81 along the world's up axis at rest), both in
the IMU frame. After ``mj_step`` the sensors describe the state *before* the step; call
``mj_forward`` (or read after ``mj_step1``) for current position and velocity sensors.

MuJoCo's log file: MuJoCo appends its warnings and errors to ``MUJOCO_LOG.TXT`` in the current
directory unless told otherwise (``mujoco.MjLogConfig.logfile``, process-wide).
:func:`build_mujoco_model` moves it to a private temporary folder when it is still at that
default, so nothing is written into the directory a program was started from;
:func:`direct_mujoco_log` puts it into a run's output folder (``python -m hal.sim --summary``).
"""

from __future__ import annotations

import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt

from hal.description import RobotDescription, fix_urdf_inertias
from hal.errors import DescriptionError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

ROOT_JOINT = "root_joint"
FLOOR = "floor"
CONTACT_SUFFIX = "_CONTACT"
SOLREF = (0.005, 1.0)
SOLIMP = (0.9, 0.95, 0.001)
IMPRATIO = 100.0
#: MuJoCo's log file name (its default path, relative to the current directory).
MUJOCO_LOG_NAME = "MUJOCO_LOG.TXT"
_LOGFILE_MAX_CHARS = 1023  # mjLogConfig.logfile is a char[1024]


def mujoco_log_path() -> Path:
    """The file MuJoCo appends its warnings and errors to (process-wide setting)."""
    return Path(mujoco.MjLogConfig.get().logfile)


def direct_mujoco_log(folder: Path | None = None) -> Path:
    """Make MuJoCo write its log file (``MUJOCO_LOG.TXT``) into ``folder``; returns the file.

    Args:
        folder: Where the log goes (created if missing); ``None``: a private temporary folder,
            ``<tmp>/prong-mujoco-<uid>``. A path too long for MuJoCo's 1023-character field
            falls back to that temporary folder too.

    The setting is process-wide (MuJoCo has one log configuration) and only changes where the
    default log handler writes; warnings still go to the console as well.
    """
    tmp = Path(tempfile.gettempdir()) / f"prong-mujoco-{os.getuid()}"
    target = (folder if folder is not None else tmp).resolve()
    path = target / MUJOCO_LOG_NAME
    if len(os.fsencode(path)) > _LOGFILE_MAX_CHARS:
        target, path = tmp, tmp / MUJOCO_LOG_NAME
    target.mkdir(parents=True, exist_ok=True, mode=0o700)
    cfg = mujoco.MjLogConfig.get()
    cfg.logfile = str(path)
    cfg.set()
    return path


def keep_mujoco_log_out_of_cwd() -> Path:
    """Move MuJoCo's log to the temporary folder if it is still at its cwd default; the file."""
    if not mujoco_log_path().is_absolute():
        return direct_mujoco_log(None)
    return mujoco_log_path()


@dataclass(frozen=True)
class BoxSpec:
    """A box in the scene.

    Attributes:
        size_m: Full edge lengths (x, y, z) [m].
        position_m: Centre in world [m] (the box is axis-aligned).
        mass_kg: Mass [kg] (ignored for fixed obstacles).

    """

    size_m: tuple[float, float, float]
    position_m: tuple[float, float, float]
    mass_kg: float = 1.0


@dataclass(frozen=True)
class SceneConfig:
    """What the world holds besides the robot and the floor.

    Attributes:
        box: A free box resting on the ground (the box-lift trial), or ``None``.
        obstacle: A fixed box (the obstacle-clearance trial), or ``None``.
        floor_friction: Friction coefficient of the floor; ``None`` uses ``desc.friction``.

    """

    box: BoxSpec | None = None
    obstacle: BoxSpec | None = None
    floor_friction: float | None = None


@dataclass(frozen=True)
class SimIndex:
    """Addresses into a compiled model. Joint-indexed arrays follow pinocchio's order.

    Attributes:
        joint_names: Actuated joints (= ``desc.joint_names``).
        free_joint_id: The base's free joint.
        qpos_slice: The robot's entries of ``qpos``: ``[p, w,x,y,z, qj]`` (7 + nj).
        qvel_slice: The robot's entries of ``qvel``: ``[v_world, ω_body, dq]`` (6 + nj).
        joint_ids: MuJoCo joint id per actuated joint.
        joint_qpos_adr: ``qpos`` address per actuated joint.
        joint_dof_adr: ``qvel`` address per actuated joint.
        actuator_ids: The motor of each joint (write torques to ``ctrl[actuator_ids]``).
        base_body_id: The base body (``xfrc_applied`` for pushes).
        foot_body_ids: Body carrying each foot's sphere (its shank, after fusion).
        foot_site_ids: Sites at the URDF ``FOOT`` frames.
        foot_contact_site_ids: Sites at the foot sphere centres (the contact frames).
        prong_site_ids: Sites at the prong tip centres.
        imu_site_id: Site at the IMU link frame.
        base_site_id: Site at the base link frame.
        end_effector_site_id: Site at the arm's end-effector frame, or ``None``.
        foot_geom_ids: Each foot's collision sphere.
        prong_geom_ids: Each prong's capsule.
        floor_geom_id: The floor plane.
        robot_geom_ids: Every geom of the robot.
        box_body_id: The free box, or ``None``.
        obstacle_geom_id: The fixed obstacle, or ``None``.
        imu_quat_adr: ``sensordata`` address of the IMU orientation (4: w, x, y, z).
        imu_gyro_adr: ``sensordata`` address of the IMU angular velocity (3, IMU frame).
        imu_accel_adr: ``sensordata`` address of the IMU specific force (3, IMU frame).

    """

    joint_names: tuple[str, ...]
    free_joint_id: int
    qpos_slice: slice
    qvel_slice: slice
    joint_ids: IntArray
    joint_qpos_adr: IntArray
    joint_dof_adr: IntArray
    actuator_ids: IntArray
    base_body_id: int
    foot_body_ids: dict[str, int]
    foot_site_ids: dict[str, int]
    foot_contact_site_ids: dict[str, int]
    prong_site_ids: dict[str, int]
    imu_site_id: int
    base_site_id: int
    end_effector_site_id: int | None
    foot_geom_ids: dict[str, int]
    prong_geom_ids: dict[str, int]
    floor_geom_id: int
    robot_geom_ids: frozenset[int]
    box_body_id: int | None
    obstacle_geom_id: int | None
    imu_quat_adr: int
    imu_gyro_adr: int
    imu_accel_adr: int

    @property
    def contact_geom_ids(self) -> dict[str, int]:
        """Feet then prongs: the geoms meant to touch the ground, by contact name."""
        return {**self.foot_geom_ids, **self.prong_geom_ids}


# --------------------------------------------------------------------------------------------
# URDF preparation


def prepare_urdf(desc: RobotDescription) -> str:
    """Return the URDF text MuJoCo loads (see the module docstring for what changes)."""
    try:
        root = ET.parse(desc.urdf_path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DescriptionError(f"cannot read URDF {desc.urdf_path}: {exc}") from exc
    for tag in ("gazebo", "transmission", "mujoco"):
        for el in root.findall(tag):
            root.remove(el)
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            link.remove(vis)
        for col in link.findall("collision"):
            if col.find("geometry/mesh") is not None:
                link.remove(col)
        for contact in link.findall("contact"):
            link.remove(contact)
    fix_urdf_inertias(root)
    joints = root.findall("joint")
    for j in joints:
        root.remove(j)
    rank = _pinocchio_joint_rank(joints)
    for j in sorted(joints, key=lambda j: rank[str(j.get("name"))]):
        root.append(j)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", discardvisual="false", fusestatic="true",
                  inertiafromgeom="false", balanceinertia="false")
    return ET.tostring(root, encoding="unicode")


def _pinocchio_joint_rank(joints: list[ET.Element]) -> dict[str, int]:
    """Rank every joint in pinocchio's traversal: depth first, sibling joints by name."""
    children: dict[str, list[tuple[str, str]]] = {}
    child_links: set[str] = set()
    parent_links: set[str] = set()
    for j in joints:
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise DescriptionError(f"URDF joint {j.get('name')!r} lacks <parent> or <child>")
        p, c = str(parent.get("link")), str(child.get("link"))
        children.setdefault(p, []).append((str(j.get("name")), c))
        child_links.add(c)
        parent_links.add(p)
    rank: dict[str, int] = {}

    def visit(link: str) -> None:
        for name, child in sorted(children.get(link, [])):
            rank[name] = len(rank)
            visit(child)

    for r in sorted(parent_links - child_links):
        visit(r)
    return rank


def _srdf_disabled_pairs(srdf_path: Path | None) -> list[tuple[str, str]]:
    if srdf_path is None:
        return []
    try:
        root = ET.parse(srdf_path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DescriptionError(f"cannot read SRDF {srdf_path}: {exc}") from exc
    return [(str(e.get("link1")), str(e.get("link2"))) for e in root.iter("disable_collisions")]


# --------------------------------------------------------------------------------------------
# Spec building


def _check_scene(scene: SceneConfig) -> None:
    def box(b: BoxSpec, key: str, needs_mass: bool) -> None:
        size = np.asarray(b.size_m, dtype=float)
        pos = np.asarray(b.position_m, dtype=float)
        if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
            raise ValueError(f"scene.{key}.size_m: expected 3 edge lengths > 0 m, got {b.size_m}")
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"scene.{key}.position_m: expected 3 finite numbers in m, "
                             f"got {b.position_m}")
        if pos[2] - size[2] / 2 < -1e-9:
            raise ValueError(f"scene.{key}.position_m: the box reaches below the floor "
                             f"(bottom at {pos[2] - size[2] / 2:.4f} m)")
        if needs_mass and not (np.isfinite(b.mass_kg) and b.mass_kg > 0):
            raise ValueError(f"scene.{key}.mass_kg: expected a mass > 0 kg, got {b.mass_kg}")

    if scene.box is not None:
        box(scene.box, "box", True)
    if scene.obstacle is not None:
        box(scene.obstacle, "obstacle", False)
    mu = scene.floor_friction
    if mu is not None and not (np.isfinite(mu) and 0 < mu <= 5):
        raise ValueError(f"scene.floor_friction: expected a coefficient in (0, 5], got {mu}")


def _moving_ancestor(spec: mujoco.MjSpec, link: str) -> str | None:
    body = spec.body(link)
    if body is None:
        return None
    while body.parent is not None and body.parent.name != "world" and not body.joints:
        body = body.parent
    return str(body.name)


def _set_contact(geom: mujoco.MjsGeom, mu: float) -> None:
    geom.friction = [mu, 0.005, 0.0001]
    geom.condim = 3
    geom.solref = list(SOLREF)
    geom.solimp = [*SOLIMP, 0.5, 2.0]


def build_spec(desc: RobotDescription, *, timestep_s: float = 0.0005,
               scene: SceneConfig | None = None) -> mujoco.MjSpec:
    """Build the (uncompiled) MuJoCo spec of the robot and its scene.

    Args:
        desc: The robot description.
        timestep_s: Physics step [s].
        scene: Extra objects and floor friction; ``None`` for the floor alone.

    Raises:
        DescriptionError: the URDF does not match the description.
        ValueError: a bad ``timestep_s`` or scene field (named in the message).

    """
    if not (np.isfinite(timestep_s) and 0 < timestep_s <= 0.01):
        raise ValueError(f"timestep_s: expected a step in (0, 0.01] s, got {timestep_s}")
    scene = scene or SceneConfig()
    _check_scene(scene)
    spec = mujoco.MjSpec.from_string(prepare_urdf(desc))
    spec.modelname = desc.name
    opt = spec.option
    opt.timestep = timestep_s
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    opt.impratio = IMPRATIO

    base = spec.body(desc.base_link)
    if base is None or base.parent is None or base.parent.name != "world":
        raise DescriptionError(f"{desc.source}: robot.base_link: {desc.base_link!r} is not the "
                               "URDF's root link")
    base.add_freejoint(name=ROOT_JOINT)

    for body in spec.bodies:
        for geom in body.geoms:
            _set_contact(geom, desc.friction)

    def site(body_name: str, name: str, pos: FloatArray | None = None,
             key: str = "robot") -> None:
        body = spec.body(body_name)
        if body is None:
            raise DescriptionError(f"{desc.source}: {key}: no link {body_name!r} in the URDF")
        body.add_site(name=name, pos=[0.0, 0.0, 0.0] if pos is None else list(pos),
                      size=[0.005, 0.005, 0.005], group=3)

    site(desc.base_link, desc.base_link, key="robot.base_link")
    site(desc.imu_link, desc.imu_link, key="robot.imu_link")
    if desc.end_effector is not None:
        site(desc.end_effector, desc.end_effector, key="robot.end_effector")
    for foot in desc.feet:
        fbody = spec.body(foot)
        if fbody is None:
            raise DescriptionError(f"{desc.source}: robot.feet: no link {foot!r} in the URDF")
        spheres = [g for g in fbody.geoms if g.type == mujoco.mjtGeom.mjGEOM_SPHERE]
        if len(spheres) != 1:
            raise DescriptionError(f"{desc.source}: robot.feet: link {foot!r} needs exactly one "
                                   f"collision sphere, found {len(spheres)}")
        sphere = spheres[0]
        if abs(sphere.size[0] - desc.foot_radius_m) > 1e-12:
            raise DescriptionError(f"{desc.source}: robot.foot_radius_m: {desc.foot_radius_m} m "
                                   f"but the URDF sphere of {foot} has radius {sphere.size[0]} m")
        sphere.name = foot
        site(foot, foot, key="robot.feet")
        site(foot, foot + CONTACT_SUFFIX, np.array(sphere.pos, dtype=float), key="robot.feet")
    for p in desc.prongs:
        base.add_geom(name=p.name, type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                      fromto=[*p.attach_position_m, *p.tip_position_m],
                      size=[p.tip_radius_m, 0.0, 0.0], mass=0.0, rgba=[0.9, 0.5, 0.1, 1.0])
        base.add_site(name=p.name, pos=list(p.tip_position_m), size=[0.005] * 3, group=3)
    for g in base.geoms:
        _set_contact(g, desc.friction)

    for link1, link2 in _srdf_disabled_pairs(desc.srdf_path):
        b1, b2 = _moving_ancestor(spec, link1), _moving_ancestor(spec, link2)
        if b1 is not None and b2 is not None and b1 != b2:
            spec.add_exclude(bodyname1=b1, bodyname2=b2)

    for name, tau in zip(desc.joint_names, desc.tau_max_Nm, strict=True):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_motor()
        act.gear = [1.0, 0, 0, 0, 0, 0]
        act.ctrllimited = True
        act.ctrlrange = [-float(tau), float(tau)]

    imu = desc.imu_link
    for sname, stype in (("imu_quat", mujoco.mjtSensor.mjSENS_FRAMEQUAT),
                         ("imu_gyro", mujoco.mjtSensor.mjSENS_GYRO),
                         ("imu_accel", mujoco.mjtSensor.mjSENS_ACCELEROMETER)):
        spec.add_sensor(name=sname, type=stype, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=imu)

    floor_mu = desc.friction if scene.floor_friction is None else scene.floor_friction
    floor = spec.worldbody.add_geom(name=FLOOR, type=mujoco.mjtGeom.mjGEOM_PLANE,
                                    size=[20.0, 20.0, 0.1], rgba=[0.5, 0.55, 0.6, 1.0])
    _set_contact(floor, floor_mu)
    floor.priority = 1
    spec.worldbody.add_light(pos=[0.0, 0.0, 3.0], dir=[0.0, 0.0, -1.0])
    if scene.box is not None:
        b = scene.box
        body = spec.worldbody.add_body(name="box", pos=list(b.position_m))
        body.add_freejoint(name="box_joint")
        geom = body.add_geom(name="box", type=mujoco.mjtGeom.mjGEOM_BOX,
                             size=[s / 2 for s in b.size_m], rgba=[0.6, 0.4, 0.2, 1.0])
        _set_contact(geom, desc.friction)
        body.explicitinertial = True
        body.ipos = [0.0, 0.0, 0.0]  # unset, MjSpec would copy the body's pos here
        body.iquat = [1.0, 0.0, 0.0, 0.0]
        sx, sy, sz = b.size_m
        body.mass = b.mass_kg
        body.inertia = [b.mass_kg / 12 * (sy**2 + sz**2), b.mass_kg / 12 * (sx**2 + sz**2),
                        b.mass_kg / 12 * (sx**2 + sy**2)]
    if scene.obstacle is not None:
        o = scene.obstacle
        geom = spec.worldbody.add_geom(name="obstacle", type=mujoco.mjtGeom.mjGEOM_BOX,
                                       pos=list(o.position_m), size=[s / 2 for s in o.size_m],
                                       rgba=[0.3, 0.3, 0.8, 1.0])
        _set_contact(geom, desc.friction)
    return spec


def build_mjcf(desc: RobotDescription, *, timestep_s: float = 0.0005,
               scene: SceneConfig | None = None) -> str:
    """Return the model as a self-contained MJCF string (for viewers and files).

    MuJoCo's XML writer keeps about 6 significant digits, so a model loaded from this text
    agrees with pinocchio to about 1e-6 relative (mass 35.6933 vs 35.693337 kg); a process that
    needs the exact model builds it with :func:`build_mujoco_model` (about 6 ms).
    """
    spec = build_spec(desc, timestep_s=timestep_s, scene=scene)
    spec.compile()
    return str(spec.to_xml())


def build_mujoco_model(desc: RobotDescription, *, timestep_s: float = 0.0005,
                       scene: SceneConfig | None = None) -> tuple[mujoco.MjModel, SimIndex]:
    """Compile the MuJoCo model of a robot description and index it.

    Raises:
        DescriptionError: the compiled joint order differs from ``desc.joint_names``.

    """
    keep_mujoco_log_out_of_cwd()  # MuJoCo's warnings would land in MUJOCO_LOG.TXT of the cwd
    spec = build_spec(desc, timestep_s=timestep_s, scene=scene)
    model = spec.compile()
    return model, make_index(model, desc)


def make_index(model: mujoco.MjModel, desc: RobotDescription) -> SimIndex:
    """Index a compiled model built by :func:`build_spec` (also one loaded from its MJCF)."""

    def oid(obj: mujoco.mjtObj, name: str) -> int:
        i = int(mujoco.mj_name2id(model, obj, name))
        if i < 0:
            raise DescriptionError(f"{desc.source}: the MuJoCo model has no "
                                   f"{obj.name.removeprefix('mjOBJ_').lower()} {name!r}")
        return i

    free = oid(mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)
    hinge_ids = [j for j in range(model.njnt)
                 if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE
                 and model.body_rootid[model.jnt_bodyid[j]] == model.jnt_bodyid[free]]
    names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in hinge_ids)
    if names != desc.joint_names:
        raise DescriptionError(
            f"{desc.source}: joints.order: MuJoCo orders the joints as {list(names)}, the "
            f"description (pinocchio) as {list(desc.joint_names)}")
    joint_ids = np.array(hinge_ids, dtype=np.int64)
    qadr = model.jnt_qposadr[joint_ids].astype(np.int64)
    dadr = model.jnt_dofadr[joint_ids].astype(np.int64)
    q0, d0 = int(model.jnt_qposadr[free]), int(model.jnt_dofadr[free])
    nj = len(names)
    if not (np.array_equal(qadr, q0 + 7 + np.arange(nj))
            and np.array_equal(dadr, d0 + 6 + np.arange(nj))):
        raise DescriptionError(f"{desc.source}: the robot's qpos/qvel entries are not contiguous")
    act_ids = np.array([oid(mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in names], dtype=np.int64)
    base_body = int(model.jnt_bodyid[free])
    site = lambda n: oid(mujoco.mjtObj.mjOBJ_SITE, n)  # noqa: E731
    geom = lambda n: oid(mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
    sensor: Callable[[str], int] = lambda n: int(  # noqa: E731
        model.sensor_adr[oid(mujoco.mjtObj.mjOBJ_SENSOR, n)])
    foot_geoms = {f: geom(f) for f in desc.feet}
    box_id = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "box"))
    obst_id = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "obstacle"))
    robot_geoms = frozenset(int(g) for g in range(model.ngeom)
                            if model.body_rootid[model.geom_bodyid[g]] == base_body)
    return SimIndex(
        joint_names=names, free_joint_id=free,
        qpos_slice=slice(q0, q0 + 7 + nj), qvel_slice=slice(d0, d0 + 6 + nj),
        joint_ids=joint_ids, joint_qpos_adr=qadr, joint_dof_adr=dadr, actuator_ids=act_ids,
        base_body_id=base_body,
        foot_body_ids={f: int(model.geom_bodyid[g]) for f, g in foot_geoms.items()},
        foot_site_ids={f: site(f) for f in desc.feet},
        foot_contact_site_ids={f: site(f + CONTACT_SUFFIX) for f in desc.feet},
        prong_site_ids={p.name: site(p.name) for p in desc.prongs},
        imu_site_id=site(desc.imu_link), base_site_id=site(desc.base_link),
        end_effector_site_id=site(desc.end_effector) if desc.end_effector else None,
        foot_geom_ids=foot_geoms, prong_geom_ids={p.name: geom(p.name) for p in desc.prongs},
        floor_geom_id=geom(FLOOR), robot_geom_ids=robot_geoms,
        box_body_id=box_id if box_id >= 0 else None,
        obstacle_geom_id=obst_id if obst_id >= 0 else None,
        imu_quat_adr=sensor("imu_quat"), imu_gyro_adr=sensor("imu_gyro"),
        imu_accel_adr=sensor("imu_accel"),
    )


# --------------------------------------------------------------------------------------------
# Contact readout


@dataclass(frozen=True)
class ConeViolation:
    """One contact whose force leaves its friction cone.

    Attributes:
        geom: Name of the robot geom (foot, prong, or another link's geom).
        normal_N: Normal force [N] (>= 0 pushes the robot away from the environment).
        tangential_N: Magnitude of the tangential force [N].
        mu: Friction coefficient of that contact.

    """

    geom: str
    normal_N: float
    tangential_N: float
    mu: float


def _robot_contacts(model: mujoco.MjModel, data: mujoco.MjData,
                    index: SimIndex) -> list[tuple[int, int, FloatArray, FloatArray]]:
    """Contacts between a robot geom and the environment.

    Returns (contact index, robot geom, force on the robot in world [N], contact-frame force
    [normal, t1, t2] with the normal positive when pushing the robot away).
    """
    out = []
    f6 = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        in1, in2 = g1 in index.robot_geom_ids, g2 in index.robot_geom_ids
        if in1 == in2:
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        frame = np.asarray(c.frame, dtype=float).reshape(3, 3)
        # mj_contactForce gives the force of geom1 on geom2 in the contact frame, whose x axis
        # (the normal) points from geom1 to geom2.
        on_g2 = frame.T @ f6[:3]
        robot, world = (g2, on_g2) if in2 else (g1, -on_g2)
        out.append((i, robot, world, f6[:3].copy()))
    return out


def contact_forces(model: mujoco.MjModel, data: mujoco.MjData,
                   index: SimIndex) -> dict[str, FloatArray]:
    """Force of the environment on each foot and prong, world frame [N], summed over contacts.

    Keys are the feet then the prongs (every key is always present; zero when not touching).
    The environment is everything that is not the robot (floor, obstacle, box). Call after
    ``mj_forward`` or ``mj_step`` (then it describes the last step's constraint forces).
    """
    out = {n: np.zeros(3) for n in index.contact_geom_ids}
    by_geom = {g: n for n, g in index.contact_geom_ids.items()}
    for _, g, f, _ in _robot_contacts(model, data, index):
        name = by_geom.get(g)
        if name is not None:
            out[name] += f
    return out


def other_robot_contacts(model: mujoco.MjModel, data: mujoco.MjData,
                         index: SimIndex) -> list[str]:
    """Names (or ids) of robot geoms other than feet and prongs touching the environment."""
    wanted = set(index.contact_geom_ids.values())
    out = []
    for _, g, _, _ in _robot_contacts(model, data, index):
        if g not in wanted:
            out.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom {g}")
    return out


def friction_cone_violation(model: mujoco.MjModel, data: mujoco.MjData, index: SimIndex, *,
                            rel_tol: float = 1e-3, abs_tol_N: float = 1e-6) -> list[ConeViolation]:
    """Contacts between the robot and the environment outside their friction cone.

    A contact violates its cone when ``|f_t| > mu · f_n · (1 + rel_tol) + abs_tol_N`` or when
    it pulls (``f_n < -abs_tol_N``). MuJoCo's elliptic cones keep every force inside, so a
    violation means a wrong model or a corrupted state; a controller's contact force demands
    are checked against the same μ.
    """
    out = []
    for i, g, _, fc in _robot_contacts(model, data, index):
        mu = float(data.contact[i].friction[0])
        fn, ft = float(fc[0]), float(np.hypot(fc[1], fc[2]))
        if fn < -abs_tol_N or ft > mu * max(fn, 0.0) * (1.0 + rel_tol) + abs_tol_N:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom {g}"
            out.append(ConeViolation(name, fn, ft, mu))
    return out

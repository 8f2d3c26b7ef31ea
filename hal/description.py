"""The robot description: one TOML file per robot, loaded into a typed, validated value.

The file (``deploy/robots/*.toml``) names the URDF shipped by ``example-robot-data``, the joint
order (pinocchio's), per-joint limits, the prongs, friction, the standing pose and the CAN mapping.
pinocchio (:mod:`wbc.model`), MuJoCo (:mod:`hal.sim.model`) and the CAN driver are all built
from the :class:`RobotDescription` this module returns, so every number exists once.

Units are part of the key names (``tau_max_Nm``, ``tip_position_m``...). Positions of prongs are
in the base frame. Every error names the file, the dotted key, and the expected unit.
"""

from __future__ import annotations

import sys
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from hal.config_reader import ConfigReader
from hal.errors import DescriptionError

FloatArray = npt.NDArray[np.float64]

SCHEMA_VERSION = 1
ROBOTS_DIR = Path(__file__).resolve().parent.parent / "deploy" / "robots"


def example_robot_data_dir() -> Path:
    """Return the ``robots/`` folder installed by the PyPI package ``example-robot-data``.

    The wheel installs it under ``<site-packages>/cmeel.prefix/share/example-robot-data/robots``.
    """
    for entry in sys.path:
        cand = Path(entry) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if cand.is_dir():
            return cand
    raise DescriptionError(
        "example-robot-data is not installed (no cmeel.prefix/share/example-robot-data/robots "
        "on sys.path): install the pinned dependencies with tools/ensure_venv.sh"
    )


@dataclass(frozen=True)
class JointLimits:
    """Limits of one actuated joint: torque [N·m], velocity [rad/s], position [rad]."""

    tau_max_Nm: float
    dq_max_rad_s: float
    q_min_rad: float
    q_max_rad: float


@dataclass(frozen=True)
class ProngSpec:
    """A rigid prong fixed to the base.

    Attributes:
        name: Frame name given to the prong tip (pinocchio frame, MuJoCo site).
        attach_position_m: Where the prong leaves the torso, base frame [m].
        tip_position_m: Centre of the hemispherical tip, base frame [m].
        tip_radius_m: Radius of the tip (and of the capsule) [m].
    """

    name: str
    attach_position_m: FloatArray
    tip_position_m: FloatArray
    tip_radius_m: float

    @property
    def contact_point_m(self) -> FloatArray:
        """Lowest point of the tip with the base level, base frame [m]."""
        return self.tip_position_m - np.array([0.0, 0.0, self.tip_radius_m])


@dataclass(frozen=True)
class ActuatorMapping:
    """Where one joint's actuator sits on the CAN buses."""

    joint: str
    joint_index: int
    bus: str
    node_id: int


@dataclass(frozen=True)
class CanBusSpec:
    """One CAN bus: its name (socketcan channel on the robot) and what is on it."""

    name: str
    actuators: tuple[ActuatorMapping, ...]
    imu: bool = False


@dataclass(frozen=True)
class CanSpec:
    """CAN configuration: bit rate [bit/s], FD flag and the buses."""

    bitrate_bps: int
    fd: bool
    buses: tuple[CanBusSpec, ...]
    data_bitrate_bps: int = 5_000_000

    @property
    def actuators(self) -> tuple[ActuatorMapping, ...]:
        """Every actuator mapping, in joint order."""
        out = [a for b in self.buses for a in b.actuators]
        return tuple(sorted(out, key=lambda a: a.joint_index))

    @property
    def imu_bus(self) -> str:
        """Name of the bus that carries the IMU node."""
        for b in self.buses:
            if b.imu:
                return b.name
        raise DescriptionError("no CAN bus carries the IMU (set imu = true on one [[can.buses]])")


@dataclass(frozen=True)
class ActuatorParams:
    """Parameters of the series-elastic actuators (shared by the driver clamp and the sim)."""

    kp_max_Nm_rad: float
    kd_max_Nms_rad: float
    watchdog_timeout_s: float
    torque_bandwidth_Hz: float
    thermal_time_constant_s: float
    thermal_resistance_K_W: float
    ambient_temperature_C: float
    max_temperature_C: float
    winding_resistance_Ohm: float
    torque_constant_Nm_A: float


@dataclass(frozen=True)
class RobotDescription:
    """Typed, validated robot description. Arrays follow :attr:`joint_names` (pinocchio order)."""

    name: str
    source: Path
    urdf_path: Path
    srdf_path: Path | None
    base_link: str
    imu_link: str
    feet: tuple[str, ...]
    foot_radius_m: float
    end_effector: str | None
    joint_names: tuple[str, ...]
    limits: tuple[JointLimits, ...]
    prongs: tuple[ProngSpec, ...]
    friction: float
    stand_base_height_m: float
    q_stand_rad: FloatArray
    can: CanSpec
    actuator: ActuatorParams
    tau_max_Nm: FloatArray = field(init=False)
    dq_max_rad_s: FloatArray = field(init=False)
    q_min_rad: FloatArray = field(init=False)
    q_max_rad: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "tau_max_Nm", np.array([lim.tau_max_Nm for lim in self.limits]))
        object.__setattr__(
            self, "dq_max_rad_s", np.array([lim.dq_max_rad_s for lim in self.limits])
        )
        object.__setattr__(self, "q_min_rad", np.array([lim.q_min_rad for lim in self.limits]))
        object.__setattr__(self, "q_max_rad", np.array([lim.q_max_rad for lim in self.limits]))
        for arr in (self.tau_max_Nm, self.dq_max_rad_s, self.q_min_rad, self.q_max_rad):
            arr.setflags(write=False)
        self.q_stand_rad.setflags(write=False)

    @property
    def n_joints(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    def joint_index(self, name: str) -> int:
        """Index of a joint in :attr:`joint_names`."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise DescriptionError(f"{self.source}: unknown joint {name!r}") from None

    @property
    def q_stand_pinocchio(self) -> FloatArray:
        """Standing configuration in pinocchio's free-flyer convention.

        ``[x, y, z, qx, qy, qz, qw, joints...]``: base position in world [m], base orientation
        quaternion (x, y, z, w) base-to-world, joint positions [rad].
        """
        return np.concatenate(
            [[0.0, 0.0, self.stand_base_height_m, 0.0, 0.0, 0.0, 1.0], self.q_stand_rad]
        )


# --------------------------------------------------------------------------------------------
# Loading and validation

_TOP_KEYS = {"schema_version", "robot", "joints", "limits", "actuator", "prongs", "contact",
             "stand", "can"}
_ROBOT_KEYS = {"name", "urdf", "srdf", "base_link", "imu_link", "feet", "foot_radius_m",
               "end_effector"}
_LIMIT_KEYS = {"tau_max_Nm", "dq_max_rad_s", "q_min_rad", "q_max_rad"}
_PRONG_KEYS = {"name", "attach_position_m", "tip_position_m", "tip_radius_m"}
_ACTUATOR_KEYS = {f.name for f in ActuatorParams.__dataclass_fields__.values()}


def urdf_actuated_joints(urdf_path: Path) -> dict[str, dict[str, float]]:
    """Actuated joints of a URDF with their ``<limit>`` attributes (effort, velocity, ...)."""
    try:
        root = ET.parse(urdf_path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DescriptionError(f"cannot read URDF {urdf_path}: {exc}") from exc
    out: dict[str, dict[str, float]] = {}
    for j in root.iter("joint"):
        if j.get("type") in ("revolute", "continuous", "prismatic"):
            lim = j.find("limit")
            attrs = {} if lim is None else {k: float(v) for k, v in lim.attrib.items()}
            out[str(j.get("name"))] = attrs
    return out


def fix_urdf_inertias(root: ET.Element) -> None:
    """Make every non-positive-definite ``<inertia>`` of a parsed URDF diagonal, in place.

    The matrix keeps ixx, iyy, izz and loses its products of inertia (ANYmal's 1e-6 base
    inertia becomes diag(1e-6)). The one rule for pinocchio (:mod:`wbc.model`) and MuJoCo
    (:mod:`hal.sim.model`), so both see the same masses and inertias.
    """
    for inertia in root.iter("inertia"):
        g = {k: float(inertia.get(k, "0")) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")}
        mat = np.array([[g["ixx"], g["ixy"], g["ixz"]],
                        [g["ixy"], g["iyy"], g["iyz"]],
                        [g["ixz"], g["iyz"], g["izz"]]])
        if not np.linalg.eigvalsh(mat)[0] > 0.0:
            for key in ("ixy", "ixz", "iyz"):
                inertia.set(key, "0")


def urdf_frame_names(urdf_path: Path) -> set[str]:
    """Names of all links and joints in a URDF (pinocchio creates a frame for each)."""
    root = ET.parse(urdf_path).getroot()
    return {str(e.get("name")) for e in root if e.tag in ("link", "joint")}


def load_description(path: str | Path) -> RobotDescription:
    """Load and validate a robot description file.

    Args:
        path: A TOML file, or the bare name of one in ``deploy/robots`` (``"anymal_b"``).

    Raises:
        DescriptionError: naming the file, the dotted key and the expected unit.
    """
    p = Path(path)
    if not p.suffix and not p.exists():
        p = ROBOTS_DIR / f"{p.name}.toml"
    try:
        text = p.read_text()
    except OSError as exc:
        raise DescriptionError(f"cannot read robot description {p}: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DescriptionError(f"{p}: not valid TOML: {exc}") from exc
    return parse_description(data, p)


def parse_description(data: Mapping[str, Any], source: Path) -> RobotDescription:
    """Validate already-parsed TOML data (see :func:`load_description`)."""
    r = ConfigReader(DescriptionError, prefix=f"{source}: ")
    r.check_keys(data, "", _TOP_KEYS, _TOP_KEYS - {"actuator"})
    if data["schema_version"] != SCHEMA_VERSION:
        raise r.fail("schema_version", f"expected {SCHEMA_VERSION}, got {data['schema_version']!r}")

    robot = r.table(data, "robot", _ROBOT_KEYS, _ROBOT_KEYS - {"srdf", "end_effector"})
    name = r.string(robot, "name", "robot")
    erd = example_robot_data_dir()
    urdf_path = erd / r.string(robot, "urdf", "robot")
    if not urdf_path.is_file():
        raise r.fail("robot.urdf", f"no such URDF in example-robot-data: {urdf_path}")
    srdf_path = erd / r.string(robot, "srdf", "robot") if "srdf" in robot else None
    if srdf_path is not None and not srdf_path.is_file():
        raise r.fail("robot.srdf", f"no such SRDF in example-robot-data: {srdf_path}")
    frames = urdf_frame_names(urdf_path)
    base_link = r.string(robot, "base_link", "robot")
    imu_link = r.string(robot, "imu_link", "robot")
    for key, frame in (("base_link", base_link), ("imu_link", imu_link)):
        if frame not in frames:
            raise r.fail(f"robot.{key}", f"{frame!r} is not a link of {urdf_path.name}")
    feet_raw = robot["feet"]
    if not isinstance(feet_raw, list) or not all(isinstance(f, str) for f in feet_raw):
        raise r.fail("robot.feet", f"expected a list of frame names, got {feet_raw!r}")
    for f in feet_raw:
        if f not in frames:
            raise r.fail("robot.feet", f"{f!r} is not a link of {urdf_path.name}")
    foot_radius = r.number(robot, "foot_radius_m", "robot", "m", positive=True, hi=0.2)
    end_effector = r.string(robot, "end_effector", "robot") if "end_effector" in robot else None
    if end_effector is not None and end_effector not in frames:
        raise r.fail("robot.end_effector", f"{end_effector!r} is not a frame of {urdf_path.name}")

    joints_tbl = r.table(data, "joints", {"order"}, {"order"})
    order = joints_tbl["order"]
    if not isinstance(order, list) or not all(isinstance(j, str) for j in order):
        raise r.fail("joints.order", f"expected a list of joint names, got {order!r}")
    if len(set(order)) != len(order):
        raise r.fail("joints.order", "duplicate joint names")
    urdf_joints = urdf_actuated_joints(urdf_path)
    if set(order) != set(urdf_joints):
        missing = sorted(set(urdf_joints) - set(order))
        extra = sorted(set(order) - set(urdf_joints))
        raise r.fail("joints.order", f"does not match the URDF's actuated joints "
                     f"(missing: {missing}, not in URDF: {extra})")
    expected_order = sorted(order, key=_pinocchio_sort_key(urdf_path))
    if list(order) != expected_order:
        raise r.fail("joints.order", "must be pinocchio's joint order (depth-first, siblings "
                     "sorted by name): " + ", ".join(expected_order))

    limits_tbl = r.table(data, "limits")
    for k in limits_tbl:
        if not any(j == k or j.endswith("_" + k) for j in order):
            raise r.fail(f"limits.{k}", "matches no joint (use a joint name or a suffix like HAA)")
    limits: list[JointLimits] = []
    for j in order:
        lim_key: str | None = (j if j in limits_tbl else
                               next((k for k in limits_tbl if j.endswith("_" + k)), None))
        if lim_key is None:
            raise r.fail(f"limits.{j}", "no limits for this joint (add [limits.<joint or suffix>])")
        where = f"limits.{lim_key}"
        lt = r.check_keys(limits_tbl[lim_key], where, _LIMIT_KEYS, _LIMIT_KEYS)
        lim = JointLimits(
            tau_max_Nm=r.number(lt, "tau_max_Nm", where, "N·m", positive=True, hi=1000.0),
            dq_max_rad_s=r.number(lt, "dq_max_rad_s", where, "rad/s", positive=True, hi=100.0),
            q_min_rad=r.number(lt, "q_min_rad", where, "rad", lo=-10.0, hi=10.0),
            q_max_rad=r.number(lt, "q_max_rad", where, "rad", lo=-10.0, hi=10.0),
        )
        if lim.q_min_rad >= lim.q_max_rad:
            raise r.fail(f"{where}.q_min_rad", "must be < q_max_rad [rad]")
        effort = urdf_joints[j].get("effort")
        if effort is not None and effort > 0 and lim.tau_max_Nm > effort:
            raise r.fail(f"{where}.tau_max_Nm",
                         f"{lim.tau_max_Nm} N·m exceeds the URDF effort {effort} N·m of {j}")
        limits.append(lim)

    act_tbl = data.get("actuator", {})
    r.check_keys(act_tbl, "actuator", _ACTUATOR_KEYS, _ACTUATOR_KEYS)
    units = {"kp_max_Nm_rad": "N·m/rad", "kd_max_Nms_rad": "N·m·s/rad", "watchdog_timeout_s": "s",
             "torque_bandwidth_Hz": "Hz", "thermal_time_constant_s": "s",
             "thermal_resistance_K_W": "K/W", "ambient_temperature_C": "°C",
             "max_temperature_C": "°C", "winding_resistance_Ohm": "Ohm",
             "torque_constant_Nm_A": "N·m/A"}
    act = ActuatorParams(**{
        k: r.number(act_tbl, k, "actuator", u, positive=not k.endswith("_C"), lo=-50.0)
        for k, u in units.items()
    })

    prongs_raw = data["prongs"]
    if not isinstance(prongs_raw, list):
        raise r.fail("prongs", "expected an array of tables [[prongs]]")
    prongs: list[ProngSpec] = []
    for i, pt in enumerate(prongs_raw):
        where = f"prongs[{i}]"
        if not isinstance(pt, Mapping):
            raise r.fail(where, "expected a table")
        r.check_keys(pt, where, _PRONG_KEYS, _PRONG_KEYS)
        pname = r.string(pt, "name", where)
        if pname in frames:
            raise r.fail(f"{where}.name", f"{pname!r} clashes with a URDF frame")
        prongs.append(ProngSpec(
            name=pname,
            attach_position_m=r.vector(pt, "attach_position_m", where, 3, "m"),
            tip_position_m=r.vector(pt, "tip_position_m", where, 3, "m"),
            tip_radius_m=r.number(pt, "tip_radius_m", where, "m", positive=True, hi=0.2),
        ))
    if len({p.name for p in prongs}) != len(prongs):
        raise r.fail("prongs", "duplicate prong names")

    contact = r.table(data, "contact", {"friction"}, {"friction"})
    friction = r.number(contact, "friction", "contact", "(dimensionless)", positive=True, hi=5.0)

    stand = r.table(data, "stand", {"base_height_m", "q_rad"}, {"base_height_m", "q_rad"})
    base_h = r.number(stand, "base_height_m", "stand", "m", positive=True, hi=2.0)
    q_tbl = r.table(data, "stand.q_rad", set(order), set(order))
    q_stand = np.array([r.number(q_tbl, j, "stand.q_rad", "rad") for j in order])
    for i, j in enumerate(order):
        if not limits[i].q_min_rad <= q_stand[i] <= limits[i].q_max_rad:
            raise r.fail(f"stand.q_rad.{j}", f"{q_stand[i]} rad outside the joint limits")

    can = _parse_can(r, data, order)
    return RobotDescription(
        name=name, source=source, urdf_path=urdf_path, srdf_path=srdf_path, base_link=base_link,
        imu_link=imu_link, feet=tuple(feet_raw), foot_radius_m=foot_radius,
        end_effector=end_effector, joint_names=tuple(order), limits=tuple(limits),
        prongs=tuple(prongs), friction=friction, stand_base_height_m=base_h, q_stand_rad=q_stand,
        can=can, actuator=act,
    )


def _parse_can(r: ConfigReader, data: Mapping[str, Any], order: Sequence[str]) -> CanSpec:
    can = r.table(data, "can", {"bitrate_bps", "fd", "data_bitrate_bps", "buses"},
                  {"bitrate_bps", "fd", "buses"})
    bitrate = int(r.number(can, "bitrate_bps", "can", "bit/s", lo=10_000, hi=1_000_000))
    data_bitrate = int(r.number(can, "data_bitrate_bps", "can", "bit/s", lo=1_000_000,
                                hi=8_000_000)) if "data_bitrate_bps" in can else 5_000_000
    fd = r.boolean(can, "fd", "can")
    buses_raw = can["buses"]
    if not isinstance(buses_raw, list) or not buses_raw:
        raise r.fail("can.buses", "expected a non-empty array of tables [[can.buses]]")
    seen_joints: set[str] = set()
    buses: list[CanBusSpec] = []
    n_imu = 0
    for i, bt in enumerate(buses_raw):
        where = f"can.buses[{i}]"
        if not isinstance(bt, Mapping):
            raise r.fail(where, "expected a table")
        r.check_keys(bt, where, {"name", "actuators", "imu"}, {"name"})
        bname = r.string(bt, "name", where)
        imu = r.boolean(bt, "imu", where) if "imu" in bt else False
        n_imu += imu
        acts: list[ActuatorMapping] = []
        nodes: set[int] = set()
        for k, at in enumerate(bt.get("actuators", [])):
            aw = f"{where}.actuators[{k}]"
            if not isinstance(at, Mapping):
                raise r.fail(aw, "expected a table {joint = ..., node_id = ...}")
            r.check_keys(at, aw, {"joint", "node_id"}, {"joint", "node_id"})
            joint = r.string(at, "joint", aw)
            if joint not in order:
                raise r.fail(f"{aw}.joint", f"unknown joint {joint!r}")
            if joint in seen_joints:
                raise r.fail(f"{aw}.joint", f"joint {joint!r} mapped twice")
            node = r.integer(at, "node_id", aw, lo=1, hi=15)
            if node in nodes:
                raise r.fail(f"{aw}.node_id", f"node id {node} used twice on bus {bname}")
            nodes.add(node)
            seen_joints.add(joint)
            acts.append(ActuatorMapping(joint, list(order).index(joint), bname, node))
        buses.append(CanBusSpec(bname, tuple(acts), imu))
    if len({b.name for b in buses}) != len(buses):
        raise r.fail("can.buses", "duplicate bus names")
    missing = [j for j in order if j not in seen_joints]
    if missing:
        raise r.fail("can.buses", f"joints without an actuator mapping: {missing}")
    if n_imu != 1:
        raise r.fail("can.buses", f"exactly one bus must carry the IMU (imu = true), found {n_imu}")
    return CanSpec(bitrate_bps=bitrate, fd=fd, buses=tuple(buses), data_bitrate_bps=data_bitrate)


def _pinocchio_sort_key(urdf_path: Path) -> Any:
    """Key that sorts joint names into pinocchio's order (depth-first, children by name)."""
    root = ET.parse(urdf_path).getroot()
    children: dict[str, list[tuple[str, str]]] = {}
    child_links: set[str] = set()
    for j in root.iter("joint"):
        parent = j.find("parent")
        child = j.find("child")
        if parent is None or child is None:
            continue
        children.setdefault(str(parent.get("link")), []).append(
            (str(j.get("name")), str(child.get("link"))))
        child_links.add(str(child.get("link")))
    roots = [str(link.get("name")) for link in root.iter("link")
             if link.get("name") not in child_links]
    rank: dict[str, int] = {}

    def visit(link: str) -> None:
        for jname, child in sorted(children.get(link, [])):
            rank[jname] = len(rank)
            visit(child)

    for rt in roots:
        visit(rt)
    return lambda name: rank.get(name, len(rank))

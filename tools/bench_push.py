"""Push the simulated robot with a rising horizontal force until it fails (docs/robustness.md).

Run ``.venv/bin/python -m tools.bench_push`` (or ``tools/bench_push.py``): for each case (a
posture and a direction) the robot process as ``deploy/run_robot --sim`` composes it
(:class:`deploy.runtime.RobotRuntime`: in-process MuJoCo sim bank on ``virtual`` CAN in
lockstep, the whole-body controller, the supervisor and the SUF worker at ``--suf-rate``) is
pushed on the base origin by a horizontal force that rises at ``--ramp-rate`` [N/s] from zero,
until the first failure tick or the end of the ramp. A readable table goes to stdout, then one
JSON line (the last line); each case's time series goes to ``--out`` as ``.npz``.

Cases (``--cases stand:+x,prongs:-y``; default: both postures × ``+x -x +y -y``, and the
diagonals ``+x+y +x-y -x+y -x-y`` with ``--diagonals``):

* ``stand``: trial ``stand`` (no phase requests), sim start pose ``stand``; the push starts at
  :data:`STAND_PUSH_START_S`; the stance is the four feet.
* ``prongs``: trial ``prongs`` (the robot lowers at 2 s and rests ON_PRONGS from about 5.5 s),
  sim start pose ``stand``; the push starts at :data:`PRONGS_PUSH_START_S` (as
  ``deploy/scenarios/push_prongs.toml``), once resting; the stance is the four feet and both
  prongs.

The push is a :class:`hal.sim.bank.PushProfile`: force ``F_end · d̂`` (world frame, horizontal
unit direction ``d̂``), ``ramp_s = F_end / rate``, then a long hold, applied at the base origin
(``point_base_m`` 0), with ``F_end = 1.3 ×`` the static limit. The static limit is the
project's own SUF ``single`` method along ``d̂`` (largest force on the base origin, world
frame, that the stance can carry statically within friction and torque limits: the same
:class:`suf.problem.ProblemBuilder` and contact convention as :class:`suf.monitor.SufMonitor`),
at the nominal pose for ``F_end`` and again at the true (sim) pose of the push start for the
reported limit and ratio.

Failure (:func:`failures`, judged every tick on the sim's ground truth read between ticks,
never seen by the controller): torso tilt > 30°; base origin below 0.2 m; a robot geom other
than the feet and the prongs touching the floor; the controller on the safe path or a latched
fault; the base origin carried more than 0.25 m horizontally from where it was at the push
start. Reported per case: which criterion fired first (all that fired on that tick), the true
push magnitude then (``SimBank.push_force_N``), the time and phase, the ratio to the static
limit, and the push magnitude when the base had moved 2 cm horizontally (a stiffness hint; it
depends on the ramp rate).

``--random N --seed S`` runs seeded random pushes while standing instead (trial ``stand``, push
from 2 s, hold 3 s; :func:`draw_random_pushes`), in two groups reported separately:
``beyond`` (peak min(1.05 L_s, 0.9 L_p), directions with L_p >= 1.2 L_s; success: no failure
and ON_PRONGS at the end) and ``below`` (peak 0.2-0.5 L_s; success: no failure and no
lowering); ramp rates uniform in 10-100 N/s. ``--plots`` draws the figures from the cases'
series (after running them, or ``--from`` a folder of existing series; :func:`make_plots`).

Wall times of this shared machine are only comparable through the yardstick printed beside
them (:func:`tools.bench_common.yardstick`). Exit codes (docs/exit_codes.md): 0 done (a robot
that falls is a result, not an error), 1 a run failed while running, 2 usage error, 4 the
simulator did not come up.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import logging
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:  # run as tools/bench_push.py
    sys.path.insert(0, str(REPO))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import numpy.typing as npt  # noqa: E402

from deploy.runtime import RobotRuntime, RuntimeConfig, StartError, start_pose  # noqa: E402
from deploy.tick import TickRecord  # noqa: E402
from hal.exit_codes import (  # noqa: E402
    EXIT_NO_HARDWARE,
    EXIT_OK,
    EXIT_RUNTIME_FAULT,
    EXIT_SIM_DOWN,
    EXIT_USAGE,
)
from hal.help_format import DefaultsHelpFormatter  # noqa: E402
from hal.sim.__main__ import bank_config_from  # noqa: E402
from hal.sim.bank import PushProfile, SimBank  # noqa: E402
from hal.sim.model import SimIndex  # noqa: E402
from suf.directions import SingleSolver  # noqa: E402
from suf.models import wbc_contacts  # noqa: E402
from suf.problem import ProblemBuilder  # noqa: E402
from suf.result import SufResult  # noqa: E402
from tools.bench_common import (  # noqa: E402
    OUT,
    check_out_dir,
    fmt_yardstick,
    format_table,
    loadavg,
    process_cpu_s,
    write_json_line,
    yardstick,
)
from wbc.model import RobotModel  # noqa: E402

FloatArray = npt.NDArray[np.float64]
log = logging.getLogger("bench_push")

ROBOT = "anymal_b"
RATE_HZ = 400.0
"""Control rate [Hz] (the runtime's default)."""
POSTURES = ("stand", "prongs")
STAND_PUSH_START_S = 2.0
"""Sim time the push starts while standing [s] (the start pose has settled by then)."""
PRONGS_PUSH_START_S = 7.0
"""Sim time the push starts on the prongs [s] (ON_PRONGS from about 5.5 s)."""
QUICK_PUSH_START_S = 1.0
"""``--quick``: sim time the push starts [s] (standing only)."""
LOCKSTEP_TIMEOUT_S = 2.0
"""The sim bank's lockstep liveness timeout [s] (see :class:`hal.sim.bank.BankConfig`)."""
LIMIT_MARGIN = 1.3
"""``F_end`` = this × the static limit [-]."""
HOLD_S = 60.0
"""Hold at ``F_end`` after the ramp [s]; the run ends at the end of the ramp, so the hold only
keeps the force from ramping down if the last tick lands past it."""
STIFFNESS_DISP_M = 0.02
"""Horizontal displacement of the base origin whose push force is reported [m]."""
DEFAULT_RAMP_N_S = 5.0
QUICK_RAMP_N_S = 50.0

_S = 1.0 / math.sqrt(2.0)
DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0),
    "+x+y": (_S, _S, 0.0), "+x-y": (_S, -_S, 0.0),
    "-x+y": (-_S, _S, 0.0), "-x-y": (-_S, -_S, 0.0),
}
"""Push directions by name: horizontal unit vectors, world frame."""
MAIN_DIRECTIONS = ("+x", "-x", "+y", "-y")
DIAGONALS = ("+x+y", "+x-y", "-x+y", "-x-y")

CRITERIA = ("tilt", "base_low", "link_contact", "safe_path", "carried")
"""Failure criteria, in the order :func:`failures` reports them."""


class BenchError(RuntimeError):
    """A case cannot be run (e.g. its stance has no static limit along the direction)."""


# --------------------------------------------------------------------------------------------
# Cases


@dataclass(frozen=True)
class Case:
    """One push run: a posture and a push direction.

    Attributes:
        posture: ``stand`` or ``prongs``.
        direction: A key of :data:`DIRECTIONS` (``+x``, ``-y``, ``+x+y``...).
    """

    posture: str
    direction: str

    def __post_init__(self) -> None:
        if self.posture not in POSTURES:
            raise ValueError(f"posture {self.posture!r}: one of {', '.join(POSTURES)}")
        if self.direction not in DIRECTIONS:
            raise ValueError(f"direction {self.direction!r}: one of {', '.join(DIRECTIONS)}")

    @property
    def label(self) -> str:
        """``posture:direction``, as ``--cases`` spells it."""
        return f"{self.posture}:{self.direction}"

    @property
    def unit(self) -> FloatArray:
        """Push direction, world frame (horizontal unit vector)."""
        return np.array(DIRECTIONS[self.direction], dtype=float)

    @property
    def slug(self) -> str:
        """A file-name-safe label (``stand_px``, ``prongs_mx_py``)."""
        d = self.direction.replace("+", "_p").replace("-", "_m")
        return f"{self.posture}{d}"


def default_cases(diagonals: bool = False) -> tuple[Case, ...]:
    """Both postures × the four main directions (then the four diagonals if asked)."""
    dirs = MAIN_DIRECTIONS + (DIAGONALS if diagonals else ())
    return tuple(Case(p, d) for p in POSTURES for d in dirs)


def parse_cases(text: str) -> tuple[Case, ...]:
    """``stand:+x,prongs:-y`` -> cases, in the given order.

    Raises:
        ValueError: an empty list, an entry without ``:``, an unknown posture or direction, or
            a case named twice (the message names the entry).
    """
    items = [s.strip() for s in text.split(",")]
    if not any(items):
        raise ValueError("no case given (e.g. stand:+x,prongs:-y)")
    out: list[Case] = []
    for item in items:
        posture, sep, direction = item.partition(":")
        if not sep:
            raise ValueError(f"{item!r}: expected posture:direction, e.g. stand:+x")
        try:
            case = Case(posture.strip(), direction.strip())
        except ValueError as exc:
            raise ValueError(f"{item!r}: {exc}") from None
        if case in out:
            raise ValueError(f"{item!r}: named twice")
        out.append(case)
    return tuple(out)


def push_start_s(posture: str, quick: bool = False) -> float:
    """Sim time the push starts in ``posture`` [s]."""
    if posture == "prongs":
        return PRONGS_PUSH_START_S
    return QUICK_PUSH_START_S if quick else STAND_PUSH_START_S


def trial_of(posture: str) -> str:
    """The runtime trial (:func:`wbc.script.named_script`) of ``posture``."""
    return {"stand": "stand", "prongs": "prongs"}[posture]


# --------------------------------------------------------------------------------------------
# Static limit (the project's SUF, ``single`` method)


def stance(rm: RobotModel, posture: str) -> tuple[str, ...]:
    """Contacts carrying the robot when the push starts: the feet (and the prongs on them)."""
    feet = tuple(rm.foot_contact_frame_ids)
    return feet + tuple(rm.prong_frame_ids) if posture == "prongs" else feet


def nominal_pose(rm: RobotModel, posture: str) -> FloatArray:
    """Level-base configuration of ``posture`` with its stance on the floor (pinocchio q).

    ``stand``: the standing joint angles at the height where the foot spheres touch the floor;
    ``prongs``: lowered until the prong tips touch it (:meth:`wbc.model.RobotModel.q_on_prongs`).
    """
    if posture == "prongs":
        return rm.q_on_prongs()
    return rm.stand_at_height(rm.standing_height_m())


class StaticLimit:
    """Largest static push on the base origin along a direction, per contact set.

    The SUF ``single`` method (:class:`suf.directions.SingleSolver`): max ``f`` such that the
    force ``F = f·d̂`` (world frame, applied by the environment on the robot at the base frame's
    origin) is rejectable with the contacts' friction pyramids (the description's μ) and the
    joint torque limits, static (v = 0, q̈ = 0). Built like :class:`suf.monitor.SufMonitor`'s
    problems (contacts where the foot and prong-tip spheres touch the ground), so it equals
    ``python -m suf compute --method single --direction ...`` on the monitor's case file.
    One builder per contact set is kept (building one costs tens of ms, a solve about 1 ms).
    """

    def __init__(self, rm: RobotModel) -> None:
        self.rm = rm
        self.end_effector = str(rm.model.frames[rm.base_frame_id].name)
        self._builders: dict[tuple[str, ...], ProblemBuilder] = {}

    def prepare(self, contacts: Sequence[str]) -> None:
        """Build the problem builder of a contact set now (else on first use)."""
        self._builder(tuple(contacts))

    def _builder(self, key: tuple[str, ...]) -> ProblemBuilder:
        b = self._builders.get(key)
        if b is None:
            rm = self.rm
            b = ProblemBuilder(rm.model, wbc_contacts(rm, key), self.end_effector,
                               float(rm.desc.friction), rm.tau_max_Nm)
            self._builders[key] = b
        return b

    def __call__(self, q: npt.ArrayLike, contacts: Sequence[str],
                 direction: npt.ArrayLike) -> SufResult:
        """The limit [N] (``suf_N``; 0 with status ``infeasible`` if nothing is rejectable).

        Args:
            q: (nq,) pinocchio configuration (base position [m], quaternion x,y,z,w, joints).
            contacts: Feet and prongs in stance (``rm.contact_names``).
            direction: (3,) push direction, world frame (normalised here).
        """
        prob = self._builder(tuple(contacts)).build(np.asarray(q, dtype=float))
        return SingleSolver(np.asarray(direction, dtype=float)).solve(prob)


def push_profile(unit: npt.ArrayLike, limit_N: float, rate_N_s: float, start_s: float,
                 margin: float = LIMIT_MARGIN, hold_s: float = HOLD_S) -> PushProfile:
    """The rising push of a case: ``F_end · d̂`` reached at ``rate_N_s`` from ``start_s``.

    Args:
        unit: Push direction, world frame (normalised here).
        limit_N: Static limit along it [N]; ``F_end = margin · limit_N``.
        rate_N_s: Ramp rate [N/s] (> 0).
        start_s: Sim time the ramp starts [s].
        margin: ``F_end`` / limit [-].
        hold_s: Hold at ``F_end`` after the ramp [s].

    Raises:
        ValueError: a non-positive limit, rate or margin, or a zero direction.
    """
    d = np.asarray(unit, dtype=float)
    n = float(np.linalg.norm(d))
    if not n > 0.0:
        raise ValueError("push direction: must be a non-zero vector")
    if not (math.isfinite(limit_N) and limit_N > 0.0):
        raise ValueError(f"static limit: must be > 0 N, got {limit_N!r}")
    if not (math.isfinite(rate_N_s) and rate_N_s > 0.0):
        raise ValueError(f"ramp rate: must be > 0 N/s, got {rate_N_s!r}")
    if not (math.isfinite(margin) and margin > 0.0):
        raise ValueError(f"margin: must be > 0, got {margin!r}")
    f_end = margin * limit_N
    force = f_end * d / n
    return PushProfile(force_N=(float(force[0]), float(force[1]), float(force[2])),
                       start_s=start_s, ramp_s=f_end / rate_N_s, hold_s=hold_s,
                       point_base_m=(0.0, 0.0, 0.0))


# --------------------------------------------------------------------------------------------
# Failure detection (ground truth)


@dataclass(frozen=True)
class FailureLimits:
    """Thresholds of :func:`failures`.

    Attributes:
        tilt_deg: Torso tilt (angle between the base z axis and world z) that is a fall [°].
        min_base_height_m: Base origin height below which the robot has fallen [m], world z.
        max_carry_m: Horizontal distance of the base origin from its position at the push
            start that counts as carried away [m].
    """

    tilt_deg: float = 30.0
    min_base_height_m: float = 0.2
    max_carry_m: float = 0.25


def read_truth(model: mujoco.MjModel, data: mujoco.MjData, index: SimIndex) -> dict[str, Any]:
    """The ground truth the failure criteria judge, from a MuJoCo state.

    Valid after ``mj_forward`` or ``mj_step`` (contacts are then those of the last step).

    Returns:
        ``base_pos_m`` (3,) base origin, world [m]; ``tilt_rad`` angle between the base z axis
        and world z [rad]; ``link_contacts``: the robot geoms other than the feet and prongs
        touching the floor, as ``body`` or ``body/geom`` names.
    """
    qpos = data.qpos[index.qpos_slice]
    w, x, y, z = (float(v) for v in qpos[3:7])  # MuJoCo's free joint: w, x, y, z
    n2 = w * w + x * x + y * y + z * z
    # world z component of the base z axis: R[2, 2] of the unit quaternion
    cz = 1.0 - 2.0 * (x * x + y * y) / n2 if n2 > 0 else 1.0
    allowed = set(index.contact_geom_ids.values())
    floor = index.floor_geom_id
    links: list[str] = []
    for i in range(data.ncon):
        c = data.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if floor not in (g1, g2) or float(c.dist) > 0.0:
            continue
        g = g2 if g1 == floor else g1
        if g in allowed or g not in index.robot_geom_ids:
            continue
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g]))
        gname = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        name = f"{body}/{gname}" if gname else f"{body}/geom {g}"
        if name not in links:
            links.append(name)
    return {"base_pos_m": np.array(qpos[:3], dtype=float),
            "tilt_rad": float(math.acos(max(-1.0, min(1.0, cz)))),
            "link_contacts": links}


def failures(truth: Mapping[str, Any], *, safe_path: bool = False, fault: str | None = None,
             origin_xy_m: npt.ArrayLike | None = None,
             limits: FailureLimits | None = None) -> list[str]:
    """The failure criteria (:data:`CRITERIA` order) that hold for one tick; empty: none.

    Args:
        truth: :func:`read_truth`'s dict (``base_pos_m``, ``tilt_rad``, ``link_contacts``).
        safe_path: The tick sent the supervisor's safe command (``TickRecord.safe_path``).
        fault: The latched fault (``TickRecord.fault``), if any.
        origin_xy_m: Base origin x, y at the push start, world [m] (None: before the push,
            ``carried`` is not judged).
        limits: Thresholds (None: the defaults of :class:`FailureLimits`).
    """
    limits = limits if limits is not None else FailureLimits()
    pos = np.asarray(truth["base_pos_m"], dtype=float)
    out: list[str] = []
    if math.degrees(float(truth["tilt_rad"])) > limits.tilt_deg:
        out.append("tilt")
    if float(pos[2]) < limits.min_base_height_m:
        out.append("base_low")
    if truth["link_contacts"]:
        out.append("link_contact")
    if safe_path or fault is not None:
        out.append("safe_path")
    if origin_xy_m is not None:
        d = float(np.hypot(*(pos[:2] - np.asarray(origin_xy_m, dtype=float))))
        if d > limits.max_carry_m:
            out.append("carried")
    return out


class PushTruth:
    """Truth probe of :meth:`RobotRuntime.run`: the sim state of each tick, read between ticks.

    Called right after the tick's receive, while the lockstep bank waits for this tick's
    commands, so the state is that of the physics the controller is answering.
    """

    def __init__(self, bank: SimBank) -> None:
        self.bank = bank

    def __call__(self, tick: int, t_s: float) -> dict[str, Any]:
        """``read_truth`` plus sim time ``t_s`` [s], ``push_N`` (3,) world [N], ``q`` (pin)."""
        bank = self.bank
        out = read_truth(bank.model, bank.data, bank.index)
        out["t_s"] = float(bank.t_s)
        out["push_N"] = bank.push_force_N().copy()
        out["q"] = bank.q_pin()
        return out


# --------------------------------------------------------------------------------------------
# One case


def ext_force_of(r: TickRecord) -> tuple[bool, FloatArray]:
    """The controller's estimate of the external force on the base, world [N], if it has one.

    Reads ``ext_force`` (an array, or an object with ``force_world_N``) or ``ext`` (an object
    with ``force_world_N`` and ``valid``, as ``wbc.external_wrench.WrenchEstimate``), whichever
    the record has; looked up by name, so records without an estimate work too.

    Returns:
        (the record has such a field, the force (3,) or NaNs when the field is None or the
        estimate is not valid yet).
    """
    nan = np.full(3, math.nan)
    for name in ("ext_force", "ext"):
        if not hasattr(r, name):
            continue
        ext = getattr(r, name)
        if ext is None or not getattr(ext, "valid", True):
            return True, nan
        value = getattr(ext, "force_world_N", ext)
        try:
            return True, np.asarray(value, dtype=float).reshape(3)
        except (TypeError, ValueError):
            return True, nan
    return False, nan


@dataclass
class PushRecorder:
    """Per-tick series of one run and the failure bookkeeping (fed by ``on_record``).

    Attributes:
        start_s: Sim time the push starts [s].
        tau_max_Nm: Joint torque bounds τ̄ [N·m] (the ratio's denominator).
        limits: Failure thresholds.
        stop: Called once at the first failure tick (ends the run).
        push_ratio_of: Reads the supervisor's push ratio of the tick just recorded
            (``RobotRuntime.supervisor.push_ratio``: estimated push / rejectable force in its
            direction, 0 when not judged); None: not recorded.
    """

    start_s: float
    tau_max_Nm: FloatArray
    limits: FailureLimits = field(default_factory=FailureLimits)
    stop: Callable[[], None] | None = None
    push_ratio_of: Callable[[], float] | None = None
    t_s: list[float] = field(default_factory=list)
    push_N: list[FloatArray] = field(default_factory=list)
    base_pos_m: list[FloatArray] = field(default_factory=list)
    tilt_deg: list[float] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    tau_ratio_cmd: list[float] = field(default_factory=list)
    suf_N: list[float] = field(default_factory=list)
    ext_force_N: list[FloatArray] = field(default_factory=list)
    push_ratio: list[float] = field(default_factory=list)
    has_ext_force: bool = False
    origin_xy_m: FloatArray | None = None
    q_at_push: FloatArray | None = None
    phase_at_push: str | None = None
    failure: dict[str, Any] | None = None
    force_at_disp_N: float | None = None
    left_stand: dict[str, Any] | None = None
    """The first tick whose phase is not STAND: ``t_s``, true push ``force_N``, ``phase``."""
    first_request: dict[str, Any] | None = None
    """The first tick the supervisor asked to lower: ``t_s``, true push ``force_N``."""

    def __call__(self, r: TickRecord) -> None:
        """Record tick ``r`` (its ``truth`` is a :class:`PushTruth` dict) and judge it."""
        truth = r.truth
        assert isinstance(truth, dict)
        t = float(truth["t_s"])
        pos = truth["base_pos_m"]
        push = truth["push_N"]
        f = float(np.linalg.norm(push))
        self.t_s.append(t)
        self.push_N.append(push)
        self.base_pos_m.append(pos)
        self.tilt_deg.append(math.degrees(truth["tilt_rad"]))
        self.phase.append(r.phase)
        out = r.wbc
        self.tau_ratio_cmd.append(float(np.max(np.abs(out.tau_Nm) / self.tau_max_Nm))
                                  if out is not None and not r.safe_path else math.nan)
        self.suf_N.append(float(r.suf.suf_N) if r.suf is not None else math.nan)
        has, ext = ext_force_of(r)
        if has:
            self.has_ext_force = True
            self.ext_force_N.append(ext)
        if self.push_ratio_of is not None:
            self.push_ratio.append(float(self.push_ratio_of()))
        if self.left_stand is None and r.phase != "STAND":
            self.left_stand = {"t_s": t, "force_N": f, "phase": r.phase}
        if self.first_request is None and getattr(r, "lower_requested", False):
            self.first_request = {"t_s": t, "force_N": f}
        if self.origin_xy_m is None and t >= self.start_s:
            self.origin_xy_m = np.array(pos[:2], dtype=float)
            self.q_at_push = np.array(truth["q"], dtype=float)
            self.phase_at_push = r.phase
        if self.origin_xy_m is not None and self.force_at_disp_N is None and float(
                np.hypot(*(pos[:2] - self.origin_xy_m))) >= STIFFNESS_DISP_M:
            self.force_at_disp_N = f
        if self.failure is None:
            fired = failures(truth, safe_path=r.safe_path, fault=r.fault,
                             origin_xy_m=self.origin_xy_m, limits=self.limits)
            if fired:
                self.failure = {"criterion": fired[0], "criteria": fired, "force_N": f,
                                "t_s": t, "phase": r.phase, "fault": r.fault,
                                "link_contacts": list(truth["link_contacts"]),
                                "before_push": self.origin_xy_m is None}
                if self.stop is not None:
                    self.stop()

    def arrays(self) -> dict[str, npt.NDArray[Any]]:
        """The series as arrays (what the ``.npz`` holds)."""
        out: dict[str, npt.NDArray[Any]] = {
            "t_s": np.asarray(self.t_s), "push_N": np.asarray(self.push_N).reshape(-1, 3),
            "base_pos_m": np.asarray(self.base_pos_m).reshape(-1, 3),
            "tilt_deg": np.asarray(self.tilt_deg), "phase": np.asarray(self.phase, dtype=str),
            "tau_ratio_cmd": np.asarray(self.tau_ratio_cmd), "suf_N": np.asarray(self.suf_N)}
        if self.has_ext_force:
            out["ext_force_N"] = np.asarray(self.ext_force_N).reshape(-1, 3)
        if self.push_ratio_of is not None:
            out["push_ratio"] = np.asarray(self.push_ratio, dtype=float)
        return out

    def meta(self) -> dict[str, Any]:
        """The run's scalars the ``.npz`` also holds (the plots read them).

        ``push_start_s``, ``failure_t_s`` (NaN: no failure), ``criterion`` ("": none).
        """
        fail = self.failure
        return {"push_start_s": np.float64(self.start_s),
                "failure_t_s": np.float64(fail["t_s"] if fail is not None else math.nan),
                "criterion": np.asarray(fail["criterion"] if fail is not None else "")}


@dataclass(frozen=True)
class Options:
    """What :func:`main` runs.

    Attributes:
        cases: The cases, in order.
        ramp_rate_N_s: Push ramp rate [N/s].
        suf_rate_hz: SUF worker rate [Hz] (0: no SUF worker).
        out_dir: Folder of the ``.npz`` series (created).
        quick: Push start at :data:`QUICK_PUSH_START_S` while standing (tests).
        limits: Failure thresholds.
        command: The command line, for the report.
        random_n: ``--random``: pushes per group (None: the push-to-failure cases).
        seed: ``--seed`` of the random draw.
        random_groups: ``--random-groups``, in :data:`RANDOM_GROUPS` order.
        plots: ``--plots``: draw the figures (after the cases, or from ``plots_from``).
        plots_from: ``--from``: the folder of existing ``.npz`` series (no run).
        report: ``--report``: a file whose last JSON line is this tool's report of those
            series (failure marks for series that do not hold them).
        figures_dir: ``--figures-dir``: also copy the figures there.
    """

    cases: tuple[Case, ...] = field(default_factory=default_cases)
    ramp_rate_N_s: float = DEFAULT_RAMP_N_S
    suf_rate_hz: float = 20.0
    out_dir: Path = OUT / "bench_push"
    quick: bool = False
    limits: FailureLimits = field(default_factory=FailureLimits)
    command: str = "python -m tools.bench_push"
    random_n: int | None = None
    seed: int = 1
    random_groups: tuple[str, ...] = ("beyond", "below")
    plots: bool = False
    plots_from: Path | None = None
    report: Path | None = None
    figures_dir: Path | None = None


def series_path(out_dir: Path, case: Case) -> Path:
    """Where a case's time series goes."""
    return out_dir / f"bench_push_{case.slug}.npz"


def _r(x: float | None, nd: int = 2) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


@dataclass
class RunOutcome:
    """What one closed-loop push run left: the series, the runtime summary, the costs."""

    rec: PushRecorder
    summary: dict[str, Any]
    counters: dict[str, float]
    wall_s: float
    cpu_s: float
    children_cpu_s: float


def run_push(rm: RobotModel, trial: str, profile: PushProfile, start_s: float,
             duration_s: float, opts: Options, label: str) -> RunOutcome:
    """Run the robot process with ``profile`` applied, until ``duration_s`` [s] or a failure.

    The recorder judges every tick (:func:`failures`) and reads the supervisor's push ratio.

    Raises:
        StartError: the runtime did not come up.
    """
    desc = rm.desc
    pose = start_pose(rm, "stand")
    # lockstep_timeout_s: a liveness guard only; a tick slower than it (first calls, a loaded
    # machine) would advance the physics on stale commands, so it is long and counted.
    bank_cfg = dataclasses.replace(
        bank_config_from({}, pose, desc, mode="lockstep", rate_hz=RATE_HZ,
                         lockstep_timeout_s=LOCKSTEP_TIMEOUT_S), push=profile)
    # silence_timeout_s: the lockstep bank paces the loop in sim time, but the driver's
    # silence watchdog runs on the wall clock; a slow tick of this loaded 2-core machine must
    # not read as a dead bus (the same value as the other closed-loop tools).
    cfg = RuntimeConfig(robot=ROBOT, sim=True, interface="virtual", sim_mode="lockstep",
                        bank=bank_cfg, start_pose="stand", trial=trial,
                        rate_hz=RATE_HZ, suf_rate_hz=opts.suf_rate_hz, silence_timeout_s=1.0)
    rt = RobotRuntime(cfg, desc)
    rec = PushRecorder(start_s, rm.tau_max_Nm, opts.limits, stop=rt.request_stop,
                       push_ratio_of=lambda: float(rt.supervisor.push_ratio))
    w0, c0 = time.perf_counter(), time.process_time()
    children_cpu = 0.0
    counters: dict[str, float] = {}
    try:
        rt.start()
        bank = rt.sim_bank
        if bank is None:
            raise StartError("sim", "the runtime did not start an in-process sim bank")
        log.info("%s: push up to %.1f N from %.1f s (ramp %.2f s, hold %.1f s)", label,
                 float(np.linalg.norm(profile.force_N)), start_s, profile.ramp_s,
                 profile.hold_s)
        rt.run(duration_s, on_record=rec, truth=PushTruth(bank))
        counters = bank.counters.as_dict()
        children_cpu = _children_cpu_s()
    finally:
        summary = rt.stop()
    return RunOutcome(rec, summary, counters, time.perf_counter() - w0,
                      time.process_time() - c0, children_cpu)


def run_case(rm: RobotModel, limit: StaticLimit, case: Case, opts: Options) -> dict[str, Any]:
    """Push ``case`` to failure with the robot runtime; returns its figures (JSON-able).

    Raises:
        StartError: the runtime did not come up.
        BenchError: the stance has no static limit along the direction.
    """
    contacts = stance(rm, case.posture)
    q0 = nominal_pose(rm, case.posture)
    nominal = limit(q0, contacts, case.unit)
    if nominal.status != "optimal" or nominal.suf_N <= 0.0:
        raise BenchError(f"{case.label}: no static limit at the nominal pose "
                           f"({nominal.status})")
    start = push_start_s(case.posture, opts.quick)
    profile = push_profile(case.unit, nominal.suf_N, opts.ramp_rate_N_s, start)
    f_end = float(np.linalg.norm(profile.force_N))
    run = run_push(rm, trial_of(case.posture), profile, start, start + profile.ramp_s, opts,
                   case.label)
    rec, summary, counters = run.rec, run.summary, run.counters
    wall, cpu, children_cpu = run.wall_s, run.cpu_s, run.children_cpu_s
    expected = "ON_PRONGS" if case.posture == "prongs" else "STAND"
    if rec.phase_at_push is not None and rec.phase_at_push != expected:
        log.warning("%s: the push started in phase %s, not %s", case.label, rec.phase_at_push,
                    expected)
    at_push = None
    if rec.q_at_push is not None:
        at_push = limit(rec.q_at_push, contacts, case.unit)
    limit_N = at_push.suf_N if at_push is not None else nominal.suf_N
    fail = rec.failure
    fail_N = fail["force_N"] if fail is not None else None
    path = series_path(opts.out_dir, case)
    arrays: dict[str, Any] = rec.arrays()
    saved: dict[str, Any] = {**arrays, **rec.meta(), "f_end_N": np.float64(f_end)}
    np.savez_compressed(path, **saved)
    return {
        "case": case.label, "posture": case.posture, "direction": case.direction,
        "direction_unit": [round(float(x), 6) for x in case.unit],
        "failed": fail is not None,
        "failure_force_N": _r(fail_N),
        "criterion": fail["criterion"] if fail is not None else "no failure up to F_end",
        "criteria": fail["criteria"] if fail is not None else [],
        "failure_t_s": _r(fail["t_s"], 4) if fail is not None else None,
        "failure_phase": fail["phase"] if fail is not None else None,
        "failure_fault": fail["fault"] if fail is not None else None,
        "failure_link_contacts": fail["link_contacts"] if fail is not None else [],
        "failure_before_push": fail["before_push"] if fail is not None else False,
        "static_limit_N": _r(limit_N),
        "static_limit_status": (at_push or nominal).status,
        "static_limit_nominal_N": _r(nominal.suf_N),
        "static_limit_contacts": list(contacts),
        "ratio": _r(fail_N / limit_N, 3) if fail_N is not None and limit_N > 0 else None,
        "force_at_2cm_N": _r(rec.force_at_disp_N),
        "f_end_N": _r(f_end), "ramp_rate_N_s": opts.ramp_rate_N_s, "push_start_s": start,
        "phase_at_push": rec.phase_at_push,
        "max_tau_ratio_cmd": _r(float(np.nanmax(arrays["tau_ratio_cmd"]))
                                if np.isfinite(arrays["tau_ratio_cmd"]).any() else None, 4),
        "sim_s": _r(rec.t_s[-1] if rec.t_s else 0.0, 4),
        "controller_s": _r(summary.get("controller_time_s"), 4),
        "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
        "loop_wall_s": _r(summary.get("wall_s")), "loop_cpu_s": _r(summary.get("cpu_s")),
        "suf_worker_cpu_s": round(children_cpu, 2),
        "real_time_factor": _r(summary.get("real_time_factor"), 3),
        "lockstep_timeouts": int(counters.get("lockstep_timeouts", 0)),
        "bank": {k: counters.get(k) for k in ("cone_violations", "other_contacts",
                                              "saturated_periods")},
        "exit_reason": summary.get("exit_reason"),
        "summary_fault": summary.get("safety_latched"),
        "summary_controller_fault": summary.get("controller_fault"),
        "summary_phase": summary.get("phase"),
        "suf_worker": summary.get("suf_worker"),
        "has_ext_force": rec.has_ext_force,
        "left_stand_N": _r(rec.left_stand["force_N"]) if rec.left_stand else None,
        "left_stand_t_s": _r(rec.left_stand["t_s"], 4) if rec.left_stand else None,
        "lower_requests": summary.get("lower_requests"),
        "first_push_event": first_push_event(summary),
        "push_ratio_max": _r(summary.get("push_ratio_max"), 3),
        "external_force_max_N": _r((summary.get("external_force") or {}).get("max_N")),
        "series": str(path),
    }


def first_push_event(summary: Mapping[str, Any]) -> str | None:
    """The message of the run summary's first safety event of source ``push`` (or None)."""
    for e in summary.get("safety_events") or ():
        if e.get("source") == "push":
            return str(e.get("message"))
    return None


def _children_cpu_s() -> float:
    """CPU time [s] of this process's live children (the SUF worker), 0 if unreadable."""
    try:
        import psutil

        total = 0.0
        for ch in psutil.Process().children(recursive=True):
            try:
                total += process_cpu_s(ch.pid)
            except psutil.Error:
                continue
        return total
    except Exception:  # psutil missing or the process table unreadable: not a figure
        return 0.0


def _report_header(opts: Any, mode: str) -> dict[str, Any]:
    """The JSON line's first fields: what ran, when, where (with the machine's yardstick)."""
    return {
        "bench": "push", "mode": mode,
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": opts.command,
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "loadavg": loadavg(), "yardstick": yardstick()},
    }


def main(opts: Options) -> dict[str, Any]:
    """Run every case; return the report (JSON-able).

    Raises:
        StartError: a runtime did not come up.
    """
    from hal.description import load_description
    from wbc.model import build_model

    rm = build_model(load_description(ROBOT))
    limit = StaticLimit(rm)
    w0, c0 = time.perf_counter(), time.process_time()
    out: dict[str, Any] = {
        **_report_header(opts, "cases"),
        "options": {"cases": [c.label for c in opts.cases],
                    "ramp_rate_N_s": opts.ramp_rate_N_s, "suf_rate_hz": opts.suf_rate_hz,
                    "quick": opts.quick, "rate_hz": RATE_HZ, "limit_margin": LIMIT_MARGIN,
                    "limits": dataclasses.asdict(opts.limits), "out": str(opts.out_dir)},
        "cases": [],
    }
    for case in opts.cases:
        res = run_case(rm, limit, case, opts)
        log.info("%s: %s at %s N (static limit %s N), %.0f s wall", case.label,
                 res["criterion"], res["failure_force_N"], res["static_limit_N"], res["wall_s"])
        out["cases"].append(res)
    out["wall_s"] = round(time.perf_counter() - w0, 2)
    out["cpu_s"] = round(time.process_time() - c0, 2)
    out["yardstick_end"] = yardstick()
    return out


# --------------------------------------------------------------------------------------------
# Random pushes while standing (--random)

RANDOM_GROUPS = ("beyond", "below")
"""The groups of ``--random``, in the order they run and are reported."""
RANDOM_TITLES = {"beyond": "beyond standing", "below": "below half"}
RANDOM_PUSH_START_S = STAND_PUSH_START_S
"""Sim time a random push starts [s] (trial ``stand``)."""
RANDOM_HOLD_S = 3.0
"""Hold at the peak [s]."""
RANDOM_TAIL_S = 0.5
"""The run goes on this long after the hold [s] (the force then ramps down)."""
RANDOM_RATE_N_S = (10.0, 100.0)
"""Ramp rate range [N/s] (uniform)."""
BEYOND_MIN_PRONGS_RATIO = 1.2
"""``beyond``: the direction is drawn again while L_p < this × L_s."""
BEYOND_STAND_FACTOR = 1.05
BEYOND_PRONGS_FACTOR = 0.9
"""``beyond``: peak = min(BEYOND_STAND_FACTOR · L_s, BEYOND_PRONGS_FACTOR · L_p)."""
BELOW_PEAK_FRACTION = (0.2, 0.5)
"""``below``: peak / L_s range (uniform)."""
MAX_REDRAWS = 1000
"""Directions drawn for one push before giving up (:class:`BenchError`)."""


@dataclass(frozen=True)
class RandomPush:
    """One drawn push while standing (``--random``).

    Attributes:
        group: ``beyond`` or ``below`` (:data:`RANDOM_GROUPS`).
        index: Its number in the group (0-based).
        angle_deg: Direction, world frame: angle from +x towards +y [°], in [0, 360).
        limit_stand_N: Static limit along it standing (four feet, nominal pose) L_s [N].
        limit_prongs_N: Static limit along it on the prongs (four feet and both prongs,
            ``rm.q_on_prongs()``) L_p [N] (0 when infeasible).
        peak_N: Peak push [N].
        rate_N_s: Ramp rate [N/s].
        redraws: Directions drawn and rejected before this one.
    """

    group: str
    index: int
    angle_deg: float
    limit_stand_N: float
    limit_prongs_N: float
    peak_N: float
    rate_N_s: float
    redraws: int = 0

    @property
    def unit(self) -> FloatArray:
        """Push direction, world frame (horizontal unit vector)."""
        return direction_of(self.angle_deg)

    @property
    def label(self) -> str:
        """``beyond#03``."""
        return f"{self.group}#{self.index:02d}"

    @property
    def ramp_s(self) -> float:
        """Ramp duration [s]."""
        return self.peak_N / self.rate_N_s

    def profile(self) -> PushProfile:
        """The push: ``peak · d̂`` at the base origin, ramp, hold, then it ramps down.

        The ramp starts at :data:`RANDOM_PUSH_START_S`; the hold is :data:`RANDOM_HOLD_S`.
        """
        f = self.peak_N * self.unit
        return PushProfile(force_N=(float(f[0]), float(f[1]), 0.0),
                           start_s=RANDOM_PUSH_START_S, ramp_s=self.ramp_s,
                           hold_s=RANDOM_HOLD_S, point_base_m=(0.0, 0.0, 0.0))

    @property
    def duration_s(self) -> float:
        """Controller time the run lasts [s]: the end of the hold plus :data:`RANDOM_TAIL_S`."""
        return RANDOM_PUSH_START_S + self.ramp_s + RANDOM_HOLD_S + RANDOM_TAIL_S


def direction_of(angle_deg: float) -> FloatArray:
    """Horizontal unit vector at ``angle_deg`` [°] from +x towards +y (world frame)."""
    a = math.radians(angle_deg)
    return np.array([math.cos(a), math.sin(a), 0.0])


def parse_groups(text: str) -> tuple[str, ...]:
    """``beyond,below`` -> the groups in :data:`RANDOM_GROUPS` order.

    Raises:
        ValueError: an empty list or an unknown group.
    """
    items = {s.strip() for s in text.split(",") if s.strip()}
    if not items:
        raise ValueError(f"no group given (one or more of {', '.join(RANDOM_GROUPS)})")
    bad = sorted(items - set(RANDOM_GROUPS))
    if bad:
        raise ValueError(f"unknown group {', '.join(bad)} (one of {', '.join(RANDOM_GROUPS)})")
    return tuple(g for g in RANDOM_GROUPS if g in items)


def draw_random_pushes(limit: StaticLimit, n: int, seed: int,
                       groups: Sequence[str] = RANDOM_GROUPS) -> tuple[RandomPush, ...]:
    """``n`` seeded pushes per group, the groups in :data:`RANDOM_GROUPS` order.

    Each group has its own stream (``numpy.random.default_rng([seed, group number])``), so a
    group draws the same pushes whether or not the other one is drawn. Per push: the angle
    uniform in [0, 360)°, drawn again while a static limit is not a positive optimum or, for
    ``beyond``, while L_p < :data:`BEYOND_MIN_PRONGS_RATIO` · L_s; then the peak (``beyond``:
    min(1.05 L_s, 0.9 L_p); ``below``: uniform in [0.2, 0.5] · L_s), then the ramp rate
    (uniform in :data:`RANDOM_RATE_N_S`).

    Raises:
        ValueError: ``n`` < 1, a negative seed or an unknown group.
        BenchError: :data:`MAX_REDRAWS` directions in a row were rejected.
    """
    if n < 1:
        raise ValueError(f"n: must be >= 1, got {n}")
    if seed < 0:
        raise ValueError(f"seed: must be >= 0, got {seed}")
    unknown = [g for g in groups if g not in RANDOM_GROUPS]
    if unknown:
        raise ValueError(f"unknown group {', '.join(unknown)}")
    rm = limit.rm
    q_stand, q_prongs = nominal_pose(rm, "stand"), nominal_pose(rm, "prongs")
    c_stand, c_prongs = stance(rm, "stand"), stance(rm, "prongs")
    out: list[RandomPush] = []
    for gi, group in enumerate(RANDOM_GROUPS):
        if group not in groups:
            continue
        rng = np.random.default_rng([seed, gi])
        for i in range(n):
            for redraws in range(MAX_REDRAWS):  # noqa: B007 (kept: the count is reported)
                angle = float(rng.uniform(0.0, 360.0))
                d = direction_of(angle)
                ls = limit(q_stand, c_stand, d)
                lp = limit(q_prongs, c_prongs, d)
                l_s = ls.suf_N if ls.status == "optimal" else 0.0
                l_p = lp.suf_N if lp.status == "optimal" else 0.0
                if not l_s > 0.0:
                    continue
                if group == "beyond" and not l_p >= BEYOND_MIN_PRONGS_RATIO * l_s:
                    continue
                break
            else:
                raise BenchError(f"{group}: {MAX_REDRAWS} directions in a row rejected")
            if group == "beyond":
                peak = min(BEYOND_STAND_FACTOR * l_s, BEYOND_PRONGS_FACTOR * l_p)
            else:
                peak = float(rng.uniform(*BELOW_PEAK_FRACTION)) * l_s
            rate = float(rng.uniform(*RANDOM_RATE_N_S))
            out.append(RandomPush(group, i, angle, float(l_s), float(l_p), float(peak), rate,
                                  redraws))
    return tuple(out)


def random_success(group: str, res: Mapping[str, Any]) -> bool:
    """Whether a random push's result counts as a success in ``group``.

    ``beyond``: no failure and the last phase ON_PRONGS. ``below``: no failure and no lowering
    (the phase never left STAND and the summary's ``lower_requests`` is 0).
    """
    if res["failed"]:
        return False
    if group == "beyond":
        return bool(res["final_phase"] == "ON_PRONGS")
    return res["left_stand_N"] is None and res["left_stand_t_s"] is None and (
        res["lower_requests"] == 0)


def random_series_path(out_dir: Path, push: RandomPush) -> Path:
    """Where a random push's time series goes."""
    return out_dir / f"bench_push_random_{push.group}_{push.index:02d}.npz"


def run_random_push(rm: RobotModel, limit: StaticLimit, push: RandomPush,
                    opts: Options) -> dict[str, Any]:
    """Run one random push while standing; returns its figures (JSON-able).

    Raises:
        StartError: the runtime did not come up.
    """
    run = run_push(rm, "stand", push.profile(), RANDOM_PUSH_START_S, push.duration_s, opts,
                   push.label)
    rec, summary = run.rec, run.summary
    at_push = None
    if rec.q_at_push is not None:
        at_push = limit(rec.q_at_push, stance(rm, "stand"), push.unit)
    fail = rec.failure
    path = random_series_path(opts.out_dir, push)
    arrays: dict[str, Any] = rec.arrays()
    saved: dict[str, Any] = {**arrays, **rec.meta(), "f_end_N": np.float64(push.peak_N)}
    np.savez_compressed(path, **saved)
    final_phase = rec.phase[-1] if rec.phase else summary.get("phase")
    ext = summary.get("external_force") or {}
    tilt = arrays["tilt_deg"]
    res: dict[str, Any] = {
        "group": push.group, "index": push.index, "label": push.label,
        "angle_deg": round(push.angle_deg, 2),
        "direction_unit": [round(float(x), 6) for x in push.unit],
        "limit_stand_N": _r(push.limit_stand_N), "limit_prongs_N": _r(push.limit_prongs_N),
        "limit_stand_at_push_N": _r(at_push.suf_N) if at_push is not None else None,
        "peak_N": _r(push.peak_N), "rate_N_s": _r(push.rate_N_s),
        "ramp_s": _r(push.ramp_s, 3), "hold_s": RANDOM_HOLD_S, "redraws": push.redraws,
        "left_stand_N": _r(rec.left_stand["force_N"]) if rec.left_stand else None,
        "left_stand_t_s": _r(rec.left_stand["t_s"], 4) if rec.left_stand else None,
        "left_stand_phase": rec.left_stand["phase"] if rec.left_stand else None,
        "request_N": _r(rec.first_request["force_N"]) if rec.first_request else None,
        "request_t_s": _r(rec.first_request["t_s"], 4) if rec.first_request else None,
        "final_phase": final_phase,
        "failed": fail is not None,
        "criterion": fail["criterion"] if fail is not None else None,
        "criteria": fail["criteria"] if fail is not None else [],
        "failure_force_N": _r(fail["force_N"]) if fail is not None else None,
        "failure_t_s": _r(fail["t_s"], 4) if fail is not None else None,
        "failure_phase": fail["phase"] if fail is not None else None,
        "failure_fault": fail["fault"] if fail is not None else None,
        "failure_link_contacts": fail["link_contacts"] if fail is not None else [],
        "max_tilt_deg": _r(float(np.max(tilt)) if tilt.size else None),
        "lower_requests": summary.get("lower_requests"),
        "push_event": first_push_event(summary),
        "push_ratio_max": _r(summary.get("push_ratio_max"), 3),
        "external_force_max_N": _r(ext.get("max_N")),
        "relaxed_ticks": summary.get("relaxed_ticks"),
        "safety_events": [f"{e.get('t_s')} {e.get('source')}: {e.get('message')}"
                          for e in (summary.get("safety_events") or ())][:20],
        "sim_s": _r(rec.t_s[-1] if rec.t_s else 0.0, 4),
        "wall_s": round(run.wall_s, 2), "cpu_s": round(run.cpu_s, 2),
        "real_time_factor": _r(summary.get("real_time_factor"), 3),
        "lockstep_timeouts": int(run.counters.get("lockstep_timeouts", 0)),
        "exit_reason": summary.get("exit_reason"),
        "summary_fault": summary.get("safety_latched"),
        "series": str(path),
    }
    res["success"] = random_success(push.group, res)
    return res


def main_random(opts: Options) -> dict[str, Any]:
    """Draw and run the random pushes; return the report (JSON-able, ``mode: random``).

    Raises:
        StartError: a runtime did not come up.
        BenchError: no direction satisfied a group's rule.
    """
    from hal.description import load_description
    from wbc.model import build_model

    assert opts.random_n is not None
    rm = build_model(load_description(ROBOT))
    limit = StaticLimit(rm)
    pushes = draw_random_pushes(limit, opts.random_n, opts.seed, opts.random_groups)
    w0, c0 = time.perf_counter(), time.process_time()
    out: dict[str, Any] = {
        **_report_header(opts, "random"),
        "options": {"n": opts.random_n, "seed": opts.seed, "groups": list(opts.random_groups),
                    "suf_rate_hz": opts.suf_rate_hz, "rate_hz": RATE_HZ,
                    "push_start_s": RANDOM_PUSH_START_S, "hold_s": RANDOM_HOLD_S,
                    "tail_s": RANDOM_TAIL_S, "rate_range_N_s": list(RANDOM_RATE_N_S),
                    "beyond": {"min_prongs_ratio": BEYOND_MIN_PRONGS_RATIO,
                               "stand_factor": BEYOND_STAND_FACTOR,
                               "prongs_factor": BEYOND_PRONGS_FACTOR},
                    "below": {"peak_fraction": list(BELOW_PEAK_FRACTION)},
                    "limits": dataclasses.asdict(opts.limits), "out": str(opts.out_dir)},
        "groups": {},
    }
    for group in opts.random_groups:
        results = []
        for push in (p for p in pushes if p.group == group):
            res = run_random_push(rm, limit, push, opts)
            log.info("%s: %.0f deg, peak %.1f N at %.1f N/s: %s, end %s, %s", push.label,
                     push.angle_deg, push.peak_N, push.rate_N_s,
                     "ok" if res["success"] else "NOT ok", res["final_phase"],
                     res["criterion"] or "no failure")
            results.append(res)
        out["groups"][group] = {"title": RANDOM_TITLES[group], "n": len(results),
                                "successes": sum(1 for r in results if r["success"]),
                                "failures": sum(1 for r in results if r["failed"]),
                                "pushes": results}
    out["wall_s"] = round(time.perf_counter() - w0, 2)
    out["cpu_s"] = round(time.process_time() - c0, 2)
    out["yardstick_end"] = yardstick()
    return out


def random_count_line(group: str, g: Mapping[str, Any]) -> str:
    """``beyond standing: 19/20 end ON_PRONGS with no fall``."""
    what = ("end ON_PRONGS with no fall" if group == "beyond"
            else "with no lowering and no fall")
    return f"{RANDOM_TITLES[group]}: {g['successes']}/{g['n']} {what}"


def random_table(res: Mapping[str, Any]) -> str:
    """The readable summary of :func:`main_random`'s report: a table and a count per group."""
    m, o = res["machine"], res["options"]
    lines = [
        f"random pushes while standing, {res['date']}, {m['platform']}, {m['cpus']} CPUs, "
        f"load {m['loadavg'][0] if m['loadavg'] else float('nan'):.2f}",
        f"  seed {o['seed']}, {o['n']} per group, push from {o['push_start_s']:g} s, hold "
        f"{o['hold_s']:g} s, SUF worker {o['suf_rate_hz']} Hz, {fmt_yardstick(m['yardstick'])}"]
    for group, g in res["groups"].items():
        rows = []
        for r in g["pushes"]:
            rows.append([r["label"], f"{r['angle_deg']:.1f}", _cell(r["limit_stand_N"]),
                         _cell(r["limit_prongs_N"]), _cell(r["peak_N"]), _cell(r["rate_N_s"]),
                         _cell(r["left_stand_N"]), _cell(r["final_phase"]),
                         _cell(r["criterion"]), _cell(r["max_tilt_deg"]),
                         _cell(r["lower_requests"]), "yes" if r["success"] else "NO",
                         _cell(r["wall_s"])])
        lines += ["", f"{RANDOM_TITLES[group]}:",
                  format_table(["push", "angle [deg]", "L_s [N]", "L_p [N]", "peak [N]",
                                "rate [N/s]", "left STAND [N]", "end phase", "failure",
                                "max tilt [deg]", "lower req", "ok", "wall [s]"], rows,
                               align="<>>>>>><<>><>")]
        for r in g["pushes"]:
            if r["push_event"] and (not r["success"] or group == "below"):
                lines.append(f"  {r['label']}: {r['push_event']}")
            if r["failed"]:
                lines.append(f"  {r['label']}: failure {', '.join(r['criteria'])} at "
                             f"{r['failure_t_s']} s, push {r['failure_force_N']} N, phase "
                             f"{r['failure_phase']}"
                             + (f", fault {r['failure_fault']}" if r["failure_fault"] else "")
                             + (f", contacts {', '.join(r['failure_link_contacts'])}"
                                if r["failure_link_contacts"] else ""))
    lines.append("")
    lines += [random_count_line(group, g) for group, g in res["groups"].items()]
    lines.append(f"total wall {res['wall_s']} s, CPU {res['cpu_s']} s (this process)")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Figures (--plots) from the saved series

FORCE_DISP_PNG = "bench_push_force_displacement.png"
STAND_MARGIN_PNG = "bench_push_stand_margin.png"
POSTURE_COLOURS = {"stand": "tab:blue", "prongs": "tab:orange"}
FORCE_AXIS_MARGIN = 1.3
"""Force axes end at this × the largest true push of the panel (the estimate can spike far
beyond it when the robot falls; those spikes are clipped)."""

Series = dict[str, npt.NDArray[Any]]


def _pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (imported on first use: runs do not need it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def load_series(folder: Path) -> dict[Case, Series]:
    """The push-to-failure series in ``folder`` (``bench_push_<slug>.npz``), by case.

    Cases in :data:`POSTURES` × :data:`DIRECTIONS` order; missing files are skipped.
    """
    out: dict[Case, Series] = {}
    for posture in POSTURES:
        for d in DIRECTIONS:
            case = Case(posture, d)
            path = series_path(folder, case)
            if path.is_file():
                with np.load(path) as z:
                    out[case] = {k: z[k] for k in z.files}
    return out


def read_report(path: Path) -> dict[str, dict[str, Any]]:
    """The cases of the last JSON line in ``path`` holding this tool's report, by label.

    Raises:
        ValueError: no such line.
    """
    import json

    for line in reversed(path.read_text(encoding="utf-8", errors="replace").splitlines()):
        line = line.strip()
        if not line.startswith("{"):
            continue
        try:
            obj = json.loads(line)
        except ValueError:
            continue
        if isinstance(obj, dict) and obj.get("bench") == "push" and "cases" in obj:
            return {str(c["case"]): c for c in obj["cases"]}
    raise ValueError(f"{path}: no JSON line of bench_push's push-to-failure report")


def _index_at(t_s: npt.NDArray[Any], t: float) -> int:
    """The first sample at or after ``t`` [s] (the last one if none)."""
    i = int(np.searchsorted(t_s, t - 1e-9))
    return min(i, t_s.size - 1)


def push_start_index(z: Series, case_report: Mapping[str, Any] | None = None) -> int:
    """The sample of the push start.

    The series' ``push_start_s``, else the report's, else the last sample before the push
    first becomes non-zero.
    """
    t = z["t_s"]
    if "push_start_s" in z:
        return _index_at(t, float(z["push_start_s"]))
    if case_report is not None and case_report.get("push_start_s") is not None:
        return _index_at(t, float(case_report["push_start_s"]))
    nz = np.flatnonzero(np.linalg.norm(z["push_N"], axis=1) > 0.0)
    return max(int(nz[0]) - 1, 0) if nz.size else 0


def failure_mark(z: Series, case_report: Mapping[str, Any] | None = None
                 ) -> tuple[int, str] | None:
    """(sample, label) of the failure; None: the run did not fail.

    From the series' ``failure_t_s`` and ``criterion``, else from the report; without either,
    the last sample labelled ``end of series`` (a run ends at its failure or at the end of its
    ramp).
    """
    t = z["t_s"]
    if t.size == 0:
        return None
    if "failure_t_s" in z:
        ft = float(z["failure_t_s"])
        if not math.isfinite(ft):
            return None
        return _index_at(t, ft), str(z["criterion"]) if "criterion" in z else "failure"
    if case_report is not None:
        if not case_report.get("failed"):
            return None
        return _index_at(t, float(case_report["failure_t_s"])), str(case_report["criterion"])
    return t.size - 1, "end of series"


def lowering_index(z: Series, start: int = 0) -> int | None:
    """The first sample from ``start`` whose phase is not STAND (None: it stayed)."""
    idx = np.flatnonzero(z["phase"][start:] != "STAND")
    return int(idx[0]) + start if idx.size else None


def horizontal_displacement_mm(z: Series, start: int) -> FloatArray:
    """Horizontal distance of the base origin from its push-start position [mm], per sample."""
    xy = z["base_pos_m"][:, :2]
    return np.asarray(1e3 * np.hypot(*(xy - xy[start]).T), dtype=float)


def ext_force_norm_N(z: Series) -> FloatArray | None:
    """|estimated external force| [N] per sample (NaN where not valid); None: not recorded."""
    if "ext_force_N" not in z:
        return None
    return np.asarray(np.linalg.norm(z["ext_force_N"], axis=1), dtype=float)


def plot_force_displacement(series: Mapping[Case, Series], path: Path,
                            report: Mapping[str, Mapping[str, Any]] | None = None) -> Path:
    """Force vs horizontal base displacement, one panel per direction, postures overlaid.

    Solid: the true push magnitude; dashed: the controller's |estimated external force| (where
    the series has it and it is valid); ``x``: the failure (its criterion); ``o``: the first
    sample off STAND (standing cases). From the push start on; the force axis ends at
    :data:`FORCE_AXIS_MARGIN` × the largest true push of the panel.

    Raises:
        ValueError: no series.
    """
    if not series:
        raise ValueError("no series to plot")
    plt = _pyplot()
    dirs = [d for d in DIRECTIONS if any(c.direction == d for c in series)]
    ncols = len(dirs) if len(dirs) < 4 else (2 if len(dirs) == 4 else 4)
    nrows = math.ceil(len(dirs) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.0 * ncols, 3.8 * nrows), squeeze=False)
    for k, d in enumerate(dirs):
        ax = axes[k // ncols][k % ncols]
        top = 0.0
        for posture in POSTURES:
            case = Case(posture, d)
            z = series.get(case)
            if z is None or z["t_s"].size == 0:
                continue
            rep = report.get(case.label) if report else None
            i0 = push_start_index(z, rep)
            x = horizontal_displacement_mm(z, i0)[i0:]
            f = np.linalg.norm(z["push_N"], axis=1)[i0:]
            col = POSTURE_COLOURS[posture]
            top = max(top, float(np.max(f)) if f.size else 0.0)
            ax.plot(x, f, color=col, lw=1.2, label=f"{posture}: true push")
            ext = ext_force_norm_N(z)
            if ext is not None and np.isfinite(ext[i0:]).any():
                ax.plot(x, ext[i0:], color=col, lw=0.8, ls="--", alpha=0.8,
                        label=f"{posture}: |estimated ext. force|")
            if posture == "stand":
                j = lowering_index(z, i0)
                if j is not None:
                    ax.plot(x[j - i0], f[j - i0], "o", color=col, mfc="none", ms=7,
                            label="stand: leaves STAND")
            mark = failure_mark(z, rep)
            if mark is not None:
                j, what = mark
                j = max(j, i0)
                ax.plot(x[j - i0], f[j - i0], "x", color=col, ms=9, mew=2)
                ax.annotate(what, (x[j - i0], f[j - i0]), textcoords="offset points",
                            xytext=(4, 4), fontsize=8, color=col)
        ax.set_ylim(0.0, FORCE_AXIS_MARGIN * top if top > 0.0 else None)
        ax.set_title(f"push {d}")
        ax.set_xlabel("horizontal base displacement from push start [mm]")
        ax.set_ylabel("force [N]")
        ax.grid(alpha=0.3)
        if k == 0:
            ax.legend(fontsize=7, loc="lower right")
    for k in range(len(dirs), nrows * ncols):
        axes[k // ncols][k % ncols].set_visible(False)
    fig.suptitle("push vs base displacement (x: failure)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_stand_margin(series: Mapping[Case, Series], path: Path,
                      report: Mapping[str, Mapping[str, Any]] | None = None) -> Path:
    """The supervisor's push ratio vs time for the standing cases, one panel per direction.

    Left axis: ``push_ratio`` (estimated push / rejectable force in its direction, as the
    supervisor judged it each tick) and the supervisor's lowering threshold; right axis: the
    true push and |estimated external force| [N]. Vertical lines: the first sample off STAND
    (the lowering) and the failure. Series without ``push_ratio`` (written before it was
    recorded) say so in their panel.

    Raises:
        ValueError: no standing series.
    """
    from safety.supervisor import SafetyConfig

    stand = [(c, z) for c, z in series.items() if c.posture == "stand" and z["t_s"].size]
    if not stand:
        raise ValueError("no standing series to plot")
    plt = _pyplot()
    threshold = SafetyConfig().push_lower_ratio
    fig, axes = plt.subplots(len(stand), 1, figsize=(9.0, 2.6 * len(stand) + 0.6),
                             sharex=True, squeeze=False)
    for k, (case, z) in enumerate(stand):
        ax = axes[k][0]
        rep = report.get(case.label) if report else None
        i0 = push_start_index(z, rep)
        t = z["t_s"] - z["t_s"][i0]
        ax2 = ax.twinx()
        f = np.linalg.norm(z["push_N"], axis=1)[i0:]
        ax2.plot(t[i0:], f, color="0.45", lw=0.9, label="true push [N]")
        if f.size and float(np.max(f)) > 0.0:
            ax2.set_ylim(0.0, FORCE_AXIS_MARGIN * float(np.max(f)))
        ext = ext_force_norm_N(z)
        if ext is not None and np.isfinite(ext[i0:]).any():
            ax2.plot(t[i0:], ext[i0:], color="0.45", lw=0.7, ls="--",
                     label="|estimated ext. force| [N]")
        ax2.set_ylabel("force [N]", color="0.35")
        if "push_ratio" in z:
            ax.plot(t[i0:], z["push_ratio"][i0:], color="tab:blue", lw=1.2, label="push ratio")
        else:
            ax.text(0.5, 0.5, "push_ratio not in this series", transform=ax.transAxes,
                    fontsize=9, color="tab:blue", ha="center", va="center")
        ax.axhline(threshold, color="tab:blue", ls=":", lw=1.0,
                   label=f"lowering threshold {threshold:g}")
        j = lowering_index(z, i0)
        if j is not None:
            ax.axvline(t[j], color="tab:green", lw=1.2,
                       label=f"leaves STAND ({z['phase'][j]}, "
                             f"{float(np.linalg.norm(z['push_N'][j])):.0f} N)")
        mark = failure_mark(z, rep)
        if mark is not None:
            fj, what = mark
            ax.axvline(t[fj], color="tab:red", lw=1.2,
                       label=f"{what} ({float(np.linalg.norm(z['push_N'][fj])):.0f} N)")
        top = float(np.nanmax(z["push_ratio"][i0:])) if "push_ratio" in z and t.size > i0 else 0.0
        ax.set_ylim(0.0, max(1.0, 1.1 * top) if math.isfinite(top) else 1.0)
        ax.set_ylabel("push ratio [-]")
        ax.set_title(f"stand {case.direction}", fontsize=9)
        ax.grid(alpha=0.3)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper left")
    axes[-1][0].set_xlabel("time from push start [s]")
    fig.suptitle("standing: supervisor push ratio (estimated push / rejectable force)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def make_plots(folder: Path, out_dir: Path, report_path: Path | None = None,
               figures_dir: Path | None = None,
               cases: Sequence[Case] | None = None) -> list[Path]:
    """Draw the figures from the series in ``folder`` into ``out_dir`` (PNG); returns the files.

    Also copies them to ``figures_dir`` when given (those copies are in the list too).
    ``cases``: only these cases' series (None: every series in ``folder``).

    Raises:
        ValueError: no series in ``folder``, or no report line in ``report_path``.
    """
    import shutil

    series = load_series(folder)
    if cases is not None:
        series = {c: z for c, z in series.items() if c in cases}
    if not series:
        raise ValueError(f"{folder}: no bench_push_<case>.npz series")
    report = read_report(report_path) if report_path is not None else None
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [plot_force_displacement(series, out_dir / FORCE_DISP_PNG, report)]
    if any(c.posture == "stand" for c in series):
        written.append(plot_stand_margin(series, out_dir / STAND_MARGIN_PNG, report))
    if figures_dir is not None:
        figures_dir.mkdir(parents=True, exist_ok=True)
        for p in list(written):
            written.append(Path(shutil.copy2(p, figures_dir / p.name)))
    return written


# --------------------------------------------------------------------------------------------
# Command line


def report_table(res: Mapping[str, Any]) -> str:
    """The readable summary of :func:`main`'s report."""
    rows = []
    for c in res["cases"]:
        rows.append([c["case"], _cell(c["failure_force_N"]), c["criterion"],
                     _cell(c["static_limit_N"]), _cell(c["ratio"]), _cell(c["force_at_2cm_N"]),
                     _cell(c["failure_t_s"]), c["failure_phase"] or "-",
                     c["phase_at_push"] or "-", _cell(c["wall_s"]),
                     str(c["lockstep_timeouts"])])
    table = format_table(["case", "fail [N]", "criterion", "limit [N]", "ratio", "2 cm [N]",
                          "t [s]", "phase", "at push", "wall [s]", "timeouts"], rows,
                         align="<><>>>><<>>")
    m = res["machine"]
    o = res["options"]
    return "\n".join([
        f"push to failure, {res['date']}, {m['platform']}, {m['cpus']} CPUs, load "
        f"{m['loadavg'][0] if m['loadavg'] else float('nan'):.2f}",
        f"  ramp {o['ramp_rate_N_s']} N/s to {o['limit_margin']} x static limit, SUF worker "
        f"{o['suf_rate_hz']} Hz, {fmt_yardstick(m['yardstick'])}",
        table,
        f"total wall {res['wall_s']} s, CPU {res['cpu_s']} s (this process)"])


def _cell(x: Any) -> str:
    return "-" if x is None else str(x)


def tracked_files(paths: Sequence[Path]) -> list[Path]:
    """Those of ``paths`` that git tracks in this repository (empty without git)."""
    inside = [p for p in paths if p.resolve().is_relative_to(REPO)]
    if not inside:
        return []
    try:
        proc = subprocess.run(["git", "-C", str(REPO), "ls-files", "-z", "--",
                               *(str(p.resolve()) for p in inside)],
                              capture_output=True, text=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError):
        return []
    if proc.returncode != 0:
        return []
    listed = {(REPO / s).resolve() for s in proc.stdout.split("\0") if s}
    return [p for p in inside if p.resolve() in listed]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (defaults in ``--help``)."""
    p = argparse.ArgumentParser(prog="python -m tools.bench_push",
                                description=(__doc__ or "").split("\n\n")[0],
                                formatter_class=DefaultsHelpFormatter)
    p.add_argument("--cases", default=None,
                   help="posture:direction list, e.g. stand:+x,prongs:-y (postures stand, "
                        "prongs; directions " + " ".join(DIRECTIONS) + "); default: both "
                        "postures x +x -x +y -y")
    p.add_argument("--diagonals", action="store_true",
                   help="add the four diagonal directions to the default cases")
    p.add_argument("--ramp-rate", type=float, default=None,
                   help=f"push ramp rate [N/s] (default {DEFAULT_RAMP_N_S:g}; "
                        f"{QUICK_RAMP_N_S:g} with --quick)")
    p.add_argument("--suf-rate", type=float, default=20.0,
                   help="SUF worker rate [Hz] (0: no SUF worker)")
    p.add_argument("--out", type=Path, default=None,
                   help="folder of the .npz time series and the figures (default "
                        "out/bench_push; with --from: that folder)")
    p.add_argument("--quick", action="store_true",
                   help="one case (stand:+x unless --cases), a fast ramp, the push from "
                        f"{QUICK_PUSH_START_S:g} s (tests)")
    p.add_argument("--random", type=int, default=None, metavar="N",
                   help="instead of the cases: N seeded random pushes per group while "
                        "standing (default: off)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the --random draw (default 1)")
    p.add_argument("--random-groups", default=None,
                   help="groups of --random: " + ",".join(RANDOM_GROUPS) + " (default: both)")
    p.add_argument("--plots", action="store_true",
                   help=f"draw the figures ({FORCE_DISP_PNG}, {STAND_MARGIN_PNG}) into --out "
                        "from the cases' series (after running them, or from --from)")
    p.add_argument("--from", dest="plots_from", type=Path, default=None, metavar="DIR",
                   help="with --plots: the folder of existing series; nothing is run "
                        "(default: run the cases first)")
    p.add_argument("--report", type=Path, default=None, metavar="FILE",
                   help="with --from: a file whose last JSON line is this tool's report of "
                        "those series; marks the failures of series that do not hold them "
                        "(default: none)")
    p.add_argument("--figures-dir", type=Path, default=None, metavar="DIR",
                   help="with --plots: also copy the figures to DIR, e.g. docs/figures "
                        "(default: none)")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress on stderr")
    return p


def parse_args(argv: Sequence[str] | None = None) -> Options:
    """Command-line arguments -> options; usage errors exit 2 (``p.error``)."""
    p = build_parser()
    a = p.parse_args(argv)
    if a.cases is not None and a.diagonals:
        p.error("--diagonals extends the default cases; with --cases name the diagonals there")
    groups: tuple[str, ...] = RANDOM_GROUPS
    if a.random is not None:
        if a.random < 1:
            p.error(f"--random {a.random}: must be a number of pushes >= 1")
        clash = [f for f, v in (("--cases", a.cases is not None), ("--diagonals", a.diagonals),
                                ("--ramp-rate", a.ramp_rate is not None),
                                ("--quick", a.quick), ("--plots", a.plots)) if v]
        if clash:
            p.error(f"--random draws its own pushes: not with {', '.join(clash)}")
        if a.random_groups is not None:
            try:
                groups = parse_groups(a.random_groups)
            except ValueError as exc:
                p.error(f"--random-groups: {exc}")
    else:
        for flag, value in (("--seed", a.seed), ("--random-groups", a.random_groups)):
            if value is not None:
                p.error(f"{flag}: only with --random")
    seed = 1 if a.seed is None else a.seed
    if seed < 0:
        p.error(f"--seed {seed}: must be >= 0")
    if not a.plots:
        for flag, value in (("--from", a.plots_from), ("--report", a.report),
                            ("--figures-dir", a.figures_dir)):
            if value is not None:
                p.error(f"{flag}: only with --plots")
    if a.report is not None and a.plots_from is None:
        p.error("--report: only with --from (a run's own series hold their failures)")
    if a.plots_from is not None:
        clash = [f for f, v in (("--cases", a.cases is not None), ("--diagonals", a.diagonals),
                                ("--ramp-rate", a.ramp_rate is not None),
                                ("--quick", a.quick)) if v]
        if clash:
            p.error(f"--from draws existing series, nothing is run: not with "
                    f"{', '.join(clash)}")
        if not any(series_path(a.plots_from, c).is_file()
                   for c in default_cases(diagonals=True)):
            p.error(f"--from {a.plots_from}: no bench_push_<case>.npz series there")
        if a.report is not None and not a.report.is_file():
            p.error(f"--report {a.report}: no such file")
    try:
        if a.cases is not None:
            cases = parse_cases(a.cases)
        elif a.quick:
            cases = (Case("stand", "+x"),)
        else:
            cases = default_cases(a.diagonals)
    except ValueError as exc:
        p.error(f"--cases: {exc}")
    rate = a.ramp_rate if a.ramp_rate is not None else (
        QUICK_RAMP_N_S if a.quick else DEFAULT_RAMP_N_S)
    if not (math.isfinite(rate) and rate > 0.0):
        p.error(f"--ramp-rate {rate}: must be a rate > 0 N/s")
    if not (math.isfinite(a.suf_rate) and 0.0 <= a.suf_rate <= RATE_HZ):
        p.error(f"--suf-rate {a.suf_rate}: must be in [0, {RATE_HZ:g}] Hz")
    out = a.out if a.out is not None else (
        a.plots_from if a.plots_from is not None else OUT / "bench_push")
    check_out_dir(p, out)
    if a.plots_from is not None:
        written = [out / FORCE_DISP_PNG, out / STAND_MARGIN_PNG]
    elif a.random is not None:
        written = [random_series_path(out, RandomPush(g, i, 0.0, 1.0, 1.0, 1.0, 1.0))
                   for g in groups for i in range(a.random)]
    else:
        written = [series_path(out, c) for c in cases]
        if a.plots:
            written += [out / FORCE_DISP_PNG, out / STAND_MARGIN_PNG]
    tracked = tracked_files(written)
    if tracked:
        p.error(f"--out {out}: would write over tracked files: "
                + ", ".join(str(t) for t in tracked))
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    args = list(sys.argv[1:] if argv is None else argv)
    return Options(cases=cases, ramp_rate_N_s=rate, suf_rate_hz=a.suf_rate, out_dir=out,
                   quick=a.quick, command=" ".join([p.prog, *args]), random_n=a.random,
                   seed=seed, random_groups=groups, plots=a.plots, plots_from=a.plots_from,
                   report=a.report, figures_dir=a.figures_dir)


_START_EXIT = {"config": EXIT_USAGE, "hardware": EXIT_NO_HARDWARE, "sim": EXIT_SIM_DOWN}


def plots_report(opts: Options, folder: Path,
                 cases: Sequence[Case] | None = None) -> dict[str, Any]:
    """Draw the figures from ``folder``'s series; the JSON-able report (``mode: plots``).

    ``cases``: only these cases' series (None: all in ``folder``).
    """
    files = make_plots(folder, opts.out_dir, opts.report, opts.figures_dir, cases)
    return {"bench": "push", "mode": "plots",
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "command": opts.command, "from": str(folder),
            "report": str(opts.report) if opts.report is not None else None,
            "cases": [c.label for c in load_series(folder) if cases is None or c in cases],
            "figures": [str(f) for f in files]}


def cli(argv: Sequence[str] | None = None) -> int:
    """Parse, run, print the table then the JSON line; returns the exit code."""
    opts = parse_args(argv)
    try:
        if opts.plots_from is not None:
            res = plots_report(opts, opts.plots_from)
            print("\n".join(["figures:", *(f"  {f}" for f in res["figures"])]), flush=True)
            write_json_line(res)
            return EXIT_OK
        if opts.random_n is not None:
            res = main_random(opts)
            print(random_table(res), flush=True)
            write_json_line(res)
            return EXIT_OK
        res = main(opts)
        if opts.plots:
            res["figures"] = plots_report(opts, opts.out_dir, opts.cases)["figures"]
    except StartError as exc:
        print(f"bench_push: the robot did not start: {exc}", file=sys.stderr)
        return _START_EXIT.get(exc.kind, EXIT_RUNTIME_FAULT)
    except (BenchError, OSError, ValueError) as exc:
        print(f"bench_push: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_RUNTIME_FAULT
    print(report_table(res), flush=True)
    if opts.plots:
        print("\n".join(["figures:", *(f"  {f}" for f in res["figures"])]), flush=True)
    write_json_line(res)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(cli())

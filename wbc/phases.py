"""Prong-contact phase logic: which contacts carry the robot and what the torso and feet track.

Phases (docs/architecture.md, the tick's stage 4)::

    STAND -> LOWER_TO_PRONGS -> ON_PRONGS -> FREE_FRONT_LEGS   (obstacle clearance)
                                         -> LEAN_FREE_LEFT_LEGS (box lift)
                       ON_PRONGS <- (feet placed back) <-
    ON_PRONGS -> RISE -> STAND

A phase is data: the contact set (feet and prongs) with a normal-force cap per contact, the torso
pose reference and the swing-foot references, produced by :meth:`PhaseManager.targets` every tick
as a :class:`~wbc.controller.PhaseTargets`. Every make and break of a contact blends its normal
force: a contact is released only after its cap ramped to 0 over ``blend_s``; a new contact's cap
ramps up from 0 (the paper enforces a smooth contact force when a leg lifts). Trajectories are
minimum-jerk.

Prong contact is detected from the estimate: both prong tips within ``touch_tolerance_m`` of the
ground (kinematics of the estimated base pose); they then join the contact set. A request that
would be unsafe is refused with the reason (lifting legs while the prongs carry no load, rising
with a leg in the air, ...). Frames: positions world [m], forces world [N].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from wbc.controller import Gains, PhaseTargets, SwingTarget
from wbc.model import RobotModel

FloatArray = npt.NDArray[np.float64]


class Phase(StrEnum):
    """Controller phases."""

    STAND = "STAND"
    LOWER_TO_PRONGS = "LOWER_TO_PRONGS"
    ON_PRONGS = "ON_PRONGS"
    FREE_FRONT_LEGS = "FREE_FRONT_LEGS"
    LEAN_FREE_LEFT_LEGS = "LEAN_FREE_LEFT_LEGS"
    PLACE_FEET = "PLACE_FEET"
    RISE = "RISE"


class Request(StrEnum):
    """Transitions the phase logic accepts (from the operator, the script or the supervisor)."""

    LOWER = "lower"
    FREE_FRONT_LEGS = "free-front-legs"
    LEAN_LIFT_LEFT = "lean-lift-left"
    PLACE_FEET = "place-feet"
    RISE = "rise"


REQUESTS = tuple(r.value for r in Request)


@dataclass(frozen=True)
class PhaseConfig:
    """Timing and geometry of the phases.

    Attributes:
        lower_duration_s: Time to lower the torso onto the prongs [s].
        press_depth_m: The lowering target is this far below prong touchdown [m].
        touch_tolerance_m: Prong tips this close to the ground count as touching [m].
        blend_s: Duration of every contact-force blend [s].
        lift_height_m: Swing-foot lift [m].
        lift_duration_s: Duration of a lift or a placement [s].
        front_reach_m: Forward motion of the freed front feet after the lift [m].
        lean_roll_rad: Roll of the torso to the right before the left legs lift [rad].
        lean_duration_s: Duration of the lean [s].
        rise_duration_s: Duration of the rise back to standing height [s].
        place_at_liftoff: ``place-feet`` puts each freed foot back on its lift-off footprint
            (moving back at its height first, then down), so that repeated trials keep the
            stance; False puts it straight down where it is (stepping onto a new spot).
        min_prong_load_fraction: Each prong must carry at least this fraction of the weight
            before legs may lift.
        emergency_lower_s: Duration of an urgent lowering (the supervisor's, against a push
            the standing robot cannot hold) [s].
        emergency_blend_s: Force blend of the prongs touching down in an urgent lowering [s]
            (the push needs their friction at once).
        gains: Task gains (swing gains are the "low gains" of the freed legs).
    """

    lower_duration_s: float = 3.0
    press_depth_m: float = 0.02
    touch_tolerance_m: float = 0.003
    blend_s: float = 0.5
    lift_height_m: float = 0.10
    lift_duration_s: float = 1.0
    front_reach_m: float = 0.05
    lean_roll_rad: float = 0.15
    lean_duration_s: float = 2.0
    rise_duration_s: float = 3.0
    place_at_liftoff: bool = True
    min_prong_load_fraction: float = 0.10
    emergency_lower_s: float = 0.8
    emergency_blend_s: float = 0.1
    gains: Gains = field(default_factory=Gains)


@dataclass
class MinJerk:
    """Minimum-jerk interpolation from ``p0`` to ``p1`` over ``[t0, t0 + T]``."""

    p0: FloatArray
    p1: FloatArray
    t0: float
    T: float

    def at(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity, acceleration at ``t``."""
        if self.T <= 0.0:
            return self.p1.copy(), np.zeros_like(self.p1), np.zeros_like(self.p1)
        s = min(max((t - self.t0) / self.T, 0.0), 1.0)
        d = self.p1 - self.p0
        pos = self.p0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
        if s >= 1.0 or s <= 0.0:
            return pos, np.zeros_like(d), np.zeros_like(d)
        vel = d * (30 * s**2 - 60 * s**3 + 30 * s**4) / self.T
        acc = d * (60 * s - 180 * s**2 + 120 * s**3) / self.T**2
        return pos, vel, acc

    def done(self, t: float) -> bool:
        """Whether the motion is over at ``t``."""
        return t >= self.t0 + self.T


@dataclass
class ForceRamp:
    """Normal-force cap of one contact ramping linearly from ``f0`` to ``f1`` [N]."""

    f0: float
    f1: float
    t0: float
    T: float

    def at(self, t: float) -> float:
        """Cap at ``t`` [N]."""
        s = 1.0 if self.T <= 0 else min(max((t - self.t0) / self.T, 0.0), 1.0)
        return self.f0 + (self.f1 - self.f0) * s

    def done(self, t: float) -> bool:
        """Whether the ramp is over at ``t``."""
        return t >= self.t0 + self.T


@dataclass
class PhaseEvent:
    """Something the phase logic did or refused (for telemetry and summaries)."""

    t_s: float
    kind: str
    message: str


class PhaseManager:
    """State machine of the phases; produces the controller's targets each tick.

    Args:
        rm: Robot model.
        config: Phase timing and geometry.
    """

    def __init__(self, rm: RobotModel, config: PhaseConfig | None = None) -> None:
        self.rm = rm
        self.cfg = config or PhaseConfig()
        self.weight_N = rm.mass_kg * 9.81
        self.feet = tuple(rm.foot_contact_frame_ids)
        self.prongs = tuple(rm.prong_frame_ids)
        self.stand_height = rm.standing_height_m()
        self.prong_height = float(rm.q_on_prongs()[2])
        self.phase = Phase.STAND
        self.phase_since = 0.0
        self.history: list[tuple[str, float]] = [(Phase.STAND.value, 0.0)]
        self.events: list[PhaseEvent] = []
        self.n_events = 0
        """Events recorded since start (``events`` keeps only the last 256)."""
        self.contacts: list[str] = list(self.feet)
        self.ramps: dict[str, ForceRamp] = {}
        self.releasing: set[str] = set()
        self.swing: dict[str, MinJerk] = {}
        self.swing_hold: dict[str, FloatArray] = {}
        self.base_plan: MinJerk | None = None
        self.roll_plan: MinJerk | None = None
        self.base_ref = np.array([0.0, 0.0, self.stand_height])
        self.yaw = 0.0
        self.roll_ref = 0.0
        self._initialised = False
        self._data = rm.new_data()
        self._last_forces: dict[str, FloatArray] = {}
        self._after_release: dict[str, str] = {}
        self._pending: list[tuple[str, str]] = []
        self._liftoff: dict[str, FloatArray] = {}
        """World position of each freed foot where it lifted off [m]."""
        self._then: dict[str, MinJerk] = {}
        """A foot's next swing segment (the descent after moving back over its footprint)."""
        self.urgent_lowering = False
        """The current (or last) lowering is the supervisor's urgent one."""

    # ------------------------------------------------------------------ helpers
    def note(self, t: float, kind: str, msg: str) -> None:
        """Record an event at controller time ``t`` [s] (the last 256 are kept)."""
        self.events.append(PhaseEvent(t, kind, msg))
        del self.events[:-256]
        self.n_events += 1

    def _enter(self, phase: Phase, t: float) -> None:
        if phase is not self.phase:
            self.phase = phase
            self.phase_since = t
            self.history.append((phase.value, t))
            self.note(t, "phase", f"-> {phase.value}")

    def _frame_pos(self, q: FloatArray, name: str) -> FloatArray:
        fid = self.rm.contact_frame_ids([name])[0]
        return self._data.oMf[fid].translation.copy()

    def _prong_load(self, name: str) -> float:
        f = self._last_forces.get(name)
        return 0.0 if f is None else float(f[2])

    def _make(self, name: str, t: float, blend_s: float | None = None) -> None:
        if name not in self.contacts:
            self.contacts.append(name)
        self.ramps[name] = ForceRamp(0.0, self.weight_N, t,
                                     self.cfg.blend_s if blend_s is None else blend_s)
        self.swing.pop(name, None)
        self.swing_hold.pop(name, None)
        self._then.pop(name, None)

    def _release(self, name: str, t: float, then: str) -> None:
        f0 = max(self._prong_load(name) if name in self._last_forces else 0.0, 1.0)
        self.ramps[name] = ForceRamp(min(f0, self.weight_N), 0.0, t, self.cfg.blend_s)
        self.releasing.add(name)
        self._after_release[name] = then

    def release_stalled(self, names: tuple[str, ...], t: float) -> None:
        """The controller had to lift the blend caps of ``names`` (level 1 infeasible with them).

        A contact being released stays in contact: its release is abandoned (the other
        contacts cannot carry its load within the friction and torque limits), with a warning
        event; a rise that was releasing the prongs returns to ON_PRONGS. Contacts being made
        keep their blend (the cap only limits how fast they take load).
        """
        stopped = [n for n in names if n in self.releasing]
        for n in stopped:
            self.releasing.discard(n)
            self.ramps.pop(n, None)
            self._after_release.pop(n, None)
            self.note(t, "warning", f"release of {n} stopped: the other contacts cannot "
                        "carry its load within the friction and torque limits; it stays in "
                        "contact")
        if stopped and self.phase is Phase.RISE and any(p in stopped for p in self.prongs):
            self._enter(Phase.ON_PRONGS, t)

    # ------------------------------------------------------------------ requests
    def request(self, what: str, t: float, urgent: bool = False) -> tuple[bool, str]:
        """Ask for a transition; returns (accepted, reason).

        Requests: ``lower``, ``free-front-legs``, ``lean-lift-left``, ``place-feet``, ``rise``.
        ``urgent`` (``lower`` only): lower in ``emergency_lower_s`` and blend the prongs in
        over ``emergency_blend_s`` (the supervisor's request against a push).
        """
        ok, reason = self._check(what)
        self.note(t, "request", f"{what}: {'accepted' if ok else 'refused'} ({reason})")
        if not ok:
            return False, reason
        cfg = self.cfg
        if what == "lower":
            target = self.base_ref.copy()
            target[2] = self.prong_height - cfg.press_depth_m
            self.urgent_lowering = bool(urgent)
            self.base_plan = MinJerk(self.base_ref.copy(), target, t,
                                     cfg.emergency_lower_s if urgent else cfg.lower_duration_s)
            self._enter(Phase.LOWER_TO_PRONGS, t)
        elif what == "free-front-legs":
            for f in ("LF_FOOT", "RF_FOOT"):
                self._release(f, t, "lift_front")
            self._enter(Phase.FREE_FRONT_LEGS, t)
        elif what == "lean-lift-left":
            self.roll_plan = MinJerk(np.array([self.roll_ref]), np.array([cfg.lean_roll_rad]), t,
                                     cfg.lean_duration_s)
            self._pending.append(("after_lean", "LF_FOOT,LH_FOOT"))
            self._enter(Phase.LEAN_FREE_LEFT_LEGS, t)
        elif what == "place-feet":
            self._place_feet(t)
            self._enter(Phase.PLACE_FEET, t)
        elif what == "rise":
            for p in self.prongs:
                if p in self.contacts:
                    self._release(p, t, "rise")
            self._enter(Phase.RISE, t)
        return True, reason

    def _check(self, what: str) -> tuple[bool, str]:
        if what not in REQUESTS:
            return False, f"unknown request {what!r} (one of {', '.join(REQUESTS)})"
        if not self._initialised:
            return False, "no state estimate yet"
        busy = bool(self.ramps or self.releasing
                    or (self.base_plan is not None and not self.base_plan.done(self._t))
                    or (self.roll_plan is not None and not self.roll_plan.done(self._t)))
        loaded = all(p in self.contacts and p not in self.ramps and
                     self._prong_load(p) >= self.cfg.min_prong_load_fraction * self.weight_N
                     for p in self.prongs)
        feet_down = all(f in self.contacts for f in self.feet)
        if what == "lower":
            return ((True, "lowering onto the prongs") if self.phase is Phase.STAND and not busy
                    else (False, f"lowering starts from STAND at rest (now {self.phase.value})"))
        if what in ("free-front-legs", "lean-lift-left"):
            if self.phase is not Phase.ON_PRONGS:
                return False, f"legs are freed only from ON_PRONGS (now {self.phase.value})"
            if busy:
                return False, "a transition is still in progress"
            if not feet_down:
                return False, "a leg is already in the air"
            if not loaded:
                loads = {p: round(self._prong_load(p), 1) for p in self.prongs}
                return False, (f"the prongs do not carry load (normal forces {loads} N, need "
                               f">= {self.cfg.min_prong_load_fraction * self.weight_N:.0f} N "
                               "each)")
            return True, "prongs loaded"
        if what == "place-feet":
            if self.phase not in (Phase.FREE_FRONT_LEGS, Phase.LEAN_FREE_LEFT_LEGS):
                return False, f"no freed legs to place (now {self.phase.value})"
            if self.releasing or self.ramps:
                return False, "a transition is still in progress"
            return True, "placing the feet"
        # rise
        if self.phase is not Phase.ON_PRONGS:
            return False, f"rising starts from ON_PRONGS (now {self.phase.value})"
        if not feet_down or busy:
            return False, "all four feet must be down and loaded before rising"
        return True, "rising to stand"

    def _place_feet(self, t: float) -> None:
        cfg = self.cfg
        for f, plan in list(self.swing.items()):
            p_now, _, _ = plan.at(t)
            ground = self.rm.contact_radius_m(f) - 0.003
            home = self._liftoff.pop(f, None)
            self.swing_hold.pop(f, None)
            if cfg.place_at_liftoff and home is not None:
                over = home.copy()
                over[2] = p_now[2]
                down = home.copy()
                down[2] = ground
                self.swing[f] = MinJerk(p_now, over, t, cfg.lift_duration_s)
                self._then[f] = MinJerk(over, down, t + cfg.lift_duration_s,
                                        cfg.lift_duration_s)
            else:
                target = p_now.copy()
                target[2] = ground
                self.swing[f] = MinJerk(p_now, target, t, cfg.lift_duration_s)
        if self.roll_plan is not None or abs(self.roll_ref) > 1e-6:
            self._pending.append(("unlean_after_place", ""))

    # ------------------------------------------------------------------ per tick
    _t = 0.0

    def targets(self, t: float, q: FloatArray, v: FloatArray,
                last_forces: dict[str, FloatArray] | None = None) -> PhaseTargets:
        """The controller's targets at time ``t`` [s] for the estimated (q, v)."""
        self._t = t
        if last_forces is not None:
            self._last_forces = last_forces
        pin.framesForwardKinematics(self.rm.model, self._data, q)
        if not self._initialised:
            self.base_ref = np.array([q[0], q[1], self.stand_height])
            rpy = pin.rpy.matrixToRpy(pin.Quaternion(q[6], q[3], q[4], q[5]).matrix())
            self.yaw = float(rpy[2])
            self._initialised = True
        cfg = self.cfg
        # base plans
        if self.base_plan is not None:
            p, vb, ab = self.base_plan.at(t)
            self.base_ref = p
            if self.base_plan.done(t):
                self.base_plan = None
        else:
            vb, ab = np.zeros(3), np.zeros(3)
        w_ref = np.zeros(3)
        if self.roll_plan is not None:
            r, dr, _ = self.roll_plan.at(t)
            self.roll_ref = float(r[0])
            w_ref = np.array([float(dr[0]), 0.0, 0.0])
            if self.roll_plan.done(t):
                self.roll_plan = None
                self._run_pending("after_lean", t)
        # prong touchdown during lowering
        if self.phase is Phase.LOWER_TO_PRONGS and all(pr not in self.contacts
                                                      for pr in self.prongs):
            clear = [self._frame_pos(q, pr)[2] - self.rm.contact_radius_m(pr)
                     for pr in self.prongs]
            if max(clear) < cfg.touch_tolerance_m:
                for pr in self.prongs:
                    self._make(pr, t, self.cfg.emergency_blend_s if self.urgent_lowering
                               else None)
                self.base_plan = None
                self.note(t, "contact", "both prongs touched down "
                            f"(clearance {[round(c * 1e3, 1) for c in clear]} mm)")
            elif self.base_plan is None and t - self.phase_since > cfg.lower_duration_s + 2.0:
                self.note(t, "warning", "prong contact not detected after lowering")
                self.phase_since = t
        # contact ramps
        for name, ramp in list(self.ramps.items()):
            if ramp.done(t):
                del self.ramps[name]
                if name in self.releasing:
                    self.releasing.discard(name)
                    if name in self.contacts:
                        self.contacts.remove(name)
                    self._after_contact_released(name, self._after_release.pop(name, ""), q, t)
                elif self.phase is Phase.LOWER_TO_PRONGS and name in self.prongs and \
                        not any(p in self.ramps for p in self.prongs):
                    self._enter(Phase.ON_PRONGS, t)
                elif self.phase is Phase.PLACE_FEET and not self.swing and not self.ramps:
                    self._pending.append(("placed", ""))
        # swing feet: touchdown detection at the end of a placement
        for f, plan in list(self.swing.items()):
            if f in self.swing_hold:
                continue
            if self.phase is Phase.PLACE_FEET and plan.done(t):
                nxt = self._then.pop(f, None)
                if nxt is not None:
                    self.swing[f] = MinJerk(nxt.p0, nxt.p1, t, nxt.T)
                else:
                    self._make(f, t)
        if self.phase is Phase.PLACE_FEET and not self.swing and not self.ramps:
            self._run_pending("unlean_after_place", t)
            if self.roll_plan is None:
                self._enter(Phase.ON_PRONGS, t)
                self._pending = [p for p in self._pending if p[0] != "placed"]
        # a finished rise
        if self.phase is Phase.RISE and self.base_plan is None and not self.releasing and \
                all(p not in self.contacts for p in self.prongs):
            self._enter(Phase.STAND, t)
        fz = {c: (self.ramps[c].at(t) if c in self.ramps else math.inf) for c in self.contacts}
        swing_targets = {}
        for f, plan in self.swing.items():
            p, vs, a = plan.at(t)
            if plan.done(t) and f in self.swing_hold:
                p = self.swing_hold[f]
            swing_targets[f] = SwingTarget(p, vs, a)
        R = pin.rpy.rpyToMatrix(self.roll_ref, 0.0, self.yaw)
        return PhaseTargets(
            phase=self.phase.value, contacts=tuple(self.contacts), fz_max_N=fz,
            base_p_world=self.base_ref.copy(), base_v_world=vb, base_a_world=ab,
            R_world_base=np.asarray(R), base_w_world=w_ref, swing=swing_targets, gains=cfg.gains)

    def _run_pending(self, key: str, t: float) -> None:
        todo = [p for p in self._pending if p[0] == key]
        self._pending = [p for p in self._pending if p[0] != key]
        for _, arg in todo:
            if key == "after_lean":
                for f in arg.split(","):
                    self._release(f, t, "lift_left")
            elif key == "unlean_after_place":
                self.roll_plan = MinJerk(np.array([self.roll_ref]), np.array([0.0]), t,
                                         self.cfg.lean_duration_s)

    def _after_contact_released(self, name: str, then: str, q: FloatArray, t: float) -> None:
        cfg = self.cfg
        if then in ("lift_front", "lift_left"):
            p0 = self._frame_pos(q, name)
            self._liftoff[name] = p0.copy()
            top = p0 + np.array([0.0, 0.0, cfg.lift_height_m])
            if then == "lift_front":
                top[0] += cfg.front_reach_m
            self.swing[name] = MinJerk(p0, top, t, cfg.lift_duration_s)
            self.swing_hold[name] = top
            self.note(t, "contact", f"{name} released and lifting")
        elif then == "rise" and all(p not in self.contacts for p in self.prongs):
            p0 = self.base_ref.copy()
            p0[2] = float(q[2])
            target = p0.copy()
            target[2] = self.stand_height
            self.base_plan = MinJerk(p0, target, t, cfg.rise_duration_s)
            self.note(t, "contact", "prongs released; rising")

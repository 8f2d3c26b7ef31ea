"""Synthetic telemetry: realistic snapshots of a prong trial, a pure function of the tick.

Until the control loop exists this drives the tests, the demo and the benchmark. The script
follows a trial: STAND, LOWER_TO_PRONGS (base from the standing height down onto the prongs),
ON_PRONGS, FREE_FRONT_LEGS (front feet lifted, weight on hind feet and prongs), RISE, STAND.
Values: joints near the standing pose with a small sway [rad], torques of a 30 kg robot
shared between the contacts [N·m], contact forces summing to the weight (world frame, [N]),
temperatures rising with the squared torque [°C], stage times of a 400 Hz tick [s], CAN
counters of one frame per actuator and direction per tick, an SUF recomputed at 50 Hz with
its worst direction, an RFP mesh recomputed every second, and events at every phase change.

``SyntheticTelemetry(desc).snapshot(tick)`` always returns the same values for the same tick
(the noise is seeded by ``(seed, tick)``), so a test can recompute what was published.
"""

from __future__ import annotations

import math

import numpy as np

from deploy.telemetry.schema import FloatArray, Rfp, SafetyEvent, TelemetrySnapshot
from hal.description import RobotDescription

GRAVITY_M_S2 = 9.81

# Phase script: (name, duration [s]).
PHASES: tuple[tuple[str, float], ...] = (
    ("STAND", 1.0),
    ("LOWER_TO_PRONGS", 1.5),
    ("ON_PRONGS", 1.0),
    ("FREE_FRONT_LEGS", 2.0),
    ("ON_PRONGS", 1.0),
    ("RISE", 1.5),
)
STAGES = ("read", "estimate", "supervisor", "phase", "hqp", "limits", "send", "telemetry")
_STAGE_MEAN_S = (40e-6, 60e-6, 15e-6, 10e-6, 700e-6, 10e-6, 40e-6, 8e-6)


def _icosphere_rfp(scale_N: FloatArray, revision: int) -> Rfp:
    """Build an icosahedron scaled per axis: a stand-in convex RFP in force space [N]."""
    p = (1.0 + math.sqrt(5.0)) / 2.0
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                  [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]],
                 dtype=float)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                  [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                  [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                  [8, 6, 7], [9, 8, 1]], dtype=np.int32)
    return Rfp(vertices_N=v * scale_N, faces=f, revision=revision)


class SyntheticTelemetry:
    """Generates snapshots of a scripted prong trial for a robot description.

    Args:
        desc: The robot (joint names, limits, standing pose, prongs, CAN buses).
        rate_hz: Control rate [Hz]; tick k is at ``k / rate_hz`` seconds.
        seed: Seed of the per-tick noise.
        mass_kg: Robot mass used for contact forces and torques [kg].
    """

    def __init__(self, desc: RobotDescription, rate_hz: float = 400.0, seed: int = 0,
                 mass_kg: float = 30.0) -> None:
        self.desc = desc
        self.rate_hz = rate_hz
        self.seed = seed
        self.mass_kg = mass_kg
        self.nj = desc.n_joints
        self.contacts = (*desc.feet, *(p.name for p in desc.prongs))
        self._phase_starts = np.cumsum([0.0] + [d for _, d in PHASES])
        self._q0 = desc.q_stand_pinocchio.copy()
        # Base height when resting on the prongs: tip contact point at z = 0.
        self._h_prongs = float(-min(p.contact_point_m[2] for p in desc.prongs))
        self._events_at = {round(float(t) * rate_hz): i for i, t in
                           enumerate(self._phase_starts[1:-1], start=1)}

    @property
    def cycle_s(self) -> float:
        """Duration of the scripted trial [s] (it repeats)."""
        return float(self._phase_starts[-1])

    def phase_at(self, time_s: float) -> tuple[str, float]:
        """Phase name and progress in [0, 1] at a time [s]."""
        t = time_s % self.cycle_s
        i = int(np.searchsorted(self._phase_starts, t, side="right")) - 1
        i = min(i, len(PHASES) - 1)
        name, dur = PHASES[i]
        return name, (t - self._phase_starts[i]) / dur

    def snapshot(self, tick: int) -> TelemetrySnapshot:
        """Return the snapshot of tick ``tick`` (deterministic)."""
        rng = np.random.default_rng([self.seed, tick])
        t = tick / self.rate_hz
        phase, s = self.phase_at(t)
        smooth = 0.5 - 0.5 * math.cos(math.pi * s)
        h_stand, h_prong = self.desc.stand_base_height_m, self._h_prongs
        if phase == "LOWER_TO_PRONGS":
            z, w_prongs = h_stand + (h_prong - h_stand) * smooth, 0.8 * smooth
        elif phase == "RISE":
            z, w_prongs = h_prong + (h_stand - h_prong) * smooth, 0.8 * (1.0 - smooth)
        elif phase in ("ON_PRONGS", "FREE_FRONT_LEGS"):
            z, w_prongs = h_prong, 0.8
        else:
            z, w_prongs = h_stand, 0.0
        front_lift = math.sin(math.pi * s) if phase == "FREE_FRONT_LEGS" else 0.0

        q = self._q0.copy()
        q[0] = 0.02 * math.sin(0.5 * t)
        q[2] = z + 0.001 * rng.standard_normal()
        pitch = 0.02 * math.sin(2 * math.pi * 0.3 * t)
        q[3:7] = [0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)]
        joints = q[7:]
        joints += 0.02 * np.sin(2 * math.pi * 0.5 * t + np.arange(self.nj))
        bend = 1.0 - (z - h_prong) / max(h_stand - h_prong, 1e-6)  # 0 standing, 1 on prongs
        for i, name in enumerate(self.desc.joint_names):
            sign = 1.0 if name[1] == "F" else -1.0
            if name.endswith("HFE"):
                joints[i] += sign * 0.35 * bend
            elif name.endswith("KFE"):
                joints[i] += -sign * 0.7 * bend
                if name[1] == "F":
                    joints[i] += -0.8 * front_lift
        joints[:] = np.clip(joints, self.desc.q_min_rad, self.desc.q_max_rad)
        v = np.zeros(6 + self.nj)
        v[2] = 0.0
        v[6:] = 0.02 * 2 * math.pi * 0.5 * np.cos(2 * math.pi * 0.5 * t + np.arange(self.nj))
        v += 0.005 * rng.standard_normal(v.shape)

        weight = self.mass_kg * GRAVITY_M_S2
        n_prongs = len(self.desc.prongs)
        feet_share = np.full(len(self.desc.feet), (1.0 - w_prongs) / len(self.desc.feet))
        if phase == "FREE_FRONT_LEGS":
            front = np.array([f[1] == "F" for f in self.desc.feet])
            moved = feet_share[front].sum() * front_lift
            feet_share[front] *= 1.0 - front_lift
            feet_share[~front] += moved / max(int((~front).sum()), 1)
        forces: dict[str, FloatArray] = {}
        state: dict[str, bool] = {}
        for k, foot in enumerate(self.desc.feet):
            fz = weight * feet_share[k]
            forces[foot] = np.array([0.03 * fz * math.sin(t + k), 0.02 * fz, fz])
            state[foot] = bool(fz > 5.0)
        for p in self.desc.prongs:
            fz = weight * w_prongs / max(n_prongs, 1)
            forces[p.name] = np.array([0.05 * fz * math.cos(t), 0.0, fz])
            state[p.name] = bool(fz > 5.0)

        tau_cmd = np.zeros(self.nj)
        for i, name in enumerate(self.desc.joint_names):
            foot = f"{name[:2]}_FOOT"
            load = forces.get(foot, np.zeros(3))[2]
            lever = {"HAA": 0.02, "HFE": 0.06, "KFE": 0.12}[name[3:]]
            sign = 1.0 if name[1] == "F" else -1.0
            tau_cmd[i] = sign * lever * load + 0.5 * math.sin(3 * t + i)
        tau_cmd = np.clip(tau_cmd, -self.desc.tau_max_Nm, self.desc.tau_max_Nm)
        tau_meas = tau_cmd + 0.3 * rng.standard_normal(self.nj)
        temperature = (self.desc.actuator.ambient_temperature_C + 8.0 * (1 - math.exp(-t / 60.0))
                       + 0.02 * tau_cmd**2 + 0.05 * rng.standard_normal(self.nj))

        stage = {name: max(1e-6, m * (1.0 + 0.15 * rng.standard_normal()))
                 for name, m in zip(STAGES, _STAGE_MEAN_S, strict=True)}
        period = 1.0 / self.rate_hz
        misses = int(tick // 4000)  # one miss every 10 s at 400 Hz

        can_counters = {"tx_frames": (tick + 1) * self.nj, "rx_frames": (tick + 1) * self.nj,
                        "rx_timeouts": tick // 2000, "error_frames": 0, "bus_off": 0}
        bus_load = {b.name: (0.30 + 0.02 * math.sin(t + i)) if b.actuators else 0.05
                    for i, b in enumerate(self.desc.can.buses)}

        suf_period = max(1, round(self.rate_hz / 50.0))
        suf_tick = tick - tick % suf_period
        ts = suf_tick / self.rate_hz
        # The SUF worker samples the state at its own rate: values hold between updates.
        s_phase, s_prog = self.phase_at(ts)
        s_lift = math.sin(math.pi * s_prog) if s_phase == "FREE_FRONT_LEGS" else 0.0
        s_prongs = {"LOWER_TO_PRONGS": 0.8 * s_prog, "RISE": 0.8 * (1.0 - s_prog),
                    "ON_PRONGS": 0.8, "FREE_FRONT_LEGS": 0.8}.get(s_phase, 0.0)
        base_suf = 60.0 + 40.0 * s_prongs / 0.8 - 25.0 * s_lift
        suf = float(base_suf + 3.0 * math.sin(2 * math.pi * 0.2 * ts))
        ang = 0.4 * ts
        direction = np.array([math.cos(ang), math.sin(ang), 0.3])
        direction /= np.linalg.norm(direction)
        rfp_rev = int(t)  # recomputed every second
        scale = np.array([120.0, 90.0, 250.0]) * (0.6 + 0.4 * w_prongs / 0.8 + 0.1 * (rfp_rev % 3))

        events: list[SafetyEvent] = []
        k_cycle = tick % round(self.cycle_s * self.rate_hz)
        if k_cycle in self._events_at or (k_cycle == 0 and tick > 0):
            events.append(SafetyEvent("info", f"phase -> {phase}", "wbc.phases"))
        if front_lift > 0.0 and suf < 40.0 and (tick % round(self.rate_hz / 2) == 0):
            events.append(SafetyEvent("warning", f"SUF {suf:.1f} N below warn threshold",
                                      "safety.suf"))

        return TelemetrySnapshot(
            time_s=t, tick=tick, phase=phase, q=q, v=v, tau_cmd_Nm=tau_cmd,
            tau_meas_Nm=tau_meas, temperature_C=temperature, contact_forces_N=forces,
            contact_state=state,
            task_errors={"base_pose": 1e-3 * rng.standard_normal(6),
                         "swing_feet": 1e-3 * front_lift * rng.standard_normal(6)},
            stage_times_s={**stage, "tick": sum(stage.values()), "period": period},
            deadline_misses=misses, can_counters=can_counters, bus_load=bus_load,
            suf_N=suf, suf_age_s=(tick - suf_tick) / self.rate_hz, suf_direction=direction,
            suf_thresholds_N={"warn": 40.0, "lower": 25.0},
            rfp=_icosphere_rfp(scale, rfp_rev), events=events,
        )

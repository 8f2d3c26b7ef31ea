"""Acceptance (wbc): the whole-body controller closed over CAN with the sim bank (lockstep).

Real parts throughout: MuJoCo physics behind the CAN protocol on python-can virtual buses, the
driver, the estimator, the phase logic and the five-level HQP. Ground truth is read from the
sim only to check, never fed to the controller.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from deploy.runtime import RobotRuntime, RuntimeConfig
from hal.sim.bank import BankConfig, PushProfile, SimBank
from hal.types import StatusBits
from wbc.phases import Phase, Request
from wbc.script import ScriptStep

RATE_HZ = 400.0
KNEES = ("LF_KFE", "LH_KFE", "RF_KFE", "RH_KFE")


@dataclass
class Run:
    rt: RobotRuntime
    bank: SimBank
    summary: dict[str, Any]
    rows: list[dict[str, Any]] = field(default_factory=list)


def _truth(bank: SimBank, knees: list[int]) -> Any:
    feet = bank.index.foot_contact_site_ids

    def read(tick: int, t: float) -> dict[str, Any]:
        return {
            "t": t, "q": bank.q_pin(),
            "feet_z": {f: float(bank.data.site_xpos[s][2]) for f, s in feet.items()},
            "feet_xy": {f: bank.data.site_xpos[s][:2].copy() for f, s in feet.items()},
            "saturated": np.flatnonzero(bank.actuators.status & int(StatusBits.SATURATED)),
            "knee_tau": np.abs(bank.actuators.tau_measured[knees]).max(),
            "push": float(np.linalg.norm(bank.push_force_N())),
        }
    return read


def run_trial(desc: Any, seconds: float, script: tuple[ScriptStep, ...] | None,
              push: PushProfile | None = None, *, estop_at_s: float | None = None) -> Run:
    """The robot runtime over the in-process sim bank (lockstep), ground truth per tick."""
    cfg = RuntimeConfig(robot=str(desc.source), script=script, bank=BankConfig(push=push),
                        rate_hz=RATE_HZ, suf_rate_hz=0.0, silence_timeout_s=1.0)
    rt = RobotRuntime(cfg, desc)
    knees = [desc.joint_index(j) for j in KNEES]
    rows: list[dict[str, Any]] = []

    def on_record(rec: Any) -> None:
        row = dict(rec.truth)
        row["phase"] = rec.phase
        row["mode"] = rec.command.mode.copy()
        row["tau_cmd"] = [round(float(x), 2) for x in rec.command.tau_ff]
        rows.append(row)
        if estop_at_s is not None and rec.tick == round(estop_at_s * RATE_HZ) - 1:
            rt.mailbox.post("estop")

    try:
        rt.start()
        assert rt.sim_bank is not None
        rt.run(seconds, on_record=on_record, truth=_truth(rt.sim_bank, knees))
    finally:
        summary = rt.stop()
    assert rt.sim_bank is not None
    return Run(rt, rt.sim_bank, summary, rows)


def _common_checks(run: Run) -> None:
    assert run.summary["controller_fault"] is None, run.summary["controller_fault"]
    assert run.summary["safety_latched"] is None, run.summary["safety_latched"]
    assert run.summary["max_abs_tau_ratio"] <= 1.0 + 1e-6  # |τ| ≤ τ̄ at every tick
    c = run.bank.counters
    assert c.cone_violations == 0
    assert c.other_contacts == 0, run.bank.other_contact_names
    sat = [(r["t"], r["phase"], r["saturated"].tolist(), r["tau_cmd"]) for r in run.rows
           if r["saturated"].size]
    assert c.saturated_periods == 0, f"saturated at (t, phase, joints, tau_ff): {sat[:5]}"


@pytest.mark.slow
def test_stand_10s_base_drift_below_5mm(anymal) -> None:
    run = run_trial(anymal, 10.0, script=())
    _common_checks(run)
    q = np.array([r["q"][:3] for r in run.rows])
    settled = q[int(1.0 * RATE_HZ):]
    drift = np.linalg.norm(settled - settled[0], axis=1).max()
    assert drift < 0.005, drift


@pytest.mark.slow
def test_full_prong_trial(anymal) -> None:
    run = run_trial(anymal, 45.0, script=None)
    _common_checks(run)
    s = run.summary
    reached = [p["phase"] for p in s["phases"]]
    assert reached == ["STAND", "LOWER_TO_PRONGS", "ON_PRONGS", "FREE_FRONT_LEGS", "PLACE_FEET",
                       "ON_PRONGS", "LEAN_FREE_LEFT_LEGS", "PLACE_FEET", "ON_PRONGS", "RISE",
                       "STAND"]
    assert s["trial_finished"]
    r_foot = anymal.foot_radius_m
    rows = run.rows

    def held(phase: str, feet: tuple[str, ...]) -> float:
        """Longest time [s] with all ``feet`` lifted ≥ 9 cm during ``phase``."""
        best = cur = 0
        for r in rows:
            up = r["phase"] == phase and all(r["feet_z"][f] - r_foot >= 0.09 for f in feet)
            cur = cur + 1 if up else 0
            best = max(best, cur)
        return best / RATE_HZ

    assert held("FREE_FRONT_LEGS", ("LF_FOOT", "RF_FOOT")) >= 5.0
    assert held("LEAN_FREE_LEFT_LEGS", ("LF_FOOT", "LH_FOOT")) >= 2.0
    on_prongs = [r["q"][2] for r in rows if r["phase"] == Phase.ON_PRONGS.value]
    assert run.rt.phases is not None
    prong_h = run.rt.phases.prong_height
    assert abs(np.median(on_prongs) - prong_h) < 0.01
    final = rows[-1]["q"]
    assert run.rt.phases is not None
    assert abs(final[2] - run.rt.phases.stand_height) < 0.01
    # place-feet puts the freed feet back on their footprints: a repeated trial keeps its stance
    for f, xy in rows[0]["feet_xy"].items():
        assert np.linalg.norm(rows[-1]["feet_xy"][f] - xy) < 0.02, f


def _push_peak_knee(run: Run, push: PushProfile) -> tuple[float, float]:
    """Peak knee torque [N·m] and base displacement [m] during the push's hold."""
    hold = [r for r in run.rows
            if push.start_s + push.ramp_s <= r["t"] <= push.start_s + push.ramp_s + push.hold_s]
    before = next(r for r in run.rows if r["t"] >= push.start_s - 0.01)["q"][:3]
    disp = max(np.linalg.norm(r["q"][:3] - before) for r in hold)
    return max(r["knee_tau"] for r in hold), float(disp)


@pytest.mark.slow
def test_push_rejected_standing_and_on_prongs_knee_torque_lower_on_prongs(anymal) -> None:
    stand_push = PushProfile(force_N=(30.0, 0.0, 0.0), start_s=1.0, ramp_s=1.0, hold_s=5.0)
    stand = run_trial(anymal, stand_push.end_s + 1.0, script=(), push=stand_push)
    _common_checks(stand)
    prong_push = PushProfile(force_N=(30.0, 0.0, 0.0), start_s=7.0, ramp_s=1.0, hold_s=5.0)
    prongs = run_trial(anymal, prong_push.end_s + 1.0,
                       script=(ScriptStep(Phase.STAND, 1.0, Request.LOWER),), push=prong_push)
    _common_checks(prongs)
    assert prongs.summary["phase"] == Phase.ON_PRONGS.value
    assert [r["phase"] for r in stand.rows][-1] == "STAND"
    knee_stand, disp_stand = _push_peak_knee(stand, stand_push)
    knee_prongs, disp_prongs = _push_peak_knee(prongs, prong_push)
    print(f"push 30 N: peak knee torque standing {knee_stand:.1f} N·m, on prongs "
          f"{knee_prongs:.1f} N·m; base displacement {disp_stand * 1e3:.1f} / "
          f"{disp_prongs * 1e3:.1f} mm")
    assert disp_stand < 0.03 and disp_prongs < 0.03  # rejected: the robot holds its pose
    assert knee_prongs < knee_stand
    # after the release the base returns
    end_stand = stand.rows[-1]["q"][:3]
    assert np.linalg.norm(end_stand - stand.rows[int(0.9 * RATE_HZ)]["q"][:3]) < 0.01


@pytest.mark.slow
def test_estop_switches_to_damping_and_stays(anymal) -> None:
    run = run_trial(anymal, 2.0, script=(), estop_at_s=1.0)
    before = [r["mode"] for r in run.rows if r["t"] < 0.99]
    after = [r["mode"] for r in run.rows if r["t"] >= 1.0]
    assert all(np.all(m == 2) for m in before)          # PVT: torque control
    assert all(np.all(m == 1) for m in after)           # DAMPING from the e-stop on
    held = run.bank.actuators._mode.copy()
    assert np.all(held == 1)
    latched = run.summary["safety_latched"]
    assert latched is not None and "estop" in latched
    assert any(e["source"] == "estop" for e in run.summary["safety_events"])
    assert run.summary["exit_reason"].startswith("fault: estop")


@pytest.mark.slow
def test_lockstep_closed_loop_is_deterministic(anymal) -> None:
    push = PushProfile(force_N=(20.0, 10.0, 0.0), start_s=0.3, ramp_s=0.3, hold_s=0.5)
    a = run_trial(anymal, 1.5, script=(), push=push)
    b = run_trial(anymal, 1.5, script=(), push=push)
    qa = np.array([r["q"] for r in a.rows])
    qb = np.array([r["q"] for r in b.rows])
    assert qa.shape == qb.shape
    assert np.array_equal(qa, qb)

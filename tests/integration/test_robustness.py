"""Pushes in closed loop: the robot runtime over the in-process MuJoCo sim bank (lockstep).

The sim's ground truth (push force, base pose) is read between ticks; the controller sees only
the CAN frames. Short runs (a few seconds of sim each):

* the external-force estimate follows a known step push on the standing robot;
* a push beyond what the standing robot can hold, in a direction where its joint torques bind
  (+y: 123 N standing, 148 N on the prongs), ramped at 50 N/s to 1.05 times that: the
  supervisor sees it coming and lowers the robot onto its prongs before the push gets there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from deploy.runtime import RobotRuntime, RuntimeConfig
from hal.sim.bank import BankConfig, PushProfile

RATE_HZ = 400.0


@dataclass
class Run:
    summary: dict[str, Any]
    rows: list[dict[str, Any]]


def _run(desc: Any, trial: str, push: PushProfile, seconds: float, suf_rate_hz: float) -> Run:
    cfg = RuntimeConfig(robot=str(desc.source), trial=trial, bank=BankConfig(push=push),
                        rate_hz=RATE_HZ, suf_rate_hz=suf_rate_hz, silence_timeout_s=1.0)
    rt = RobotRuntime(cfg, desc)
    rows: list[dict[str, Any]] = []

    def truth(tick: int, t_s: float) -> dict[str, Any]:
        bank = rt.sim_bank
        assert bank is not None
        return {"t": float(bank.t_s), "q": bank.q_pin().copy(),
                "push": bank.push_force_N().copy()}

    def on_record(rec: Any) -> None:
        row = dict(rec.truth)
        row["phase"] = rec.phase
        row["ext"] = None if rec.ext is None or not rec.ext.valid else rec.ext.force_world_N
        row["safe"] = rec.safe_path
        rows.append(row)

    try:
        rt.start()
        rt.run(seconds, on_record=on_record, truth=truth)
    finally:
        summary = rt.stop()
    return Run(summary, rows)


def _tilt_deg(q: np.ndarray) -> float:
    x, y = float(q[3]), float(q[4])
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


@pytest.mark.slow
def test_the_estimate_follows_a_known_push(anymal) -> None:
    push = PushProfile(force_N=(40.0, -25.0, 0.0), start_s=1.0, ramp_s=0.0, hold_s=10.0)
    run = _run(anymal, "stand", push, 1.8, suf_rate_hz=0.0)
    true = np.array(push.force_N)
    before = [r for r in run.rows if 0.6 <= r["t"] < 1.0]
    assert before and all(np.linalg.norm(r["ext"]) < 3.0 for r in before)
    settled = [r for r in run.rows if r["t"] >= 1.0 + 0.2]  # settling ≤ 0.2 s after the step
    assert settled
    tol = 0.1 * np.linalg.norm(true) + 3.0
    err = max(np.linalg.norm(r["ext"] - true) for r in settled)
    print(f"estimate error after 0.2 s: max {err:.2f} N (tolerance {tol:.1f} N)")
    assert err <= tol
    assert run.summary["external_force"]["max_N"] == pytest.approx(np.linalg.norm(true),
                                                                   abs=tol)
    assert run.summary["controller_fault"] is None


@pytest.mark.slow
def test_a_push_beyond_the_standing_limit_lowers_the_robot_onto_its_prongs_in_time(anymal):
    """+y (torque-bound standing: 123 N; 148 N on the prongs), 50 N/s to 129 N (1.05x).

    The supervisor must see the push coming and lower before the push reaches the standing
    limit; the robot must be resting on its prongs, upright, while the push is beyond what
    it could hold standing. (How long it then holds that push is measured by
    ``tools/bench_push.py --random``, docs/robustness.md.)
    """
    limit = 123.0
    push = PushProfile(force_N=(0.0, 1.05 * limit, 0.0), start_s=1.0,
                       ramp_s=1.05 * limit / 50.0, hold_s=3.0)
    run = _run(anymal, "stand", push, push.start_s + push.ramp_s + 0.5, suf_rate_hz=20.0)
    s = run.summary
    pushes = [e for e in s["safety_events"] if e["source"] == "push"]
    assert pushes, s["safety_events"]  # the supervisor saw the push, not the torque margin
    lowered = next(r for r in run.rows if r["phase"] != "STAND")
    print(f"lowering requested at a true push of {np.linalg.norm(lowered['push']):.0f} N; "
          f"{pushes[0]['message']}")
    assert np.linalg.norm(lowered["push"]) < limit
    on = [r for r in run.rows if r["phase"] == "ON_PRONGS"]
    assert on, [p["phase"] for p in s["phases"]]
    assert np.linalg.norm(on[0]["push"]) < 1.05 * limit + 1.0
    beyond = [r for r in on if np.linalg.norm(r["push"]) > limit]
    assert beyond  # resting on the prongs while pushed beyond the standing limit
    assert max(_tilt_deg(r["q"]) for r in run.rows) < 10.0
    assert min(r["q"][2] for r in run.rows) > 0.3
    assert not any(r["safe"] for r in run.rows)
    assert s["controller_fault"] is None and s["safety_latched"] is None

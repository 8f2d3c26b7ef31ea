"""Benchmark of the controller core: model terms + tasks/levels build + HQP solve per tick.

Phases (ANYmal B from its description): ``stand`` (4 feet), ``prongs`` (4 feet + 2 prongs),
``free_front`` (hind feet + 2 prongs, both front feet tracking a lift), ``blend_out_LF``
(4 feet + 2 prongs with the LF normal force capped at 5 N, as before a lift: the torque
optimum violates the cap, so the QP backend runs every tick). Each tick perturbs the
velocity slightly (a deterministic sine) so the problems change as in a loop. Figures are wall
times [µs] on the calling thread; run it on a quiet machine, never in tests with asserts.

It times the Task-object path (task builders + :meth:`LevelBuilder.build`). The controller's own
tick (:meth:`wbc.controller.WholeBodyController.compute`) uses the faster
:meth:`LevelBuilder.build_rows`, which builds the same levels; ``tools/bench_wbc.py`` measures
that tick per trial phase, closed loop and replayed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from wbc.formulation import LevelBuilder
from wbc.hqp import HqpSolver
from wbc.model import RobotModel, build_model
from wbc.tasks import (
    Contact,
    VariableLayout,
    base_angular_acceleration_task,
    base_linear_acceleration_task,
    compute_terms,
    swing_foot_task,
)

PHASES = ("stand", "prongs", "free_front", "blend_out_LF")


def _phase_setup(robot: RobotModel, phase: str) -> tuple[np.ndarray, list[str], tuple[str, ...]]:
    feet = list(robot.desc.feet)
    prongs = list(robot.prong_frame_ids)
    if phase == "stand":
        return robot.q_stand(), feet, ()
    if phase == "prongs":
        return robot.q_on_prongs(), feet + prongs, ()
    if phase in ("prongs", "blend_out_LF"):
        return robot.q_on_prongs(), feet + prongs, ()
    if phase == "free_front":
        return robot.q_on_prongs(), ["LH_FOOT", "RH_FOOT", *prongs], ("LF_FOOT", "RF_FOOT")
    raise ValueError(f"unknown phase {phase!r} (known: {', '.join(PHASES)})")


def _stats(samples_s: Sequence[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e6
    return {"median_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99)),
            "max_us": float(a.max())}


def bench_phase(robot: RobotModel, phase: str, backend: str, n_ticks: int) -> dict[str, object]:
    """Time ``n_ticks`` controller ticks of one phase with one backend."""
    model = robot.model
    data = robot.new_data()
    q, names, swing = _phase_setup(robot, phase)
    caps = {"LF_FOOT": 5.0} if phase == "blend_out_LF" else {}
    contacts = [Contact(n, i, fz_max_N=caps.get(n, math.inf))
                for n, i in zip(names, robot.contact_frame_ids(names), strict=True)]
    lay = VariableLayout(model.nv, len(contacts))
    builder = LevelBuilder(model, robot.tau_max_Nm, robot.desc.friction)
    solver = HqpSolver(backend)  # type: ignore[arg-type]
    base = robot.base_frame_id
    R_des = np.eye(3)
    p_des = q[:3].copy()
    pin.framesForwardKinematics(model, data, q)
    lift = np.array([0.0, 0.0, 0.1])
    swing_ref = {f: data.oMf[robot.foot_contact_frame_ids[f]].translation + lift for f in swing}
    rng = np.random.default_rng(0)
    v_dir = rng.normal(size=model.nv)
    t_model, t_build, t_solve, t_total = [], [], [], []
    qp_levels = 0
    perf = time.perf_counter
    for i in range(n_ticks):
        v = 0.05 * math.sin(0.01 * i) * v_dir
        t0 = perf()
        terms = compute_terms(model, data, q, v)
        t1 = perf()
        tasks = [
            [base_angular_acceleration_task(model, data, lay, base, R_des, 100.0, 20.0)],
            [base_linear_acceleration_task(model, data, lay, base, p_des, 100.0, 20.0)],
            [swing_foot_task(model, data, lay, robot.foot_contact_frame_ids[f], swing_ref[f],
                             100.0, 20.0, name=f"swing_{f}") for f in swing],
            [],
        ]
        problem = builder.build(data, q, v, contacts, tasks, terms)
        t2 = perf()
        sol = solver.solve(problem)
        t3 = perf()
        t_model.append(t1 - t0)
        t_build.append(t2 - t1)
        t_solve.append(t3 - t2)
        t_total.append(t3 - t0)
        qp_levels += sum(r.status == "solved_qp" for r in sol.levels)
    return {
        "phase": phase, "backend": backend, "n_ticks": n_ticks,
        "n_contacts": len(contacts),
        "model": _stats(t_model), "build": _stats(t_build), "solve": _stats(t_solve),
        "total": _stats(t_total), "qp_levels_per_tick": qp_levels / max(1, n_ticks),
        "no_freedom_levels": list(sol.no_freedom_levels()),
    }


def bench_hqp(n_ticks: int = 2000, robot: RobotModel | None = None,
              backends: Sequence[str] = ("proxsuite", "daqp"),
              phases: Sequence[str] = PHASES) -> dict[str, object]:
    """Benchmark every phase × backend; returns ``{"<phase>/<backend>": figures}``."""
    if robot is None:
        from hal.description import load_description

        robot = build_model(load_description("anymal_b"))
    out: dict[str, object] = {}
    for phase in phases:
        for backend in backends:
            bench_phase(robot, phase, backend, min(200, n_ticks))  # warm-up
            out[f"{phase}/{backend}"] = bench_phase(robot, phase, backend, n_ticks)
    return out


if __name__ == "__main__":
    import json
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    res = bench_hqp(n)
    for key, r in res.items():
        assert isinstance(r, dict)
        tot, bld, slv, mdl = r["total"], r["build"], r["solve"], r["model"]
        sys.stdout.write(
            f"{key:24s} total {tot['median_us']:6.0f}/{tot['p99_us']:6.0f} µs  "
            f"(model {mdl['median_us']:4.0f}, build {bld['median_us']:4.0f}, "
            f"solve {slv['median_us']:4.0f}/{slv['p99_us']:4.0f})  "
            f"QP levels/tick {r['qp_levels_per_tick']:.2f}\n"
        )
    sys.stdout.write(json.dumps(res) + "\n")

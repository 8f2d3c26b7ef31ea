"""The SUF as the safety supervisor computes it every control tick.

:class:`SufMonitor` wraps the robot description's pinocchio model (:class:`wbc.model.
RobotModel`, the controller's model) and answers ``compute(q, contacts)``: the SUF [N] of a
force applied by the environment on the robot at the push point, for the feet and prongs in
stance, with the description's friction and torque limits.

Push point: ``end_effector`` names a frame of ``rm.model``. ``None`` picks the arm's
end-effector if the robot has an arm, else the **base** frame: then the SUF is the smallest
force on the torso (applied at the base origin, any direction) that the robot cannot resist
in its current stance — the quantity the supervisor watches on a robot without an arm.

Contact convention (see docs/suf.md, "Contact convention"): a foot or prong touches the
ground where its sphere touches it, ``centre − radius·e_z``, computed from the model's
sphere-centre frames (``<FOOT>_CONTACT`` and the prong frames) and radii, as a point of the
shank or base at the current configuration. The controller's point contacts at the sphere
centres give the same forces and the same moments of normal forces; they differ only by the
moment ``radius·e_z × λ_t`` of the friction forces, which the SUF does not neglect because the
worst force is usually friction-limited.

Costs: one :class:`~suf.problem.ProblemBuilder` and one solver per contact set are created
on first use and reused; a tick is one RNEA, a few Jacobians and the solve.

Warm start across ticks (exact method, see :mod:`suf.exact`): each tick's
:class:`~suf.exact.WarmStart` (the directions of the final hull's vertices and each LP's DAQP
active set) starts the next tick's solve when the contact set is the same as at the previous
tick and no component of ``q`` moved by more than ``warm_max_jump``; otherwise (first tick,
a contact made or broken, a jump) the tick is solved cold. The answer is certified the same
way either way. Torso push on ANYmal B (``tools/bench_suf_monitor.py``): cold 17-24 LPs per
tick of 30-60 DAQP iterations each; warm ≈ 10-13 LPs (the pruned hull directions, then
usually one certifying LP) of about 10 iterations, the first batch certified at once:
≈ 0.6-0.85 ms per tick instead of 1.5-2.7 ms (median, idle machine).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from suf.blas import limit_blas_threads
from suf.dense_lp import RayLP
from suf.errors import SufInputError
from suf.exact import ExactSolver, WarmStart
from suf.methods import METHODS, SufSolver, make_solver
from suf.models import wbc_contacts
from suf.problem import ProblemBuilder
from suf.result import SufResult

FloatArray = npt.NDArray[np.float64]

#: URDF file names of case files (:mod:`suf.case`) by the description's URDF file name.
_CASE_URDF = {"anymal.urdf": "anymal.urdf", "anymal-kinova.urdf": "anymal-kinova.urdf"}


@dataclass
class _ContactSet:
    """Builder, solver and warm-start state of one contact set."""

    builder: ProblemBuilder
    solver: SufSolver
    warm: WarmStart | None = None
    q: FloatArray | None = None


class SufMonitor:
    """SUF of the robot in its current stance, for the safety supervisor's loop.

    Args:
        rm: the controller's model (``wbc.model.build_model(load_description(...))``).
        end_effector: frame where the disturbance force acts; None: the arm's end-effector
            if any, else the base frame (a push on the torso).
        method: one of :data:`suf.methods.METHODS` ("exact" by default).
        mu: friction coefficient; None: the description's ``friction``.
        tau_max: (n_joints,) torque limits [N·m]; None: ``rm.tau_max_Nm``.
        limit_blas: set numpy's OpenBLAS to one thread (process-wide; see :mod:`suf.blas`),
            which keeps small products fast on a loaded machine.
        warm_start: start each exact solve from the previous tick's (module docstring).
        warm_max_jump: largest change of any component of ``q`` since the previous tick
            (base position [m], quaternion components, joint angles [rad]) that still
            warm-starts; a larger jump is solved cold.
    """

    def __init__(self, rm: Any, end_effector: str | None = None, method: str = "exact",
                 mu: float | None = None, tau_max: FloatArray | None = None,
                 limit_blas: bool = True, warm_start: bool = True,
                 warm_max_jump: float = 0.1) -> None:
        if method not in METHODS:
            raise SufInputError(f"method: expected one of {', '.join(METHODS)}, "
                                f"got {method!r}")
        if end_effector is None:
            fid = rm.end_effector_frame_id
            end_effector = str(rm.model.frames[fid if fid is not None
                                               else rm.base_frame_id].name)
        if not rm.model.existFrame(end_effector):
            raise SufInputError(f"end_effector: no frame {end_effector!r} in the model")
        self.rm = rm
        self.end_effector = end_effector
        self.method = method
        self.mu = float(rm.desc.friction if mu is None else mu)
        self.tau_max = np.array(rm.tau_max_Nm if tau_max is None else tau_max, dtype=float)
        if self.tau_max.shape != (rm.n_joints,):
            raise SufInputError(f"tau_max: expected {rm.n_joints} limits [N·m], "
                                f"got shape {self.tau_max.shape}")
        if not (np.isfinite(warm_max_jump) and warm_max_jump >= 0.0):
            raise SufInputError(f"warm_max_jump: expected a finite value >= 0, "
                                f"got {warm_max_jump!r}")
        self.warm_start = bool(warm_start)
        self.warm_max_jump = float(warm_max_jump)
        self._sets: dict[tuple[str, ...], _ContactSet] = {}
        self._last_key: tuple[str, ...] | None = None
        self._ray_lp: RayLP | None = None
        if limit_blas:
            limit_blas_threads(1)

    def _entry(self, contacts: Sequence[str]) -> tuple[ProblemBuilder, SufSolver]:
        st = self._state(tuple(contacts))
        return st.builder, st.solver

    def _state(self, key: tuple[str, ...]) -> _ContactSet:
        entry = self._sets.get(key)
        if entry is None:
            if not key:
                raise SufInputError("contacts: at least one contact is needed")
            if len(set(key)) != len(key):
                raise SufInputError(f"contacts: duplicate names in {list(key)}")
            known = self.rm.contact_names
            for i, n in enumerate(key):
                if n not in known:
                    raise SufInputError(f"contacts[{i}]: unknown contact {n!r} "
                                        f"(known: {', '.join(known)})")
            builder = ProblemBuilder(self.rm.model, wbc_contacts(self.rm, key),
                                     self.end_effector, self.mu, self.tau_max)
            entry = _ContactSet(builder, make_solver(self.method))
            self._sets[key] = entry
        return entry

    def prepare(self, contacts: Sequence[str]) -> None:
        """Preallocate the builder and solver of a contact set (optional; else first use)."""
        self._entry(contacts)

    def compute(self, q: FloatArray, contacts: Sequence[str],
                v: FloatArray | None = None, a: FloatArray | None = None,
                support_direction: FloatArray | None = None) -> SufResult:
        """SUF [N] at configuration ``q`` with ``contacts`` in stance.

        Args:
            q: (nq,) pinocchio configuration (base position [m], quaternion x,y,z,w, joints
                [rad] in ``rm.joint_names`` order), base in world.
            contacts: names from ``rm.contact_names`` (feet and prongs on the ground).
            v: optional (nv,) velocity (static if None), pinocchio's convention.
            a: optional (nv,) desired acceleration (static if None).
            support_direction: optional world direction (need not be unit): the largest
                force along it that the stance rejects (the rejectable-force polytope's
                extent along the ray, the ``single`` metric) is added as
                ``info["support_N"]`` [N] (0 if not even a small force is; NaN if the LP
                failed), from the same problem.

        Returns:
            :class:`SufResult`; ``time_ms`` includes building the matrices; ``direction`` is
            the worst force direction (world, force on the robot); exact: ``info["warm"]``
            says whether the tick was warm-started.
        """
        import time

        t0 = time.perf_counter()
        key = tuple(contacts)
        st = self._state(key)
        q = np.asarray(q, dtype=float)
        if q.shape != (self.rm.nq,) or not np.all(np.isfinite(q)):
            raise SufInputError(f"q: expected {self.rm.nq} finite values, got shape {q.shape}")
        prob = st.builder.build(q, v, a)
        solver = st.solver
        if isinstance(solver, ExactSolver):
            warm = None
            if (self.warm_start and key == self._last_key and st.warm is not None
                    and st.q is not None
                    and float(np.abs(q - st.q).max()) <= self.warm_max_jump):
                warm = st.warm
            # Until this solve succeeds, the next tick starts cold.
            self._last_key = None
            res = solver.solve(prob, warm=warm)
            st.warm = res.info.pop("warm_start", None)
            st.q = q.copy()
        else:
            self._last_key = None
            res = solver.solve(prob)
        self._last_key = key
        if support_direction is not None:
            res.info["support_N"] = self._support(prob, support_direction)
        res.time_ms = (time.perf_counter() - t0) * 1e3
        res.info["end_effector"] = self.end_effector
        res.info["contacts"] = list(contacts)
        return res

    def _support(self, prob: Any, direction: FloatArray) -> float:
        d = np.asarray(direction, dtype=float).reshape(3)
        if not (np.isfinite(d).all() and float(np.linalg.norm(d)) > 1e-9):
            raise SufInputError("support_direction: expected a finite non-zero 3-vector")
        if self._ray_lp is None:
            self._ray_lp = RayLP()
        self._ray_lp.load(prob)
        out = self._ray_lp.ray(d)
        if out.status != "optimal":
            return 0.0 if out.status == "infeasible" else float("nan")
        return max(0.0, float(out.value))

    def case_dict(self, q: FloatArray, contacts: Sequence[str]) -> dict[str, Any]:
        """A case file (:mod:`suf.case`) with the same model, contacts and limits as ``compute``.

        The contacts become sphere contacts (centre in the foot link or the base, radius).
        """
        desc = self.rm.desc
        name = desc.urdf_path.name
        if name not in _CASE_URDF:
            raise SufInputError(f"urdf: {name} has no case-file name (known: "
                                f"{', '.join(_CASE_URDF)})")
        out: list[dict[str, Any]] = []
        prongs = {p.name: p for p in desc.prongs}
        for n in contacts:
            if n in prongs:
                p = prongs[n]
                out.append({"parent": desc.base_link, "name": n, "radius": p.tip_radius_m,
                            "position": [float(x) for x in p.tip_position_m]})
            elif n in self.rm.foot_spheres:
                sph = self.rm.foot_spheres[n]
                out.append({"parent": n, "name": n, "radius": sph.radius_m,
                            "position": [float(x) for x in sph.offset_m]})
            else:
                raise SufInputError(f"contacts: unknown contact {n!r}")
        return {"urdf": _CASE_URDF[name], "q": [float(x) for x in q], "contacts": out,
                "end_effector": self.end_effector, "mu": self.mu,
                "tau_max": [float(x) for x in self.tau_max]}
